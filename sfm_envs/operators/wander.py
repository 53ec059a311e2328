"""Controllers for ``sfm_envs/Wander-v0``: the teacher (a careful human) and a naive avoider.

Both have SB3's policy interface, ``predict(obs, state=None, episode_start=None,
deterministic=True) -> (action, state)``, act on the observation alone (ranges, encoder wheel
speeds, bumper, stall flag; never the pose), and return ``(2,)`` float32 wheel speeds in [-1, 1]
(or ``(1, 2)`` for a batch of one). ``sfm_envs.operators.make_operator(env, "wander")`` returns a
:class:`WanderTeacher`; :func:`make_naive_controller` a :class:`NaiveAvoider`.

Geometry used by both: ray ``k`` of ``n`` looks at bearing ``b_k = 2 pi k / n`` (rad, CCW from
the front); the range in metres from the robot's surface is ``d_k = ranges_k * max_range``; a
wheel-speed action ``(l, r)`` gives forward speed ``v = (l + r) / 2`` and turn rate
``omega = (r - l) / (2 h)`` in action units, ``h = WHEEL_SEPARATION / 2``.

The teacher, :class:`WanderTeacher`
-----------------------------------
A careful human teleoperator with a joystick, watching the robot. Modes:

``cruise``
    Drive at ``cruise`` (0.6 of full speed), slowing down as the nearest obstacle in the front
    +-45 degrees gets closer than ``slow_distance`` (0.7 m; down to 0.25 of cruise). Steer
    towards open space: the turn rate is ``k_open`` times the bearing of the range-weighted
    mean direction of the front +-90 degrees (weights ``d_k^2``; ``k_open`` 1.5), minus
    ``k_avoid`` (5) times the lateral push ``sum_k w_k sin(b_k)`` of the obstacles closer than
    ``avoid_distance`` (0.4 m; ``w_k = (1 - d_k / avoid_distance)^2``), both scaled by
    ``cruise``, plus a slow random meander (an Ornstein-Uhlenbeck turn rate with standard
    deviation ``meander_std`` = 0.3 and correlation time ``meander_time`` = 3 s).
``back``
    On a stall, a bump, or a *jam*, back up at ``back_speed`` (0.4) for 0.6-1.2 s (drawn), or
    until the rear +-45 degrees is closer than 0.1 m. A jam is what a watching human sees: the
    robot's dead-reckoned position (integrated from the encoder speeds in the observations) has
    stayed within ``jam_radius`` (0.2 m) for ``jam_time`` (4 s), or the front is closer than
    5 cm for 1 s.
``turn``
    Then turn in place towards the side with more open space (the larger sum of ranges, left
    half vs right half) by 60-150 degrees (drawn; 150-210 after three escapes within 20 s: the
    operator turns round), measured by dead reckoning, and at least until the front +-30 degrees
    is clear for 0.5 m; then cruise again.

Human imperfection: the teacher acts on the observation ``delay_steps`` old (default 4 steps,
0.2 s at 20 Hz, a human reaction time), the meander is always present (a seeded property of the
operator), and with ``deterministic=False`` white noise (``noise_std``, 0.05 of full speed) is
added to each wheel. Escape durations, turn angles and the meander come from the operator's own
generator (``seed``). Delay, meander (the base class's wander), noise and seeding are the shared
plumbing of :class:`sfm_envs.operators.base.Operator`.

Operator styles, :class:`WanderStyle`
-------------------------------------
Real demonstrators differ. ``WanderTeacher(env, style=WanderStyle.draw(s))`` (or ``style=s``, an
int seed; or a dict of the fields) is one seeded *operator style*: cruise speed 0.4-0.8, back-up
speed 0.3-0.5, slow-down distance 0.5-0.9 m, reaction delay 2-8 steps (0.1-0.4 s), back-up
duration drawn from ``[a, b]`` s with ``a`` in 0.4-0.9 and ``b - a`` in 0.3-0.8, turn angle drawn
from ``[c, e]`` degrees with ``c`` in 45-90 and ``e - c`` in 45-100, turn preference ``open``
(today's: the side with more open space; drawn with probability 1/2), ``left`` or ``right``
(1/4 each: always that way), and jam patience ``jam_time`` 2.5-6 s (the dead-reckoned jam rule).
``style=None`` (the default) is today's teacher, bit for bit: ``WanderStyle()`` holds its values
(:data:`STYLE_RANGES` the ranges drawn from). A style's fields take precedence over the
teacher's keyword arguments of the same name.

The naive controller, :class:`NaiveAvoider`
-------------------------------------------
A Braitenberg-style reactive avoider that never backs up: forward speed ``v = cruise * clip((f -
stop_distance) / (slow_distance - stop_distance), v_min, 1)`` with ``f`` the nearest range in the
front +-45 degrees and ``v_min = 0.2 > 0``; turn rate ``omega = -k_avoid * cruise * sum_k w_k
sin(b_k)`` (``k_avoid`` 6) with ``w_k = (1 - d_k / avoid_distance)^2`` for rays closer than
``avoid_distance`` (0.5 m): it turns away from the nearer side. No memory, no delay, no noise,
no reaction to the bumper or the stall flag. Where the pushes from both sides balance, or where
the ring does not see the obstacle at all (a 5 cm wall met end-on between two rays, 22.5 degrees
apart with 16 rays), it keeps creeping forward into it. A round robot that can turn on the spot
is not trapped by a dead end's shape alone: inside a U the naive avoider usually turns round
(measured: out of 0.42-0.6 m wide Us in 7-12 s); it jams at wall ends, in wedges and corners.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from sfm_envs.assets.make_wander_robot_urdf import WHEEL_RADIUS, WHEEL_SEPARATION
from sfm_envs.envs.wander import WanderEnv
from sfm_envs.envs.wander.rays import ray_bearings, sector
from sfm_envs.operators.base import Operator, unwrap_env
from sfm_envs.robots.wander_robot import MAX_WHEEL_SPEED

__all__ = ["WanderTeacher", "WanderStyle", "STYLE_RANGES", "TURN_PREFERENCES", "NaiveAvoider",
           "make_wander_operator", "make_naive_controller"]

_HALF_TRACK = WHEEL_SEPARATION / 2
_V_MAX = MAX_WHEEL_SPEED * WHEEL_RADIUS  # m/s at action 1


def _wander_env(env: gym.Env) -> WanderEnv:
    return unwrap_env(env, WanderEnv, "Wander-v0", "a wander controller")


class _RangeGeometry:
    """Ray bearings and sector masks of an environment."""

    def __init__(self, base: WanderEnv) -> None:
        self.n = base.n_rays
        self.max_range = base.max_range
        self.bearing = ray_bearings(self.n)  # (-pi, pi]
        self.sin = np.sin(self.bearing)
        self.cos = np.cos(self.bearing)
        self.front45 = sector(self.n, np.pi / 4)
        self.front30 = sector(self.n, np.pi / 6)
        self.front90 = sector(self.n, np.pi / 2)
        self.rear45 = np.abs(self.bearing) >= 3 * np.pi / 4 - 1e-9
        self.left = (self.bearing > 0) & (self.bearing < np.pi)
        self.right = self.bearing < 0

    def metres(self, ranges: np.ndarray) -> np.ndarray:
        return np.asarray(ranges, dtype=float) * self.max_range


def _wheels(v: float, omega: float) -> np.ndarray:
    """Wheel actions ``(l, r)`` for forward speed ``v`` and turn rate ``omega`` (action units)."""
    return np.array([v - omega * _HALF_TRACK, v + omega * _HALF_TRACK])


#: how an operator picks the side to turn to after backing up
TURN_PREFERENCES = ("open", "left", "right")
#: the ranges :meth:`WanderStyle.draw` samples uniformly (``back_time``: the lower end and the
#: width of the drawn duration's interval, s; ``turn_angle`` the same in degrees)
STYLE_RANGES: dict[str, tuple[float, float]] = {
    "cruise": (0.4, 0.8), "back_speed": (0.3, 0.5), "slow_distance": (0.5, 0.9),
    "delay_steps": (2, 8), "back_time_low": (0.4, 0.9), "back_time_width": (0.3, 0.8),
    "turn_angle_low": (45.0, 90.0), "turn_angle_width": (45.0, 100.0), "jam_time": (2.5, 6.0),
}


@dataclasses.dataclass(frozen=True)
class WanderStyle:
    """One demonstrator's style (module docstring: *Operator styles*). The defaults are today's
    teacher; :meth:`draw` samples a plausible one from :data:`STYLE_RANGES`.

    ``cruise``, ``back_speed`` (fractions of full wheel speed), ``slow_distance`` (m),
    ``delay_steps`` (reaction delay, steps), ``back_time`` (s) and ``turn_angle`` (degrees):
    the ``(low, high)`` intervals the back-up duration and the turn angle of each escape are drawn
    from, ``turn_preference`` (one of :data:`TURN_PREFERENCES`), ``jam_time`` (s), ``seed``: the
    seed it was drawn with (``None``: not drawn).
    """

    cruise: float = 0.6
    back_speed: float = 0.4
    slow_distance: float = 0.7
    delay_steps: int = 4
    back_time: tuple[float, float] = (0.6, 1.2)
    turn_angle: tuple[float, float] = (60.0, 150.0)
    turn_preference: str = "open"
    jam_time: float = 4.0
    seed: int | None = None

    def __post_init__(self) -> None:
        if self.turn_preference not in TURN_PREFERENCES:
            raise ValueError(f"turn_preference={self.turn_preference!r}: one of "
                             f"{TURN_PREFERENCES}.")
        for name in ("back_time", "turn_angle"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(f"{name}={getattr(self, name)!r}: need 0 < low <= high.")
            object.__setattr__(self, name, (float(lo), float(hi)))
        if int(self.delay_steps) < 0 or self.jam_time <= 0:
            raise ValueError(f"delay_steps={self.delay_steps!r} must be >= 0 and "
                             f"jam_time={self.jam_time!r} > 0.")

    @classmethod
    def draw(cls, seed: int) -> WanderStyle:
        """A seeded style, every field uniform within :data:`STYLE_RANGES` (the turn preference
        ``open`` with probability 1/2, ``left`` and ``right`` 1/4 each)."""
        rng = np.random.default_rng([int(seed), 0x57A1E])
        r = STYLE_RANGES

        def u(key: str) -> float:
            return float(rng.uniform(*r[key]))

        back_lo, back_w = u("back_time_low"), u("back_time_width")
        turn_lo, turn_w = u("turn_angle_low"), u("turn_angle_width")
        lo, hi = r["delay_steps"]
        return cls(cruise=round(u("cruise"), 3), back_speed=round(u("back_speed"), 3),
                   slow_distance=round(u("slow_distance"), 3),
                   delay_steps=int(rng.integers(int(lo), int(hi) + 1)),
                   back_time=(round(back_lo, 2), round(back_lo + back_w, 2)),
                   turn_angle=(round(turn_lo, 1), round(turn_lo + turn_w, 1)),
                   turn_preference=str(rng.choice(TURN_PREFERENCES, p=[0.5, 0.25, 0.25])),
                   jam_time=round(u("jam_time"), 2), seed=int(seed))

    @classmethod
    def coerce(cls, style: WanderStyle | int | Mapping[str, Any] | None) -> WanderStyle | None:
        """``None``, a style, a seed (:meth:`draw`) or a dict of fields (:meth:`as_dict`)."""
        if style is None or isinstance(style, WanderStyle):
            return style
        if isinstance(style, Mapping):
            fields = {f.name for f in dataclasses.fields(cls)}
            unknown = sorted(set(style) - fields)
            if unknown:
                raise ValueError(f"style: unknown field(s) {unknown}; fields {sorted(fields)}.")
            kw = dict(style)
            for name in ("back_time", "turn_angle"):
                if name in kw:
                    kw[name] = tuple(kw[name])
            return cls(**kw)
        if isinstance(style, (int, np.integer)) and not isinstance(style, bool):
            return cls.draw(int(style))
        raise TypeError(f"style={style!r}: a WanderStyle, a seed (int) or a dict of fields.")

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready fields (tuples as lists), e.g. for a dataset's metadata."""
        return {k: list(v) if isinstance(v, tuple) else v
                for k, v in dataclasses.asdict(self).items()}

    def teacher_kwargs(self) -> dict[str, Any]:
        """The :class:`WanderTeacher` keyword arguments this style sets."""
        d = dataclasses.asdict(self)
        d.pop("seed")
        d["delay_steps"] = int(d["delay_steps"])
        return d


