"""Streaming calibration over recorded datasets: the estimate's error over time.

::

    from sfm_toolkit.stream_calibration import stream_datasets
    result = stream_datasets(["sfm/puma-insitu/scripted-v0"], known_loads="K.npz",
                             half_life=60.0, bias_half_life=10.0)
    print(result.report())          # the error of the estimate over time
    result.calibration              # the last calibration (calibration.Calibration)

The samples of every episode of every dataset, in order (datasets as given, episodes as
recorded), are cut into chunks of ``chunk_seconds`` and streamed through
``ShapeFromMotionCalibrator.partial_fit`` (3-DOF force, one constant load: all episodes must
carry the same proof mass at the same arm). Before each chunk is streamed the current estimate
predicts it, and its error against the recorded true wrench is the error *over time* (a
prediction, never in-sample): RMSE per axis in N with known loads, frame-free (after the best
rotation/mirror and scale) without. Samples with a gauge at the ADC limit are dropped.
``sfm-calibrate --stream`` prints this report.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from calibration import CalibrationError, ShapeFromMotionCalibrator, TrialSetupError
from calibration.metrics import frame_free_rmse
from calibration.model import Calibration
from sfm_toolkit.calibrate import SensorInfo, _known, load_groups

__all__ = ["StreamResult", "stream_datasets"]

DEFAULT_SAMPLE_PERIOD = 0.02  # s: PumaWrist-v0's control period


@dataclass
class StreamResult:
    """The streamed calibration and its error over time.

    ``times (k,)`` s at the end of each evaluated chunk, ``errors (k,)`` force RMSE per axis
    (N; frame-free without known loads), ``held (k,)`` whether the update after that chunk was
    held back, ``coverage (k,)`` the direction coverage of the statistics then (NaN before a
    first solution), ``reasons`` the distinct hold reasons.
    """

    calibration: Calibration | None
    estimator: ShapeFromMotionCalibrator
    times: np.ndarray
    errors: np.ndarray
    held: np.ndarray
    coverage: np.ndarray
    samples: int
    sample_period: float
    frame_free: bool
    sensor: SensorInfo
    datasets: list[dict[str, Any]]
    settings: dict[str, Any]
    reasons: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        cal = self.calibration
        return {
            "stream": True, "samples": self.samples, "sample_period": self.sample_period,
            "frame_free": self.frame_free, "settings": self.settings, "datasets": self.datasets,
            "calibration": None if cal is None else cal.to_dict(),
            "over_time": [{"t": float(t), "error": None if not np.isfinite(e) else float(e),
                           "held": bool(h), "coverage": None if not np.isfinite(c) else float(c)}
                          for t, e, h, c in zip(self.times, self.errors, self.held,
                                                self.coverage, strict=True)],
            "hold_reasons": list(self.reasons),
            "force_range": self.sensor.force_range,
        }

    def report(self, rows: int = 24) -> str:
        """The error over time, at most ``rows`` lines (windows of equal length, RMS over each)."""
        kind = "frame-free RMSE" if self.frame_free else "RMSE per axis"
        fs = self.sensor.force_range
        lines = [
            f"streamed {self.samples} samples ({self.samples * self.sample_period:.1f} s) in "
            f"chunks of {self.settings['chunk_seconds']:g} s; half-life "
            f"{_fmt(self.settings['half_life'])}, bias half-life "
            f"{_fmt(self.settings['bias_half_life'])}, lag compensation "
            f"{'on' if self.settings['lag_compensation'] else 'off'}",
            f"force error of the estimate over time ({kind}, N, each chunk predicted before it "
            "is streamed):",
            f"{'t from (s)':>10} {'to (s)':>8} | {'error (N)':>10} | {'% of FS':>7} | "
            f"{'held':>5} | coverage",
        ]
        k = self.times.size
        if k == 0:
            lines.append("  (no chunk after the first: record more data or shorten --chunk)")
        edges = np.unique(np.linspace(0, k, min(rows, k) + 1).astype(int)) if k else []
        for a, b in zip(edges[:-1], edges[1:], strict=False):
            e = self.errors[a:b]
            e = e[np.isfinite(e)]
            err = float(np.sqrt(np.mean(e**2))) if e.size else float("nan")
            pct = f"{100 * err / fs:7.3f}" if (fs and np.isfinite(err)) else f"{'-':>7}"
            cov = self.coverage[b - 1]
            t0 = self.times[a - 1] if a else self.times[0] - self.settings["chunk_seconds"]
            lines.append(f"{t0:10.1f} {self.times[b - 1]:8.1f} | "
                         + (f"{err:10.4f}" if np.isfinite(err) else f"{'none yet':>10}")
                         + f" | {pct} | {int(self.held[a:b].sum()):5d} | "
                         + ("-" if not np.isfinite(cov) else f"{cov:.3f}"))
        if self.reasons:
            lines.append("held back because: " + " | ".join(self.reasons[:3]))
        if self.calibration is None:
            lines.append("no calibration: the data never excited the sensor enough.")
        else:
            lines.append(f"final calibration: frame {self.calibration.frame}, units "
                         f"{self.calibration.units[0]}")
        return "\n".join(lines)


def _fmt(h: float | None) -> str:
    return "none" if h is None else f"{h:g} s"


def stream_datasets(
    dataset_ids: str | Sequence[str],
    *,
    known_loads: str | os.PathLike | tuple | None = None,
    bias: bool = True,
    half_life: float | None = None,
    bias_half_life: float | None = None,
    lag_compensation: bool = False,
    chunk_seconds: float = 5.0,
    sample_period: float | None = None,
    data_path: str | os.PathLike | None = None,
    gauge_key: str = "gauges",
) -> StreamResult:
    """Stream recorded datasets through ``partial_fit`` (module docstring).

    ``half_life``/``bias_half_life`` (s) and ``lag_compensation``: as
    :class:`~calibration.ShapeFromMotionCalibrator`. ``known_loads``: a known-loads ``.npz`` or
    ``(Z (k, p), F (k, 3))``, given with the first chunk. ``sample_period`` (s): default the
    environment's ``control_dt`` (PumaWrist-v0: 0.02 s).
    """
    for name, v in (("half_life", half_life), ("bias_half_life", bias_half_life)):
        if v is not None and not (np.isfinite(v) and v > 0):
            raise CalibrationError(f"{name}={v!r} must be a positive number of seconds.")
    if not (np.isfinite(chunk_seconds) and chunk_seconds > 0):
        raise CalibrationError(f"chunk_seconds={chunk_seconds!r} must be > 0.")
    if lag_compensation and half_life is None:
        raise CalibrationError("lag compensation needs a half-life (--half-life).")
    groups, sensor, summary = load_groups(dataset_ids, data_path, gauge_key)
    if len(groups) != 1:
        raise TrialSetupError(
            f"streaming calibrates 3-DOF force under one constant load, but the datasets hold "
            f"{len(groups)} proof-mass settings ({'; '.join(g.describe() for g in groups)}); "
            "stream one load at a time."
        )
    group = groups[0]
    if sample_period is None:
        sample_period = _control_dt(dataset_ids, data_path)
    known = _known(known_loads, group.Z.shape[1])
    kl = None if known is None else (known[0], known[1])
    est = ShapeFromMotionCalibrator(bias=bias, refine="none", half_life=half_life,
                                    bias_half_life=bias_half_life,
                                    lag_compensation=lag_compensation,
                                    sample_period=sample_period)
    step = max(1, int(round(chunk_seconds / sample_period)))
    Z, W = group.Z, group.wrench
    times, errors, held, coverage, reasons = [], [], [], [], []
    for start in range(0, Z.shape[0], step):
        chunk = Z[start:start + step]
        if start > 0:  # predict the chunk with the estimate so far
            err = float("nan")
            if W is not None and hasattr(est, "calibration_"):
                F_hat, F_true = est.predict(chunk), W[start:start + step, :3]
                err = (frame_free_rmse(F_hat, F_true) if est.calibration_.frame != "sensor"
                       else float(np.sqrt(np.mean((F_hat - F_true) ** 2))))
            times.append((start + chunk.shape[0]) * sample_period)
            errors.append(err)
        est.partial_fit(chunk, known_loads=kl if start == 0 else None)
        diag = est.diagnostics_
        if start > 0:
            held.append(bool(diag["held"]))
            coverage.append(float(diag.get("direction_coverage", float("nan"))))
        reason = diag.get("hold_reason")
        if reason and reason.split(":")[0] + ":" not in " ".join(reasons) and len(reasons) < 5:
            reasons.append(reason)
    return StreamResult(
        calibration=getattr(est, "calibration_", None), estimator=est,
        times=np.asarray(times), errors=np.asarray(errors), held=np.asarray(held, dtype=bool),
        coverage=np.asarray(coverage), samples=int(Z.shape[0]), sample_period=float(sample_period),
        frame_free=kl is None, sensor=sensor, datasets=summary["datasets"],
        settings={"half_life": half_life, "bias_half_life": bias_half_life,
                  "lag_compensation": bool(lag_compensation), "chunk_seconds": chunk_seconds,
                  "known_loads": kl is not None},
        reasons=reasons)


def _control_dt(dataset_ids: str | Sequence[str], data_path: Any) -> float:
    """The recorded environment's ``control_dt`` (its spec kwargs), else the PumaWrist default."""
    from sfm_envs.recording import load_dataset

    first = dataset_ids if isinstance(dataset_ids, str) else list(dataset_ids)[0]
    ds = load_dataset(first, data_path=data_path)
    kwargs = dict(ds.env_spec.kwargs) if ds.env_spec is not None else {}
    dt = kwargs.get("control_dt")
    return float(dt) if dt else DEFAULT_SAMPLE_PERIOD
