"""``CollaborativeCalibrator``: two force sensors pressing on each other (paper section 5).

The two sensors see forces of equal magnitude, ``‖f_a,i‖ = ‖f_b,i‖``. In the whitened
coordinates ``x (d,)`` of each sensor's factorization, ``‖f‖² = q(x) = xᵀQx + 2bᵀx + e``, so the
constraint (paper eq. 16) is homogeneous and linear in the coefficients of both quadrics::

    [quad(x_a,i), lin(x_a,i), -quad(x_b,i), -lin(x_b,i), 1] · θ = 0,  θ = (Q_a, 2b_a, Q_b, 2b_b, δ)

with ``δ = e_a - e_b``. Zero is always a solution, which is why the paper's alternation
re-normalises; the *direct* method reads the whole null space off an eigen-decomposition.

**Identifiability.** The dimension of that null space is a property of the experiment, and
:attr:`CollaborativeCalibrator.diagnostics_` reports it as measured on the data:

* when the relative orientation of the two sensors is *constant* (fingertips pressing in a fixed
  posture), any linear map applied to both forces keeps their magnitudes equal: the null space is
  6-dimensional of 12 unknowns without bias and 9 of 19 here with bias (10 of 20 when both
  constants are counted). Equal magnitudes then tie the sensors together but do not fix the
  shared metric: three non-coplanar known loads with ``tare`` readings, four affinely independent
  known loads, or an ``anchor`` (one sensor's own constant-mass SfM) are required;
* when the relative orientation *varies* (the paper's hand-held universal joint), the null space
  is 1-dimensional: the sensors are determined up to one common scale and each one's frame, as in
  single-sensor shape from motion, and known loads only orient and scale them.

With too little information for the measured null space, :class:`UnidentifiableError` is raised.
"""

from __future__ import annotations

import time
from typing import Literal

import numpy as np

from calibration._validation import as_matrix, as_real, check_fitted
from calibration.constraints import Ellipsoid, _make_positive_definite
from calibration.exceptions import (
    CalibrationError,
    DegenerateKnownLoadsError,
    RankDeficiencyError,
    UnidentifiableError,
)
from calibration.model import Calibration, default_axes, default_units
from calibration.orientation import procrustes_align
from calibration.shape_from_motion import ShapeFromMotionCalibrator
from calibration.subspace import LoadSubspace

__all__ = ["CollaborativeCalibrator"]

D = 3  # force dimension
#: A ratio of consecutive small singular values that separates the null space from weakly
#: excited directions of the equal-magnitude system.
NULL_GAP = 10.0
#: Relative singular values below this are round-off (the system is solved through AᵀA).
ROUNDOFF = 1e-7
#: Singular-value gap below which a sensor's readings do not span three force directions.
MIN_GAP = 5.0
#: The relative orientation counts as constant when ``f_a ≈ -R f_b`` holds to this RMS fraction.
RELATIVE_ROTATION_TOL = 0.05


def _pairs(d: int) -> list[tuple[int, int]]:
    return [(a, b) for a in range(d) for b in range(a, d)]


def _quad_lin(x: np.ndarray, bias: bool) -> np.ndarray:
    """Monomials ``[x_a x_b (a <= b), x_a if bias]`` of ``x (n, d)``: ``(n, m)``."""
    cols = [x[:, a] * x[:, b] for a, b in _pairs(x.shape[1])]
    if bias:
        cols += [x[:, a] for a in range(x.shape[1])]
    return np.column_stack(cols)


class _Side(LoadSubspace):
    """One sensor of the pair: its load subspace, plus the noise of its quadric."""

    def __init__(self, name: str, Z: np.ndarray, bias: bool) -> None:
        super().__init__(Z, D, bias=bias, min_gap=MIN_GAP, who=f"sensor {name}: ")
        self.name = name

    def residual_variance(self, part: np.ndarray) -> np.ndarray:
        """Variance ``(n,)`` of ``q(x_i)`` from the gauge noise, to first order:
        ``∇qᵀ Σ_x ∇q`` with ``∇q = 2 (Q x + b)`` and ``Σ_x`` the noise of the coordinates."""
        nq = len(_pairs(D))
        Q = np.zeros((D, D))
        for k, (i, j) in enumerate(_pairs(D)):
            Q[i, j] = Q[j, i] = part[k] if i == j else part[k] / 2.0
        grad = 2.0 * self.x @ Q + (part[nq:] if self.bias else 0.0)
        return grad**2 @ self.noise_var_x