class NaiveAvoider(Operator):
    """The reactive avoider that never backs up (module docstring). Stateless, deterministic."""

    label = "naive"
    batch_key = "ranges"

    def __init__(
        self,
        env: gym.Env,
        cruise: float = 0.6,
        v_min: float = 0.2,
        stop_distance: float = 0.1,
        slow_distance: float = 0.7,
        avoid_distance: float = 0.5,
        k_avoid: float = 6.0,
    ) -> None:
        base = _wander_env(env)
        if not (0 < v_min <= 1 and 0 < cruise <= 1):
            raise ValueError(f"cruise={cruise!r} and v_min={v_min!r} must be within (0, 1].")
        super().__init__(base.dt, seed=None)
        self.geom = _RangeGeometry(base)
        self.cruise, self.v_min = float(cruise), float(v_min)
        self.stop_distance, self.slow_distance = float(stop_distance), float(slow_distance)
        self.avoid_distance, self.k_avoid = float(avoid_distance), float(k_avoid)

    def _act(self, obs: dict[str, np.ndarray], deterministic: bool) -> np.ndarray:
        """Wheel speeds ``(2,)``; the same with ``deterministic=False`` (no noise)."""
        g = self.geom
        d = g.metres(obs["ranges"])
        front = float(d[g.front45].min())
        scale = (front - self.stop_distance) / (self.slow_distance - self.stop_distance)
        v = self.cruise * min(max(scale, self.v_min), 1.0)
        w = np.clip(1.0 - d / self.avoid_distance, 0.0, None) ** 2
        omega = -self.k_avoid * float(w @ g.sin) * self.cruise
        return _wheels(v, omega)


