"""``ShapeFromMotionCalibrator``: calibration from raw gauge data alone (paper sections 3-4).

A constant load (a proof mass) is waved through many orientations; the raw readings
``Z (n, p)`` then lie on an ellipsoid in the sensor's ``d``-dimensional load subspace. The fit:

1. :func:`~calibration.factorization.factorize` with rank ``d`` (centred when ``bias=True``:
   the constant column of ``[M 1][S; z0]`` becomes the centre of the ellipsoid);
2. the unit-magnitude metric upgrade of :mod:`calibration.constraints` in whitened coordinates
   ``x = √n U_d``: a linear (moment) fit, then a refinement;
3. ``C = L diag(√n / σ) V_dᵀ (d, p)`` and ``z0 = z̄ + V_d diag(σ / √n) c``, in an arbitrary
   orthogonal frame with the proof-mass magnitude as unit;
4. orientation and scale from a few known loads (:mod:`calibration.orientation`).

For 6-DOF force/torque, :meth:`ShapeFromMotionCalibrator.fit_trials` repeats this for trials
with different moment arms ``r_k`` and recovers the full shape from the squashed ones (eq. 11-12):
``S_k = [I X_kᵀ] S̃``, ``S̃ = pinv([[I X_1ᵀ]; [I X_2ᵀ]; ...]) [S_1; S_2; ...]``.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Literal

import numpy as np

from calibration import stream_update as _streaming
from calibration._validation import as_matrix, as_real, check_fitted
from calibration.constraints import fit_quadric, refine_orthogonal, refine_radial
from calibration.exceptions import (
    CalibrationError,
    DegenerateKnownLoadsError,
    InsufficientExcitationError,
    NonlinearResponseError,
    NonlinearResponseWarning,
    RankDeficiencyError,
)
from calibration.model import Calibration, default_axes, default_units
from calibration.nonlinearity import (
    NONLINEAR_WARN,
    ExcessDiagnosis,
    diagnose_excess,
    excess_message,
)
from calibration.orientation import Alignment, procrustes_align
from calibration.polynomial_sfm import MIN_KNOWN_LOADS, refine_quadratic
from calibration.streaming import MomentStatistics
from calibration.subspace import LoadSubspace

__all__ = ["ShapeFromMotionCalibrator", "cross_matrix"]

Refinement = Literal["auto", "none", "radial", "orthogonal"]

#: With ``refine="auto"``, data sets larger than this keep the (noise-corrected, consistent)
#: linear solution instead of the maximum-likelihood refinement, whose cost grows with ``n``.
AUTO_ML_MAX_SAMPLES = 200_000

#: Magnitude residuals and direction coverage are computed on at most this many samples.
DIAGNOSTIC_SAMPLES = 50_000

#: Default ``max_nonlinearity``: past a nonlinear share of 5 % of the load signal the linear
#: fit is refused (its error is then at least 5 % of the load; measured on the simulated sensor
#: about 2.1 times the share, ``benchmarks/nonlinear_sensor.py``).
MAX_NONLINEARITY = 0.05


def cross_matrix(r: np.ndarray) -> np.ndarray:
    """``X (3, 3)`` with ``X f = r × f``."""
    x, y, z = np.asarray(r, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _torque_map(r: np.ndarray, force_dim: int) -> np.ndarray:
    """``T`` with ``τ = T f``: ``X (3, 3)`` in 3-D, ``[-r_y, r_x] (1, 2)`` in the plane."""
    r = np.asarray(r, dtype=float).reshape(-1)
    if force_dim == 3:
        if r.shape != (3,):
            raise CalibrationError(f"moment arm {r.tolist()} must have 3 components (m).")
        return cross_matrix(r)
    if r.shape not in ((2,), (3,)):
        raise CalibrationError(f"planar moment arm {r.tolist()} must have 2 (or 3) components.")
    return np.array([[-r[1], r[0]]])


class ShapeFromMotionCalibrator:
    """Shape-from-motion calibration of a force (or force/torque) sensor.

    Parameters
    ----------
    bias: estimate the sensor bias ``z0`` (rank ``d + 1``; the ellipsoid centre). With
        ``False`` the readings must already be bias-free.
    force_dim: 3 for a 3-D force (default) or 2 for a planar sensor (fx, fy[, tz]).
    refine: ``"orthogonal"`` (maximum likelihood for isotropic gauge noise: the most accurate in
        ``benchmarks/calibration_accuracy.py``), ``"radial"`` (least squares on the magnitude
        errors), ``"none"`` (the linear moment solution only, noise-corrected; one pass over the
        data) or ``"auto"`` (default): ``"orthogonal"`` up to ``AUTO_ML_MAX_SAMPLES`` samples,
        ``"none"`` above (there the linear solution is within a few per cent of it, and a fit of
        1e6 samples stays under 10 Gram passes).
    noise_correction: correct the linear fit's moments for the gauge noise estimated from the
        discarded singular values (adjusted least squares).
    channel_scale: ``(p,)`` per-gauge noise scale, when gauges are not equally noisy.
    min_gap: the singular-value gap ``σ_d / σ_(d+1)`` below which the load subspace is
        considered not excited (:class:`InsufficientExcitationError`).
    min_coverage: the smallest eigenvalue of the covariance of the recovered unit directions
        below which the loads are considered confined to a plane or a small cone (the whole
        sphere gives 1/3, a hemisphere 1/12, a 45° cone 0.006).
    max_iter: iteration limit of the refinement.
    degree: 1 (default, the paper's linear calibration) or 2: :meth:`fit` then refines the
        oriented linear solution into a map quadratic in the load coordinates and linear in the
        discarded ones, fitted to the magnitudes and the known loads together
        (:mod:`calibration.polynomial_sfm`; at least 8 known loads: from 8 it was measured to
        beat least squares with the same known loads, ``benchmarks/nonlinear_sensor.py``);
        the result is a degree-2 :class:`Calibration`. Not for :meth:`fit_trials` or
        :meth:`partial_fit`.
    max_nonlinearity: the fit measures the nonlinear share ``ρ`` of the response (the rms of
        the readings outside the load subspace above the noise measured on the data, relative
        to the load signal; :mod:`calibration.nonlinearity`); a linear calibration's relative
        error is at least ``ρ``. It warns (:class:`NonlinearResponseWarning`) from
        ``NONLINEAR_WARN`` (0.2 %) and refuses (:class:`NonlinearResponseError`) above this
        (default 5 %; ``None`` never refuses). See ``docs/design.md``, "Nonlinear sensors".
    half_life: :meth:`partial_fit` only: forgetting half-life, in samples (or in seconds when
        ``sample_period`` is given); ``None`` (default) weighs all samples equally.
    sample_period: seconds per sample, when ``half_life`` is in seconds.
    bias_half_life: :meth:`partial_fit` only: a shorter half-life for the bias, which drifts
        faster than the shape: the bias is refitted on its own stream with the current matrix
        (a sphere of known radius needs far fewer directions than the whole ellipsoid), and the
        shape's statistics accumulate the readings less the tracked drift (so a long
        ``half_life`` is not smeared by it; they are then no longer those of the raw data).
    lag_compensation: :meth:`partial_fit` with ``half_life`` only: also accumulate with twice
        the half-life and take the bias as ``2 z0(h) - z0(2h)``, which removes the lag behind a
        linear drift (double exponential smoothing) at the price of more noise.

    Fitted attributes
    -----------------
    calibration_: :class:`Calibration` (``frame`` is ``"arbitrary"`` and ``units`` ``"unit"``
        until known loads orient and scale it).
    diagnostics_: singular values, gap, noise estimate, conditioning of the constraint system and
        of the refinement, magnitude residuals, direction coverage, refinement costs.
    alignment_: the :class:`Alignment` applied (or ``None``).
    stats_: after :meth:`partial_fit`, the :class:`~calibration.streaming.MomentStatistics`.
    """

    def __init__(
        self,
        bias: bool = True,
        *,
        force_dim: int = 3,
        refine: Refinement = "auto",
        noise_correction: bool = True,
        channel_scale: np.ndarray | None = None,
        min_gap: float = 5.0,
        min_coverage: float = 0.01,
        max_iter: int = 50,
        max_nonlinearity: float | None = MAX_NONLINEARITY,
        degree: int = 1,
        force_unit: str = "N",
        half_life: float | None = None,
        sample_period: float | None = None,
        bias_half_life: float | None = None,
        lag_compensation: bool = False,
    ) -> None:
        self.bias = bias
        self.force_dim = force_dim
        self.refine = refine
        self.noise_correction = noise_correction
        self.channel_scale = channel_scale
        self.min_gap = min_gap
        self.min_coverage = min_coverage
        self.max_iter = max_iter
        self.max_nonlinearity = max_nonlinearity
        self.degree = degree
        self.force_unit = force_unit
        self.half_life = half_life
        self.sample_period = sample_period
        self.bias_half_life = bias_half_life
        self.lag_compensation = lag_compensation

    # ------------------------------------------------------------------------------------
    def _check_params(self) -> None:
        if self.force_dim not in (2, 3):
            raise CalibrationError(f"force_dim={self.force_dim!r}; use 3 (3-D) or 2 (planar).")
        if self.refine not in ("auto", "none", "radial", "orthogonal"):
            raise CalibrationError(
                f"refine={self.refine!r}; use 'auto', 'orthogonal', 'radial' or 'none'."
            )
        if isinstance(self.degree, bool) or self.degree not in (1, 2):
            raise CalibrationError(
                f"degree={self.degree!r}; use 1 (linear) or 2 (quadratic refinement with known "
                "loads)."
            )
        limit = self.max_nonlinearity
        if limit is not None and not (isinstance(limit, int | float) and limit > 0):
            raise CalibrationError(
                f"max_nonlinearity={limit!r}; give a share > 0 (default {MAX_NONLINEARITY}) or "
                "None to never refuse."
            )

    def _fit_unit_frame(self, Z: np.ndarray, magnitudes: np.ndarray | None = None
                        ) -> tuple[np.ndarray, np.ndarray, dict]:
        """Arbitrary-frame, unit-magnitude calibration ``C (d, p)``, ``z0 (p,)`` of one trial."""
        self._check_params()
        d = self.force_dim
        Z = as_matrix("Z", Z)
        n, p = Z.shape
        n_coef = d * (d + 1) // 2 + (d if self.bias else 0)
        if p < d:
            raise RankDeficiencyError(
                f"Z has {p} gauge channels but a {d}-D load needs at least {d}; "
                "check that Z is (n samples, p gauges) and not transposed."
            )
        need = max(n_coef + 1, p + 2)
        if n < need:
            raise RankDeficiencyError(
                f"{n} samples are fewer than the {need} needed to fit {n_coef} metric "
                f"coefficients{' and the bias' if self.bias else ''} from {p} gauges; "
                "record more samples (hundreds to thousands while waving the load)."
            )
        if magnitudes is not None:
            magnitudes = as_real("magnitudes", magnitudes).reshape(-1)
            if magnitudes.shape != (n,) or not np.all(np.isfinite(magnitudes)) or np.any(
                    magnitudes <= 0):
                raise CalibrationError(
                    f"magnitudes must be {n} positive finite numbers, one relative load "
                    f"magnitude per sample; got shape {magnitudes.shape}."
                )
            if self.refine == "none":
                raise CalibrationError(
                    "magnitudes enter through the refinement; use refine='orthogonal', "
                    "'radial' or 'auto' with magnitudes."
                )
        space = LoadSubspace(Z, d, bias=self.bias, channel_scale=self.channel_scale,
                             min_gap=self.min_gap)
        fac, x, to_x = space.fac, space.x, space.to_x
        sv = fac.singular_values
        ellipsoid = fit_quadric(
            x, centered=self.bias, noise_var=space.noise_var_x if self.noise_correction else None
        )
        linear = ellipsoid
        refine = self.refine
        if refine == "auto":
            small = n <= AUTO_ML_MAX_SAMPLES or magnitudes is not None
            refine = "orthogonal" if small else "none"
        if refine == "radial":
            ellipsoid = refine_radial(x, ellipsoid, centered=self.bias, max_iter=self.max_iter,
                                      magnitudes=magnitudes)
        elif refine == "orthogonal":
            y_scale = 1.0 / to_x  # y = (Z - z̄) V: isotropic gauge noise
            refined = refine_orthogonal(x * y_scale, ellipsoid.transformed(y_scale),
                                        centered=self.bias, max_iter=self.max_iter,
                                        magnitudes=magnitudes)
            ellipsoid = refined.transformed(to_x)
        C, z0 = space.calibration(ellipsoid.L, ellipsoid.center)
        # Diagnostics on at most DIAGNOSTIC_SAMPLES evenly spaced samples (they only report).
        stride = max(1, n // DIAGNOSTIC_SAMPLES)
        u = ellipsoid.directions(x[::stride])
        mags = np.linalg.norm(u, axis=1)
        if magnitudes is not None:
            mags = mags / magnitudes[::stride]
        directions = u / mags[:, None]
        coverage = float(np.linalg.eigvalsh(np.cov(directions.T))[0])
        diag = {
            "n_samples": n,
            "singular_values": sv,
            "gap": fac.gap,
            "noise_std_counts": space.noise_std,
            "relative_noise": space.relative_noise,
            "constraint_condition": linear.diagnostics["constraint_condition"],
            "clipped_eigenvalues": ellipsoid.diagnostics.get("clipped_eigenvalues", []),
            "refinement": refine,
            "iterations": ellipsoid.diagnostics.get("iterations", 0),
            "cost_linear": ellipsoid.diagnostics.get("cost_start"),
            "cost_refined": ellipsoid.diagnostics.get("cost"),
            "jacobian_condition": ellipsoid.diagnostics.get("jacobian_condition"),
            "magnitude_residual_rms": float(np.sqrt(np.mean((mags - 1.0) ** 2))),
            "direction_coverage": coverage,
            "mean_direction_length": float(np.linalg.norm(directions.mean(axis=0))),
        }
        excess = diagnose_excess(Z, d, channel_scale=self.channel_scale)
        diag["excess"] = excess.as_dict()
        diag["nonlinear_share"] = (excess.nonlinear_share if excess.cause == "nonlinear"
                                   else 0.0)
        if coverage < self.min_coverage:
            raise InsufficientExcitationError(
                f"the recovered load directions cover too little of the sphere (smallest "
                f"direction variance {coverage:.4f} < min_coverage={self.min_coverage}; the "
                "whole sphere gives 0.333, a hemisphere 0.083): the loads stayed in a plane or "
                "a small cone, so the shape is not identifiable. Wave the proof mass through "
                "all orientations."
            )
        self._check_nonlinearity(excess, d)
        return C, z0, diag

    def _check_nonlinearity(self, excess: ExcessDiagnosis, d: int) -> None:
        """Warn from ``NONLINEAR_WARN``, refuse above ``max_nonlinearity``: the response is
        measurably not linear (:mod:`calibration.nonlinearity`)."""
        if (excess.cause != "nonlinear" or excess.nonlinear_share < NONLINEAR_WARN
                or self.degree == 2):  # the quadratic refinement is the remedy
            return
        share = excess.nonlinear_share
        limit = self.max_nonlinearity
        if limit is not None and share > limit:
            raise NonlinearResponseError(excess_message(
                excess, d, f"the nonlinear share {share:.2%} exceeds max_nonlinearity={limit}"))
        warnings.warn(
            f"the sensor's response is not linear in the load: {excess.figures()}. The "
            f"nonlinear share is {share:.2%} of the load signal, so this linear calibration's "
            f"error is at least {share:.2%} of the load (about 2.1 times that was measured on "
            "the simulated sensor, benchmarks/nonlinear_sensor.py). With 8 or more known loads "
            "ShapeFromMotionCalibrator(degree=2) fits a quadratic map; with references for "
            "every sample, LeastSquaresCalibrator(degree=2). See docs/design.md, 'Nonlinear "
            "sensors'.",
            NonlinearResponseWarning, stacklevel=4,
        )

    def _calibration(self, C: np.ndarray, z0: np.ndarray, frame: str, units: str,
                     planar_torque: bool = False, extra: dict | None = None) -> Calibration:
        axes = default_axes(C.shape[0], planar=planar_torque)
        return Calibration(
            matrix_=C, bias_=z0, axes=axes, units=default_units(axes, units), frame=frame,
            metadata={"method": "shape_from_motion", "bias": self.bias, "refine": self.refine,
                      **(extra or {})},
        )

    # ------------------------------------------------------------------------------------
    def fit(
        self,
        Z: np.ndarray,
        known_loads: tuple[np.ndarray, np.ndarray] | None = None,
        prior: np.ndarray | None = None,
        magnitudes: np.ndarray | None = None,
    ) -> ShapeFromMotionCalibrator:
        """Fit from readings ``Z (n, p)`` taken under a load of constant magnitude.

        ``magnitudes (n,)``: when the magnitude is not constant but known up to one factor
        (e.g. ``‖g - a_i‖ / g`` from the robot's acceleration while waving a proof mass), the
        relative magnitude of every sample; the unit is then the load at ``s = 1``. It enters
        the (default) refinement, which must not be ``"none"``.

        ``known_loads = (Z_known (k, p), F_known (k, d))`` orients and scales the result into
        the sensor frame (three non-coplanar loads, or two plus ``prior``, a nominal calibration
        matrix ``(d, p)`` of the same sensor that only decides the handedness). With
        ``degree=2`` they are required (at least 8) and also fit the quadratic refinement.
        """
        self._check_params()
        if self.degree == 2 and known_loads is None:
            raise DegenerateKnownLoadsError(
                "degree=2 fits the quadratic map to the magnitudes and the known loads together: "
                "the magnitudes alone leave a rotation field free, so give known_loads (at least "
                f"{MIN_KNOWN_LOADS[self.force_dim]} loads in different directions), or use "
                "degree=1."
            )
        C, z0, diag = self._fit_unit_frame(Z, magnitudes)
        for name in ("stats_", "stats_slow_", "stats_bias_", "stats_bias_slow_",
                     "stream_counts_", "_pending_known_loads", "_stream_bias", "_bias_ref"):
            self.__dict__.pop(name, None)  # a new fit starts a new stream
        self.diagnostics_ = diag
        self.calibration_ = self._calibration(C, z0, "arbitrary", "unit")
        self.alignment_: Alignment | None = None
        if known_loads is not None:
            self._align(*known_loads, prior=prior, before="fitting")
        if self.degree == 2:
            Zf = np.asarray(Z, dtype=float)
            mags = (np.ones(Zf.shape[0]) if magnitudes is None
                    else as_real("magnitudes", magnitudes).reshape(-1))
            Zk = as_matrix("Z_known", known_loads[0], cols=Zf.shape[1], rows="known loads")
            Fk = as_matrix("F_known", known_loads[1], cols=self.force_dim, rows="known loads")
            cal, qdiag = refine_quadratic(Zf, mags, Zk, Fk, self.calibration_,
                                          max_iter=self.max_iter)
            cal.metadata["degree"] = 2
            self.calibration_ = cal
            self.diagnostics_["quadratic"] = qdiag
        return self

    def align(
        self,
        Z_known: np.ndarray,
        F_known: np.ndarray,
        prior: np.ndarray | None = None,
        Z_prior: np.ndarray | None = None,
    ) -> ShapeFromMotionCalibrator:
        """Orient and scale the fitted calibration by known loads ``F_known (k, d)``.

        ``Z_prior (m, p)``: readings on which the prior's handedness is compared (default: the
        readings that the unit-frame calibration maps to its axes, which compares the prior and
        the fit on the whole load subspace).
        """
        return self._align(Z_known, F_known, prior, Z_prior, before="aligning")

    def _align(self, Z_known: np.ndarray, F_known: np.ndarray, prior: np.ndarray | None = None,
               Z_prior: np.ndarray | None = None, *, before: str) -> ShapeFromMotionCalibrator:
        check_fitted(self)
        d = self.force_dim
        cal = self.calibration_
        if cal.frame != "arbitrary":
            raise CalibrationError(
                "this calibration is already oriented; fit again before aligning anew."
            )
        Zk = as_matrix("Z_known", Z_known, cols=cal.n_gauges, before=before, rows="known loads")
        Fk = as_matrix("F_known", F_known, cols=d, before=before, rows="known loads")
        if Zk.shape[0] != Fk.shape[0]:
            raise DegenerateKnownLoadsError(
                f"Z_known has {Zk.shape[0]} rows but F_known has {Fk.shape[0]}; pair them."
            )
        U = cal.apply(Zk)
        prior_U = prior_F = None
        if prior is not None:
            prior = as_real("prior", prior)
            if prior.shape != (d, cal.n_gauges):
                raise CalibrationError(
                    f"prior has shape {prior.shape}; expected a nominal calibration matrix "
                    f"({d}, {cal.n_gauges})."
                )
            if Z_prior is None:
                # readings that the unit-frame calibration maps to its own axes: comparing the
                # prior there compares the two matrices on the load subspace, without data
                Zp = cal.bias_ + np.linalg.pinv(cal.matrix_).T
            else:
                Zp = as_matrix("Z_prior", Z_prior, cols=cal.n_gauges, before=before)
            prior_U = cal.apply(Zp)
            prior_F = (Zp - cal.bias_) @ prior.T
        alignment = procrustes_align(U, Fk, prior_U=prior_U, prior_F=prior_F)
        self.alignment_ = alignment
        self.calibration_ = self._calibration(
            alignment.transform @ cal.matrix_, cal.bias_, "sensor", self.force_unit,
            extra={"known_loads": int(Fk.shape[0]),
                   "mirror_resolved_by": alignment.mirror_resolved_by,
                   "alignment_rms": alignment.rms_residual},
        )
        self.diagnostics_["alignment_rms"] = alignment.rms_residual
        self.diagnostics_["load_scale"] = alignment.scale
        return self

    def fit_trials(
        self,
        trials: Sequence[np.ndarray],
        moment_arms: Sequence[np.ndarray],
        known_loads: Sequence[tuple[np.ndarray, np.ndarray]],
        prior: np.ndarray | None = None,
        magnitudes: Sequence[np.ndarray] | None = None,
    ) -> ShapeFromMotionCalibrator:
        """6-DOF force/torque (or planar fx, fy, tz) from trials with different moment arms.

        ``trials``: ``Z_k (n_k, p)``, each under a constant load at arm ``r_k`` (3,) (m, from
        the sensor origin to the load, sensor frame; torque is ``r × f``). ``known_loads``: per
        trial ``(Z_known_k (j, p), F_known_k (j, d))``, forces acting at that trial's arm. The
        arms must not lie on one line (two different arms in the planar case).
        ``prior``: an optional nominal ``(6, p)`` (planar ``(3, p)``) matrix for the handedness.
        ``magnitudes``: optional per-trial relative load magnitudes ``(n_k,)`` (see :meth:`fit`).
        """
        self._check_params()
        if self.degree != 1:
            raise CalibrationError("fit_trials is linear (degree=1); the quadratic refinement "
                                   "is for fit(Z, known_loads=..., magnitudes=...).")
        d = self.force_dim
        K = len(trials)
        if not (len(moment_arms) == K and len(known_loads) == K):
            raise CalibrationError(
                f"{K} trials, {len(moment_arms)} moment arms and {len(known_loads)} known-load "
                "sets: give one arm and one known-load set per trial."
            )
        need = 3 if d == 3 else 2
        if K < need:
            raise InsufficientExcitationError(
                f"{K} trial(s): the {'6-DOF' if d == 3 else 'planar'} shape needs at least "
                f"{need} trials with linearly independent moment arms."
            )
        blocks, torque_maps = [], []
        for r in moment_arms:
            T = _torque_map(r, d)
            torque_maps.append(T)
            blocks.append(np.hstack([np.eye(d), T.T]))
        stack = np.vstack(blocks)  # (K d, d + t)
        sv = np.linalg.svd(stack, compute_uv=False)
        if sv[-1] <= 1e-6 * sv[0]:
            raise InsufficientExcitationError(
                f"the moment arms {[np.asarray(r).tolist() for r in moment_arms]} do not "
                "determine the torque rows (their end points lie on one line): choose arms "
                "whose differences are not parallel."
            )
        shapes, biases, weights, trial_diags = [], [], [], []
        if magnitudes is not None and len(magnitudes) != K:
            raise CalibrationError(f"{len(magnitudes)} magnitude arrays for {K} trials.")
        for k, (Z, (Zk, Fk)) in enumerate(zip(trials, known_loads, strict=True)):
            try:
                C, z0, diag = self._fit_unit_frame(
                    Z, None if magnitudes is None else magnitudes[k])
            except CalibrationError as exc:
                raise type(exc)(f"trial {k}: {exc}") from exc
            cal = self._calibration(C, z0, "arbitrary", "unit")
            Zk = as_matrix(f"known_loads[{k}] readings", Zk, cols=cal.n_gauges,
                           rows="known loads")
            Fk = as_matrix(f"known_loads[{k}] loads", Fk, cols=d, rows="known loads")
            prior_U = prior_F = None
            if prior is not None:
                prior = as_real("prior", prior)
                nominal_shape = np.linalg.pinv(prior).T  # S̃ (d + t, p)
                trial_prior = np.linalg.pinv((blocks[k] @ nominal_shape).T)
                Zp = np.asarray(Z)
                prior_U, prior_F = cal.apply(Zp), (Zp - z0) @ trial_prior.T
            try:
                alignment = procrustes_align(cal.apply(Zk), Fk, prior_U=prior_U, prior_F=prior_F)
            except CalibrationError as exc:
                raise type(exc)(f"trial {k}: {exc}") from exc
            C_sensor = alignment.transform @ C
            shapes.append(np.linalg.pinv(C_sensor.T))  # S_k (d, p) = (C_kᵀ)⁺
            biases.append(z0)
            weights.append(np.asarray(Z).shape[0])
            diag["alignment_rms"] = alignment.rms_residual
            trial_diags.append(diag)
        full_shape = np.linalg.pinv(stack) @ np.vstack(shapes)  # S̃ (d + t, p)
        C_full = np.linalg.pinv(full_shape.T)
        z0 = np.average(np.vstack(biases), axis=0, weights=weights)
        self.calibration_ = self._calibration(
            C_full, z0, "sensor", self.force_unit, planar_torque=(d == 2),
            extra={"trials": K, "moment_arms": [np.asarray(r).tolist() for r in moment_arms]},
        )
        self.alignment_ = None
        self.diagnostics_ = {
            "trials": trial_diags,
            "moment_arm_condition": float(sv[0] / sv[-1]),
            "bias_spread_counts": float(np.max(np.std(np.vstack(biases), axis=0))),
        }
        return self

    # -- streaming (calibration.streaming) -------------------------------------------------
    def partial_fit(
        self,
        Z_chunk: np.ndarray,
        known_loads: tuple[np.ndarray, np.ndarray] | None = None,
        prior: np.ndarray | None = None,
    ) -> ShapeFromMotionCalibrator:
        """Add readings ``Z_chunk (m, p)`` (a constant load, the newest last) to the stream.

        Memory is constant in the number of samples: the exact moments up to order four
        (:class:`~calibration.streaming.MomentStatistics`, ``stats_``), exponentially forgotten
        with ``half_life``. After every call ``calibration_`` and ``diagnostics_`` are current;
        without forgetting, after all the data the calibration equals ``fit`` of the whole with
        ``refine="none"`` to round-off (up to its orthogonal frame, which is arbitrary there).

        Frame: ``known_loads`` (as in :meth:`fit`) orient and scale the current solution; later
        updates keep that frame by orthogonal Procrustes onto the previous calibration (compared
        on the current data) with the load scale the known loads fixed, so the constant load
        (a tool's weight) carries the scale through gain drift. Without known loads the frame
        stays arbitrary but continuous; :meth:`align` orients it at any time.

        Excitation is checked at every update: when the data are too thin (too few effective
        samples, no singular-value gap, direction coverage below ``min_coverage``, no ellipsoid)
        the previous calibration is kept and ``diagnostics_["held"]`` is true, with the reason
        in ``diagnostics_["hold_reason"]``; known loads given then are applied at the next
        accepted update. With ``bias_half_life`` the bias is refitted on its own stream after
        the shape and held on its own (``diagnostics_["bias_held"]``, ``"bias_hold_reason"``).
        Only the linear (noise-corrected) solution is streamed; 3-D or planar forces
        (``fit_trials`` has no streaming form). See ``docs/insitu.md``.
        """
        if self.degree != 1:
            raise CalibrationError("partial_fit streams the linear solution (degree=1); the "
                                   "quadratic refinement is for fit(Z, known_loads=...).")
        return _streaming.partial_fit(self, Z_chunk, known_loads, prior)

    def merge(self, other: ShapeFromMotionCalibrator | MomentStatistics
              ) -> ShapeFromMotionCalibrator:
        """Add the streamed statistics of ``other`` (a calibrator after :meth:`partial_fit`, or
        a :class:`~calibration.streaming.MomentStatistics`) to this stream and re-solve: the
        result is that of one stream of both data sets."""
        return _streaming.merge(self, other)

    def predict(self, Z: np.ndarray) -> np.ndarray:
        """Loads from raw counts ``Z (n, p)``: ``(n, d)`` forces, or ``(n, 6)`` wrenches after
        :meth:`fit_trials` (``(n, 3)`` = fx, fy, tz in the planar case)."""
        check_fitted(self)
        return self.calibration_._apply(Z, "predicting")
