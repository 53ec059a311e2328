"""Metric upgrade: the constraint on the motion that fixes the affine ambiguity ``A``.

With a constant load magnitude, the rows of the true motion ``M = M̂ A⁻¹`` are unit vectors
(paper eq. 10). In the coordinates of the factorization every sample ``x_i (d,)`` then lies on an
ellipsoid, centred at the origin without bias and at the bias point ``c`` with bias (eq. 15: the
plane of the constant column is removed by centring, the cylinder becomes an ellipsoid)::

    (x_i - c)ᵀ Q (x_i - c) = 1,     Q = Lᵀ L,     u_i = L (x_i - c)   (unit force directions)

Three estimators of ``(Q, c)`` live here, from cheapest to statistically best:

* :func:`fit_quadric` — *linear*: the quadric ``xᵀQx + 2bᵀx + e = 0`` is linear in its
  coefficients; it is solved as a homogeneous problem (smallest eigenvector of the moment matrix),
  because least squares with a right-hand side of 1 has the trivial answer ``Q = 0``. Only
  moments up to order four of ``x`` enter, so it costs one pass over the data. With the noise
  variances known it applies the *adjusted least squares* correction (Markovsky, Kukush & Van
  Huffel 2004), which removes the ``O(σ²)`` bias of the algebraic fit.
* :func:`refine_radial` — *geometric*: Levenberg-Marquardt on ``‖L(x_i - c)‖ - 1``, the error of
  each sample's force magnitude.
* :func:`refine_orthogonal` — *maximum likelihood* for isotropic Gaussian noise in the
  coordinates given: the orthogonal distance of each sample to the ellipsoid, with the per-sample
  unit directions eliminated by a Schur complement (variable projection), so one Gauss-Newton step
  costs ``O(n d²)``.

Every refinement starts from a given solution and only accepts steps that lower its own cost.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from calibration.exceptions import InsufficientExcitationError, NotPositiveDefiniteError

__all__ = [
    "Ellipsoid",
    "fit_quadric",
    "fit_quadric_moments",
    "refine_radial",
    "refine_orthogonal",
    "monomial_exponents",
]

#: Eigenvalues of ``Q`` below ``-CLIP_TOL * max`` cannot honestly be clipped.
CLIP_TOL = 1e-3


@dataclass
class Ellipsoid:
    """``{x : (x - c)ᵀ Q (x - c) = 1}`` in ``d`` dimensions; ``Q = Lᵀ L`` with ``L (d, d)``."""

    Q: np.ndarray
    center: np.ndarray
    diagnostics: dict = field(default_factory=dict)

    @property
    def L(self) -> np.ndarray:
        """A square root of ``Q``: ``u = L (x - c)`` are unit vectors on the ellipsoid."""
        w, E = np.linalg.eigh(self.Q)
        return np.sqrt(w)[:, None] * E.T

    def directions(self, x: np.ndarray) -> np.ndarray:
        """``u_i = L (x_i - c)`` for ``x (n, d)``; returns ``(n, d)``."""
        return (x - self.center) @ self.L.T

    def radial_residuals(self, x: np.ndarray) -> np.ndarray:
        """``‖u_i‖ - 1 (n,)``: the magnitude error of each sample, in units of the load."""
        w = x - self.center
        return np.sqrt(np.einsum("ij,jk,ik->i", w, self.Q, w)) - 1.0

    def transformed(self, scale: np.ndarray) -> Ellipsoid:
        """The same ellipsoid in coordinates ``y = x * scale`` (a diagonal change of units)."""
        inv = 1.0 / np.asarray(scale, dtype=float)
        return Ellipsoid(self.Q * np.outer(inv, inv), self.center * scale, dict(self.diagnostics))


# --------------------------------------------------------------------------------------------
# linear (algebraic) fit from moments
# --------------------------------------------------------------------------------------------
def monomial_exponents(d: int, max_degree: int = 2) -> list[tuple[int, ...]]:
    """Exponent tuples of all monomials of degree ``<= max_degree`` in ``d`` variables."""
    out: list[tuple[int, ...]] = []
    for degree in range(max_degree + 1):
        for combo in itertools.combinations_with_replacement(range(d), degree):
            e = [0] * d
            for j in combo:
                e[j] += 1
            out.append(tuple(e))
    return out


_HERMITE = {  # probabilists' Hermite polynomials in x with variance v: coefficients of x^k v^m
    0: {(0, 0): 1.0},
    1: {(1, 0): 1.0},
    2: {(2, 0): 1.0, (0, 1): -1.0},
    3: {(3, 0): 1.0, (1, 1): -3.0},
    4: {(4, 0): 1.0, (2, 1): -6.0, (0, 2): 3.0},
}


def _raw_moments(x: np.ndarray) -> dict[tuple[int, ...], float]:
    """All sample moments ``mean(x^α)`` with ``|α| <= 4`` of ``x (n, d)``, from one ``DᵀD``
    product of the monomials of degree <= 2 (measured faster than smaller separate blocks)."""
    n, d = x.shape
    exps = monomial_exponents(d, 2)
    xt = np.ascontiguousarray(x.T)  # free when x is a transposed (d, n) array, as from factorize
    rows = np.empty((len(exps), n))
    for k, e in enumerate(exps):
        idx = [j for j in range(d) for _ in range(e[j])]
        if not idx:
            rows[k] = 1.0
        elif len(idx) == 1:
            rows[k] = xt[idx[0]]
        else:
            np.multiply(xt[idx[0]], xt[idx[1]], out=rows[k])
    P = (rows @ rows.T) / n
    moments: dict[tuple[int, ...], float] = {}
    for k, ek in enumerate(exps):
        for m in range(k, len(exps)):
            key = tuple(a + b for a, b in zip(ek, exps[m], strict=True))
            moments.setdefault(key, float(P[k, m]))
    return moments


def _corrected_moment(alpha: tuple[int, ...], raw: dict, noise_var: np.ndarray) -> float:
    """``E[Π_j He_{α_j}(x_j; v_j)]``: an unbiased estimate of the noise-free moment."""
    total = 0.0
    per_axis = [_HERMITE[a] for a in alpha]
    for terms in itertools.product(*[list(h.items()) for h in per_axis]):
        coef = 1.0
        beta = []
        for j, ((k, m), c) in enumerate(terms):
            coef *= c * noise_var[j] ** m
            beta.append(k)
        if coef != 0.0:
            total += coef * raw[tuple(beta)]
    return total


def fit_quadric(
    x: np.ndarray,
    *,
    centered: bool,
    noise_var: np.ndarray | None = None,
) -> Ellipsoid:
    """Linear fit of the ellipsoid ``(x - c)ᵀ Q (x - c) = 1`` to samples ``x (n, d)``.

    ``centered=False`` fixes ``c = 0`` (no bias). ``noise_var (d,)``: variance of independent
    Gaussian noise on each coordinate; when given, the moments are corrected for it (adjusted
    least squares), which makes the estimate consistent.
    """
    return fit_quadric_moments(_raw_moments(x), x.shape[1], centered=centered,
                               noise_var=noise_var)


def fit_quadric_moments(
    raw: dict[tuple[int, ...], float],
    d: int,
    *,
    centered: bool,
    noise_var: np.ndarray | None = None,
) -> Ellipsoid:
    """:func:`fit_quadric` from the sample moments ``raw[α] = mean(x^α)`` (``|α| <= 4``) of
    ``x (n, d)``: all the linear fit needs, so accumulated statistics can feed it."""
    monomials = [e for e in monomial_exponents(d, 2) if sum(e) == 2]
    if centered:
        monomials += [e for e in monomial_exponents(d, 1) if sum(e) == 1]
    monomials.append((0,) * d)
    m = len(monomials)
    v = np.zeros(d) if noise_var is None else np.asarray(noise_var, dtype=float)
    psi = np.empty((m, m))
    for k in range(m):
        for j in range(k, m):
            key = tuple(a + b for a, b in zip(monomials[k], monomials[j], strict=True))
            psi[k, j] = psi[j, k] = (
                raw[key] if noise_var is None else _corrected_moment(key, raw, v)
            )
    scale = np.sqrt(np.diag(psi).clip(min=1e-300))
    evals, evecs = np.linalg.eigh(psi / np.outer(scale, scale))
    theta = evecs[:, 0] / scale
    Q = np.zeros((d, d))
    b = np.zeros(d)
    for coef, e in zip(theta, monomials, strict=True):
        idx = [j for j in range(d) for _ in range(e[j])]
        if len(idx) == 2:
            a, c = idx
            if a == c:
                Q[a, a] = coef
            else:
                Q[a, c] = Q[c, a] = coef / 2.0
        elif len(idx) == 1:
            b[idx[0]] = coef / 2.0
        else:
            const = coef
    if centered:
        try:
            center = -np.linalg.solve(Q, b)
        except np.linalg.LinAlgError as exc:
            raise InsufficientExcitationError(
                "the quadric fit is singular (its quadratic part has no inverse): the loads do "
                "not bend around the bias point in every direction. Cover more of the sphere."
            ) from exc
        k = center @ Q @ center - const
    else:
        center = np.zeros(d)
        k = -const
    Qn = Q / k
    diagnostics = {
        "constraint_eigenvalues": evals,
        # how sharply the null direction stands out: larger is better determined
        "constraint_condition": float(evals[-1] / max(abs(evals[1]), 1e-300)),
        "noise_corrected": noise_var is not None,
    }
    Qn, clip_info = _make_positive_definite(0.5 * (Qn + Qn.T))
    diagnostics.update(clip_info)
    return Ellipsoid(Qn, center, diagnostics)


def _make_positive_definite(Q: np.ndarray) -> tuple[np.ndarray, dict]:
    w, E = np.linalg.eigh(Q)
    if not np.all(np.isfinite(w)) or w[-1] <= 0:
        raise NotPositiveDefiniteError(
            f"the metric solution Q has eigenvalues {w.tolist()}: no ellipsoid fits the data. "
            "The loads may not have constant magnitude or may not excite all directions."
        )
    floor = CLIP_TOL * w[-1]
    info = {"metric_eigenvalues": w.copy(), "clipped_eigenvalues": w[w < floor].tolist()}
    if w[0] < -floor:
        raise NotPositiveDefiniteError(
            f"the metric solution Q has a negative eigenvalue {w[0]:.3g} (largest {w[-1]:.3g}); "
            "clipping it would invent a calibration along an unexcited direction. Excite the "
            "sensor in all directions (cover the sphere) or check that the load is constant."
        )
    if w[0] < floor:
        w = np.maximum(w, floor)
        Q = (E * w) @ E.T
    return Q, info


# --------------------------------------------------------------------------------------------
# refinements
# --------------------------------------------------------------------------------------------
def _sym_index(d: int) -> list[tuple[int, int]]:
    return [(a, b) for a in range(d) for b in range(a, d)]


def _lm_solve(H: np.ndarray, g: np.ndarray, mu: float) -> np.ndarray:
    D = np.diag(np.diag(H)).clip(min=1e-300)
    return np.linalg.solve(H + mu * D, g)


def refine_radial(
    x: np.ndarray,
    start: Ellipsoid,
    *,
    centered: bool,
    max_iter: int = 50,
    tol: float = 1e-12,
    magnitudes: np.ndarray | None = None,
) -> Ellipsoid:
    """Levenberg-Marquardt on the magnitude errors ``‖L(x_i - c)‖ - s_i`` (``x (n, d)``).

    ``magnitudes``: the known relative load magnitudes ``s (n,)`` (default: all 1).
    """
    n, d = x.shape
    s_known = np.ones(n) if magnitudes is None else np.asarray(magnitudes, dtype=float)
    pairs = _sym_index(d)

    def unpack(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        Q = np.zeros((d, d))
        for k, (a, b) in enumerate(pairs):
            Q[a, b] = Q[b, a] = theta[k]
        c = theta[len(pairs):] if centered else np.zeros(d)
        return Q, c

    def residual(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        Q, c = unpack(theta)
        w = x - c
        qw = w @ Q
        rad = np.sqrt(np.clip(np.einsum("ij,ij->i", qw, w), 1e-300, None))
        return rad - s_known, w, qw / rad[:, None]

    theta = np.r_[[start.Q[a, b] for a, b in pairs], start.center if centered else []]
    r, w, qwr = residual(theta)
    cost = float(r @ r)
    start_cost = cost
    floor = (1e-14) ** 2 * float(np.einsum("ij,ij->", x, x))  # round-off level of the data
    mu = 1e-6
    it = 0
    for _ in range(max_iter):
        it += 1
        rad = r + s_known
        J = np.empty((n, theta.size))
        for k, (a, b) in enumerate(pairs):
            J[:, k] = w[:, a] * w[:, b] * ((1.0 if a != b else 0.5) / rad)
        if centered:
            J[:, len(pairs):] = -qwr
        H = J.T @ J
        g = J.T @ r
        improved = False
        for _ in range(20):
            step = _lm_solve(H, g, mu)
            r_new, w_new, qwr_new = residual(theta - step)
            new_cost = float(r_new @ r_new)
            if np.isfinite(new_cost) and new_cost <= cost:
                improved = True
                break
            mu *= 10.0
        if not improved:
            break
        theta -= step
        decrease = cost - new_cost
        r, w, qwr, cost = r_new, w_new, qwr_new, new_cost
        mu = max(mu / 10.0, 1e-12)
        if decrease <= tol * cost or cost <= floor:
            break
    Q, c = unpack(theta)
    Q, info = _make_positive_definite(0.5 * (Q + Q.T))
    diagnostics = dict(start.diagnostics)
    diagnostics.update(info)
    diagnostics.update(
        {"refinement": "radial", "iterations": it, "cost_start": start_cost, "cost": cost,
         "jacobian_condition": _scaled_condition(H)}
    )
    return Ellipsoid(Q, c, diagnostics)


def _scaled_condition(H: np.ndarray) -> float:
    s = np.sqrt(np.diag(H).clip(min=1e-300))
    return float(np.sqrt(np.linalg.cond(H / np.outer(s, s))))


def _nearest_on_ellipsoid(y: np.ndarray, B: np.ndarray, c: np.ndarray,
                          scales: np.ndarray | None = None,
                          newton_steps: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Nearest point ``c + s_i B u_i`` (``‖u_i‖ = 1``) of the ellipsoid to each ``y_i (n, d)``.

    ``scales``: per-sample ellipsoid sizes ``s (n,)`` (known relative load magnitudes; default
    1): the problem is solved for ``(y_i - c) / s_i`` on the unit ellipsoid and scaled back.

    In the principal frame ``B = E diag(b) Eᵀ`` the nearest point is ``p_j = b_j² w_j/(b_j² + t)``
    with ``w = Eᵀ(y - c)`` and ``t`` the root of ``Σ_j (b_j w_j / (b_j² + t))² = 1``, found by
    Newton's method per sample (convex and decreasing for ``t > -min b²``). Returns ``u (n, d)``
    and the residuals ``e = y - c - B u (n, d)``.
    """
    b, E = np.linalg.eigh(B)
    w = (y - c) @ E
    if scales is not None:
        w = w / scales[:, None]
    b2 = b * b
    t = np.zeros(w.shape[0])
    lower = -b2.min() * (1.0 - 1e-12)
    bw = b * w
    for _ in range(newton_steps):
        q = bw / (b2 + t[:, None])
        f = np.einsum("ij,ij->i", q, q) - 1.0
        df = -2.0 * np.einsum("ij,ij->i", q * q, 1.0 / (b2 + t[:, None]))
        t = np.maximum(t - f / df, 0.5 * (t + lower))
    u_principal = bw / (b2 + t[:, None])
    u_principal /= np.linalg.norm(u_principal, axis=1, keepdims=True)
    u = u_principal @ E.T
    e = y - c - (u @ B.T if scales is None else (u @ B.T) * scales[:, None])
    return u, e


