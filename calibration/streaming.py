"""Streaming shape from motion: the exact sufficient statistics of the linear solution.

The linear, noise-corrected fit of :class:`~calibration.ShapeFromMotionCalibrator` needs of the
readings ``z (n, p)`` only the count, the mean ``z̄ (p,)``, the centred Gram ``G (p, p)`` (its
eigenvectors ``V_d`` and singular values ``σ`` give the load subspace and the noise) and the
moments up to order four of the whitened coordinates ``x = diag(√n/σ) V_dᵀ (z - z̄) (d,)``.
``x`` depends on ``G``, known only at the end, but it is an affine function of ``z``, so every
moment of ``x`` of order <= 4 is a fixed linear combination of the moments of ``z`` of order <= 4.
:class:`MomentStatistics` therefore accumulates, about a fixed origin ``a (p,)``::

    P = Σ_i w_i m(y_i) m(y_i)ᵀ   (k, k),   y_i = z_i - a,
    m(y) = [1, y_1 .. y_p, y_j y_k (j <= k)]   (k = 1 + p + p(p+1)/2; 45 for p = 8)

which holds every moment of ``z`` up to order four (``C(p+4, 4)`` distinct ones, 495 for p = 8)
exactly, in ``O(k²)`` memory whatever the number of samples. For ``x = B y + c`` the monomials map
linearly, ``m(x) = T(B, c) m(y)`` (:func:`monomial_map`), so ``mean m(x) m(x)ᵀ = T P Tᵀ / Σw``:
the same matrix :func:`calibration.constraints.fit_quadric` forms from ``x``, to round-off.

Weights ``w_i``: 1 without forgetting; with a half-life of ``h`` samples, ``w_i = λ^age_i`` with
``λ = 2^(-1/h)``: each update multiplies ``P`` by ``λ^m`` (``m`` new samples) before adding them.
The effective sample count is ``(Σw)² / Σw²`` (``2h/ln 2 ≈ 2.9 h`` in the steady state), and the
estimate lags a linear drift by the mean age of the data, ``h / ln 2 ≈ 1.44 h`` samples.

Statistics merge (:meth:`MomentStatistics.merge`, ``a + b``): ``P`` is moved to a common origin
(exactly, ``P' = T P Tᵀ`` with ``T = T(I, a_b - a_a)``) and added. So logs of many days or many
runs of one sensor reduce in any map-reduce engine: map each shard to its statistics, reduce
with ``+``, and solve once (:func:`linear_solution`); ``to_dict``/``from_dict`` carry them
between processes as plain JSON-able numbers.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import blas as _blas

from calibration._validation import as_matrix
from calibration.constraints import Ellipsoid, fit_quadric_moments, monomial_exponents
from calibration.exceptions import CalibrationError, InsufficientExcitationError
from calibration.factorization import GRAM_ROUNDOFF

__all__ = ["MomentStatistics", "monomial_map", "linear_solution", "BLOCK_ROWS"]

#: Rows per block when the monomials of a chunk are formed (keeps the block in cache).
BLOCK_ROWS = 2048


def _pairs(p: int) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(j, k)``, ``j <= k``, in the order of :func:`monomial_exponents`."""
    return np.triu_indices(p)


