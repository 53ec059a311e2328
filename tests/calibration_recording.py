"""What the ``sfm-calibrate`` tests share: the fast calibration sweep they record with, and
static-hold stand-ins for known loads picked from a recorded trial."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from sfm_envs.operators import CalibrateOperator
from sfm_envs.teleop.base import ScriptedDevice

#: ±x, ±y, ±z.
AXES = np.vstack([np.eye(3), -np.eye(3)])


def fast_sweep(env: gym.Env) -> ScriptedDevice:
    """A ``record()`` device factory: the scripted calibrate operator sweeping in 12 s and
    spinning at 2 rad/s."""
    return ScriptedDevice(env, operator=CalibrateOperator(env, seed=0, sweep_time=12.0,
                                                          spin_speed=2.0))


def axis_holds(trial: Any, directions: np.ndarray = AXES, samples: int | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """Per direction ``d (3,)``, the 5-sample averages of the trial's readings ``Z (k, p)`` and
    true forces ``F (k, 3)`` around the sample whose force points most nearly along ``d``
    (among the first ``samples``; all by default)."""
    f = trial.wrench[:samples, :3]
    u = f / np.linalg.norm(f, axis=1, keepdims=True)
    Z, F = [], []
    for d in directions:
        j = int(np.argmax(u @ d))
        sl = slice(max(0, j - 2), j + 3)
        Z.append(trial.Z[sl].mean(axis=0))
        F.append(trial.wrench[sl, :3].mean(axis=0))
    return np.array(Z), np.array(F)


def perturbed_holds(trial: Any, directions: np.ndarray = AXES, seed: int = 0
                    ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`axis_holds` with each force perturbed like a real reference: 0.3° about a random
    axis (``sfm_cli.calibrate.perturb_reference``, generator seeded ``seed``) and +0.2 % scale."""
    from sfm_cli.calibrate import perturb_reference

    Z, F = axis_holds(trial, directions)
    rng = np.random.default_rng(seed)
    return Z, 1.002 * perturb_reference(np.c_[F, np.zeros_like(F)], None, 0.3, 0.0, rng)[:, :3]
