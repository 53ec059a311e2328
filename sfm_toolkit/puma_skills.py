"""PUMA skills (``sfm_envs/PumaWrist-v0``): extraction defaults per task, the damping operators'
true raw-count controller, a mating operator with labels, episodes of the contact tasks scored,
and the re-tare transform. Found by :mod:`sfm_toolkit.skills` from a dataset's environment id.

Defaults (:func:`skill_defaults`, per recorded ``task``)
-------------------------------------------------------
``guarded_move`` and ``accommodate`` (also the mating, recorded as ``accommodate``): the raw
gauge counts, the reaction delay estimated from the data (``lags="auto"``), the unsupervised
TLS fit (``sfm-skills extract DATASET`` as before; the damping operators are exactly linear in
the counts, below). ``calibrate`` records calibration poses, not a skill: no defaults.

The true controller (``sfm_envs/PumaWrist-v0``, ``control="twist"``)
-------------------------------------------------------------------
The damping operator (``sfm_envs.operators.DampingOperator``) commands the TCP twist
``u = K_d (w - w_ref)`` from its own wrench estimate ``w = T C (z_seen - z_tare)``, where

* ``C (6, p)`` is the sensor's *true* calibration (``sensor.true_calibration_matrix``, counts ->
  N, N·m at the sensor origin), ``z_tare (p,)`` the first reading of the episode (the reset
  observation), ``z_seen`` the reading ``d = delay_steps`` steps old (``z_(t-d)``, and ``z_0``
  while fewer than ``d`` steps have passed);
* ``T = [[I, 0], [-[r_tcp]x, I]] (6, 6)`` moves the wrench from the sensor origin to the TCP
  (``r_tcp = TCP_OFFSET``, 8 cm along the tool axis: ``tau_tcp = tau - r_tcp x f``);
* ``w_ref = (0, 0, -f_ref, 0, 0, 0)``.

The action is the twist over the full-scale speeds, ``a = D^-1 u`` with ``D = diag(v_max (x3),
omega_max (x3))``, plus the operator's wander (and white noise when recorded stochastically),
clipped to [-1, 1]. Hence, in raw counts,

    a_t = K z_(t-d) + b,   K = D^-1 K_d T C  (6, p),   b = -K z_tare - D^-1 K_d w_ref  (6,).

``K`` has rank 3 for a guarded move (``K_d`` acts on forces only) and 6 for accommodation. The
tare puts the episode's gravity load (the tool's weight in the sensor frame) into ``b``. The
reaction delay is accounted for by pairing each action with the observation ``d`` steps
earlier: a single delay ``lags=[d]`` in the extractor (``sfm_toolkit.skills.estimate_delay``
picks ``d`` as the delay whose fitted primitive predicts held-out actions best).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from sfm_envs.envs.puma_wrist import FORCE_LIMIT, FORCE_TARGET
from sfm_envs.operators import ACCOMMODATE_KD, GUARDED_MOVE_KD, DampingOperator
from sfm_envs.robots.puma import TCP_OFFSET

__all__ = ["ENV_ID", "TASK_DEFAULTS", "skill_defaults", "replay_report", "TrueController",
           "true_controller", "MatingOperator", "mating_device", "EpisodeOutcome",
           "ReplaySummary", "run_policy", "TaredPolicy"]

ENV_ID = "sfm_envs/PumaWrist-v0"
#: Extraction defaults per recorded task (``SkillDefaults`` fields; module docstring).
TASK_DEFAULTS: dict[str, dict[str, Any]] = {
    task: {"obs_keys": ("gauges",), "lags": "auto", "use_labels": False, "extractor": {},
           "why": "raw counts, reaction delay from the data; the damping operator is linear in "
                  "them"}
    for task in ("guarded_move", "accommodate")}


def skill_defaults(env_kwargs: dict[str, Any]) -> Any:
    """The ``sfm_toolkit.skills.SkillDefaults`` for a dataset recorded with ``env_kwargs``
    (its ``task``, default ``calibrate``: no defaults, ``None``)."""
    from sfm_toolkit.skills import SkillDefaults

    task = str(env_kwargs.get("task", "calibrate"))
    if task not in TASK_DEFAULTS:
        return None
    return SkillDefaults(env_id=ENV_ID, source=__name__, task=task, **TASK_DEFAULTS[task])


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


@dataclass(frozen=True)
class TrueController:
    """``a_t = clip(K z_(t-d) + offset - K z_tare)``: a damping operator in raw counts.

    ``K (6, p)`` action per count, ``offset (6,)`` the action at zero wrench error
    (``-D^-1 K_d w_ref``), ``delay_steps`` the reaction delay ``d`` (module docstring).
    """

    K: np.ndarray
    offset: np.ndarray
    delay_steps: int

    def bias(self, z_tare: np.ndarray) -> np.ndarray:
        """``b (6,) = offset - K z_tare`` for an episode whose first reading is ``z_tare (p,)``."""
        return self.offset - self.K @ np.asarray(z_tare, dtype=float)

    def actions(self, Z: np.ndarray, clip: bool = True) -> np.ndarray:
        """The operator's actions ``(T, 6)`` (without wander and noise) for one episode's
        readings ``Z (T, p)``, each chosen from the reading ``d`` steps earlier (``Z[0]`` tares)."""
        Z = np.asarray(Z, dtype=float)
        seen = Z[np.maximum(np.arange(len(Z)) - self.delay_steps, 0)]
        A = seen @ self.K.T + self.bias(Z[0])
        return np.clip(A, -1.0, 1.0) if clip else A


def true_controller(
    env: gym.Env,
    task: str | None = None,
    K_d: np.ndarray | None = None,  # noqa: N803 - the paper's symbol
    f_ref: float = FORCE_TARGET,
    delay_steps: int = 4,
    operator: DampingOperator | None = None,
) -> TrueController:
    """The raw-count controller ``(K, b)`` of a PUMA damping operator (module docstring).

    ``env``: a ``PumaWrist-v0`` (wrapped or not) in twist control; its ``unwrapped.sensor`` gives
    the true calibration. ``task`` (``"guarded_move"`` or ``"accommodate"``, default the env's)
    picks the default gains ``K_d``; an ``operator`` given instead supplies ``K_d``, ``f_ref``
    and ``delay_steps``.
    """
    base = env.unwrapped
    if getattr(base, "control", None) != "twist":
        raise ValueError(
            f"true_controller needs PumaWrist-v0 with control='twist' (got "
            f"{getattr(base, 'control', None)!r}): in joint-velocity control the operator's "
            "action goes through the arm's Jacobian and is not linear in the counts."
        )
    if operator is not None:
        K_d, f_ref, delay_steps = operator.K_d, operator.f_ref, operator.delay_steps
    elif K_d is None:
        task = base.task if task is None else task
        if task not in ("guarded_move", "accommodate"):
            raise ValueError(f"task={task!r}: the damping operators are 'guarded_move' and "
                             "'accommodate'.")
        K_d = GUARDED_MOVE_KD if task == "guarded_move" else ACCOMMODATE_KD
    K_d = np.asarray(K_d, dtype=float)
    T = np.eye(6)
    T[3:, :3] = -_skew(TCP_OFFSET)
    C = base.sensor.true_calibration_matrix
    D_inv = 1.0 / np.array([base.max_linear_speed] * 3 + [base.max_angular_speed] * 3)
    K = D_inv[:, None] * (K_d @ T @ C)
    w_ref = np.array([0.0, 0.0, -float(f_ref), 0.0, 0.0, 0.0])
    return TrueController(K=K, offset=-D_inv * (K_d @ w_ref), delay_steps=int(delay_steps))


class MatingOperator(DampingOperator):
    """Flat-plate mating: a guarded move, then rotational accommodation once contact is felt.

    The operator approaches with :data:`GUARDED_MOVE_KD` (label ``"guarded_move"``) and switches
    for good to :data:`ACCOMMODATE_KD` (label ``"accommodate"``) when its own (delayed) estimate
    of the axial force first reaches ``switch_fraction * f_ref``. Other settings as
    ``DampingOperator`` (delay, wander, noise).
    """

    def __init__(self, env: gym.Env, seed: int | None = 0, switch_fraction: float = 0.5,
                 **kwargs: Any) -> None:
        super().__init__(env, "accommodate", seed=seed, **kwargs)
        if not 0.0 < switch_fraction <= 1.5:
            raise ValueError(f"switch_fraction={switch_fraction!r} must be in (0, 1.5].")
        self.switch_fraction = float(switch_fraction)
        self._switched = False
        self.label = "guarded_move"

    def reset(self) -> None:
        """Forget the episode: back to the guarded move."""
        super().reset()
        self._switched = False
        self.label = "guarded_move"

    def _command(self, obs: dict[str, np.ndarray]) -> tuple[np.ndarray, str]:
        w = self.wrench_estimate(obs["gauges"])
        if not self._switched and -w[2] >= self.switch_fraction * self.f_ref:
            self._switched = True
            self.label = "accommodate"
        K_d = ACCOMMODATE_KD if self._switched else GUARDED_MOVE_KD
        return K_d @ (w - self.w_ref), "twist"


def mating_device(seed: int = 0, stochastic: bool = True, **kwargs: Any) -> Any:
    """A recording device (``sfm_envs.recording.record(device=...)``) of :class:`MatingOperator`
    (``stochastic``: with the operator's white command noise)."""
    from sfm_envs.teleop.base import ScriptedDevice

    return lambda env: ScriptedDevice(env, operator=MatingOperator(env, seed=seed, **kwargs),
                                      deterministic=not stochastic)


# -- running a policy in an environment ------------------------------------------------------
@dataclass(frozen=True)
class EpisodeOutcome:
    """One episode of a contact task: ``success`` (the env's ``is_success``: the target force
    held, and for accommodation the plate flat), the peak and final axial contact force (N),
    ``exceeded`` (the peak above ``FORCE_LIMIT``), the final tilt error (degrees; accommodate)."""

    seed: int
    success: bool
    steps: int
    peak_force: float
    final_force: float
    exceeded: bool
    final_tilt_deg: float | None


@dataclass
class ReplaySummary:
    """Outcomes of a policy over several random starts (seeds) of one environment."""

    env_id: str
    env_kwargs: dict[str, Any]
    policy: str
    episodes: list[EpisodeOutcome]

    @property
    def success_rate(self) -> float:
        return float(np.mean([e.success for e in self.episodes])) if self.episodes else 0.0

    @property
    def exceeded(self) -> int:
        return int(sum(e.exceeded for e in self.episodes))

    def describe(self) -> str:
        n = len(self.episodes)
        ok = sum(e.success for e in self.episodes)
        peak = max((e.peak_force for e in self.episodes), default=float("nan"))
        text = (f"{self.policy} on {self.env_id} {self.env_kwargs}: {ok}/{n} successful "
                f"({100 * self.success_rate:.0f} %), {self.exceeded} over the force limit "
                f"({FORCE_LIMIT:g} N), peak force {peak:.1f} N, median steps "
                f"{np.median([e.steps for e in self.episodes]):.0f}")
        tilts = [e.final_tilt_deg for e in self.episodes if e.final_tilt_deg is not None]
        if tilts:
            text += f", final tilt median {np.median(tilts):.2f} deg, max {max(tilts):.2f} deg"
        return text


def run_policy(
    env: gym.Env,
    policy: Any,
    seeds: Sequence[int],
    deterministic: bool = True,
    name: str | None = None,
    env_id: str = "",
    env_kwargs: dict[str, Any] | None = None,
    on_step: Any = None,
) -> ReplaySummary:
    """Run ``policy`` (SB3 ``predict(obs, state, episode_start, deterministic)``) for one
    episode per seed of a contact task (``env.reset(seed=seed)`` draws the gap, tilt and pose).

    ``episode_start=True`` is passed on each episode's first step, so operators, primitives'
    history buffers and gates reset; ``on_step(env)`` is called after every step (rendering).
    """
    out = []
    for seed in seeds:
        obs, info = env.reset(seed=int(seed))
        state, start, peak, steps = None, True, 0.0, 0
        while True:
            action, state = policy.predict(obs, state=state, episode_start=start,
                                           deterministic=deterministic)
            start = False
            obs, _, terminated, truncated, info = env.step(np.asarray(action).reshape(-1))
            steps += 1
            if on_step is not None:
                on_step(env)
            if "contact_force" not in info:
                raise ValueError("run_policy scores the contact tasks (info['contact_force']); "
                                 f"got an environment without it: {env}.")
            peak = max(peak, float(info["contact_force"]))
            if terminated or truncated:
                break
        tilt = info.get("tilt_error")
        out.append(EpisodeOutcome(
            seed=int(seed), success=bool(info.get("is_success", False)), steps=steps,
            peak_force=peak, final_force=float(info["contact_force"]),
            exceeded=peak > FORCE_LIMIT,
            final_tilt_deg=None if tilt is None else float(np.degrees(tilt))))
    return ReplaySummary(env_id, dict(env_kwargs or {}), name or type(policy).__name__, out)


class TaredPolicy:
    """Re-tares a library policy on every episode's first observation (a frame change).

    A primitive in raw counts carries the gravity load of its training set-up in its offset
    ``b = b_0 - K z_tare``. In another set-up (a wall instead of a table: the tool horizontal, so
    gravity acts along another sensor axis) the first reading differs; this wrapper feeds the
    policy ``s_t + (s_ref - s_0)`` with ``s_ref (d_s,)`` the training set-up's mean first reading
    (``library.metadata["first_observation"]``), i.e. ``b' = b + K (s_ref - s_0)``, so the
    contact load is measured from the new rest load as the operator's own tare does. The surface
    relative to the tool is the same (the tool is oriented toward it), so ``K`` itself is
    unchanged: in the tool frame the frame change ``K' = R K R^T`` has ``R = I``.
    """

    def __init__(self, library: Any, env: gym.Env | None = None) -> None:
        ref = library.metadata.get("first_observation")
        if ref is None or np.shape(ref) != (library.d_s,):
            raise ValueError("the library has no metadata['first_observation'] (d_s,) to tare "
                              "against; extract it with sfm_toolkit.skills.extract.")
        self.library = library
        self.reference = np.asarray(ref, dtype=float)
        self.policy = library.policy(env)
        self._offset: np.ndarray | None = None
        dims = library.obs_dims or (library.d_s,)
        self._slices = dict(zip(library.obs_keys or (), np.split(np.arange(library.d_s),
                                                                 np.cumsum(dims)[:-1]),
                                strict=False))

    @property
    def last_primitive(self) -> np.ndarray:
        return self.policy.last_primitive

    def predict(self, obs: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """SB3 signature; ``episode_start`` (or the first call) takes the new tare."""
        s = np.concatenate([np.asarray(obs[k], dtype=float).reshape(-1) for k in self._slices])
        if self._offset is None or (episode_start is not None and bool(np.any(episode_start))):
            self._offset = self.reference - s
        shifted = dict(obs)
        for k, idx in self._slices.items():
            shifted[k] = (s[idx] + self._offset[idx]).reshape(np.shape(obs[k]))
        return self.policy.predict(shifted, state, episode_start, deterministic)


def replay_report(library: Any, episodes: int = 10, seed: int = 1000,
                  env_kwargs: dict[str, Any] | None = None, render_mode: str | None = None,
                  video: Any = None, workers: int = 1, ray: str | None = None) -> str:
    """``sfm-skills replay sfm_envs/PumaWrist-v0 skills.json``: successes, force limit, peak
    force, the share of steps each primitive acted and one line per episode; ``workers`` local
    processes or ``ray`` (an address) score the episodes in parallel, with the same figures."""
    from sfm_toolkit.skills import replay

    summary, used = replay(ENV_ID, library, episodes=episodes, seed=seed, env_kwargs=env_kwargs,
                           render_mode=render_mode, video=video, workers=workers, ray=ray)
    lines = [summary.describe()]
    if video is not None:
        lines.append(f"wrote {video}")
    lines.append("steps acted by each primitive: "
                 + ", ".join(f"{k} {100 * v:.0f} %" for k, v in used.items()))
    for e in summary.episodes:
        tilt = "" if e.final_tilt_deg is None else f", tilt {e.final_tilt_deg:.2f} deg"
        lines.append(f"  seed {e.seed}: {'success' if e.success else 'FAILED'} after {e.steps} "
                     f"steps, peak {e.peak_force:.1f} N, final {e.final_force:.1f} N{tilt}")
    return "\n".join(lines)
