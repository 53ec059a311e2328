"""The classical baseline: least squares from known loads, ``F ≈ Z Cᵀ + c₀``.

Every sample needs its load measured externally (mass, orientation), and the errors of those
measurements enter the fit directly; shape from motion avoids them.

``degree=2`` fits ``F ≈ c + U Cᵀ + φ₂(U) Qᵀ`` on the bias-free counts ``U = Z - z0``: every
monomial of degree <= 2, cross terms included (the span of scikit-learn's
``PolynomialFeatures(2)``), for sensors that are not linear (3-D printed flexures, skins). The
reference ``z0`` is that of the linear fit; ``c`` is the load the polynomial gives there.
"""

from __future__ import annotations

import numpy as np

from calibration._validation import as_matrix, check_fitted
from calibration.exceptions import CalibrationError, RankDeficiencyError
from calibration.model import Calibration, default_axes, default_units, quadratic_monomials

__all__ = ["LeastSquaresCalibrator"]


class LeastSquaresCalibrator:
    """Linear (or quadratic) calibration from paired readings and known loads.

    Parameters
    ----------
    bias: also fit the offset (``z0``); otherwise readings are assumed bias-free.
    ridge: Tikhonov weight ``λ`` on ``C`` (and ``Q``): ``min ‖F - Z Cᵀ - c₀‖² + λ ‖C‖²`` (on
        centred data; degree 2: ``+ λ ‖Q‖²``, the features centred, as scikit-learn's ``Ridge``).
    degree: 1 (linear in the counts) or 2 (every monomial of degree <= 2 of the bias-free
        counts, ``p + p (p + 1) / 2`` features: 44 for 8 gauges, plus the offset).
    planar: with 3 load columns, name them ``fx, fy, tz`` (planar sensor) instead of forces.
    force_unit: unit of the load columns (torques get ``force_unit·m``).

    Fitted attributes
    -----------------
    calibration_: :class:`Calibration`, ``matrix_ (m, p)``, ``bias_ (p,)`` (degree 2 also
        ``quadratic_ (m, p (p + 1) / 2)`` and ``offset_ (m,)``).
    diagnostics_: ``rank``, ``singular_values`` of the (centred) readings (degree 2: of the
        centred features, columns scaled to unit norm when ``ridge=0``), ``n_features``,
        ``residual_rms (m,)``.
    """

    def __init__(self, bias: bool = True, ridge: float = 0.0, planar: bool = False,
                 force_unit: str = "N", degree: int = 1) -> None:
        self.bias = bias
        self.ridge = ridge
        self.planar = planar
        self.force_unit = force_unit
        self.degree = degree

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
        if isinstance(self.degree, bool) or self.degree not in (1, 2):
            raise CalibrationError(
                f"degree={self.degree!r}; use 1 (linear in the counts) or 2 (quadratic, cross "
                "terms included)."
            )
        m = F.shape[1]
        need = m + (1 if self.bias else 0)
        if n < need:
            raise RankDeficiencyError(
                f"{n} samples cannot determine a {m}-output calibration"
                f"{' with bias' if self.bias else ''}: at least {need} are needed (and many "
                "more to average out noise)."
            )
        C, f_mean, z_mean, rank, s = _solve(Z, F, self.ridge, self.bias, "readings")
        C = C.T
        if self.bias:
            offset = f_mean - C @ z_mean  # F ≈ C z + offset  →  z0 = -C⁺ offset
            z0 = -np.linalg.pinv(C) @ offset
        else:
            z0 = np.zeros(p)
        poly: dict = {}
        n_features = p
        if self.degree == 2:
            C, Q, c, rank, s, n_features = self._fit_quadratic(Z - z0, F)
            poly = {"quadratic_": Q, "offset_": c}
        axes = default_axes(m, planar=self.planar)
        self.calibration_ = Calibration(
            matrix_=C,
            bias_=z0,
            axes=axes,
            units=default_units(axes, self.force_unit),
            frame="sensor",
            metadata={"method": "least_squares", "bias": self.bias, "ridge": self.ridge,
                      "degree": self.degree, "n_samples": n},
            **poly,
        )
        residual = F - self.calibration_.apply(Z)
        self.diagnostics_ = {
            "rank": rank,
            "singular_values": s,
            "n_features": n_features,
            "residual_rms": np.sqrt(np.mean(residual**2, axis=0)),
        }
        return self

    def _fit_quadratic(self, U: np.ndarray, F: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, np.ndarray, int]:
        """``F (n, m) ≈ c + U Cᵀ + φ₂(U) Qᵀ`` on ``U (n, p)``: ``C (m, p)``, ``Q (m, q)``,
        ``c (m,)`` (zero without bias), the rank and singular values of the (centred) features
        ``Φ = [U φ₂(U)] (n, p + q)``, and ``p + q``.

        The minimum-norm least-squares (``λ = 0``) or ridge solution, as scikit-learn's
        ``LinearRegression`` / ``Ridge`` on ``PolynomialFeatures(2, include_bias=False)``. With
        ``λ = 0`` the columns are equilibrated first (counts and counts² differ by ~1e4; the
        solution does not change, its rounding does)."""
        n, p = U.shape
        Phi = np.hstack([U, quadratic_monomials(U)])
        k = Phi.shape[1]
        need = k + (1 if self.bias else 0)
        if n < need:
            raise RankDeficiencyError(
                f"{n} samples cannot determine a degree-2 calibration of {p} gauges: its {k} "
                f"monomials{' and the offset' if self.bias else ''} need at least {need} "
                "samples (and many more to average out noise); record more, or use degree=1."
            )
        B, f_mean, phi_mean, rank, s = _solve(Phi, F, self.ridge, self.bias,
                                              "readings' monomials", equilibrate=self.ridge == 0)
        c = f_mean - phi_mean @ B if self.bias else np.zeros(F.shape[1])
        return B[:p].T, B[p:].T, c, rank, s, k

    def predict(self, Z: np.ndarray) -> np.ndarray:
        """Loads ``(n, m)`` from raw counts ``Z (n, p)``."""
        check_fitted(self)
        return self.calibration_._apply(Z, "predicting")


