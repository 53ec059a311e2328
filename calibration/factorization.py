"""The shared SVD core: a low-rank data matrix split into *motion* and *shape*.

``Z (n, p) = U Σ Vᵀ``; keeping rank ``r`` gives the motion ``M̂ = U_r Σ_r^½ (n, r)`` and the shape
``Ŝ = Σ_r^½ V_rᵀ (r, p)`` with ``M̂ Ŝ`` the best rank-``r`` approximation of ``Z``. They are
determined only up to an invertible ``A (r, r)``: ``M̂ Ŝ = (M̂ A⁻¹)(A Ŝ)``; a constraint on the
motion (a unit magnitude, a plane, equal magnitudes of two sensors) fixes ``A`` later.

The factorization is computed from the Gram matrix ``ZᵀZ (p, p)`` when ``n ≫ p``: one pass over
the data, then an ``eigh`` of a small matrix, instead of an SVD of the tall matrix. Nothing here
knows about forces; :mod:`primordial` uses the same core for skills.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from calibration._validation import as_matrix
from calibration.exceptions import RankDeficiencyError, WeakRankGapWarning

__all__ = ["Factorization", "factorize", "choose_rank", "gram_moments"]

#: A gap ``σ_r / σ_(r+1)`` below this draws a :class:`WeakRankGapWarning`.
WEAK_GAP = 5.0

#: With ``method="gram"``, singular values below this many ``√eps ‖Z‖_F`` are round-off.
GRAM_ROUNDOFF = 30.0


@dataclass(frozen=True)
class Factorization:
    """Result of :func:`factorize`.

    Attributes
    ----------
    motion: ``M̂ (n, r)`` = ``U_r Σ_r^½`` (of the centred data when ``mean`` is set).
    shape: ``Ŝ (r, p)`` = ``Σ_r^½ V_rᵀ``, in the units of the *unscaled* channels.
    singular_values: ``σ (min(n, p),)``, descending, of the (centred, channel-scaled) data.
    rank: ``r``.
    mean: ``z̄ (p,)`` subtracted before the factorization, or ``None``.
    channel_scale: ``(p,)`` divisor applied to each channel before the SVD (1 = none).
    basis: ``V_r (p, r)``, orthonormal right singular vectors (in scaled channel units).
    """

    motion: np.ndarray
    shape: np.ndarray
    singular_values: np.ndarray
    rank: int
    mean: np.ndarray | None
    channel_scale: np.ndarray
    basis: np.ndarray
    n_samples: int
    diagnostics: dict = field(default_factory=dict)

    @property
    def gap(self) -> float:
        """``σ_r / σ_(r+1)``: how clearly the data has rank ``r`` (``inf`` when exact)."""
        return float(self.diagnostics["gap"])

    def reconstruct(self) -> np.ndarray:
        """``M̂ Ŝ (+ z̄)``: the rank-``r`` approximation of ``Z (n, p)``."""
        z = self.motion @ self.shape
        return z if self.mean is None else z + self.mean


def gram_moments(Z: np.ndarray, center: bool) -> tuple[np.ndarray, np.ndarray]:
    """Second moment ``(p, p)`` of ``Z`` (centred when asked) and the mean ``z̄ (p,)``.

    One BLAS pass: ``ZᵀZ`` and ``1ᵀZ``; centring is applied to the small matrix.
    """
    n = Z.shape[0]
    total = np.ones(n) @ Z
    mean = total / n
    gram = Z.T @ Z
    if center:
        gram = gram - np.outer(total, mean)
    return 0.5 * (gram + gram.T), mean


def choose_rank(singular_values: np.ndarray, max_rank: int | None = None) -> int:
    """Rank at the largest gap ``σ_k / σ_(k+1)`` (values below round-off count as zero)."""
    s = np.asarray(singular_values, dtype=float)
    if s.size < 2:
        return int(s.size)
    floor = max(s[0], 1e-300) * 1e-13
    s = np.maximum(s, floor)
    ratios = s[:-1] / s[1:]
    if max_rank is not None:
        ratios = ratios[: max(1, int(max_rank))]
    return int(np.argmax(ratios)) + 1


def factorize(
    Z: np.ndarray,
    rank: int | Literal["auto"] = "auto",
    *,
    center: bool = False,
    channel_scale: np.ndarray | None = None,
    method: Literal["auto", "gram", "svd"] = "auto",
    warn_gap: float = WEAK_GAP,
    check_finite: bool = True,
) -> Factorization:
    """Rank-``r`` factorization ``Z ≈ M̂ Ŝ`` (plus the mean when ``center``).

    Parameters
    ----------
    Z: ``(n, p)`` data, rows are samples.
    rank: ``r``, or ``"auto"`` for the largest singular-value gap.
    center: subtract the column mean first (an affine rather than a linear subspace).
    channel_scale: ``(p,)`` divide each channel by this before the SVD, so channels of different
        units or noise enter with comparable weight; the returned shape is in original units.
    method: ``"gram"`` (eigen-decomposition of ``ZᵀZ``; fast for ``n ≫ p``), ``"svd"`` (of ``Z``
        itself; more accurate when the spectrum spans more than ~1e6), or ``"auto"``.
    warn_gap: emit :class:`WeakRankGapWarning` when ``σ_r / σ_(r+1)`` is below this.
    check_finite: check ``Z`` for NaN/inf (one pass); callers that validated it already may skip.

    Raises
    ------
    RankDeficiencyError: ``rank`` exceeds ``min(n, p)`` or ``σ_r`` is at round-off level.
    """
    if check_finite or not (isinstance(Z, np.ndarray) and Z.dtype == np.float64 and Z.ndim == 2):
        Z = as_matrix("Z", Z, min_rows=2, before="factorizing")
    n, p = Z.shape
    if channel_scale is None:
        scale = np.ones(p)
    else:
        scale = np.asarray(channel_scale, dtype=float).reshape(-1)
        if scale.shape != (p,) or not np.all(np.isfinite(scale)) or np.any(scale <= 0):
            raise RankDeficiencyError(
                f"channel_scale must be {p} positive finite numbers, got {scale.tolist()}."
            )
    Zs = Z / scale if channel_scale is not None else Z
    if method == "auto":
        method = "gram" if n >= 4 * p else "svd"
    if method == "gram":
        gram, mean = gram_moments(Zs, center)
        # ‖Z‖_F² of the *uncentred* data sets the round-off of the eigenvalues of ZᵀZ.
        frob2 = float(np.trace(gram) + (n * (mean @ mean) if center else 0.0))
        evals, evecs = np.linalg.eigh(gram)
        order = np.argsort(evals)[::-1]
        sv = np.sqrt(np.clip(evals[order], 0.0, None))
        V = evecs[:, order]
        k = min(n, p)
        sv, V = sv[:k], V[:, :k]
    elif method == "svd":
        mean = Zs.mean(axis=0)
        _, sv, Vt = np.linalg.svd(Zs - mean if center else Zs, full_matrices=False)
        V = Vt.T
    else:
        raise ValueError(f"method={method!r}; use 'auto', 'gram' or 'svd'.")

    max_rank = min(n - (1 if center else 0), p)
    if rank == "auto":
        r = choose_rank(sv[:max_rank])
    else:
        r = int(rank)
        if r < 1 or r > max_rank:
            raise RankDeficiencyError(
                f"rank={rank} but the data ({n} samples x {p} channels"
                f"{', centred' if center else ''}) supports at most rank {max_rank}: "
                "record more samples or use more gauges than the rank."
            )
    if method == "gram":
        # The Gram route squares the spectrum: its eigenvalues carry an absolute round-off of
        # ~eps ‖Z‖_F², so singular values below ~√eps ‖Z‖_F are noise of the arithmetic (a
        # direct SVD resolves ~eps σ_1). Measured: up to ~10 √eps ‖Z‖_F at n = 1e6.
        roundoff = GRAM_ROUNDOFF * np.sqrt(np.finfo(float).eps * frob2)
    else:
        roundoff = sv[0] * 1e-12
    if sv[r - 1] <= roundoff or sv[r - 1] == 0.0:
        raise RankDeficiencyError(
            f"singular value {r} is {sv[r - 1]:.3g}, at round-off level relative to σ_1="
            f"{sv[0]:.3g}: the data has rank below {r}. The motion does not excite {r} "
            "independent directions; vary the loads more."
        )
    tail = sv[r:]
    gap = float(sv[r - 1] / tail[0]) if tail.size and tail[0] > 0 else float("inf")
    dof = max(1, (n - (1 if center else 0)) * (p - r))
    noise_std = float(np.sqrt(np.sum(tail**2) / dof)) if tail.size else float("nan")
    if gap < warn_gap:
        warnings.warn(
            f"weak singular-value gap σ_{r}/σ_{r + 1} = {gap:.3g} (< {warn_gap}): rank {r} is "
            f"not clearly separated from noise. Singular values: {np.round(sv, 6).tolist()}",
            WeakRankGapWarning,
            stacklevel=2,
        )

    Vr = V[:, :r]
    sr = sv[:r]
    # M̂ = U_r Σ_r^½ = (Z - z̄) V_r Σ_r^-½, one pass over the data.
    # M̂ = U_r Σ_r^½ = (Z - z̄) V_r Σ_r^-½: one BLAS pass, computed as (r, n) so that each
    # motion column is contiguous for the moment computations that follow.
    projected_t = Vr.T @ Zs.T
    if center:
        projected_t -= (Vr.T @ mean)[:, None]
    projected_t /= np.sqrt(sr)[:, None]
    motion = projected_t.T
    shape = (np.sqrt(sr)[:, None] * Vr.T) * scale
    diagnostics = {
        "singular_values": sv.copy(),
        "rank": r,
        "gap": gap,
        "noise_std": noise_std,
        "relative_singular_values": sv / sv[0],
        "method": method,
    }
    return Factorization(
        motion=motion,
        shape=shape,
        singular_values=sv,
        rank=r,
        mean=mean.copy() if center else None,
        channel_scale=scale,
        basis=Vr,
        n_samples=n,
        diagnostics=diagnostics,
    )