def refine_orthogonal(
    y: np.ndarray,
    start: Ellipsoid,
    *,
    centered: bool,
    max_iter: int = 50,
    tol: float = 1e-12,
    magnitudes: np.ndarray | None = None,
) -> Ellipsoid:
    """Maximum likelihood: minimise the squared orthogonal distances of ``y (n, d)``.

    ``magnitudes``: known relative load magnitudes ``s (n,)``; sample ``i`` then lies on the
    ellipsoid scaled by ``s_i`` about its centre (default: all 1).

    The ellipsoid is ``{c + B u : ‖u‖ = 1}`` with ``B = Q^-½`` symmetric positive definite; the
    nearest unit direction ``u_i`` of each sample is eliminated (a Schur complement), leaving a
    Gauss-Newton step in the ``d(d+1)/2 (+ d)`` ellipsoid parameters only.
    """
    n, d = y.shape
    pairs = _sym_index(d)
    w, E = np.linalg.eigh(start.Q)
    B = (E / np.sqrt(w)) @ E.T
    c = start.center.copy()

    scales = None if magnitudes is None else np.asarray(magnitudes, dtype=float)
    u, e = _nearest_on_ellipsoid(y, B, c, scales)
    cost = float(np.einsum("ij,ij->", e, e))
    start_cost = cost
    floor = (1e-14) ** 2 * float(np.einsum("ij,ij->", y, y))  # round-off level of the data
    mu = 1e-6
    it = 0
    H = np.eye(len(pairs) + (d if centered else 0))
    for _ in range(max_iter):
        it += 1
        normal = np.linalg.solve(B, u.T).T  # ∝ B⁻¹u, the ellipsoid normal at c + B u
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        s = np.einsum("ij,ij->i", normal, e)
        J = np.empty((n, len(pairs) + (d if centered else 0)))
        su = u if scales is None else u * scales[:, None]  # ∂(s B u)/∂B acts on s u
        for k, (a, b) in enumerate(pairs):
            J[:, k] = normal[:, a] * su[:, b] + (normal[:, b] * su[:, a] if a != b else 0.0)
        if centered:
            J[:, len(pairs):] = normal
        H = J.T @ J
        g = J.T @ s
        improved = False
        for _ in range(20):
            step = _lm_solve(H, g, mu)
            B_new = B.copy()
            for k, (a, b) in enumerate(pairs):
                B_new[a, b] += step[k]
                if a != b:
                    B_new[b, a] += step[k]
            c_new = c + step[len(pairs):] if centered else c
            if np.linalg.eigvalsh(B_new)[0] > 0:
                u_new, e_new = _nearest_on_ellipsoid(y, B_new, c_new, scales)
                new_cost = float(np.einsum("ij,ij->", e_new, e_new))
                if np.isfinite(new_cost) and new_cost <= cost:
                    improved = True
                    break
            mu *= 10.0
        if not improved:
            break
        decrease = cost - new_cost
        B, c, u, e, cost = B_new, c_new, u_new, e_new, new_cost
        mu = max(mu / 10.0, 1e-12)
        if decrease <= tol * cost or cost <= floor:
            break
    # B stays symmetric positive definite (steps that break it are rejected), so Q = B⁻² needs
    # no clipping; clipping here, in unwhitened coordinates, would distort a sensor whose axes
    # differ in sensitivity by more than √(1/CLIP_TOL).
    Binv = np.linalg.inv(B)
    Q = 0.5 * (Binv @ Binv + (Binv @ Binv).T)
    info = {"metric_eigenvalues": np.linalg.eigvalsh(Q), "clipped_eigenvalues": []}
    diagnostics = dict(start.diagnostics)
    diagnostics.update(info)
    diagnostics.update(
        {"refinement": "orthogonal", "iterations": it, "cost_start": start_cost, "cost": cost,
         "jacobian_condition": _scaled_condition(H)}
    )
    return Ellipsoid(Q, c, diagnostics)