def monomial_map(B: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``T (k_q, k_p)`` with ``m(x) = T m(y)`` for ``x = B y + c``, ``B (q, p)``, ``c (q,)``.

    ``m`` lists the monomials of degree <= 2 (``[1, y_j, y_j y_k (j <= k)]``).
    """
    B = np.asarray(B, dtype=float)
    c = np.asarray(c, dtype=float)
    q, p = B.shape
    jp, kp = _pairs(p)
    jq, kq = _pairs(q)
    kp_len, kq_len = 1 + p + jp.size, 1 + q + jq.size
    T = np.zeros((kq_len, kp_len))
    T[0, 0] = 1.0
    T[1:q + 1, 0] = c
    T[1:q + 1, 1:p + 1] = B
    # x_j x_k = (B_j·y + c_j)(B_k·y + c_k)
    Bj, Bk = B[jq], B[kq]  # (n_pairs_q, p)
    rows = slice(q + 1, kq_len)
    T[rows, 0] = c[jq] * c[kq]
    T[rows, 1:p + 1] = c[jq][:, None] * Bk + c[kq][:, None] * Bj
    quad = Bj[:, jp] * Bk[:, kp] + Bj[:, kp] * Bk[:, jp]  # y_l y_m, l < m: both orders
    diag = jp == kp
    quad[:, diag] *= 0.5
    T[rows, p + 1:] = quad
    return T


class MomentStatistics:
    """Accumulated moments of readings ``z (n, p)`` up to order four (module docstring).

    Parameters
    ----------
    n_gauges: ``p``.
    half_life: forgetting half-life in samples (``None``: no forgetting, all samples weigh 1).
    origin: ``a (p,)``, the point the moments are taken about (default: the first reading);
        only round-off depends on it.
    """

    def __init__(self, n_gauges: int, half_life: float | None = None,
                 origin: np.ndarray | None = None) -> None:
        p = int(n_gauges)
        if p < 1:
            raise CalibrationError(f"n_gauges={n_gauges!r} must be a positive integer.")
        if half_life is not None and not (np.isfinite(half_life) and half_life > 0):
            raise CalibrationError(
                f"half_life={half_life!r} must be a positive number of samples (or None for "
                "no forgetting)."
            )
        self.n_gauges = p
        self.half_life = None if half_life is None else float(half_life)
        self.origin = None if origin is None else np.asarray(origin, dtype=float).copy()
        k = 1 + p + p * (p + 1) // 2
        self.P = np.zeros((k, k))
        self.weight_sq = 0.0  # Σ w²
        self.samples_seen = 0

    # -- accumulation ---------------------------------------------------------------------
    @property
    def decay(self) -> float:
        """Per-sample weight factor ``λ = 2^(-1/h)`` (1 without forgetting)."""
        return 1.0 if self.half_life is None else float(0.5 ** (1.0 / self.half_life))

    def update(self, Z: np.ndarray) -> MomentStatistics:
        """Add readings ``Z (m, p)`` (the newest last); older data decay by ``λ^m``."""
        Z = as_matrix("Z", Z, cols=self.n_gauges, before="updating the statistics")
        m, p = Z.shape
        if self.origin is None:
            self.origin = Z[0].copy()
        lam = self.decay
        weights = None
        if lam < 1.0:
            self.P *= lam**m
            self.weight_sq *= lam ** (2 * m)
            ages = np.arange(m - 1, -1, -1, dtype=float)
            weights = lam**ages
            self.weight_sq += float(weights @ weights)
        else:
            self.weight_sq += m
        k = self.P.shape[0]
        acc = np.zeros((k, k), order="F")
        # monomials as rows of a (k, block) array: each product is one contiguous row operation,
        # and syrk forms only the upper triangle of D Dᵀ (with the row layout: measured ~4x faster
        # than (n, k) columns and D.T @ D)
        D = np.empty((k, min(BLOCK_ROWS, m)))
        for s in range(0, m, BLOCK_ROWS):
            Zb = Z[s:s + BLOCK_ROWS]
            Dv = D[:, : Zb.shape[0]]
            Dv[0] = 1.0
            np.subtract(Zb.T, self.origin[:, None], out=Dv[1:p + 1])
            row = p + 1
            for j in range(p):
                np.multiply(Dv[1 + j], Dv[1 + j:p + 1], out=Dv[row:row + p - j])
                row += p - j
            if weights is not None:
                Dv *= np.sqrt(weights[s:s + BLOCK_ROWS])
            acc = _blas.dsyrk(1.0, Dv.T, beta=1.0, c=acc, trans=1, overwrite_c=1)
        upper = np.triu(acc)
        self.P += upper + np.triu(upper, 1).T
        self.P = 0.5 * (self.P + self.P.T)
        self.samples_seen += m
        return self

    def age(self, n_samples: float) -> MomentStatistics:
        """Decay the statistics as if ``n_samples`` samples had passed without data (to bring
        two streams to a common time before merging them)."""
        if self.half_life is not None and n_samples > 0:
            lam = self.decay
            self.P *= lam**n_samples
            self.weight_sq *= lam ** (2 * n_samples)
        return self

    def shifted(self, origin: np.ndarray) -> MomentStatistics:
        """The same statistics about another origin ``(p,)`` (exact: ``T P Tᵀ``)."""
        out = self.copy()
        origin = np.asarray(origin, dtype=float)
        if self.origin is not None:
            T = monomial_map(np.eye(self.n_gauges), self.origin - origin)
            out.P = T @ self.P @ T.T
            out.P = 0.5 * (out.P + out.P.T)
        out.origin = origin.copy()
        return out

    def merge(self, other: MomentStatistics) -> MomentStatistics:
        """Add the statistics of another stream of the same sensor, in place; returns self.

        With forgetting the two are added as they stand: :meth:`age` the older one first when
        they end at different times."""
        if not isinstance(other, MomentStatistics):
            raise CalibrationError(f"cannot merge MomentStatistics with {type(other).__name__}.")
        if other.n_gauges != self.n_gauges:
            raise CalibrationError(
                f"cannot merge statistics of {self.n_gauges} and {other.n_gauges} gauges: they "
                "come from different sensors."
            )
        if other.samples_seen == 0:
            return self
        if self.origin is None:
            self.origin = other.origin.copy()
        src = other if np.array_equal(other.origin, self.origin) else other.shifted(self.origin)
        self.P = self.P + src.P
        self.weight_sq += other.weight_sq
        self.samples_seen += other.samples_seen
        return self

    def __add__(self, other: MomentStatistics) -> MomentStatistics:
        return self.copy().merge(other)

    def copy(self) -> MomentStatistics:
        out = MomentStatistics(self.n_gauges, self.half_life, self.origin)
        out.P = self.P.copy()
        out.weight_sq = self.weight_sq
        out.samples_seen = self.samples_seen
        return out

    # -- what the solution needs ----------------------------------------------------------
    @property
    def weight(self) -> float:
        """``Σ w`` (the sample count without forgetting)."""
        return float(self.P[0, 0])

    @property
    def effective_samples(self) -> float:
        """``(Σw)² / Σw²``: the number of equally weighted samples with the same variance."""
        return self.weight**2 / self.weight_sq if self.weight_sq > 0 else 0.0

    @property
    def nbytes(self) -> int:
        """Memory held by the statistics, bytes (independent of the samples seen)."""
        return int(self.P.nbytes + (0 if self.origin is None else self.origin.nbytes))

    def mean(self) -> np.ndarray:
        """Weighted mean reading ``z̄ (p,)``."""
        self._check_nonempty()
        p = self.n_gauges
        return self.origin + self.P[0, 1:p + 1] / self.weight

    def gram(self, center: bool) -> np.ndarray:
        """``Σ w (z - z̄)(z - z̄)ᵀ (p, p)`` (``center``) or ``Σ w z zᵀ``."""
        self._check_nonempty()
        p = self.n_gauges
        s1 = self.P[0, 1:p + 1]
        S2 = self.P[1:p + 1, 1:p + 1]
        if center:
            G = S2 - np.outer(s1, s1) / self.weight
        else:
            a = self.origin
            G = S2 + np.outer(a, s1) + np.outer(s1, a) + self.weight * np.outer(a, a)
        return 0.5 * (G + G.T)

    def moment_matrix(self, B: np.ndarray, c: np.ndarray) -> np.ndarray:
        """``mean m(x) m(x)ᵀ`` for ``x = B (z - a) + c`` (weighted mean; ``B (q, p)``)."""
        self._check_nonempty()
        T = monomial_map(B, c)
        M = T @ self.P @ T.T / self.weight
        return 0.5 * (M + M.T)

    def _check_nonempty(self) -> None:
        if self.samples_seen == 0 or self.weight <= 0:
            raise CalibrationError("the statistics hold no samples yet; update them with data.")

    # -- persistence ----------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Plain numbers (JSON-able): ship statistics between processes of a map-reduce."""
        return {"n_gauges": self.n_gauges, "half_life": self.half_life,
                "origin": None if self.origin is None else self.origin.tolist(),
                "P": self.P.tolist(), "weight_sq": self.weight_sq,
                "samples_seen": self.samples_seen}

    @classmethod
    def from_dict(cls, data: dict) -> MomentStatistics:
        try:
            out = cls(int(data["n_gauges"]), data.get("half_life"), data.get("origin"))
            P = np.asarray(data["P"], dtype=float)
            if P.shape != out.P.shape:
                raise CalibrationError(f"P has shape {P.shape}; expected {out.P.shape}.")
            out.P = P
            out.weight_sq = float(data["weight_sq"])
            out.samples_seen = int(data["samples_seen"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"malformed moment statistics: {exc}") from exc
        return out


def _moments_dict(M: np.ndarray, d: int) -> dict[tuple[int, ...], float]:
    """``mean(x^α)`` keyed by exponent tuples from ``M = mean m(x) m(x)ᵀ`` (as ``_raw_moments``)."""
    exps = monomial_exponents(d, 2)
    out: dict[tuple[int, ...], float] = {}
    for k, ek in enumerate(exps):
        for j in range(k, len(exps)):
            key = tuple(a + b for a, b in zip(ek, exps[j], strict=True))
            out.setdefault(key, float(M[k, j]))
    return out


def linear_solution(
    stats: MomentStatistics,
    d: int,
    *,
    bias: bool = True,
    channel_scale: np.ndarray | None = None,
    noise_correction: bool = True,
    min_gap: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, Ellipsoid, dict]:
    """The linear shape-from-motion solution from accumulated statistics.

    Returns ``C (d, p)`` and ``z0 (p,)`` (arbitrary frame, unit magnitude), the ellipsoid in the
    whitened coordinates and diagnostics. Equals what
    ``ShapeFromMotionCalibrator(refine="none").fit(Z)`` computes from the same readings, to
    round-off and up to the orthogonal frame (eigenvector signs). Raises
    :class:`InsufficientExcitationError` when the load subspace is not excited (rank, gap) and
    the errors of :func:`~calibration.constraints.fit_quadric` when no ellipsoid fits.

    Diagnostics that the batch fit takes from samples come from moments here:
    ``direction_coverage`` is the smallest eigenvalue of the covariance of ``u = L (x - c)``
    (not normalised to unit length; equal to the sample version where ``‖u‖ = 1``) and
    ``magnitude_residual_rms`` is ``rms(‖u‖² - 1) / 2`` (first order in the error).
    """
    p = stats.n_gauges
    W = stats.weight
    if W <= 0:
        raise InsufficientExcitationError("no samples (or all weights decayed to zero).")
    scale = np.ones(p) if channel_scale is None else np.asarray(channel_scale, float).ravel()
    if scale.shape != (p,) or not np.all(np.isfinite(scale)) or np.any(scale <= 0):
        raise CalibrationError(f"channel_scale must be {p} positive finite numbers.")
    if d > p:
        raise CalibrationError(f"{p} gauges cannot hold a {d}-D load; check the data.")
    G = stats.gram(center=bias) / np.outer(scale, scale)
    mean_s = stats.mean() / scale if bias else np.zeros(p)
    frob2 = float(np.trace(G) + (W * (mean_s @ mean_s) if bias else 0.0))
    evals, evecs = np.linalg.eigh(G)
    order = np.argsort(evals)[::-1]
    sv = np.sqrt(np.clip(evals[order], 0.0, None))
    V = evecs[:, order]
    roundoff = GRAM_ROUNDOFF * np.sqrt(np.finfo(float).eps * frob2)
    if sv[d - 1] <= roundoff or sv[d - 1] == 0.0:
        raise InsufficientExcitationError(
            f"singular value {d} is {sv[d - 1]:.3g}, at round-off level relative to σ_1="
            f"{sv[0]:.3g}: the readings do not span {d} load directions (a still robot?)."
        )
    tail = sv[d:]
    gap = float(sv[d - 1] / tail[0]) if tail.size and tail[0] > 0 else float("inf")
    if gap < min_gap:
        raise InsufficientExcitationError(
            f"singular value {d} ({sv[d - 1]:.4g}) is not separated from the noise "
            f"({tail[0] if tail.size else 0:.4g}; gap {gap:.3g} < min_gap={min_gap}): the loads "
            "are confined to a plane or too small for the noise."
        )
    # weighted (n - 1): W - Σw²/W, which is n - 1 with unit weights
    dof = max(1e-12, (W - (stats.weight_sq / W if bias else 0.0)) * (p - d))
    noise_std = float(np.sqrt(np.sum(tail**2) / dof)) if tail.size else 0.0
    Vd, sd = V[:, :d], sv[:d]
    to_x = np.sqrt(W) / sd
    Bx = (Vd * to_x).T / scale  # x = Bx (z - a) + cx
    cx = (Vd * to_x).T @ (stats.origin / scale - mean_s)
    Mx = stats.moment_matrix(Bx, cx)
    raw = _moments_dict(Mx, d)
    noise_var_x = (noise_std * to_x) ** 2 if (noise_correction and p > d) else None
    ell = fit_quadric_moments(raw, d, centered=bias, noise_var=noise_var_x)
    L, c = ell.L, ell.center
    C = (L @ (Vd * to_x).T) / scale
    z0 = (mean_s + (c / to_x) @ Vd.T) * scale if bias else np.zeros(p)
    # diagnostics from the moments of x: E[x] = Mx[0, 1:d+1], E[xxᵀ] from the quadratic block
    ex = Mx[0, 1:d + 1]
    exx = Mx[1:d + 1, 1:d + 1]
    cov_u = L @ (exx - np.outer(ex, ex)) @ L.T
    mean_u = L @ (ex - c)
    jq, kq = _pairs(d)
    Q = ell.Q
    h = np.zeros(Mx.shape[0])  # ‖u‖² - 1 = hᵀ m(x)
    h[0] = c @ Q @ c - 1.0
    h[1:d + 1] = -2.0 * (Q @ c)
    h[d + 1:] = np.where(jq == kq, 1.0, 2.0) * Q[jq, kq]
    mag_sq = max(float(h @ Mx @ h), 0.0)
    diag = {
        "n_samples": int(stats.samples_seen),
        "effective_samples": float(stats.effective_samples),
        "singular_values": sv,
        "gap": gap,
        "noise_std_counts": noise_std,
        "relative_noise": float(noise_std / np.sqrt(np.sum(sd**2) / W)),
        "constraint_condition": ell.diagnostics["constraint_condition"],
        "clipped_eigenvalues": ell.diagnostics.get("clipped_eigenvalues", []),
        "refinement": "none",
        "iterations": 0,
        "cost_linear": None,
        "cost_refined": None,
        "jacobian_condition": None,
        "magnitude_residual_rms": float(np.sqrt(mag_sq) / 2.0),
        "direction_coverage": float(np.linalg.eigvalsh(0.5 * (cov_u + cov_u.T))[0]),
        "mean_direction_length": float(np.linalg.norm(mean_u)),
    }
    return C, z0, ell, diag



def bias_solution(
    stats: MomentStatistics,
    C: np.ndarray,
    z0_ref: np.ndarray,
    *,
    radius: float = 1.0,
    noise_std: float = 0.0,
    min_excitation: float = 0.005,
    max_residual: float = 0.02,
    max_iter: int = 20,
) -> tuple[np.ndarray, dict]:
    """The bias ``z0 (p,)`` of readings with a known calibration matrix ``C (d, p)``.

    With the shape known, the readings of a constant load ``radius`` lie on a sphere about
    ``C z0``: ``u = C (z - z0_ref)`` gives ``‖u - c‖ = radius`` with ``c = C (z0 - z0_ref)``. ``c``
    minimises ``E[(‖u - c‖² - r²)²]`` (``r² = radius² + noise_std² tr(C Cᵀ)``, the noise's
    share), a quartic in ``c`` whose coefficients are moments of ``u`` up to order four (from
    the statistics); Newton's method from ``c = 0``. Far fewer directions determine the centre
    of a sphere of known radius than a whole ellipsoid, so a short forgetting window suffices.
    The bias outside the load subspace is the weighted mean there. Raises
    :class:`InsufficientExcitationError` when ``λ_min E[v vᵀ]`` (``v`` the unit directions from
    the centre) is below ``min_excitation`` (a still robot or too narrow a cone), when Newton's
    method does not converge to a minimum, or when the rms magnitude error at the solution
    exceeds ``max_residual`` of the radius (the load was not constant, or the matrix is wrong).
    """
    C = np.asarray(C, dtype=float)
    d, p = C.shape
    z0_ref = np.asarray(z0_ref, dtype=float)
    if stats.effective_samples < d + 2:
        raise InsufficientExcitationError(
            f"{stats.effective_samples:.1f} effective samples cannot place a {d}-D sphere.")
    M = stats.moment_matrix(C, C @ (stats.origin - z0_ref))  # moments of u
    r2 = radius**2 + noise_std**2 * float(np.trace(C @ C.T))
    jq, kq = _pairs(d)
    h_quad = np.where(jq == kq, 1.0, 0.0)
    c = np.zeros(d)
    scale2 = radius**2
    converged = False
    for _ in range(max_iter):
        h = np.zeros(M.shape[0])  # e = ‖u - c‖² - r² = hᵀ m(u)
        h[0] = c @ c - r2
        h[1:d + 1] = -2.0 * c
        h[d + 1:] = h_quad
        Mh = M @ h
        e_mean, e_u = Mh[0], Mh[1:d + 1]
        grad = -4.0 * (e_u - c * e_mean)
        eu = M[0, 1:d + 1]
        euu = M[1:d + 1, 1:d + 1]
        second = euu - np.outer(eu, c) - np.outer(c, eu) + np.outer(c, c)  # E[(u-c)(u-c)ᵀ]
        H = 8.0 * second + 4.0 * e_mean * np.eye(d)
        if np.linalg.eigvalsh(0.5 * (H + H.T))[0] <= 0:
            break  # not a minimum: no honest centre from these data
        step = np.linalg.solve(H, grad)
        c = c - step
        if float(step @ step) <= 1e-20 * scale2:
            converged = True
            break
    eu = M[0, 1:d + 1]
    euu = M[1:d + 1, 1:d + 1]
    second = (euu - np.outer(eu, c) - np.outer(c, eu) + np.outer(c, c)) / max(r2, 1e-300)
    excitation = float(np.linalg.eigvalsh(0.5 * (second + second.T))[0])
    h = np.zeros(M.shape[0])
    h[0], h[1:d + 1], h[d + 1:] = c @ c - r2, -2.0 * c, h_quad
    residual = float(np.sqrt(max(h @ M @ h, 0.0)) / (2.0 * radius**2))  # rms ‖u-c‖/r - 1
    info = {"bias_excitation": excitation, "bias_effective_samples": stats.effective_samples,
            "bias_magnitude_residual": residual}
    if not converged or not np.all(np.isfinite(c)):
        raise InsufficientExcitationError(
            "the bias fit did not converge to a minimum: the recent directions cannot place "
            "the centre.")
    if residual > max_residual:
        raise InsufficientExcitationError(
            f"the recent readings do not lie on the sphere of the current calibration (rms "
            f"magnitude error {100 * residual:.2f} % > {100 * max_residual:g} %): the load "
            "changed (contact?) or the matrix is stale.")
    if excitation < min_excitation:
        raise InsufficientExcitationError(
            f"bias excitation λ_min E[v vᵀ] = {excitation:.4f} < {min_excitation} (whole "
            "sphere 0.333): the recent directions are too few to place the centre (a still "
            "robot or a narrow cone)."
        )
    Cp = np.linalg.pinv(C)
    perp = np.eye(p) - Cp @ C
    z0 = z0_ref + Cp @ c + perp @ (stats.mean() - z0_ref)
    return z0, info