def _solve(A: np.ndarray, F: np.ndarray, ridge: float, center: bool, what: str,
           equilibrate: bool = False
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, np.ndarray]:
    """``B (k, m)`` minimising ``‖F_c - A_c B‖² + λ ‖B‖²`` on the numerical range of the
    (centred when ``center``) features ``A (n, k)``, ``F (n, m)``: ``B = V diag(s / (s² + λ))
    Uᵀ F_c``; also the means of ``F (m,)`` and ``A (k,)`` (zeros without centring), the rank and
    the singular values ``s`` (of the columns scaled to unit norm with ``equilibrate``, which
    changes the rounding, not the least-squares solution; use it only with ``λ = 0``)."""
    n, k = A.shape
    if center:
        a_mean, f_mean = A.mean(axis=0), F.mean(axis=0)
        Ac, Fc = A - a_mean, F - f_mean
    else:
        a_mean, f_mean = np.zeros(k), np.zeros(F.shape[1])
        Ac, Fc = A, F
    scale = np.ones(k)
    if equilibrate:
        norms = np.linalg.norm(Ac, axis=0)
        scale = np.where(norms > 0, norms, 1.0)
    U, s, Vt = np.linalg.svd(Ac / scale if equilibrate else Ac, full_matrices=False)
    keep = s > s[0] * max(n, k) * np.finfo(float).eps
    rank = int(np.sum(keep))
    m = F.shape[1]
    if rank < m:
        raise RankDeficiencyError(
            f"the {what} span only {rank} independent directions but {m} load axes are "
            "fitted: the loads do not excite every axis. Vary their directions (and, for "
            "torques, their moment arms)."
        )
    filt = np.where(keep, s / (s**2 + ridge), 0.0)
    B = ((Vt.T * filt) @ (U.T @ Fc)) / scale[:, None]
    return B, f_mean, a_mean, rank, s