class CollaborativeCalibrator:
    """Calibrate two force sensors from readings taken while they press on each other.

    Parameters
    ----------
    bias: estimate both sensors' biases.
    method: ``"direct"`` (null space of the homogeneous constraint from one eigen-decomposition)
        or ``"alternating"`` (the paper's algorithm: hold one side fixed, solve the other by least
        squares, re-normalise, repeat).
    null_tol: relative singular value below which a direction of the homogeneous system may count
        as null. By default ``max(1e-8, 50 x`` the relative gauge noise of the data). Below it, a
        clear gap (a factor ``NULL_GAP``) separates the null space from merely weakly excited
        directions (a press confined to a cone), which are then not counted.
    max_iter, tol: limits of the alternation.
    reweight: passes of Sampson reweighting after the first solution: each row of the constraint
        is divided by the standard deviation of its residual, which grows with the force
        magnitude, so strong and weak presses count by their real precision. 0 = plain.

    Fitted attributes
    -----------------
    calibrations_: ``(Calibration, Calibration)`` for sensors a and b; each ``frame`` says where
        its forces are expressed (``"sensor"``, ``"sensor_a"`` through the estimated relative
        rotation, or ``"arbitrary"``).
    relative_rotation_: ``R (3, 3)`` with ``f_a ≈ -R f_b`` (b's frame into a's frame), or
        ``None`` when the relative orientation is not constant.
    diagnostics_: ``null_space_dim``, ``constraint_singular_values``, ``constraint_residual_rms``
        (relative magnitude mismatch), ``relative_rotation_rms``, and for the alternation its
        ``iterations`` and ``seconds``.
    """

    def __init__(
        self,
        bias: bool = True,
        method: Literal["direct", "alternating"] = "direct",
        *,
        null_tol: float | None = None,
        max_iter: int = 5000,
        tol: float = 1e-12,
        reweight: int = 2,
        force_unit: str = "N",
    ) -> None:
        self.bias = bias
        self.method = method
        self.null_tol = null_tol
        self.max_iter = max_iter
        self.tol = tol
        self.reweight = reweight
        self.force_unit = force_unit

    # --------------------------------------------------------------------------------------
    def fit(
        self,
        Z_a: np.ndarray,
        Z_b: np.ndarray,
        known_loads: tuple[np.ndarray, np.ndarray] | None = None,
        *,
        tare: np.ndarray | None = None,
        known_loads_b: tuple[np.ndarray, np.ndarray] | None = None,
        tare_b: np.ndarray | None = None,
        anchor: ShapeFromMotionCalibrator | Calibration | None = None,
    ) -> CollaborativeCalibrator:
        """Fit from synchronous readings ``Z_a (n, p_a)``, ``Z_b (n, p_b)`` of the two sensors.

        ``known_loads = (Z_known (k, p_a), F_known (k, 3))``: known forces on sensor a (sensor a's
        frame). ``tare (p_a,)`` or ``(j, p_a)``: sensor a's readings with nothing touching.
        ``known_loads_b``, ``tare_b``: the same for sensor b. ``anchor``: a fitted
        :class:`ShapeFromMotionCalibrator` (or :class:`Calibration`) of sensor a from its own
        constant-mass run.
        """
        if self.method not in ("direct", "alternating"):
            raise CalibrationError(f"method={self.method!r}; use 'direct' or 'alternating'.")
        Z_a = as_matrix("Z_a", Z_a)
        Z_b = as_matrix("Z_b", Z_b)
        n = Z_a.shape[0]
        if Z_b.shape[0] != n:
            raise CalibrationError(
                f"Z_a has {n} samples and Z_b {Z_b.shape[0]}: the readings must be synchronous, "
                "one row per instant for both sensors."
            )
        m_side = len(_pairs(D)) + (D if self.bias else 0)
        n_unknowns = 2 * m_side + (1 if self.bias else 0)
        if n < 3 * n_unknowns:
            raise RankDeficiencyError(
                f"{n} samples for {n_unknowns} unknowns of the equal-magnitude constraint; "
                f"record at least {3 * n_unknowns} (thousands in practice)."
            )
        a, b = _Side("a", Z_a, self.bias), _Side("b", Z_b, self.bias)
        t0 = time.perf_counter()
        A = np.hstack([_quad_lin(a.x, self.bias), -_quad_lin(b.x, self.bias)]
                      + ([np.ones((n, 1))] if self.bias else []))
        sv, basis = _null_basis(A)
        noise_rel = max(a.relative_noise, b.relative_noise)
        tol = self.null_tol if self.null_tol is not None else max(1e-8, 50.0 * noise_rel)
        null_dim = _null_dimension(sv, tol)
        self.diagnostics_ = {
            "null_space_dim": null_dim,
            "n_unknowns": n_unknowns,
            "constraint_singular_values": sv,
            "null_tol": tol,
        }
        rows, rhs, given = self._constraints(a, b, m_side, n_unknowns, known_loads, tare,
                                             known_loads_b, tare_b, anchor)
        if not rows and null_dim > 1:
            raise UnidentifiableError(
                f"the equal-magnitude constraint leaves a {null_dim}-dimensional family of "
                "calibrations (the sensors' relative orientation is constant, so any shared "
                "linear map keeps the magnitudes equal). Give three non-coplanar known loads "
                "with tare readings (tare=), four affinely independent known loads, or "
                "anchor= (a sensor's own constant-mass SfM fit)."
            )
        weights = np.ones(n)
        theta = np.zeros(n_unknowns)
        for sweep in range(self.reweight + 1):
            if sweep:
                # Sampson weights: 1 / std of each row's residual q_a(x_a) - q_b(x_b), which
                # grows with the force magnitude (∇q = 2(Qx + b)).
                weights = 1.0 / np.sqrt(
                    sum(side.residual_variance(part) for side, part in
                        ((a, theta[:m_side]), (b, theta[m_side:2 * m_side]))) + 1e-300)
                _, basis = _null_basis(A * weights[:, None])
            null = basis[:, n_unknowns - null_dim:]
            if rows:
                theta = self._pin(null, np.vstack(rows), np.asarray(rhs), null_dim, given)
                if self.method == "alternating" and null_dim == 1:
                    theta = self._alternate(A * weights[:, None], m_side)
                    theta = self._pin(theta[:, None], np.vstack(rows), np.asarray(rhs), 1, given)
            else:
                theta = null[:, 0]
                if self.method == "alternating":
                    theta = self._alternate(A * weights[:, None], m_side)
                # unit: the mean squared magnitude of sensor a over the data is 1
                theta = theta / np.mean(_quad_lin(a.x, self.bias) @ theta[:m_side])
        self.diagnostics_["seconds"] = time.perf_counter() - t0
        mags = A @ theta
        self.diagnostics_["constraint_residual_rms"] = float(
            np.sqrt(np.mean(mags**2)) / np.mean(_quad_lin(a.x, self.bias) @ theta[:m_side]))
        self._finish(a, b, theta, m_side, bool(rows), known_loads, known_loads_b, anchor)
        return self

    @staticmethod
    def _pin(null: np.ndarray, K: np.ndarray, k: np.ndarray, null_dim: int,
             given: str) -> np.ndarray:
        """The member of the null space that satisfies the known-load equations ``K θ = k``."""
        KN = K @ null
        ksv = np.linalg.svd(KN, compute_uv=False)
        pinned = int(np.sum(ksv > 1e-9 * max(ksv[0], 1e-300))) if ksv.size else 0
        if pinned < null_dim:
            raise UnidentifiableError(
                f"the equal-magnitude constraint leaves a {null_dim}-dimensional family of "
                f"calibrations and {given} pin only {pinned} of its dimensions. Give three "
                "non-coplanar known loads with tare readings (tare=), four affinely "
                "independent known loads, or anchor= (a sensor's own constant-mass SfM fit)."
            )
        return null @ np.linalg.lstsq(KN, k, rcond=None)[0]

    # --------------------------------------------------------------------------------------
    def _constraints(self, a: _Side, b: _Side, m_side: int, n_unknowns: int,
                     known_loads, tare, known_loads_b, tare_b, anchor) -> tuple:
        rows: list[np.ndarray] = []
        rhs: list[float] = []
        given: list[str] = []
        if anchor is not None:
            cal = anchor.calibration_ if hasattr(anchor, "calibration_") else anchor
            if not isinstance(cal, Calibration) or cal.n_outputs != D:
                raise CalibrationError(
                    "anchor must be a fitted 3-DOF ShapeFromMotionCalibrator or Calibration of "
                    "sensor a."
                )
            if cal.n_gauges != a.n_gauges:
                raise CalibrationError(
                    f"anchor has {cal.n_gauges} gauges but sensor a has {a.n_gauges}."
                )
            origin = a.readings(np.zeros((1, D)))[0]
            G = cal.matrix_ @ (a.readings(np.eye(D)) - origin).T  # f = G x + g on a's subspace
            g = cal.matrix_ @ (origin - cal.bias_)
            Q, bvec = G.T @ G, G.T @ g  # ‖f‖² = xᵀQx + 2 bᵀx + gᵀg
            for k, (i, j) in enumerate(_pairs(D)):
                rows.append(self._unit_row(n_unknowns, 0, k))
                rhs.append(Q[i, j] if i == j else 2.0 * Q[i, j])
            if self.bias:
                for i in range(D):
                    rows.append(self._unit_row(n_unknowns, 0, len(_pairs(D)) + i))
                    rhs.append(2.0 * bvec[i])
            given.append("the anchor")
        for side, offset, loads, tare_z in ((a, 0, known_loads, tare),
                                            (b, m_side, known_loads_b, tare_b)):
            if loads is None and tare_z is None:
                continue
            r, v, what = self._load_rows(side, offset, n_unknowns, loads, tare_z)
            rows += r
            rhs += v
            given.append(what)
        return rows, rhs, " and ".join(given) if given else "no known loads"

    @staticmethod
    def _unit_row(n_unknowns: int, offset: int, k: int) -> np.ndarray:
        row = np.zeros(n_unknowns)
        row[offset + k] = 1.0
        return row

    def _load_rows(self, side: _Side, offset: int, n_unknowns: int, loads, tare_z) -> tuple:
        """Linear equations on one sensor's ``(Q, b)`` from known loads (and a tare)."""
        if loads is None:
            raise DegenerateKnownLoadsError(
                f"sensor {side.name}: a tare alone fixes only the bias; add known loads."
            )
        Zk = as_matrix(f"known loads of sensor {side.name}", loads[0], cols=side.n_gauges,
                       rows="known loads")
        Fk = as_matrix(f"known forces of sensor {side.name}", loads[1], cols=D,
                       rows="known loads")
        if Zk.shape[0] != Fk.shape[0]:
            raise DegenerateKnownLoadsError(
                f"sensor {side.name}: {Zk.shape[0]} known readings but {Fk.shape[0]} forces."
            )
        xk = side.coords(Zk)
        nq = len(_pairs(D))
        rows, rhs = [], []

        def put(qrow: np.ndarray, brow: np.ndarray | None, value: float) -> None:
            row = np.zeros(n_unknowns)
            row[offset:offset + nq] = qrow
            if brow is not None:
                row[offset + nq:offset + nq + D] = brow
            rows.append(row)
            rhs.append(value)

        if tare_z is not None or not self.bias:
            if self.bias:
                tz = as_matrix(f"tare of sensor {side.name}",
                               np.atleast_2d(as_real(f"tare of sensor {side.name}", tare_z)),
                               cols=side.n_gauges, rows="tare readings")
                c = side.coords(tz).mean(axis=0)
            else:
                c = np.zeros(D)
            dx, df = xk - c, Fk
            for i in range(len(dx)):
                for j in range(i, len(dx)):
                    put(_gram_row(dx[i], dx[j]), None, float(df[i] @ df[j]))
            if self.bias:
                for i in range(D):  # b + Q c = 0, i.e. θ_lin,i + 2 (Q c)_i = 0
                    qrow = np.array([2.0 * c[i] if p == q == i else
                                     (c[q] if p == i else c[p]) if p != q and i in (p, q)
                                     else 0.0 for p, q in _pairs(D)])
                    brow = np.zeros(D)
                    brow[i] = 1.0
                    put(qrow, brow, 0.0)
            need = "three non-coplanar known loads with a tare" if self.bias else \
                "three non-coplanar known loads"
            if np.linalg.matrix_rank(dx, tol=1e-9 * np.abs(dx).max()) < D:
                raise DegenerateKnownLoadsError(
                    f"sensor {side.name}: the known loads are coplanar; {need} are needed."
                )
            what = f"{len(dx)} known loads{' with a tare' if self.bias else ''} on sensor " \
                   f"{side.name}"
        else:
            if len(xk) < D + 1:
                raise DegenerateKnownLoadsError(
                    f"sensor {side.name}: {len(xk)} known loads without a tare; four affinely "
                    "independent loads are needed (or three with tare=)."
                )
            dx, df = xk[1:] - xk[0], Fk[1:] - Fk[0]
            if np.linalg.matrix_rank(dx, tol=1e-9 * np.abs(dx).max()) < D:
                raise DegenerateKnownLoadsError(
                    f"sensor {side.name}: the known loads are not affinely independent (their "
                    "differences are coplanar); spread them in all three directions."
                )
            for i in range(len(dx)):
                for j in range(i, len(dx)):
                    put(_gram_row(dx[i], dx[j]), None, float(df[i] @ df[j]))
            for i in range(1, len(xk)):
                # ‖f_i‖² - ‖f_0‖² = x_iᵀQx_i - x_0ᵀQx_0 + 2 bᵀ(x_i - x_0)
                put(_gram_row(xk[i], xk[i]) - _gram_row(xk[0], xk[0]), xk[i] - xk[0],
                    float(Fk[i] @ Fk[i] - Fk[0] @ Fk[0]))
            what = f"{len(xk)} known loads on sensor {side.name}"
        return rows, rhs, what

    def _alternate(self, A: np.ndarray, m_side: int) -> np.ndarray:
        """The paper's alternation: fix one side, solve the other, re-normalise, repeat.

        Starts from the guess that sensor b is already whitened (``Q_b = I``, no offset).
        """
        Aa = A[:, :m_side]
        Ab = np.hstack([A[:, m_side:2 * m_side]] + ([A[:, 2 * m_side:]] if self.bias else []))
        theta_b = np.zeros(Ab.shape[1])
        theta_b[[k for k, (i, j) in enumerate(_pairs(D)) if i == j]] = 1.0
        theta_b /= np.linalg.norm(theta_b)
        pa, pb = np.linalg.pinv(Aa), np.linalg.pinv(Ab)
        it = 0
        for _ in range(self.max_iter):
            it += 1
            theta_a = -pa @ (Ab @ theta_b)
            new_b = -pb @ (Aa @ theta_a)
            new_b /= np.linalg.norm(new_b)  # re-normalise: zero is the only exact solution
            change = np.linalg.norm(new_b - theta_b)
            theta_b = new_b
            if change < self.tol:
                break
        theta_a = -pa @ (Ab @ theta_b)
        self.diagnostics_["iterations"] = it
        return np.r_[theta_a, theta_b]

    # --------------------------------------------------------------------------------------
    def _finish(self, a: _Side, b: _Side, theta: np.ndarray, m_side: int, absolute: bool,
                known_loads, known_loads_b, anchor) -> None:
        nq = len(_pairs(D))
        calibrations = []
        for side, part in ((a, theta[:m_side]), (b, theta[m_side:2 * m_side])):
            Q = np.zeros((D, D))
            for k, (i, j) in enumerate(_pairs(D)):
                Q[i, j] = Q[j, i] = part[k] if i == j else part[k] / 2.0
            # the linear monomials carry 2b, and the centre is c = -Q⁻¹ b
            center = -np.linalg.solve(Q, part[nq:] / 2.0) if self.bias else np.zeros(D)
            try:
                Q, _ = _make_positive_definite(Q)
            except CalibrationError as exc:
                raise type(exc)(f"sensor {side.name}: {exc}") from exc
            calibrations.append(side.calibration(Ellipsoid(Q, center).L, center))
        (Ca, z0a), (Cb, z0b) = calibrations
        Za_fit, Zb_fit = a.readings(a.x), b.readings(b.x)  # readings on the load subspaces
        frame_a = frame_b = "arbitrary"
        if anchor is not None:  # take over the anchor's frame
            cal = anchor.calibration_ if hasattr(anchor, "calibration_") else anchor
            Ca, frame_a = procrustes_align((Za_fit - z0a) @ Ca.T, cal.apply(Za_fit)).R @ Ca, \
                cal.frame
        for loads, which in ((known_loads, "a"), (known_loads_b, "b")):
            if loads is None:
                continue
            C, z0 = (Ca, z0a) if which == "a" else (Cb, z0b)
            R = procrustes_align((np.asarray(loads[0], float) - z0) @ C.T,
                                 np.asarray(loads[1], float)).R
            if which == "a":
                Ca, frame_a = R @ Ca, "sensor"
            else:
                Cb, frame_b = R @ Cb, "sensor"
        # relative rotation on the collaborative data: f_a ≈ -R f_b
        Fa, Fb = (Za_fit - z0a) @ Ca.T, (Zb_fit - z0b) @ Cb.T
        W, _, Xt = np.linalg.svd((-Fa).T @ Fb)
        R = W @ Xt
        rms = float(np.sqrt(np.mean((Fa + Fb @ R.T) ** 2) / np.mean(Fa**2)))
        self.diagnostics_["relative_rotation_rms"] = rms
        constant = rms < RELATIVE_ROTATION_TOL
        self.relative_rotation_ = R if constant else None
        if constant and frame_a != "arbitrary" and frame_b == "arbitrary":
            Cb, frame_b = R @ Cb, "sensor_a"  # b's forces in a's axes, via the rotation
        units = self.force_unit if absolute else "unit"
        axes = default_axes(D)
        self.calibrations_ = tuple(
            Calibration(C, z0, axes=axes, units=default_units(axes, units), frame=frame,
                        metadata={"method": f"collaborative-{self.method}", "sensor": name,
                                  "bias": self.bias})
            for C, z0, frame, name in ((Ca, z0a, frame_a, "a"), (Cb, z0b, frame_b, "b"))
        )

    def predict(self, Z_a: np.ndarray, Z_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forces ``(F_a (n, 3), F_b (n, 3))``, each in the frame its calibration names."""
        check_fitted(self, "calibrations_")
        return (self.calibrations_[0]._apply(Z_a, "predicting"),
                self.calibrations_[1]._apply(Z_b, "predicting"))


def _null_dimension(sv: np.ndarray, tol: float) -> int:
    """Dimension of the numerical null space from relative singular values ``sv`` (descending).

    The candidates are the values below ``tol``; if a ratio of at least ``NULL_GAP`` separates
    consecutive ones (or the largest candidate from the first value above ``tol``), the null
    space ends at the largest such gap; otherwise every candidate counts.
    """
    # values at the round-off of the eigen-decomposition of AᵀA (~√eps) are equally null
    ascending = np.maximum(np.sort(sv), ROUNDOFF)
    k = int(np.sum(ascending < max(tol, ROUNDOFF * (1 + 1e-9))))
    if k == 0:
        return 1
    upto = min(k + 1, ascending.size)
    ratios = ascending[1:upto] / np.maximum(ascending[:upto - 1], 1e-300)
    if ratios.size and ratios.max() >= NULL_GAP:
        return int(np.argmax(ratios)) + 1
    return k


def _null_basis(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Relative singular values (descending) of ``A (n, m)`` with unit-norm columns, and the
    matching right singular vectors in the original column units ``(m, m)``."""
    col = np.linalg.norm(A, axis=0)
    col[col == 0] = 1.0
    evals, evecs = np.linalg.eigh((A / col).T @ (A / col))
    sv = np.sqrt(np.clip(evals, 0.0, None))[::-1] / np.sqrt(max(evals[-1], 1e-300))
    return sv, evecs[:, ::-1] / col[:, None]


def _gram_row(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Coefficients of ``uᵀQv`` in the unknowns ``θ_ab`` where ``Q_aa = θ_aa`` and
    ``Q_ab = θ_ab / 2`` (the quadric's monomial coefficients)."""
    return np.array([u[p] * v[q] if p == q else 0.5 * (u[p] * v[q] + u[q] * v[p])
                     for p, q in _pairs(len(u))])
