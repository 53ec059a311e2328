"""Ridge least squares for a primitive (``fit="ls"``): errors in the actions only.

Symbols: features ``F (n, d_f)``, actions ``A (n, d_a)`` of one primitive's steps, channel
divisors ``σ_φ (d_f,)`` (the extractor's feature scale) and ``σ_a (d_a,)``. With the centred,
scaled features ``U = (F - 1 φ̄ᵀ) D_φ⁻¹`` and centred actions ``A_c = A - 1 āᵀ``::

    B = argmin ‖A_c - U B‖² + λ n ‖B‖²      (B (d_f, d_a), solved as one least-squares problem)
    K = (D_φ⁻¹ B)ᵀ,   b = ā - K φ̄           (the intercept is not penalised)

so ``λ`` (``ridge``) is the penalty per step in units of the scaled features. ``λ = 0`` is plain
least squares (the minimum-norm solution, in scaled units, when the steps do not determine every
gain).

**The units.** :class:`primordial.SkillExtractor` passes ``σ_φ = ρ``, each feature's *range*
``max - min`` over all demonstration steps (:func:`ridge_units`), not its robust spread. A column
of spread ``s`` on the primitive's steps is then shrunk by about ``s² / (s² + λ ρ²)``: a feature
that is rarely active (a hinge below a close knot, a contact flag, their traces: spread far
below range) is shrunk strongly, a busy one hardly, and ``λ`` does not depend on the channel's
units. Hinge values, flags and their traces lie in ``[0, 1]`` with ranges near 1, so this is
close to the unscaled penalty the Wander prototype used. Dividing by the robust spread instead
(MAD, or the std when the MAD is 0: tiny for mostly-zero columns) made those columns' penalty
negligible: on the curated Wander demonstration (hinges at 0.15, 0.3, 0.6 of the ranges, bump
and stall flags with traces of 10 and 40 steps, ``λ = 1e-3``, 5-fold held-out episodes) the
196-step ``back`` primitive's held-out action RMS was 0.294 with the robust spread against 0.094
with the range (0.093 unscaled); cruise 0.213 against 0.207. In closed loop (20 arenas x 5 min,
arenas 100-119) the two were alike within the arenas' spread (coverage 0.190 / 0.220,
collisions per minute 2.60 / 2.82, stuck 0.364 / 0.304, robust spread / range). This is the limit of
TLS when the features are exact (range sensors in simulation): TLS attributes part of the
action noise to the features and inflates the gains along weakly excited directions.
The residuals ``R = A - F Kᵀ - 1 bᵀ`` give ``Σ = RᵀR / n`` (plus the floor of
:data:`primordial.primitive.COV_FLOOR` in scaled units), so scores, novelty thresholds,
recognition and the gate work as for a TLS primitive.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from primordial.exceptions import PrimordialError

__all__ = ["fit_least_squares", "check_ridge", "ridge_units", "RIDGE"]

#: Default ridge ``λ`` (``SkillExtractor(ridge=)``, ``fit_primitive(ridge=)``).
RIDGE = 1e-3

#: Singular values of ``U`` below this fraction of the largest are not excited directions.
RANK_RTOL = 1e-9


def check_ridge(ridge: Any) -> float:
    """``λ`` as a float, or an error that says what to pass."""
    try:
        lam = float(ridge)
    except (TypeError, ValueError):
        lam = float("nan")
    if isinstance(ridge, bool) or not np.isfinite(lam) or lam < 0:
        raise PrimordialError(f"ridge={ridge!r}: use a finite λ >= 0 (default {RIDGE:g}; "
                              "0 = plain least squares).")
    return lam


def ridge_units(F: np.ndarray) -> np.ndarray:
    """``ρ (d_f,)``: each feature's range ``max - min`` over ``F (n, d_f)`` (1 if constant), the
    units :class:`primordial.SkillExtractor` penalises the gains in (module docstring)."""
    r = np.ptp(F, axis=0).astype(np.float64)
    return np.where(r > 0, r, 1.0)


def fit_least_squares(F: np.ndarray, A: np.ndarray, feature_scale: np.ndarray,
                      action_scale: np.ndarray, ridge: float = RIDGE,
                      cov_floor: float = 1e-8) -> dict[str, Any]:
    """Ridge LS of ``A (n, d_a)`` on ``F (n, d_f)`` (module docstring).

    Returns ``K (d_a, d_f)``, ``b (d_a,)``, ``cov Σ (d_a, d_a)``, ``excited (r, d_f)``
    (orthonormal rows, input units: the feature directions the steps span), ``rank r``,
    ``singular_values (min(n, d_f),)`` of ``U`` and ``noise_std`` (rms scaled residual).
    """
    lam = check_ridge(ridge)
    n, d_f = F.shape
    f_mean, a_mean = F.mean(axis=0), A.mean(axis=0)
    U = (F - f_mean) / feature_scale
    U[:, np.ptp(F, axis=0) == 0] = 0.0  # constant on these steps: exactly no information
    Ac = A - a_mean
    if lam > 0:
        lhs = np.concatenate([U, np.sqrt(lam * n) * np.eye(d_f)])
        rhs = np.concatenate([Ac, np.zeros((d_f, A.shape[1]))])
    else:
        lhs, rhs = U, Ac
    B = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
    K = (B / feature_scale[:, None]).T
    b = a_mean - K @ f_mean
    R = A - F @ K.T - b
    cov = R.T @ R / n + cov_floor * np.diag(action_scale**2)
    _, sv, Vt = np.linalg.svd(U, full_matrices=False)
    r = int(np.sum(sv > RANK_RTOL * sv[0])) if sv.size and sv[0] > 0 else 0
    excited = (np.linalg.qr(feature_scale[:, None] * Vt[:r].T)[0].T if r
               else np.zeros((0, d_f)))
    noise = float(np.sqrt(np.mean((R / action_scale) ** 2)))
    return {"K": K, "b": b, "cov": cov, "excited": excited, "rank": r,
            "singular_values": sv, "noise_std": noise}
