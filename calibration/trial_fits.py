"""Fitting shape from motion and least squares on trial groups, and the errors against truth.

:func:`fit_sfm_groups`: 6-DOF ``fit_trials`` over three or more arm groups, each oriented by its
own known loads, or the 3-DOF ``fit`` of one arm's samples stacked (groups of different masses
enter with relative magnitudes ``m / max m``). :func:`fit_ls_groups`: least squares against the
groups' true wrench, optionally perturbed like a real reference. :func:`ground_truth_errors`:
RMSE of a calibration against the true wrench on the groups' samples. Pure numpy.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from calibration.exceptions import CalibrationError, TrialSetupError
from calibration.known_loads import KnownLoads, assign_known_loads, known_loads_at_arm
from calibration.least_squares import LeastSquaresCalibrator
from calibration.metrics import frame_free_rmse, percent_of_full_scale, rmse_per_axis
from calibration.model import Calibration
from calibration.shape_from_motion import ShapeFromMotionCalibrator
from calibration.trials import (
    MIN_TORQUE_EXCITATION,
    TrialGroup,
    direction_coverage,
    perturb_reference,
    torque_excitation,
)

__all__ = ["GroupFit", "fit_sfm_groups", "fit_ls_groups", "ground_truth_errors",
           "relative_singular_values", "format_values"]


@dataclass
class GroupFit:
    """A fit on trial groups: the ``calibration``, the fitted ``estimator``, its ``dof``, the
    ``diagnostics`` (plain numbers and lists, JSON-ready) and ``notes`` for the reader."""

    calibration: Calibration
    estimator: ShapeFromMotionCalibrator | LeastSquaresCalibrator
    dof: int
    diagnostics: dict[str, Any]
    notes: list[str] = field(default_factory=list)


def relative_singular_values(sv: np.ndarray, k: int = 5) -> list[float]:
    """The first ``k`` singular values relative to ``σ_1``."""
    sv = np.asarray(sv, dtype=float)
    return (sv[:k] / sv[0]).tolist() if sv.size and sv[0] > 0 else sv[:k].tolist()


def format_values(values: Sequence[float], spec: str = ".3g") -> str:
    """``[a, b, ...]`` with each value formatted by ``spec``."""
    return "[" + ", ".join(format(float(v), spec) for v in values) + "]"


def _sfm_trial_diag(d: dict) -> dict[str, Any]:
    return {
        "samples": int(d["n_samples"]),
        "singular_values_rel": relative_singular_values(d["singular_values"]),
        "gap": float(d["gap"]),
        "direction_coverage": float(d["direction_coverage"]),
        "constraint_condition": d.get("constraint_condition"),
        "jacobian_condition": d.get("jacobian_condition"),
        "magnitude_residual_rms": float(d["magnitude_residual_rms"]),
        "relative_noise": float(d["relative_noise"]),
        "refinement": d.get("refinement"),
        "alignment_rms": d.get("alignment_rms"),
    }


def fit_sfm_groups(groups: Sequence[TrialGroup], dof: int, bias: bool = True,
                   known: KnownLoads | None = None) -> GroupFit:
    """Shape from motion on trial groups: ``dof`` 6 (``fit_trials``, one trial per group at its
    ``load_arm``; ``known`` must give every load's arm) or 3 (``fit`` of all samples)."""
    notes: list[str] = []
    est = ShapeFromMotionCalibrator(bias=bias)
    if dof == 6:
        if known is None:
            raise TrialSetupError(
                "6-DOF shape from motion needs known loads to orient and scale each trial (and "
                "the arms to combine them): give known loads with Z, F and arm, or fit 3-DOF.")
        loads = assign_known_loads(groups, known)
        names = "; ".join(f"trial {k} = {g.describe()}" for k, g in enumerate(groups))
        try:
            est.fit_trials([g.Z for g in groups], [g.load_arm for g in groups], loads)
        except CalibrationError as exc:
            hint = "" if bias else "; without bias the readings must already be bias-free"
            raise type(exc)(f"{exc} ({names}{hint})") from exc
        diag = est.diagnostics_
        report = {
            "trials": [_sfm_trial_diag(d) for d in diag["trials"]],
            "moment_arm_condition": float(diag["moment_arm_condition"]),
            "bias_spread_counts": float(diag["bias_spread_counts"]),
            "known_loads_per_trial": [int(len(f)) for _, f in loads],
        }
        return GroupFit(est.calibration_, est, 6, report, notes)
    Z = np.vstack([g.Z for g in groups])
    magnitudes = None
    masses = {g.load_mass for g in groups}
    if len(masses) > 1:
        if None in masses:
            raise TrialSetupError("some trials have no recorded payload mass and others do; the "
                                  "unit-magnitude fit needs one proof mass (or all masses known).")
        ref = max(m for m in masses if m is not None)
        magnitudes = np.concatenate([np.full(g.n, g.load_mass / ref) for g in groups])
        notes.append(f"load masses differ ({sorted(masses)} kg with the tool): relative "
                     "magnitudes mass / max mass enter the fit")
    loads = None if known is None else known_loads_at_arm(groups[0], known)
    try:
        est.fit(Z, known_loads=loads, magnitudes=magnitudes)
    except CalibrationError as exc:
        hint = ("" if bias else " (without bias the readings must already be bias-free; "
                "estimating the bias is the default)")
        raise type(exc)(f"{exc}{hint}") from exc
    if loads is None:
        notes.append("no known loads: the result is a 3-DOF calibration in an ARBITRARY frame "
                     "(a rotation or mirror away from the sensor frame) with the proof-mass "
                     "magnitude as unit; pass known loads to orient and scale it")
    d = est.diagnostics_
    report: dict[str, Any] = {"trials": [_sfm_trial_diag(d)]}
    if "alignment_rms" in d:
        report["alignment_rms"] = float(d["alignment_rms"])
        report["load_scale"] = float(d["load_scale"])
    return GroupFit(est.calibration_, est, 3, report, notes)


def fit_ls_groups(groups: Sequence[TrialGroup], dof: str | int = "auto", bias: bool = True,
                  error_deg: float = 0.0, mass_error: float = 0.0, seed: int = 0,
                  min_torque: float = MIN_TORQUE_EXCITATION, degree: int = 1) -> GroupFit:
    """Least squares against the groups' true wrench, perturbed when ``error_deg`` (a rotation
    per sample about a random axis) or ``mass_error`` (a scale ``1 + e``) are given. ``dof``
    ``"auto"``: 6 when :func:`torque_excitation` reaches ``min_torque`` (N·m), else 3.
    ``degree`` 2: quadratic in the counts (:class:`LeastSquaresCalibrator`)."""
    if any(g.wrench is None for g in groups):
        raise TrialSetupError("least squares needs the reference wrench of every sample, but "
                              "none was given (a dataset without 'wrench' info: record with an "
                              "sfm_envs environment; a log: name its reference columns with "
                              "--wrench-columns), or use shape from motion.")
    Z = np.vstack([g.Z for g in groups])
    W = np.vstack([g.wrench for g in groups])
    exc_t = torque_excitation(W)
    if str(dof) == "auto":
        d = 6 if exc_t >= min_torque else 3
    else:
        d = int(dof)
        if d == 6 and exc_t < min_torque:
            raise TrialSetupError(
                f"6-DOF asked: the recorded wrenches do not excite torque independently of force "
                f"(weakest unexplained torque {exc_t:.3g} N·m < {min_torque:g} N·m): record "
                "trials with at least three moment arms whose end points are not collinear.")
    notes: list[str] = []
    if error_deg or mass_error:
        has_arms = all(g.load_arm is not None for g in groups)
        arms = (np.vstack([np.tile(g.load_arm, (g.n, 1)) for g in groups]) if has_arms
                else None)
        ref = perturb_reference(W, arms, error_deg, mass_error, np.random.default_rng(seed))
        err = np.sqrt(np.mean((ref - W) ** 2, axis=0))
        notes.append(f"reference perturbed: {error_deg:g} deg orientation error per sample, "
                     f"mass error {mass_error:+g} (seed {seed}); reference rms error force "
                     f"{format_values(err[:3])} N, torque {format_values(err[3:])} N·m")
    else:
        ref, err = W, np.zeros(6)
        notes.append("reference: the recorded true wrench, exact (an oracle; a reference error "
                     "and a mass error make it realistic)")
    est = LeastSquaresCalibrator(bias=bias, degree=degree).fit(Z, ref[:, :d])
    diag = est.diagnostics_
    report = {
        "samples": int(Z.shape[0]),
        "rank": int(diag["rank"]),
        "singular_values_rel": relative_singular_values(diag["singular_values"], 8),
        "residual_rms": np.asarray(diag["residual_rms"]).tolist(),
        "direction_coverage": direction_coverage(W[:, :3]),
        "torque_excitation": exc_t,
        "reference_rms_error": err[:d].tolist(),
        "degree": int(degree),
    }
    return GroupFit(est.calibration_, est, d, report, notes)


def ground_truth_errors(cal: Calibration, groups: Sequence[TrialGroup],
                        force_range: float | None = None, torque_range: float | None = None
                        ) -> dict[str, Any] | None:
    """Errors of ``cal`` against the groups' true wrench on their samples (``None`` when a group
    has none): per-axis RMSE (N, N·m) and mean force-magnitude error, or for an arbitrary-frame
    calibration the frame-free force RMSE; in % of full scale when the ranges are given."""
    if any(g.wrench is None for g in groups):
        return None
    Z = np.vstack([g.Z for g in groups])
    W = np.vstack([g.wrench for g in groups])
    P = cal.apply(Z)
    m = cal.n_outputs
    fs = None
    if force_range is not None and torque_range is not None:
        fs = np.array([force_range] * 3 + [torque_range] * 3)[:m]
    out: dict[str, Any] = {"samples": int(Z.shape[0]), "axes": list(cal.axes)}
    if cal.frame == "arbitrary":
        rmse = frame_free_rmse(P, W[:, :3])
        out["frame_free_rmse"] = rmse
        if fs is not None:
            out["frame_free_rmse_pct_fs"] = float(percent_of_full_scale(rmse, fs[0]))
    else:
        rmse_axes = rmse_per_axis(P, W[:, :m])
        out["rmse"] = rmse_axes.tolist()
        if fs is not None:
            out["rmse_pct_fs"] = percent_of_full_scale(rmse_axes, fs).tolist()
        mag_err = np.linalg.norm(P[:, :3], axis=1) - np.linalg.norm(W[:, :3], axis=1)
        out["force_magnitude_error_mean"] = float(np.mean(mag_err))
    if fs is not None:
        out["full_scale"] = fs.tolist()
    return out