class WanderTeacher(Operator):
    """The scripted human-like wanderer that escapes stalls and jams (module docstring).

    Parameters (speeds in action units, fractions of full wheel speed; distances in m; times s)
    ----------
    env:
        A ``Wander-v0`` environment (wrapped or not).
    seed:
        Seeds the meander, the noise and the drawn escape durations and turn angles.
    delay_steps:
        Reaction delay in environment steps (>= 0).
    noise_std:
        White noise on each wheel when ``deterministic=False``.
    meander_std, meander_time:
        The OU meander of the turn rate (action units of ``omega``) and its correlation time.
    back_time, turn_angle:
        ``(low, high)`` of the uniform back-up duration (s) and turn angle (degrees) drawn for
        each escape (150-210 degrees when turning round).
    turn_preference:
        ``"open"`` (the side with more open space), ``"left"`` or ``"right"``.
    style:
        A :class:`WanderStyle` (or a seed to draw one, or a dict of its fields) whose fields
        replace the arguments of the same names; ``None``: the arguments as given.
    """

    label = "wander"
    batch_key = "ranges"

    def __init__(
        self,
        env: gym.Env,
        seed: int | None = 0,
        delay_steps: int = 4,
        noise_std: float = 0.05,
        meander_std: float = 0.3,
        meander_time: float = 3.0,
        cruise: float = 0.6,
        back_speed: float = 0.4,
        slow_distance: float = 0.7,
        avoid_distance: float = 0.4,
        k_open: float = 1.5,
        k_avoid: float = 5.0,
        jam_radius: float = 0.2,
        jam_time: float = 4.0,
        back_time: tuple[float, float] = (0.6, 1.2),
        turn_angle: tuple[float, float] = (60.0, 150.0),
        turn_preference: str = "open",
        style: WanderStyle | int | Mapping[str, Any] | None = None,
    ) -> None:
        base = _wander_env(env)
        #: the operator style (``None``: the keyword arguments as given)
        self.style = WanderStyle.coerce(style)
        if self.style is not None:
            kw = self.style.teacher_kwargs()
            cruise, back_speed, slow_distance = kw["cruise"], kw["back_speed"], \
                kw["slow_distance"]
            delay_steps, jam_time = kw["delay_steps"], kw["jam_time"]
            back_time, turn_angle = kw["back_time"], kw["turn_angle"]
            turn_preference = kw["turn_preference"]
        if turn_preference not in TURN_PREFERENCES:
            raise ValueError(f"turn_preference={turn_preference!r}: one of {TURN_PREFERENCES}.")
        for name, value in (("cruise", cruise), ("back_speed", back_speed)):
            if not (0 < value <= 1):
                raise ValueError(f"{name}={value!r} must be within (0, 1].")
        self.jam_steps = max(1, int(round(jam_time / base.dt)))
        # the meander is the base class's wander, a scalar turn rate
        super().__init__(base.dt, seed=seed, delay_steps=delay_steps, ou_shape=None,
                         ou_std=meander_std)
        # libm's exp (np.exp differs in the last bit for some arguments): the same episodes as
        # before the operators shared a base class
        self.set_ou_alpha(math.exp(-self.dt / float(meander_time)))
        self.env = base
        self.geom = _RangeGeometry(base)
        self.noise_std = float(noise_std)
        self.meander_std = float(meander_std)
        self.cruise, self.back_speed = float(cruise), float(back_speed)
        self.slow_distance, self.avoid_distance = float(slow_distance), float(avoid_distance)
        self.k_open, self.k_avoid = float(k_open), float(k_avoid)
        self.jam_radius = float(jam_radius)
        self.back_time = (float(back_time[0]), float(back_time[1]))
        self.turn_angle = (float(turn_angle[0]), float(turn_angle[1]))
        self.turn_preference = str(turn_preference)
        self.reset()

    # -- interface -------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the episode (call at every ``env.reset``; ``episode_start`` does it too)."""
        super().reset()
        self.mode = "cruise"
        self._timer = 0
        self._turn_left = True
        self._turn_goal = 0.0
        self._turned = 0.0
        self._close_steps = 0
        self._x = self._y = self._th = 0.0
        self._trail: deque[tuple[float, float]] = deque(maxlen=self.jam_steps + 1)
        self._escapes: deque[int] = deque(maxlen=3)
        #: number of escape manoeuvres started this episode
        self.n_escapes = 0

    def _act(self, seen: dict[str, np.ndarray], deterministic: bool) -> np.ndarray:
        """Wheel speeds ``(2,)`` for the delayed observation ``seen``."""
        self._dead_reckon(seen)
        action = self._decide(seen)  # uses the meander of the previous step
        self._ou_step()
        if not deterministic:
            action = action + self.noise_std * self._white(2)
        return action

    # -- internals -------------------------------------------------------------------------
    def _dead_reckon(self, obs: dict[str, np.ndarray]) -> None:
        """Integrate the encoder speeds in ``obs`` (the operator's sense of the motion)."""
        left, right = obs["wheel_speed"] * _V_MAX
        v = 0.5 * (left + right)
        self._th += (right - left) / WHEEL_SEPARATION * self.dt
        self._x += v * math.cos(self._th) * self.dt
        self._y += v * math.sin(self._th) * self.dt
        if self.mode == "turn":
            self._turned += abs(right - left) / WHEEL_SEPARATION * self.dt
        self._trail.append((self._x, self._y))

    def _jammed(self, d: np.ndarray) -> bool:
        g = self.geom
        self._close_steps = self._close_steps + 1 if d[g.front45].min() < 0.05 else 0
        if self._close_steps >= int(round(1.0 / self.dt)):
            return True
        if len(self._trail) <= self.jam_steps:
            return False
        x0, y0 = self._trail[0]
        return max(math.hypot(x - x0, y - y0) for x, y in self._trail) < self.jam_radius

    def _start_escape(self, d: np.ndarray) -> None:
        g = self.geom
        self.mode = "back"
        self.n_escapes += 1
        self._escapes.append(self.steps)
        self._timer = int(round(self._rng.uniform(*self.back_time) / self.dt))
        if self.turn_preference == "open":
            self._turn_left = bool(d[g.left].sum() >= d[g.right].sum())
        else:
            self._turn_left = self.turn_preference == "left"
        turn_round = len(self._escapes) == 3 and \
            (self.steps - self._escapes[0]) * self.dt < 20.0
        lo, hi = (150.0, 210.0) if turn_round else self.turn_angle
        self._turn_goal = math.radians(self._rng.uniform(lo, hi))
        self._trail.clear()
        self._close_steps = 0

    def _decide(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        g = self.geom
        d = g.metres(obs["ranges"])
        trouble = obs["stalled"][0] > 0.5 or obs["bump"][0] > 0.5
        if self.mode == "cruise":
            if trouble or self._jammed(d):
                self._start_escape(d)
            else:
                return self._cruise(d)
        if self.mode == "back":
            self._timer -= 1
            if self._timer <= 0 or d[g.rear45].min() < 0.1:
                self.mode = "turn"
                self._turned = 0.0
            else:
                return _wheels(-self.back_speed, 0.0)
        # turn in place
        done = self._turned >= self._turn_goal and d[g.front30].min() > 0.5
        if done or self._turned > 2 * math.pi:
            self.mode = "cruise"
            self._trail.clear()
            return self._cruise(d)
        omega = (1.0 if self._turn_left else -1.0) * 0.5 / _HALF_TRACK
        return _wheels(0.0, omega)

    def _cruise(self, d: np.ndarray) -> np.ndarray:
        g = self.geom
        front = float(d[g.front45].min())
        v = self.cruise * min(max((front - 0.15) / (self.slow_distance - 0.15), 0.25), 1.0)
        w2 = d[g.front90] ** 2
        open_bearing = math.atan2(float(w2 @ g.sin[g.front90]), float(w2 @ g.cos[g.front90]))
        w = np.clip(1.0 - d / self.avoid_distance, 0.0, None) ** 2
        omega = self.k_open * open_bearing * self.cruise \
            - self.k_avoid * float(w @ g.sin) * self.cruise + self._ou
        return _wheels(v, omega)


def make_wander_operator(env: gym.Env, **kwargs: Any) -> WanderTeacher:
    """The teacher for ``Wander-v0``; ``kwargs`` go to :class:`WanderTeacher`."""
    return WanderTeacher(env, **kwargs)


def make_naive_controller(env: gym.Env, **kwargs: Any) -> NaiveAvoider:
    """The naive reactive avoider for ``Wander-v0``; ``kwargs`` go to :class:`NaiveAvoider`."""
    return NaiveAvoider(env, **kwargs)
