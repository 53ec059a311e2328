"""Shape from motion on a nonlinear sensor: a quadratic map fitted to magnitudes and known loads.

A magnitude constraint alone cannot pin down a nonlinear map: ``f -> R(f) f`` with ``R(f)`` a
rotation keeps every magnitude. Within maps quadratic in the load coordinates the freedom left
is small: to first order ``R(f) = exp([ω(f)]×)`` with ``ω(f) = ω₀ + A f`` (``A`` up to a
multiple of the identity, which does nothing), 3 + 8 = 11 directions in 3-D, which a handful of
known loads (3 equations each) fix. So the refinement fits

    g(z) = c + B ψ(z),   ψ(z) = [y, φ₂(y), t]   (y: the d load coordinates of z, t: the p - d
                                                 discarded ones, whitened, φ₂ as scikit-learn)

by ``min Σ_i (‖g(z_i)‖ - s m_i)² + Σ_k ‖g(z_k) - f_k‖²`` over ``B (d, d + d(d+1)/2 + p - d)``,
``c (d,)`` and the scale ``s``: the waved samples with relative magnitudes ``m_i``, the known
loads ``(z_k, f_k)``, from the linear shape-from-motion solution. The discarded coordinates
enter linearly: on a quadratic sensor they are themselves quadratic functions of the load, which
is what a linear map of every gauge uses (``docs/design.md``, "Nonlinear sensors"). The result
is written as a degree-2 :class:`~calibration.model.Calibration` in the counts. Pure numpy/scipy.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from calibration.exceptions import DegenerateKnownLoadsError
from calibration.model import Calibration, quadratic_monomials

__all__ = ["refine_quadratic", "MIN_KNOWN_LOADS"]

#: The known loads the quadratic refinement takes. 4 would fix the 11 free directions in 3-D
#: (3 equations each), but measured with 4 the map is worse than the linear one (0.053 against
#: 0.0045 N on a linear sensor, 0.55 against 0.49 N at 10 % nonlinearity) and from 8 better
#: than least squares on the same loads (``benchmarks/nonlinear_sensor.py``). Planar: 3 free
#: directions (2 equations each), the same margin.
MIN_KNOWN_LOADS = {3: 8, 2: 4}


def _features(Z: np.ndarray, mean: np.ndarray, V: np.ndarray, scale: np.ndarray,
              d: int) -> np.ndarray:
    """``ψ(Z) (n, k)``: whitened load coordinates, their monomials, the discarded coordinates."""
    x = ((Z - mean) @ V) / scale
    y = x[:, :d]
    return np.hstack([y, quadratic_monomials(y), x[:, d:]])


def refine_quadratic(Z: np.ndarray, magnitudes: np.ndarray, Zk: np.ndarray, Fk: np.ndarray,
                     cal: Calibration, *, max_iter: int = 100) -> tuple[Calibration, dict]:
    """The quadratic map of the module docstring from readings ``Z (n, p)`` with relative
    magnitudes ``m (n,)``, known loads ``Zk (k, p)``, ``Fk (k, d)`` and the oriented linear
    calibration ``cal`` (``C (d, p)``, ``z0``) to start from. Returns the degree-2
    calibration (``m = c + C u + Q φ₂(u)``, ``u = z - z0``) and diagnostics (costs, the
    scale ``s``, the known-load rms before and after)."""
    n, p = Z.shape
    d = cal.n_outputs
    need = MIN_KNOWN_LOADS.get(d, 4)
    if Zk.shape[0] < need:
        raise DegenerateKnownLoadsError(
            f"{Zk.shape[0]} known loads are too few for the quadratic map: the magnitudes leave "
            f"{11 if d == 3 else 3} directions free, and below {need} known loads the fitted "
            f"map was measured worse than the linear one; give at least {need} known loads in "
            "different directions, or use degree=1."
        )
    mean = Z.mean(axis=0)
    _, sv, Vt = np.linalg.svd(Z - mean, full_matrices=False)
    V = Vt.T
    scale = np.where(sv > 0, sv / np.sqrt(n), 1.0)
    if sv.size < p:  # fewer samples than gauges: not reached by the fit (n >= p + 2)
        raise DegenerateKnownLoadsError("too few samples for the quadratic refinement.")
    Psi = _features(Z, mean, V, scale, d)
    Psik = _features(Zk, mean, V, scale, d)
    k = Psi.shape[1]
    # start: the linear map in ψ coordinates (exact for the y and t parts, 0 for the monomials)
    lin0 = cal.apply(mean[None, :])[0]
    B0 = np.zeros((d, k))
    M = cal.matrix_ @ (V * scale)  # (d, p) on the whitened coordinates x
    B0[:, :d] = M[:, :d]
    B0[:, d + d * (d + 1) // 2:] = M[:, d:]
    s0 = float(np.median(np.linalg.norm(cal.apply(Z), axis=1) / magnitudes))
    theta0 = np.concatenate([B0.ravel(), lin0, [s0]])

    def unpack(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        return theta[:d * k].reshape(d, k), theta[d * k:d * k + d], float(theta[-1])

    def residuals(theta: np.ndarray) -> np.ndarray:
        B, c, s = unpack(theta)
        g = Psi @ B.T + c
        gk = Psik @ B.T + c
        return np.concatenate([np.linalg.norm(g, axis=1) - s * magnitudes, (gk - Fk).ravel()])

    def jacobian(theta: np.ndarray) -> np.ndarray:
        B, c, s = unpack(theta)
        g = Psi @ B.T + c
        unit = g / np.maximum(np.linalg.norm(g, axis=1), 1e-300)[:, None]
        J1 = np.hstack([(unit[:, :, None] * Psi[:, None, :]).reshape(n, d * k), unit,
                        -magnitudes[:, None]])
        kk = Psik.shape[0]
        J2 = np.zeros((kk * d, d * k + d + 1))
        for j in range(d):
            J2[j::d, j * k:(j + 1) * k] = Psik
            J2[j::d, d * k + j] = 1.0
        return np.vstack([J1, J2])

    start = residuals(theta0)
    sol = least_squares(residuals, theta0, jac=jacobian, method="lm",
                        max_nfev=max_iter * (theta0.size + 1))
    B, c, s = unpack(sol.x)
    # back to counts: ψ = [y, φ₂(y), t] with x = (z - z̄) V / scale, written about u = z - z0
    z0 = cal.bias_
    W = V / scale  # x = (u - (z̄ - z0)) W
    a = (mean - z0) @ W  # x = u W - a
    By, Bq, Bt = B[:, :d], B[:, d:d + d * (d + 1) // 2], B[:, d + d * (d + 1) // 2:]
    Wy, ay = W[:, :d], a[:d]
    # linear part in x: By y + Bt t  ->  in u: (By Wyᵀ + Bt Wtᵀ) u - (By ay + Bt at)
    C_lin = By @ Wy.T + Bt @ W[:, d:].T
    const = c - By @ ay - Bt @ a[d:]
    # quadratic part: y_i y_j with y = Wyᵀ u - ay: Σ coefficient (Wy_i·u - ay_i)(Wy_j·u - ay_j)
    Qfull = np.zeros((d, p, p))
    col = 0
    for i in range(d):
        for j in range(i, d):
            b = Bq[:, col]
            col += 1
            Qfull += b[:, None, None] * np.outer(Wy[:, i], Wy[:, j])[None]
            C_lin = C_lin - np.outer(b, ay[j] * Wy[:, i] + ay[i] * Wy[:, j])
            const = const + b * ay[i] * ay[j]
    Qsym = Qfull + Qfull.transpose(0, 2, 1)
    # φ₂(u) holds u_i u_j once for i < j and u_i² once: coefficients Q_ii and Q_ij + Q_ji
    iu = [(i, j) for i in range(p) for j in range(i, p)]
    Q = np.stack([Qsym[:, i, j] * (0.5 if i == j else 1.0) for i, j in iu], axis=1)
    out = Calibration(matrix_=C_lin, bias_=z0, axes=cal.axes, units=cal.units, frame=cal.frame,
                      metadata=dict(cal.metadata), quadratic_=Q, offset_=const)
    end = residuals(sol.x)
    diag = {
        "magnitude_rms_start": float(np.sqrt(np.mean(start[:n] ** 2))),
        "magnitude_rms": float(np.sqrt(np.mean(end[:n] ** 2))),
        "known_load_rms_start": float(np.sqrt(np.mean(start[n:] ** 2))),
        "known_load_rms": float(np.sqrt(np.mean(end[n:] ** 2))),
        "scale": s,
        "n_parameters": int(sol.x.size),
        "nfev": int(sol.nfev),
    }
    return out, diag
