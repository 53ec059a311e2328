"""The streaming state of :class:`~calibration.ShapeFromMotionCalibrator` (``partial_fit``).

At every update the linear solution is recomputed from the accumulated statistics
(:mod:`calibration.streaming`) and either accepted or *held*: when the data are too thin (few
effective samples, no singular-value gap, poor direction coverage, no ellipsoid) the previous
calibration stays and ``diagnostics_`` says why. An accepted solution keeps the previous frame:
orthogonal Procrustes of the new arbitrary-frame matrix onto the previous calibration, compared
on the current data, with the load scale that the known loads fixed (the constant load, e.g. a
tool's weight, carries the scale through gain drift).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from calibration._validation import as_matrix
from calibration.exceptions import CalibrationError, InsufficientExcitationError
from calibration.streaming import MomentStatistics, bias_solution, linear_solution

__all__ = ["half_life_samples", "partial_fit", "merge", "refresh", "MIN_BIAS_EXCITATION"]

#: With ``bias_half_life``, the bias is held when ``λ_min E[v vᵀ]`` of the recent unit directions
#: is below this (whole sphere 1/3; a still robot 0).
MIN_BIAS_EXCITATION = 0.005


def half_life_samples(est: object) -> float | None:
    """The estimator's half-life in samples (``half_life / sample_period`` when in seconds)."""
    h = getattr(est, "half_life", None)
    if h is None:
        return None
    period = getattr(est, "sample_period", None)
    if period is not None and not (np.isfinite(period) and period > 0):
        raise CalibrationError(f"sample_period={period!r} must be a positive number of seconds.")
    return float(h) if period is None else float(h) / float(period)


def partial_fit(est, Z_chunk: np.ndarray, known_loads: tuple | None = None,
                prior: np.ndarray | None = None):
    """:meth:`ShapeFromMotionCalibrator.partial_fit` (see there)."""
    est._check_params()
    Z = as_matrix("Z_chunk", Z_chunk, before="partial_fit")
    stats = getattr(est, "stats_", None)
    if stats is None:
        stats = MomentStatistics(Z.shape[1], half_life=half_life_samples(est))
    elif Z.shape[1] != stats.n_gauges:
        raise CalibrationError(
            f"Z_chunk has {Z.shape[1]} gauge columns but the stream so far has "
            f"{stats.n_gauges}; one calibrator streams one sensor."
        )
    hb = bias_half_life_samples(est)
    drift = None
    if hb is not None and getattr(est, "_stream_bias", None) is not None:
        # the shape stream sees the readings with the tracked bias drift removed, so that its
        # long window holds one ellipsoid rather than one smeared along the drift
        drift = est._stream_bias - est._bias_ref
    stats.update(Z if drift is None else Z - drift)
    est.stats_ = stats
    if hb is not None:
        for name, h in (("stats_bias_", hb), ("stats_bias_slow_", 2.0 * hb)):
            if name == "stats_bias_slow_" and not est.lag_compensation:
                break
            st = getattr(est, name, None)
            if st is None:
                st = MomentStatistics(Z.shape[1], half_life=h, origin=stats.origin)
            setattr(est, name, st.update(Z))
    elif getattr(est, "lag_compensation", False):
        if stats.half_life is None:
            raise CalibrationError("lag_compensation needs a half_life (it extrapolates the "
                                   "drift from two forgetting rates).")
        slow = getattr(est, "stats_slow_", None)
        if slow is None:
            slow = MomentStatistics(Z.shape[1], half_life=2.0 * stats.half_life,
                                    origin=stats.origin)
        est.stats_slow_ = slow.update(Z)
    return refresh(est, known_loads, prior)


def merge(est, other):
    """:meth:`ShapeFromMotionCalibrator.merge` (see there)."""
    other_stats = other if isinstance(other, MomentStatistics) else getattr(other, "stats_", None)
    if other_stats is None:
        raise CalibrationError(
            f"cannot merge {type(other).__name__}: give a MomentStatistics or a calibrator "
            "that has streamed data (partial_fit)."
        )
    mine = getattr(est, "stats_", None)
    est.stats_ = other_stats.copy() if mine is None else mine.merge(other_stats)
    for name in ("stats_slow_", "stats_bias_", "stats_bias_slow_"):
        slow, other_slow = getattr(est, name, None), getattr(other, name, None)
        if slow is not None or other_slow is not None:
            if slow is None or other_slow is None:
                raise CalibrationError(
                    "merge two streams with the same settings (half_life, bias_half_life, "
                    f"lag_compensation): only one has {name}.")
            slow.merge(other_slow)
    return refresh(est)


