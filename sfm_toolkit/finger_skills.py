"""FingerPress-v0 skills: the pressing primitive's defaults and the scoring of presses.

Found by :mod:`sfm_toolkit.skills` from a dataset's environment id (``ENV_ID``).

The demonstrations (``sfm-record sfm_envs/FingerPress-v0 --task press``) are the scripted
:class:`sfm_envs.operators.PressOperator`: presses of 1.5 s (lift-off and move, ramp up, hold,
ramp down) to peaks log-uniform in 0.5-30 N, with new press directions and wrist angles each
press. That operator is **open loop** (its plan runs on time, it never reads the sensors), so no
primitive ``a = K s + b`` on the sensor reproduces its sequence of presses: what a linear
sensorimotor primitive can learn is the force law ``f = K s + b`` around the demonstrated
contacts, whose closed loop is one press that approaches, touches and settles at a force.

Defaults (:data:`FINGER_DEFAULTS`): sensor a's raw counts (``gauges_a``) at the current step
(``lags=0``), one primitive for the operator's label ``press``, fitted by ridge least squares
with ``ridge=0.1`` and kept within the 3-97 % envelope of the demonstrated actions. Why
(``benchmarks/finger_skill.py`` measures the result): the actions are the operator's plan, not a
function of the readings (TLS spreads that error over the gauges and inflates the gains: the
replay chattered between 0 and 35 N); the direction and wrist targets of each press are not
predictable from the force at all; with ``ridge=1e-3`` the closed loop depended on the
demonstration (one demonstration settled at 1-2 N, another of the same size never touched),
with ``ridge=0.1`` both settled at about 3 N within 0.2 s. Joint positions among the features
made the primitive copy the pose it had caused (the causal confusion seen with Wander's wheel
speeds) and drift into 42 N presses.

Scoring (:func:`run_policy`, :func:`press_stats`): an episode of ``steps`` steps is cut into
windows of one operator press (:data:`PRESS_STEPS`, 150 steps); per window the peak normal
contact force (N, ``info["contact_normal_force"]``) and the mean over its steps in contact.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from sfm_toolkit.skills import SkillDefaults

__all__ = ["ENV_ID", "FINGER_DEFAULTS", "PRESS_STEPS", "skill_defaults", "PressWindow",
           "PressSummary", "press_stats", "run_policy", "replay_report"]

ENV_ID = "sfm_envs/FingerPress-v0"
#: Steps of one operator press (``PressOperator.press_time`` 1.5 s at 100 Hz).
PRESS_STEPS = 150
FINGER_DEFAULTS = SkillDefaults(
    env_id=ENV_ID, source=__name__, obs_keys=("gauges_a",), lags=0, use_labels=True,
    extractor={"fit": "ls", "ridge": 0.1, "action_envelope": 0.03},
    why="the press's force law on sensor a, least squares, module docstring")


def skill_defaults(env_kwargs: dict[str, Any]) -> SkillDefaults:
    """The extraction defaults for a FingerPress-v0 dataset (any coupling or friction)."""
    return FINGER_DEFAULTS


@dataclass(frozen=True)
class PressWindow:
    """One press window: ``peak`` and ``mean`` normal force (N; the mean over the steps in
    contact, ``nan`` if none) and ``contact`` (the share of its steps in contact)."""

    peak: float
    mean: float
    contact: float


def press_stats(normal_force: np.ndarray, window: int = PRESS_STEPS) -> list[PressWindow]:
    """Per ``window``-step window of ``normal_force (T,)`` N (a trailing partial window is left
    out): :class:`PressWindow`."""
    F = np.asarray(normal_force, dtype=float)
    out = []
    for k in range(len(F) // int(window)):
        w = F[k * window:(k + 1) * window]
        touch = w > 0.0
        out.append(PressWindow(float(w.max()), float(w[touch].mean()) if touch.any()
                               else float("nan"), float(touch.mean())))
    return out


@dataclass
class PressSummary:
    """Press windows of a policy over several seeds (``windows[i]``: seed ``seeds[i]``)."""

    env_id: str
    env_kwargs: dict[str, Any]
    policy: str
    seeds: list[int]
    windows: list[list[PressWindow]]
    first_contact: list[int | None]

    def per_seed(self, name: str) -> np.ndarray:
        """``(n_seeds,)``: the mean over each seed's windows of ``peak``, ``mean`` or
        ``contact`` (nan-aware)."""
        return np.array([np.nanmean([getattr(w, name) for w in ws]) if ws else np.nan
                         for ws in self.windows])

    def describe(self) -> str:
        touched = sum(c is not None for c in self.first_contact)

        def spread(name: str) -> str:
            v = self.per_seed(name)
            return f"{np.nanmean(v):.2f} ± {np.nanstd(v):.2f}"

        return (f"{self.policy} on {self.env_id} {self.env_kwargs}: {touched}/{len(self.seeds)} "
                f"seeds reached contact; per {PRESS_STEPS}-step press window (mean ± std over "
                f"seeds): peak normal force {spread('peak')} N, mean in contact "
                f"{spread('mean')} N, share of steps in contact {spread('contact')}")


def run_policy(env: gym.Env, policy: Any, seeds: Sequence[int], deterministic: bool = True,
               name: str | None = None, env_id: str = ENV_ID,
               env_kwargs: dict[str, Any] | None = None,
               on_step: Callable[[gym.Env], None] | None = None,
               steps: int = 4 * PRESS_STEPS) -> PressSummary:
    """Run ``policy`` (SB3 ``predict``) for ``steps`` steps from ``env.reset(seed=s)`` per seed
    (FingerPress-v0 never ends by itself) and score its press windows; ``on_step(env)`` after
    every step."""
    windows, first = [], []
    for seed in seeds:
        obs, _ = env.reset(seed=int(seed))
        start, F = True, []
        for _ in range(int(steps)):
            action, _ = policy.predict(obs, episode_start=start, deterministic=deterministic)
            start = False
            obs, _, terminated, truncated, info = env.step(np.asarray(action).reshape(-1))
            if on_step is not None:
                on_step(env)
            F.append(float(info["contact_normal_force"]))
            if terminated or truncated:
                break
        F_arr = np.array(F)
        windows.append(press_stats(F_arr))
        first.append(int(np.argmax(F_arr > 0)) if np.any(F_arr > 0) else None)
    return PressSummary(env_id, dict(env_kwargs or {}), name or type(policy).__name__,
                        [int(s) for s in seeds], windows, first)


def replay_report(library: Any, episodes: int = 10, seed: int = 1000,
                  env_kwargs: dict[str, Any] | None = None, render_mode: str | None = None,
                  video: Any = None) -> str:
    """``sfm-skills replay sfm_envs/FingerPress-v0 skills.json``: the press windows pooled and
    per seed, and the share of steps each primitive acted."""
    from sfm_toolkit.skills import replay

    summary, used = replay(ENV_ID, library, episodes=episodes, seed=seed, env_kwargs=env_kwargs,
                           render_mode=render_mode, video=video)
    lines = [summary.describe()] + ([f"wrote {video}"] if video is not None else [])
    lines.append("steps acted by each primitive: "
                 + ", ".join(f"{k} {100 * v:.0f} %" for k, v in used.items()))
    for s, ws, c in zip(summary.seeds, summary.windows, summary.first_contact, strict=True):
        lines.append(f"  seed {s}: first contact at step {c}, per window peak "
                     + ", ".join(f"{w.peak:.1f}" for w in ws) + " N, mean in contact "
                     + ", ".join(f"{w.mean:.1f}" for w in ws) + " N")
    return "\n".join(lines)
