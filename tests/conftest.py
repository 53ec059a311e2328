"""Shared helpers for the calibration tests: load generators and noise-free sensors.

Kept as session-scoped fixtures (plain functions inside) so hypothesis tests can use them too.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from sfm_envs.sensors import StrainGaugeSensor

#: The proof-mass weight used throughout (N): 1 kg under standard gravity.
G = 9.81


def unit_sphere(rng: np.random.Generator, n: int) -> np.ndarray:
    """``(n, 3)`` directions drawn uniformly over the whole sphere."""
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def hemisphere(rng: np.random.Generator, n: int) -> np.ndarray:
    """``(n, 3)`` directions uniform over the upper hemisphere (their mean is far from 0)."""
    v = unit_sphere(rng, n)
    v[:, 2] = np.abs(v[:, 2])
    return v


def wrench(F: np.ndarray, arm: np.ndarray | None = None) -> np.ndarray:
    """``(n, 6)`` wrenches ``[f, r × f]`` of forces ``F (n, 3)`` acting at ``arm`` (default 0)."""
    F = np.atleast_2d(np.asarray(F, dtype=float))
    if arm is None:
        return np.c_[F, np.zeros_like(F)]
    return np.c_[F, np.cross(np.asarray(arm, dtype=float), F)]


def clean_sensor(seed: int = 0) -> StrainGaugeSensor:
    """A noise-free, unquantized sensor: its readings are exactly ``z0 + Sᵀ w``."""
    return StrainGaugeSensor(seed=seed, noise_std=0.0, quantize=False)


@pytest.fixture(scope="session")
def loads() -> SimpleNamespace:
    """The helpers above, as one namespace: ``loads.sphere(rng, n)``, ``loads.wrench(F, r)``..."""
    return SimpleNamespace(G=G, sphere=unit_sphere, hemisphere=hemisphere, wrench=wrench,
                           clean_sensor=clean_sensor)