def _rotation_deg(A: np.ndarray, B: np.ndarray) -> float:
    """Angle (degrees) of the orthogonal map that best takes ``B (d, p)`` onto ``A (d, p)``."""
    W, _, Xt = np.linalg.svd(A @ B.T)
    R = W @ Xt
    c = (np.trace(R) - 1.0) / 2.0 if R.shape[0] == 3 else R[0, 0]
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def bias_half_life_samples(est: object) -> float | None:
    """The estimator's bias half-life in samples (``None``: the bias comes with the shape)."""
    h = getattr(est, "bias_half_life", None)
    if h is None:
        return None
    if not (np.isfinite(h) and h > 0):
        raise CalibrationError(f"bias_half_life={h!r} must be a positive number (or None).")
    period = getattr(est, "sample_period", None)
    return float(h) if period is None else float(h) / float(period)


def refresh(est, known_loads: tuple | None = None, prior: np.ndarray | None = None):
    """Solve from the statistics: the shape (accepted or held), then the bias when it has a
    stream of its own (``bias_half_life``)."""
    _refresh_shape(est, known_loads, prior)
    if getattr(est, "stats_bias_", None) is not None and hasattr(est, "calibration_"):
        _refresh_bias(est)
    return est


def _refresh_bias(est) -> None:
    """The bias from the fast stream with the current calibration matrix (or held)."""
    cal = est.calibration_
    alignment = getattr(est, "alignment_", None)
    radius = alignment.scale if (cal.frame == "sensor" and alignment is not None) else 1.0
    noise = float(getattr(est, "_noise_std", 0.0))
    diag = est.diagnostics_
    try:
        z0, info = bias_solution(est.stats_bias_, cal.matrix_, cal.bias_, radius=radius,
                                 noise_std=noise, min_excitation=MIN_BIAS_EXCITATION)
        slow = getattr(est, "stats_bias_slow_", None)
        if slow is not None:  # lag compensation, as for the shape stream
            z0_slow, _ = bias_solution(slow, cal.matrix_, cal.bias_, radius=radius,
                                       noise_std=noise, min_excitation=MIN_BIAS_EXCITATION)
            z0 = 2.0 * z0 - z0_slow
        diag.update(info)
        diag.update({"bias_held": False, "bias_hold_reason": None})
    except CalibrationError as exc:
        diag.update({"bias_held": True, "bias_hold_reason": f"{type(exc).__name__}: {exc}"})
        z0 = getattr(est, "_stream_bias", None)
        if z0 is None:
            return
    if getattr(est, "_stream_bias", None) is None:
        est._bias_ref = z0.copy()  # the shape stream's bias: drift is measured from here
    est._stream_bias = z0
    est.calibration_ = dataclasses.replace(cal, bias_=z0)


