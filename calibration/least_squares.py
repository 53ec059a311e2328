"""The classical baseline: least squares from known loads, ``F ≈ Z Cᵀ + c₀``.

Every sample needs its load measured externally (mass, orientation), and the errors of those
measurements enter the fit directly; shape from motion avoids them.
"""

from __future__ import annotations

import numpy as np

from calibration._validation import as_matrix, check_fitted
from calibration.exceptions import CalibrationError, RankDeficiencyError
from calibration.model import Calibration, default_axes, default_units

__all__ = ["LeastSquaresCalibrator"]


class LeastSquaresCalibrator:
    """Linear calibration from paired readings and known loads.

    Parameters
    ----------
    bias: also fit the offset (``z0``); otherwise readings are assumed bias-free.
    ridge: Tikhonov weight ``λ`` on ``C``: ``min ‖F - Z Cᵀ - c₀‖² + λ ‖C‖²`` (on centred data).
    planar: with 3 load columns, name them ``fx, fy, tz`` (planar sensor) instead of forces.
    force_unit: unit of the load columns (torques get ``force_unit·m``).

    Fitted attributes
    -----------------
    calibration_: :class:`Calibration`, ``matrix_ (m, p)``, ``bias_ (p,)``.
    diagnostics_: ``rank``, ``singular_values`` of the (centred) readings, ``residual_rms (m,)``.
    """

    def __init__(self, bias: bool = True, ridge: float = 0.0, planar: bool = False,
                 force_unit: str = "N") -> None:
        self.bias = bias
        self.ridge = ridge
        self.planar = planar
        self.force_unit = force_unit

    def fit(self, Z: np.ndarray, F: np.ndarray) -> LeastSquaresCalibrator:
        """``Z (n, p)`` raw counts, ``F (n, m)`` known loads (m = 2, 3 or 6)."""
        Z = as_matrix("Z", Z, min_rows=2)
        F = as_matrix("F", F, cols=(2, 3, 6))
        n, p = Z.shape
        if F.shape[0] != n:
            raise CalibrationError(
                f"Z has {n} samples but F has {F.shape[0]}; give one known load per reading."
            )
        if not np.isfinite(self.ridge) or self.ridge < 0:
            raise CalibrationError(f"ridge={self.ridge!r} must be a finite number >= 0.")
        m = F.shape[1]
        need = m + (1 if self.bias else 0)
        if n < need:
            raise RankDeficiencyError(
                f"{n} samples cannot determine a {m}-output calibration"
                f"{' with bias' if self.bias else ''}: at least {need} are needed (and many "
                "more to average out noise)."
            )
        if self.bias:
            z_mean, f_mean = Z.mean(axis=0), F.mean(axis=0)
            Zc, Fc = Z - z_mean, F - f_mean
        else:
            Zc, Fc = Z, F
        U, s, Vt = np.linalg.svd(Zc, full_matrices=False)
        tol = s[0] * max(n, p) * np.finfo(float).eps
        rank = int(np.sum(s > tol))
        if rank < m:
            raise RankDeficiencyError(
                f"the readings span only {rank} independent directions but {m} load axes are "
                "fitted: the loads do not excite every axis. Vary their directions (and, for "
                "torques, their moment arms)."
            )
        # C^T = V diag(s / (s² + λ)) U^T F: least squares (λ = 0) or ridge, on the numerical range.
        keep = s > tol
        filt = np.where(keep, s / (s**2 + self.ridge), 0.0)
        Ct = (Vt.T * filt) @ (U.T @ Fc)
        C = Ct.T
        if self.bias:
            offset = f_mean - C @ z_mean  # F ≈ C z + offset  →  z0 = -C⁺ offset
            z0 = -np.linalg.pinv(C) @ offset
        else:
            z0 = np.zeros(p)
        residual = F - (Z - z0) @ C.T
        axes = default_axes(m, planar=self.planar)
        self.calibration_ = Calibration(
            matrix_=C,
            bias_=z0,
            axes=axes,
            units=default_units(axes, self.force_unit),
            frame="sensor",
            metadata={"method": "least_squares", "bias": self.bias, "ridge": self.ridge,
                      "n_samples": n},
        )
        self.diagnostics_ = {
            "rank": rank,
            "singular_values": s,
            "residual_rms": np.sqrt(np.mean(residual**2, axis=0)),
        }
        return self

    def predict(self, Z: np.ndarray) -> np.ndarray:
        """Loads ``(n, m)`` from raw counts ``Z (n, p)``."""
        check_fitted(self)
        return self.calibration_._apply(Z, "predicting")
