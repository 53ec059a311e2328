"""Synthetic switching demonstrations with a known truth, fitted once per session."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from primordial import SkillExtractor
from primordial.synthetic import make_primitives, simulate


def match_labels(found: np.ndarray, true: np.ndarray) -> tuple[dict[int, int], float]:
    """Best one-to-one map found label -> true label and the accuracy under it (-1 = wrong)."""
    kf, kt = int(found.max()) + 1, int(true.max()) + 1
    C = np.zeros((max(kf, 1), kt))
    for i in range(kf):
        for j in range(kt):
            C[i, j] = np.sum((found == i) & (true == j))
    r, c = linear_sum_assignment(-C)
    mapping = {int(a): int(b) for a, b in zip(r, c, strict=True)}
    mapped = np.array([mapping.get(int(v), -2) for v in found])
    return mapping, float(np.mean(mapped == true))


def excited_error(K_hat: np.ndarray, K_true: np.ndarray, E: np.ndarray) -> float:
    """``‖(K̂ - K) Eᵀ‖ / ‖K Eᵀ‖`` on the excited directions ``E (r, d_f)``."""
    return float(np.linalg.norm((K_hat - K_true) @ E.T) / np.linalg.norm(K_true @ E.T))


@pytest.fixture(scope="session")
def switching():
    """3 primitives, 8 sensors, 6 actions, 30 dB, 6,000 training steps in 3 sequences, fitted;
    a held-out set and an unseen 4th primitive from the same generator."""
    rng = np.random.default_rng(7)
    truth = make_primitives(rng, 4, 8, 6)
    S, A, z = simulate(rng, truth, 6000, snr_db=30, n_sequences=3, primitives=[0, 1, 2])
    ext = SkillExtractor().fit(S, A)
    S_ho, A_ho, z_ho = simulate(rng, truth, 3000, snr_db=30, primitives=[0, 1, 2])
    S_nov, A_nov, z_nov = simulate(rng, truth, 3000, snr_db=30, primitives=[0, 1, 3])
    return SimpleNamespace(truth=truth, S=S, A=A, z=z, ext=ext, lib=ext.library_,
                           held_out=(S_ho[0], A_ho[0], z_ho[0]),
                           novel=(S_nov[0], A_nov[0], z_nov[0]))