def _refresh_shape(est, known_loads: tuple | None = None, prior: np.ndarray | None = None):
    """Solve from ``est.stats_``; accept the solution or hold the last good calibration."""
    stats: MomentStatistics = est.stats_
    d, p = est.force_dim, stats.n_gauges
    counts = est.__dict__.setdefault("stream_counts_", {"accepted": 0, "held": 0})
    n_coef = d * (d + 1) // 2 + (d if est.bias else 0)
    need = max(n_coef + 1, p + 2)
    diag: dict = {}
    try:
        if stats.effective_samples < need:
            raise InsufficientExcitationError(
                f"{stats.effective_samples:.1f} effective samples are fewer than the {need} "
                "a fit needs."
            )
        C, z0, _, diag = linear_solution(
            stats, d, bias=est.bias, channel_scale=est.channel_scale,
            noise_correction=est.noise_correction, min_gap=est.min_gap)
        slow = getattr(est, "stats_slow_", None)
        if slow is not None and diag["direction_coverage"] >= est.min_coverage:
            # lag compensation: with a half-life h the estimate lags a linear drift by the
            # data's mean age h/ln2, with 2h by twice that, so 2 z0(h) - z0(2h) removes the
            # lag (double exponential smoothing); the matrix, which drifts far less, comes from
            # the slower (less noisy) solution
            C_slow, z0_slow, _, diag_slow = linear_solution(
                slow, d, bias=est.bias, channel_scale=est.channel_scale,
                noise_correction=est.noise_correction, min_gap=est.min_gap)
            diag["bias_lag_correction_counts"] = float(np.max(np.abs(z0 - z0_slow)))
            diag["direction_coverage_slow"] = diag_slow["direction_coverage"]
            C, z0 = C_slow, 2.0 * z0 - z0_slow
        if diag["direction_coverage"] < est.min_coverage:
            raise InsufficientExcitationError(
                f"direction coverage {diag['direction_coverage']:.4f} < min_coverage="
                f"{est.min_coverage} (whole sphere 0.333, hemisphere 0.083): the recent data are "
                "thin (a cone of orientations or a still robot)."
            )
    except CalibrationError as exc:
        counts["held"] += 1
        if known_loads is not None:
            est._pending_known_loads = (known_loads, prior)
        est.diagnostics_ = {
            **diag, "n_samples": int(stats.samples_seen),
            "effective_samples": float(stats.effective_samples), "held": True,
            "hold_reason": f"{type(exc).__name__}: {exc}",
            "updates_accepted": counts["accepted"], "updates_held": counts["held"],
            "calibration_from_samples": getattr(est, "_accepted_at", None),
        }
        return est
    counts["accepted"] += 1
    est._accepted_at = int(stats.samples_seen)
    est._noise_std = diag["noise_std_counts"]
    diag.update({"held": False, "hold_reason": None, "updates_accepted": counts["accepted"],
                 "updates_held": counts["held"], "calibration_from_samples": est._accepted_at})
    extra = {"streaming": True, "samples_seen": int(stats.samples_seen),
             "half_life_samples": stats.half_life}
    prev = getattr(est, "calibration_", None)
    pending = est.__dict__.pop("_pending_known_loads", None)
    if known_loads is None and pending is not None:
        known_loads, prior = pending
    est.diagnostics_ = diag
    if known_loads is not None:
        est.calibration_ = est._calibration(C, z0, "arbitrary", "unit", extra=extra)
        est._align(*known_loads, prior=prior, before="partial_fit")
        est.calibration_.metadata.update(extra)
    elif prev is not None and prev.n_gauges == p and prev.n_outputs == d:
        # keep the previous frame: orthogonal Procrustes of the new unit-frame matrix onto the
        # previous one, compared on the current data (centred Gram); the load scale stays the
        # one the known loads fixed (the tool's weight is the constant load)
        sensor = prev.frame == "sensor"
        alignment = getattr(est, "alignment_", None)
        scale = alignment.scale if (sensor and alignment is not None) else 1.0
        G = stats.gram(center=True)
        W, _, Xt = np.linalg.svd(prev.matrix_ @ G @ C.T)
        R = W @ Xt
        keep = {k: prev.metadata[k] for k in ("known_loads", "mirror_resolved_by",
                                              "alignment_rms") if k in prev.metadata}
        est.calibration_ = est._calibration(scale * R @ C, z0, prev.frame,
                                            est.force_unit if sensor else "unit",
                                            extra={**keep, **extra})
        if sensor and alignment is not None:
            diag["load_scale"] = alignment.scale
            diag["alignment_rms"] = alignment.rms_residual
    else:
        est.calibration_ = est._calibration(C, z0, "arbitrary", "unit", extra=extra)
        est.alignment_ = None
    if prev is not None and prev.matrix_.shape == est.calibration_.matrix_.shape:
        diag["frame_change_deg"] = _rotation_deg(prev.matrix_, est.calibration_.matrix_)
        diag["bias_change_counts"] = float(np.max(np.abs(est.calibration_.bias_ - prev.bias_)))
    return est
