"""The scripted pressing operator of ``sfm_envs/FingerPress-v0`` (``make_operator(env, "press")``).

:class:`PressOperator` presses the two fingertips together in a sequence of *presses*, each
``press_time`` s long (default 1.5 s = 150 steps at 100 Hz):

1. **move** (35 %): at the force ``f_low`` (default -0.5 N: finger b lifts off, about 1 mm in
   dome mode; 0 N in ujoint mode) the press direction and all four wrist angles blend (raised
   cosine) to the new press's values, so the domes do not slide under load and static friction
   stores no tangential force for the next press (resting in contact at 0 N instead raised the
   median friction torque of 0.5-5 N presses from 1.7 % to 2.6 % of ``R |f|`` at friction 0.5);
2. **ramp up** (25 %): raised cosine from ``f_low`` to the press's peak ``|f|``;
3. **hold** (15 %) at the peak; 4. **ramp down** (25 %) back to ``f_low``.

Per press (all drawn from the operator's seeded generator): the peak magnitude log-uniform in
``force_range`` (default 0.5 N to 30 N), stratified: every block of :data:`STRATA` (8) presses
has one peak in each of 8 log-spaced bins, in random order, so the whole range is covered in
any session of 8 presses or more; in ujoint mode the sign alternates (push, pull), so both
sensors see each direction and its opposite; the press direction uniform over the disc of the
direction cone (azimuth/elevation); each wrist angle uniform in ``±wrist_fraction`` of the
environment's ``wrist_range``. The wrists of both fingers change independently from press to
press, so the **relative orientation of the two sensor frames varies** during a session (the
identifiable case of :class:`calibration.CollaborativeCalibrator`); ``vary_wrists=False`` keeps
them at zero (constant relative orientation, the 9-dim null-space case).

Human-like imperfection: an Ornstein-Uhlenbeck tremor on the force (``tremor`` relative, 0.2 s
correlation) and on the direction (``direction_jitter`` rad), present also with
``deterministic=True`` (it is a seeded property of the hand); ``deterministic=False`` adds white
noise of the same size (the wander and noise plumbing is :mod:`sfm_envs.operators.base`'s; the
operator has no reaction delay). The direction jitter is 0 by default: with the domes in contact a
tangential tremor of the pushing finger is taken up by static friction (up to ``mu N``), and
0.005 rad (0.1 mm at the 2 cm lever) raised the median friction torque of 0.5-5 N presses from
1.7 % to 25 % of ``R |f|`` at friction 0.5. ``predict`` follows Stable-Baselines3.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from sfm_envs.envs.finger_press import FingerPressEnv
from sfm_envs.operators.base import Operator, unwrap_env

__all__ = ["PressOperator", "make_press_operator", "STRATA"]

#: Presses per block; each block has one peak magnitude in each of STRATA log-spaced bins.
STRATA = 8


def _blend(s: float) -> float:
    """Raised cosine 0 -> 1 on s in [0, 1]."""
    s = min(max(s, 0.0), 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * s)


class PressOperator(Operator):
    """Presses the fingertips together (module docstring for the plan).

    Parameters
    ----------
    env: a ``FingerPress-v0`` environment (wrapped or not).
    seed: seeds the plan and the tremor.
    force_range: ``(lo, hi)`` N, the peak magnitudes (stratified log-uniform).
    press_time: s per press.
    f_low: N, the force between presses (< 0 lifts off; dome coupling; always 0 in ujoint mode).
    wrist_fraction: wrist angles uniform in ``±wrist_fraction * env.wrist_range``.
    vary_wrists: move the wrists between presses (``False``: all wrist angles 0).
    tremor: relative OU force tremor (std); direction_jitter: rad (std) per axis.
    """

    label = "press"
    batch_key = "gauges_a"
    reseed_on_reset = True  # the same plan again for the same seed

    def __init__(
        self,
        env: gym.Env,
        seed: int | None = 0,
        force_range: tuple[float, float] = (0.5, 30.0),
        press_time: float = 1.5,
        f_low: float = -0.5,
        wrist_fraction: float = 1.0,
        vary_wrists: bool = True,
        tremor: float = 0.02,
        direction_jitter: float = 0.0,
    ) -> None:
        base = unwrap_env(env, FingerPressEnv, "FingerPress-v0", "the press operator")
        lo, hi = (float(v) for v in force_range)
        if not (0 < lo < hi <= base.max_force):
            raise ValueError(f"force_range={force_range!r} must satisfy 0 < lo < hi <= "
                             f"max_force={base.max_force} N.")
        if not press_time > 0 or not 0 <= wrist_fraction <= 1:
            raise ValueError(f"press_time={press_time!r} s must be > 0 and wrist_fraction="
                             f"{wrist_fraction!r} in [0, 1].")
        # the tremor is the base class's wander: (force, azimuth, elevation), unit std, 0.2 s
        super().__init__(base.sim.control_dt, seed=seed, ou_shape=(3,), ou_std=1.0,
                         ou_time=0.2)
        self.env = base
        self.force_range = (lo, hi)
        self.press_time = float(press_time)
        self.f_low = 0.0 if base.coupling == "ujoint" else float(f_low)
        self.wrist_fraction = float(wrist_fraction)
        self.vary_wrists = bool(vary_wrists)
        self.tremor = float(tremor)
        self.direction_jitter = float(direction_jitter)
        self.reset()

    def reset(self) -> None:
        """Start a new session (the same plan again for the same seed)."""
        super().reset()
        self._prev = np.zeros(6)  # (az, el, 4 wrists) normalised, of the previous press
        self._press_index = -1
        self._queue: list[float] = []
        self._new_press()

    def _new_press(self) -> None:
        rng = self._rng
        self._press_index += 1
        self._prev = getattr(self, "_cur", np.zeros(6)).copy()
        lo, hi = self.force_range
        if not self._queue:  # a block of STRATA presses, one per log-spaced magnitude bin
            edges = np.linspace(np.log(lo), np.log(hi), STRATA + 1)
            self._queue = list(np.exp(rng.uniform(edges[:-1], edges[1:]))[rng.permutation(STRATA)])
        mag = float(self._queue.pop())
        sign = -1.0 if (self.env.coupling == "ujoint" and self._press_index % 2) else 1.0
        # uniform over the disc of normalised (az, el)
        rad, ang = np.sqrt(rng.uniform()), rng.uniform(0.0, 2 * np.pi)
        wr = rng.uniform(-self.wrist_fraction, self.wrist_fraction, size=4)
        self._peak = sign * mag
        self._cur = np.r_[rad * np.cos(ang), rad * np.sin(ang),
                          wr if self.vary_wrists else np.zeros(4)]

    def plan(self) -> tuple[float, np.ndarray]:
        """The planned force (N, signed) and ``(az, el, yaw_a, pitch_a, yaw_b, pitch_b)``
        (normalised action units) at the current step, without imperfection."""
        t = self.steps * self.dt
        k = int(t // self.press_time)
        while k > self._press_index:
            self._new_press()
        s = (t - k * self.press_time) / self.press_time
        low = self.f_low  # 0 in ujoint mode, where pulls occur
        if s < 0.35:
            pose = self._prev + (self._cur - self._prev) * _blend(s / 0.35)
            return float(low), pose
        if s < 0.60:
            return float(low + (self._peak - low) * _blend((s - 0.35) / 0.25)), self._cur.copy()
        if s < 0.75:
            return float(self._peak), self._cur.copy()
        return float(self._peak + (low - self._peak) * _blend((s - 0.75) / 0.25)), self._cur.copy()

    def _act(self, seen: dict[str, np.ndarray], deterministic: bool) -> np.ndarray:
        """The action ``(7,)``: the plan with tremor; it does not look at the observation."""
        force, pose = self.plan()
        a = np.r_[0.0, pose]
        ou = self._ou_step()
        force *= 1.0 + self.tremor * ou[0]
        jitter = self.direction_jitter / self.env.direction_cone
        a[1:3] += jitter * ou[1:]
        if not deterministic:
            force *= 1.0 + self.tremor * self._white()
            a[1:3] += jitter * self._white(2)
        a[0] = force / self.env.max_force
        return a


def make_press_operator(env: gym.Env, **kwargs: Any) -> PressOperator:
    """:class:`PressOperator` for ``env``; ``kwargs`` go to its constructor."""
    return PressOperator(env, **kwargs)
