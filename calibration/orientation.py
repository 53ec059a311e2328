"""Orientation and scale from a few known loads: scaled Procrustes over O(d).

Shape from motion leaves the force frame arbitrary up to an orthogonal matrix (a rotation *or a
reflection*) and the load magnitude at 1. Known pairs ``(u_k, f_k)``—unit-frame predictions and
the true loads—fix it::

    min over s > 0, R ∈ O(d) of  Σ_k ‖f_k - s R u_k‖²
    Fᵀ U = W Σ Xᵀ  →  R = W Xᵀ,  s = tr Σ / Σ_k ‖u_k‖²

Two loads (or any coplanar set) in 3-D leave the reflection through their plane undetermined:
``W diag(1, 1, -1) Xᵀ`` fits them equally well. Then a *prior* (a nominal calibration) decides,
or :class:`AmbiguousOrientationError` is raised; one of the two is never picked silently.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration.exceptions import AmbiguousOrientationError, DegenerateKnownLoadsError

__all__ = ["Alignment", "procrustes_align", "rotation_angle_deg"]

#: Known loads whose smallest singular value is below this fraction of the largest are coplanar
#: (3-D) or collinear (2-D) for the purpose of fixing handedness.
COPLANAR_TOL = 0.05


@dataclass(frozen=True)
class Alignment:
    """``f ≈ scale * R u``: ``R (d, d)`` orthogonal, ``scale`` in load units per unit."""

    R: np.ndarray
    scale: float
    rms_residual: float
    mirror_resolved_by: str  # "loads", "prior" or "not needed"

    @property
    def transform(self) -> np.ndarray:
        """``scale * R (d, d)``: multiply an arbitrary-frame calibration matrix on the left."""
        return self.scale * self.R


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation ``R (3, 3)`` (or ``(2, 2)``) in degrees; reflections are composed
    with a mirror first, so a pure mirror reads 180."""
    R = np.asarray(R, dtype=float)
    if R.shape == (2, 2):
        return float(np.degrees(abs(np.arctan2(R[1, 0], R[0, 0]))))
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def procrustes_align(
    U: np.ndarray,
    F: np.ndarray,
    *,
    prior_U: np.ndarray | None = None,
    prior_F: np.ndarray | None = None,
    coplanar_tol: float = COPLANAR_TOL,
) -> Alignment:
    """Scaled orthogonal Procrustes from unit-frame predictions ``U (k, d)`` to loads ``F (k, d)``.

    ``prior_U, prior_F (m, d)``: the same samples predicted by the arbitrary-frame calibration
    and by a nominal (prior) calibration; they decide the handedness when the loads cannot.
    """
    U = np.asarray(U, dtype=float)
    F = np.asarray(F, dtype=float)
    k, d = F.shape
    if U.shape != F.shape:
        raise DegenerateKnownLoadsError(
            f"known loads: {U.shape[0]} gauge rows but {F.shape} loads; pair every reading "
            "with one load."
        )
    f_sv = np.linalg.svd(F, compute_uv=False)
    f_sv = np.r_[f_sv, np.zeros(d - f_sv.size)]  # fewer loads than axes: the rest are zero
    if k < 2 or f_sv[1] <= coplanar_tol * f_sv[0]:
        raise DegenerateKnownLoadsError(
            f"{k} known load(s) with singular values {np.round(f_sv, 6).tolist()}: they are "
            "collinear, so they fix the scale but not the orientation. Apply known loads in at "
            f"least {d} non-coplanar directions (2 plus a prior suffice)."
        )
    W, sv, Xt = np.linalg.svd(F.T @ U)
    R = W @ Xt
    ambiguous = f_sv[-1] <= coplanar_tol * f_sv[0]
    resolved = "loads"
    if ambiguous:
        mirror = W @ np.diag([1.0] * (d - 1) + [-1.0]) @ Xt
        if prior_U is None or prior_F is None:
            raise AmbiguousOrientationError(
                f"the {k} known loads are {'collinear' if d == 2 else 'coplanar'} (singular "
                f"values {np.round(f_sv, 6).tolist()}), so a mirror image through their "
                f"{'line' if d == 2 else 'plane'} fits them equally well. Add a known load out "
                "of that plane, or pass prior= (a nominal calibration matrix) to choose the "
                "handedness."
            )
        s_try = float(sv.sum() / np.sum(U * U))
        errs = [float(np.sum((prior_F - s_try * prior_U @ cand.T) ** 2)) for cand in (R, mirror)]
        if not min(errs) < 0.5 * max(errs):
            raise AmbiguousOrientationError(
                f"the prior does not tell the mirror images apart (misfits {errs[0]:.3g} and "
                f"{errs[1]:.3g}); add a known load out of the plane of the others."
            )
        if errs[1] < errs[0]:
            R = mirror
            sv = sv * np.r_[np.ones(d - 1), -1.0]
        resolved = "prior"
    scale = float(sv.sum() / np.sum(U * U))
    if scale <= 0:
        raise DegenerateKnownLoadsError(
            "the known loads give a non-positive scale; check that gauges and loads are paired."
        )
    resid = F - scale * U @ R.T
    return Alignment(
        R=R,
        scale=scale,
        rms_residual=float(np.sqrt(np.mean(resid**2))),
        mirror_resolved_by=resolved,
    )
