"""Accuracy measures for calibrations, always on held-out predictions (never matrix entries:
for ``p > d`` many calibration matrices fit the same data).

* :func:`table1` — the paper's Table-1 protocol: a known load slowly reoriented; mean measured
  magnitude, error in % of the true magnitude, and ``acc``, the standard deviation of the
  smoothed magnitude (a measure of shape accuracy; 0 is ideal).
* :func:`rmse_per_axis`, :func:`percent_of_full_scale` — held-out errors.
* :func:`frame_free_rmse` — RMSE after the best rotation/reflection and scale are fitted on the
  test set itself: it measures the shape alone, so an unaligned shape-from-motion result can be
  compared with anything.
"""

from __future__ import annotations

import numpy as np

from calibration._validation import as_matrix

__all__ = [
    "table1",
    "smoothed_magnitude",
    "rmse_per_axis",
    "percent_of_full_scale",
    "frame_free_rmse",
    "best_similarity",
]


def smoothed_magnitude(F: np.ndarray, window: int = 10) -> np.ndarray:
    """``‖f_i‖`` of ``F (n, d)`` smoothed by a centred moving average of ``window`` samples
    (``(n - window + 1,)``: only full windows)."""
    F = as_matrix("F", F, before="computing errors")
    mag = np.linalg.norm(F, axis=1)
    window = int(max(1, min(window, mag.size)))
    kernel = np.ones(window) / window
    return np.convolve(mag, kernel, mode="valid")


def table1(F_measured: np.ndarray, true_magnitude: float, window: int = 10) -> dict[str, float]:
    """The paper's Table-1 figures for a load of ``true_magnitude`` reoriented slowly.

    ``F_measured (n, d)``: forces predicted by a calibration along the reorientation.
    Returns ``mean`` (N), ``error_pct`` (``|mean - true| / true`` in %) and ``acc`` (standard
    deviation of the magnitude smoothed over ``window`` samples, N).
    """
    if not np.isfinite(true_magnitude) or true_magnitude <= 0:
        raise ValueError(f"true_magnitude={true_magnitude!r} must be a positive number (N).")
    smooth = smoothed_magnitude(F_measured, window)
    mean = float(np.mean(np.linalg.norm(np.asarray(F_measured, dtype=float), axis=1)))
    return {
        "mean": mean,
        "error_pct": 100.0 * abs(mean - true_magnitude) / true_magnitude,
        "acc": float(np.std(smooth)),
    }


def rmse_per_axis(F_pred: np.ndarray, F_true: np.ndarray) -> np.ndarray:
    """Root-mean-square error of each column, ``(m,)``, in the loads' units."""
    P = as_matrix("F_pred", F_pred, before="computing errors")
    T = as_matrix("F_true", F_true, cols=P.shape[1], before="computing errors")
    if P.shape != T.shape:
        raise ValueError(f"F_pred {P.shape} and F_true {T.shape} must have the same shape.")
    return np.sqrt(np.mean((P - T) ** 2, axis=0))


def percent_of_full_scale(errors: np.ndarray, full_scale: np.ndarray | float) -> np.ndarray:
    """``100 * errors / full_scale`` (per axis when ``full_scale`` is ``(m,)``)."""
    return 100.0 * np.asarray(errors, dtype=float) / np.asarray(full_scale, dtype=float)


def best_similarity(F_pred: np.ndarray, F_true: np.ndarray) -> tuple[float, np.ndarray]:
    """``s, R`` minimising ``‖F_true - s F_pred Rᵀ‖`` with ``R ∈ O(d)`` (rotation or mirror)."""
    P = as_matrix("F_pred", F_pred, before="computing errors")
    T = as_matrix("F_true", F_true, cols=P.shape[1], before="computing errors")
    W, sv, Xt = np.linalg.svd(T.T @ P)
    R = W @ Xt
    s = float(sv.sum() / np.sum(P * P))
    return s, R


def frame_free_rmse(F_pred: np.ndarray, F_true: np.ndarray) -> float:
    """RMSE per component after the best rotation/reflection and scale (no translation: a bias
    error is a shape error). ``F_pred, F_true (n, d)``, forces only."""
    s, R = best_similarity(F_pred, F_true)
    resid = np.asarray(F_true, dtype=float) - s * np.asarray(F_pred, dtype=float) @ R.T
    return float(np.sqrt(np.mean(resid**2)))
