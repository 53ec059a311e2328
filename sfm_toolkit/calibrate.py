"""Calibrating a force/torque sensor from recorded Minari datasets in one call.

::

    result = calibrate_datasets(["sfm/puma-arm0/scripted-v0", "sfm/puma-arm1/scripted-v0",
                                 "sfm/puma-arm2/scripted-v0"], method="sfm", known_loads="K.npz")
    result.calibration.save("wrist.json")

Every episode of every dataset is a trial (``sfm_envs.recording.calibration_trials``). Trials are
grouped by the moment arm and mass of their proof mass (``calibration.trials``); the 6-DOF moment
arm of a group is the centre of mass of proof mass plus tool side (PumaWrist-v0: its 0.1 kg
adapter, from the environment's model). ``method="sfm"`` fits shape from motion (6-DOF with at
least three non-collinear arms, 3-DOF with one), ``method="ls"`` least squares against the
recorded true wrench (``calibration.trial_fits``). ``degree=2``: least squares quadratic in the
counts, or shape from motion's quadratic map (``ShapeFromMotionCalibrator(degree=2)``: 3-DOF at
one arm, with at least 8 known loads; the 6-DOF fit over several arms is linear). Errors are
reported against the recorded true wrench on the calibration samples. Bad input raises
``ValueError`` subclasses of ``calibration`` (and ``sfm_envs.recording.DatasetError`` for a
missing or malformed dataset).
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from calibration import (
    CalibrationError,
    DegenerateKnownLoadsError,
    ShapeFromMotionCalibrator,
    TrialSetupError,
)
from calibration.known_loads import (
    KnownLoads,
    check_known_loads,
    known_loads_at_arm,
    load_known_loads,
)
from calibration.model import Calibration
from calibration.polynomial_sfm import MIN_KNOWN_LOADS
from calibration.trial_fits import (
    GroupFit,
    _sfm_trial_diag,
    fit_ls_groups,
    fit_sfm_groups,
    ground_truth_errors,
)
from calibration.trials import (
    MIN_TORQUE_EXCITATION,
    TrialGroup,
    choose_sfm_dof,
    drop_saturated,
    group_trials,
    set_tool_side,
)
from sfm_toolkit.calibrate_report import format_report

__all__ = ["SensorInfo", "CalibrationResult", "load_groups", "calibrate_datasets", "LogColumns",
           "dataset_statistics", "LogFileError", "calibrate_logs", "is_log", "load_log_groups",
           "read_log"]

METHOD_NAMES = {"sfm": "shape from motion", "ls": "least squares"}


@dataclass
class SensorInfo:
    """What the datasets tell about the sensor: identity, full scale, ADC limit and the tool
    side it carries besides the proof mass (``tool_mass`` kg at ``tool_com (3,)`` m)."""

    env_id: str | None
    sensor_seed: int | None
    sensor_kwargs: dict[str, Any]
    force_range: float | None = None
    torque_range: float | None = None
    adc_limit: float | None = None
    tool_mass: float = 0.0
    tool_com: np.ndarray = field(default_factory=lambda: np.zeros(3))


def sensor_info(ds: Any, trial: Any) -> SensorInfo:
    """The :class:`SensorInfo` of a dataset from its env spec and first trial."""
    env_id = ds.env_spec.id if ds.env_spec is not None else None
    kwargs = dict(trial.env_kwargs.get("sensor_kwargs") or {})
    info = SensorInfo(env_id, trial.sensor_seed, kwargs)
    if env_id == "sfm_envs/PumaWrist-v0":
        from sfm_envs.assets.make_puma_urdf import ADAPTER_COM, ADAPTER_MASS
        from sfm_envs.sensors import StrainGaugeSensor  # pure numpy

        info.tool_mass, info.tool_com = float(ADAPTER_MASS), np.asarray(ADAPTER_COM, float)
        try:
            sensor = StrainGaugeSensor(seed=int(trial.sensor_seed or 0), **kwargs)
        except (TypeError, ValueError):
            return info
        info.force_range = float(sensor.force_range)
        info.torque_range = float(sensor.torque_range)
        info.adc_limit = float(sensor.adc_limit)
    return info


def load_groups(dataset_ids: str | Sequence[str], data_path: str | os.PathLike | None = None,
                gauge_key: str = "gauges", tool_mass: float | None = None,
                tool_com: Sequence[float] | None = None
                ) -> tuple[list[TrialGroup], SensorInfo, dict[str, Any]]:
    """Every episode of every dataset, grouped by (moment arm, mass), with their load centre of
    mass set; plus the sensor and a summary (episodes and samples per dataset, saturated
    samples dropped). ``tool_mass`` (kg), ``tool_com (3,)`` m: the tool side besides the proof
    mass; default from the environment's model (PumaWrist-v0: its adapter), else none."""
    from sfm_envs.recording import calibration_trials, load_dataset  # looked up at call time

    ids = [dataset_ids] if isinstance(dataset_ids, str) else list(dataset_ids)
    if not ids:
        raise TrialSetupError("no dataset ids given; name at least one recorded dataset.")
    if len(set(ids)) != len(ids):
        raise TrialSetupError(f"dataset ids {ids} repeat a dataset; give each once.")
    sensor: SensorInfo | None = None
    summary: dict[str, Any] = {"datasets": [], "saturated_dropped": 0}
    Zs, Ws, arms, masses, names = [], [], [], [], []
    for dataset_id in ids:
        ds = load_dataset(dataset_id, data_path=data_path)
        trials = calibration_trials(ds, gauge_key=gauge_key)
        if not trials:
            raise TrialSetupError(f"dataset {dataset_id!r} has no episodes.")
        info = sensor_info(ds, trials[0])
        if sensor is None:
            sensor = info
        check_same_sensor(dataset_id, info, sensor)
        n_ds = 0
        for tr in trials:
            Z, W, dropped = drop_saturated(tr.Z, tr.wrench, sensor.adc_limit)
            summary["saturated_dropped"] += dropped
            n_ds += int(np.shape(Z)[0]) if np.ndim(Z) else 0
            Zs.append(Z)
            Ws.append(W)
            arms.append(tr.payload_offset)
            masses.append(tr.payload_mass)
            names.append(f"dataset {dataset_id!r} episode {tr.episode}")
        summary["datasets"].append({"id": dataset_id, "episodes": len(trials), "samples": n_ds,
                                    "env_id": info.env_id})
    assert sensor is not None
    groups = group_trials(Zs, arms, masses, Ws, names)
    if tool_mass is not None:
        sensor.tool_mass = float(tool_mass)
    if tool_com is not None:
        sensor.tool_com = np.asarray(tool_com, dtype=float)
    set_tool_side(groups, sensor.tool_mass, sensor.tool_com)
    return groups, sensor, summary


@dataclass
class CalibrationResult:
    """What :func:`calibrate_datasets` returns.

    ``calibration``: the fitted :class:`calibration.Calibration` (``m = C (z - z0)``);
    ``estimator``: the fitted calibrator; ``diagnostics``: JSON-ready numbers of the fit;
    ``errors``: against the recorded true wrench on the calibration samples (``None`` when the
    datasets hold none); ``groups``: the trial groups (``Z (n, p)`` stacked per arm);
    ``notes``: what the reader must know (arbitrary frame, perturbed reference, warnings).
    """

    calibration: Calibration
    estimator: Any
    method: str
    dof: int
    bias: bool
    diagnostics: dict[str, Any]
    errors: dict[str, Any] | None
    groups: list[TrialGroup]
    notes: list[str]
    sensor: SensorInfo
    datasets: list[dict[str, Any]]
    saturated_dropped: int = 0
    tool_from_env: bool = True
    min_torque_excitation: float = MIN_TORQUE_EXCITATION

    def to_dict(self) -> dict[str, Any]:
        """The report as plain data (what ``sfm-calibrate --json-report`` writes)."""
        cal = self.calibration
        return {
            "method": self.method, "method_name": METHOD_NAMES[self.method],
            "bias": bool(self.bias), "dof": self.dof, "degree": cal.degree,
            "axes": list(cal.axes),
            "units": list(cal.units), "frame": cal.frame, "datasets": self.datasets,
            "saturated_dropped": self.saturated_dropped,
            "groups": [{"describe": g.describe(), "describe_load": g.describe_load(),
                        "arm": None if g.arm is None else g.arm.tolist(), "mass": g.mass,
                        "load_arm": None if g.load_arm is None else g.load_arm.tolist(),
                        "load_mass": g.load_mass, "samples": g.n, "episodes": len(g.sources)}
                       for g in self.groups],
            "tool": {"mass": self.sensor.tool_mass, "com": self.sensor.tool_com.tolist(),
                     "from_env": self.tool_from_env},
            "diagnostics": self.diagnostics, "notes": list(self.notes),
            "min_torque_excitation": self.min_torque_excitation,
            "ground_truth": self.errors,
        }

    def report(self) -> str:
        """The human-readable report (datasets, trial groups, diagnostics, notes, errors)."""
        return format_report(self.to_dict(), prog="calibrate_datasets")


def _known(known_loads: Any, n_gauges: int) -> KnownLoads | None:
    if known_loads is None:
        return None
    if isinstance(known_loads, str | os.PathLike):
        return load_known_loads(known_loads, n_gauges)
    if not isinstance(known_loads, tuple | list) or len(known_loads) not in (2, 3):
        raise CalibrationError("known_loads must be a .npz path or a tuple (Z (k, p), F (k, 3)[, "
                               f"arm (k, 3)]); got {type(known_loads).__name__}.")
    Z, F, *arm = known_loads
    return check_known_loads(Z, F, arm[0] if arm else None, n_gauges, source="known_loads")


def calibrate_datasets(
    dataset_ids: str | Sequence[str],
    method: str = "sfm",
    *,
    known_loads: str | os.PathLike | tuple | None = None,
    bias: bool = True,
    dof: str | int = "auto",
    data_path: str | os.PathLike | None = None,
    gauge_key: str = "gauges",
    reference_error_deg: float = 0.0,
    mass_error: float = 0.0,
    seed: int = 0,
    tool_mass: float | None = None,
    tool_com: Sequence[float] | None = None,
    min_torque_excitation: float = MIN_TORQUE_EXCITATION,
    degree: int = 1,
) -> CalibrationResult:
    """Calibrate the sensor of recorded datasets: ``method`` ``"sfm"`` or ``"ls"``.

    ``known_loads``: a known-loads ``.npz`` (``Z (k, p)``, ``F (k, 3)``, optional ``arm (k, 3)``,
    see ``calibration.known_loads``) or the tuple ``(Z, F[, arm])``; orients and scales shape from
    motion (required for 6-DOF, with ``arm``). ``dof``: ``"auto"``, 3 or 6. ``reference_error_deg``
    / ``mass_error`` / ``seed`` perturb the least-squares reference like a real one.
    ``tool_mass``/``tool_com``: the tool side besides the proof mass (default from the
    environment). ``min_torque_excitation`` (N·m): least squares fits torques from there.
    ``degree``: 1 (linear) or 2: least squares quadratic in the counts, or shape from motion's
    quadratic map (``ShapeFromMotionCalibrator(degree=2)``; 3-DOF at one arm, with at least 8
    known loads). Warnings of the fit are caught into ``notes``."""
    _check_options(method, known_loads, reference_error_deg, mass_error, min_torque_excitation,
                   tool_mass, tool_com, degree, dof)
    groups, sensor, summary = load_groups(dataset_ids, data_path, gauge_key, tool_mass, tool_com)
    return _fit_groups(groups, sensor, summary, method, known_loads, bias, dof,
                       reference_error_deg, mass_error, seed, min_torque_excitation,
                       tool="sfm_toolkit.calibrate_datasets", degree=degree,
                       tool_from_env=tool_mass is None and tool_com is None)


def check_same_sensor(dataset_id: str, info: SensorInfo, first: SensorInfo) -> None:
    """Refuse dataset ``dataset_id`` (its sensor ``info``) unless it was recorded with the first
    dataset's sensor (same environment, sensor seed and sensor settings)."""
    if (info.env_id, info.sensor_seed, info.sensor_kwargs) != (
            first.env_id, first.sensor_seed, first.sensor_kwargs):
        raise TrialSetupError(
            f"dataset {dataset_id!r} was recorded with another sensor (env {info.env_id}, "
            f"sensor_seed {info.sensor_seed}, sensor_kwargs {info.sensor_kwargs}) than the "
            f"first (env {first.env_id}, sensor_seed {first.sensor_seed}, sensor_kwargs "
            f"{first.sensor_kwargs}); calibrate one sensor at a time.")


def dataset_statistics(dataset_ids: str | Sequence[str],
                       data_path: str | os.PathLike | None = None, gauge_key: str = "gauges",
                       workers: int = 1, ray: str | None = None) -> Any:
    """The moment statistics (:class:`calibration.streaming.MomentStatistics`, no forgetting)
    of every unsaturated reading of the datasets, sharded: each dataset's own statistics on a
    worker (``workers`` local processes, or Ray tasks with ``ray`` an address or ``"local"``,
    :func:`sfm_envs.parallel.run_tasks`), merged in the order given (sums about a common origin:
    exact to round-off, and the same whatever the workers or the engine). Solve once with
    ``ShapeFromMotionCalibrator().merge(stats)``: the streamed linear solution of all the data.
    On Ray every node must read ``data_path`` (a shared disk) or its own copy of the datasets."""
    from functools import partial

    from sfm_envs.parallel import run_tasks

    ids = [dataset_ids] if isinstance(dataset_ids, str) else list(dataset_ids)
    if not ids:
        raise TrialSetupError("no dataset ids given; name at least one recorded dataset.")
    parts = run_tasks(partial(_shard_statistics, data_path=data_path, gauge_key=gauge_key),
                      ids, workers=workers, ray=ray)
    total = parts[0]
    for part in parts[1:]:
        total.merge(part)
    return total


def _shard_statistics(dataset_id: str, data_path: str | os.PathLike | None = None,
                      gauge_key: str = "gauges") -> Any:
    """One dataset's :class:`~calibration.streaming.MomentStatistics` (a worker's task)."""
    from calibration.streaming import MomentStatistics

    groups, _, _ = load_groups([dataset_id], data_path, gauge_key)
    stats = MomentStatistics(groups[0].Z.shape[1])
    for g in groups:
        stats.update(g.Z)
    return stats


def _check_options(method: str, known_loads: Any, reference_error_deg: float,
                   mass_error: float, min_torque_excitation: float, tool_mass: float | None,
                   tool_com: Sequence[float] | None, degree: int,
                   dof: str | int = "auto") -> None:
    """The checks shared by :func:`calibrate_datasets` and :func:`calibrate_logs`."""
    if method not in METHOD_NAMES:
        raise CalibrationError(f"method={method!r}; use 'sfm' (shape from motion) or 'ls' "
                               "(least squares against the recorded wrench).")
    for name, v in (("reference_error_deg", reference_error_deg), ("mass_error", mass_error),
                    ("min_torque_excitation", min_torque_excitation)):
        if not np.isfinite(v):
            raise CalibrationError(f"{name}={v!r} must be a finite number.")
    if method == "sfm" and (reference_error_deg or mass_error):
        raise CalibrationError("reference_error_deg and mass_error perturb the least-squares "
                               "reference; they apply to method='ls' only.")
    if method == "ls" and known_loads is not None:
        raise CalibrationError("known_loads orient shape from motion; method='ls' uses the "
                               "dataset's recorded wrench as its reference.")
    if degree not in (1, 2) or isinstance(degree, bool):
        raise CalibrationError(f"degree={degree!r}; use 1 (linear) or 2 (quadratic in the "
                               "counts, cross terms included).")
    if method == "sfm" and degree == 2:
        if str(dof) == "6":
            raise CalibrationError(SFM_QUADRATIC_6DOF)
        if known_loads is None:
            raise DegenerateKnownLoadsError(
                "degree=2 shape from motion fits the quadratic map to the magnitudes and the "
                "known loads together (the magnitudes alone leave a rotation field free): give "
                f"known_loads, at least {MIN_KNOWN_LOADS[3]} in different directions at the "
                "trials' arm, or use degree=1.")
    if not mass_error > -1:
        raise CalibrationError(f"mass_error={mass_error} must be > -1 (a fraction, e.g. 0.01).")
    if tool_mass is not None and not (np.isfinite(tool_mass) and tool_mass >= 0):
        raise CalibrationError(f"tool_mass={tool_mass} must be a finite mass >= 0 (kg).")
    if tool_com is not None and (np.shape(tool_com) != (3,) or not np.all(np.isfinite(tool_com))):
        raise CalibrationError("tool_com must be 3 finite numbers (m, sensor frame).")


#: Why shape from motion of degree 2 is not 6-DOF, and what to do instead.
SFM_QUADRATIC_6DOF = (
    "degree 2 shape from motion is a 3-DOF force fit at one moment arm; its 6-DOF fit over "
    "several arms (fit_trials) is linear only: for a quadratic calibration give one arm's "
    "trials (dof 3 or auto), for 6-DOF use degree 1.")


def _fit_sfm_quadratic(groups: list[TrialGroup], dof: int, bias: bool,
                       known: KnownLoads | None) -> GroupFit:
    """:func:`calibration.trial_fits.fit_sfm_groups`' 3-DOF fit with
    ``ShapeFromMotionCalibrator(degree=2)``: the oriented linear solution of all samples (groups
    of different masses with relative magnitudes ``m / max m``) refined into a map quadratic in
    the load coordinates, fitted to the magnitudes and the known loads together."""
    if dof == 6:
        raise CalibrationError(SFM_QUADRATIC_6DOF)
    if known is None:  # _check_options refuses this before loading; a caller may skip it
        raise DegenerateKnownLoadsError("degree=2 shape from motion needs known loads.")
    loads = known_loads_at_arm(groups[0], known)
    need = MIN_KNOWN_LOADS[3]
    if len(loads[1]) < need:
        raise DegenerateKnownLoadsError(
            f"{len(loads[1])} known loads are too few for degree 2 shape from motion: below "
            f"{need} the quadratic map was measured worse than the linear one; give at least "
            f"{need} known loads in different directions at the trials' arm, or use degree 1.")
    notes: list[str] = []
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
    est = ShapeFromMotionCalibrator(bias=bias, degree=2)
    try:
        est.fit(Z, known_loads=loads, magnitudes=magnitudes)
    except CalibrationError as exc:
        hint = ("" if bias else " (without bias the readings must already be bias-free; "
                "estimating the bias is the default)")
        raise type(exc)(f"{exc}{hint}") from exc
    d = est.diagnostics_
    q = d["quadratic"]
    report: dict[str, Any] = {"trials": [_sfm_trial_diag(d)],
                              "alignment_rms": float(d["alignment_rms"]),
                              "load_scale": float(d["load_scale"]), "degree": 2,
                              "quadratic": dict(q)}
    notes.append(
        f"degree 2: the oriented linear solution refined into a map quadratic in the load "
        f"coordinates (ShapeFromMotionCalibrator(degree=2), {len(loads[1])} known loads): "
        f"magnitude rms {q['magnitude_rms_start']:.3g} -> {q['magnitude_rms']:.3g} "
        f"(relative), known-load rms {q['known_load_rms_start']:.3g} -> "
        f"{q['known_load_rms']:.3g} N")
    return GroupFit(est.calibration_, est, 3, report, notes)


def _fit_groups(groups: list[TrialGroup], sensor: SensorInfo, summary: dict[str, Any],
                method: str, known_loads: Any, bias: bool, dof: str | int,
                reference_error_deg: float, mass_error: float, seed: int,
                min_torque_excitation: float, *, tool: str, degree: int = 1,
                tool_from_env: bool = True, known_reader: Any = None) -> CalibrationResult:
    """Fit ``groups`` (shape from motion or least squares) into a :class:`CalibrationResult`;
    ``known_reader(known_loads, n_gauges)`` reads a known-loads argument (default
    :func:`_known`)."""
    known = (known_reader or _known)(known_loads, groups[0].Z.shape[1])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if method == "sfm" and degree == 2:
            fit = _fit_sfm_quadratic(groups, choose_sfm_dof(groups, dof), bias, known)
        elif method == "sfm":
            fit = fit_sfm_groups(groups, choose_sfm_dof(groups, dof), bias, known)
            fit.diagnostics["degree"] = 1
        else:
            fit = fit_ls_groups(groups, dof, bias, reference_error_deg, mass_error, seed,
                                min_torque_excitation, degree=degree)
    cal = fit.calibration
    cal.metadata.update({
        "tool": tool,
        "datasets": [d["id"] for d in summary["datasets"]],
        "trial_groups": [g.describe() for g in groups],
        "samples": int(sum(g.n for g in groups)),
        "sensor": {"env_id": sensor.env_id, "sensor_seed": sensor.sensor_seed,
                   "sensor_kwargs": sensor.sensor_kwargs},
    })
    if method == "ls":
        cal.metadata["reference"] = {"error_deg": reference_error_deg, "mass_error": mass_error,
                                     "seed": seed}
    return CalibrationResult(
        calibration=cal, estimator=fit.estimator, method=method, dof=fit.dof, bias=bool(bias),
        diagnostics=fit.diagnostics, groups=groups, sensor=sensor,
        errors=ground_truth_errors(cal, groups, sensor.force_range, sensor.torque_range),
        notes=fit.notes + [f"warning: {w.message}" for w in caught],
        datasets=summary["datasets"], saturated_dropped=summary["saturated_dropped"],
        tool_from_env=tool_from_env,
        min_torque_excitation=float(min_torque_excitation))


# -- real logs: CSV and .npz files ----------------------------------------------------------
#: File suffixes read as logs (anything else is a dataset id).
LOG_SUFFIXES = (".csv", ".npz")


class LogFileError(CalibrationError):
    """A CSV or .npz log is missing, malformed, or lacks a column that was named."""


def is_log(name: str | os.PathLike) -> bool:
    """Whether ``name`` is a log file (by its suffix) rather than a dataset id."""
    return Path(name).suffix.lower() in LOG_SUFFIXES


def read_log(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The columns of a log: a CSV file with a header line of column names (one sample per
    line, comma separated), or an ``.npz`` whose arrays are columns (``(n,)``, or ``(n, k)``
    standing for ``k`` columns). Values stay as read (strings for CSV) until a column is used."""
    path = Path(path)
    if not path.is_file():
        raise LogFileError(f"{path}: no such log file (a .csv with a header line, or an .npz).")
    if path.suffix.lower() == ".npz":
        try:
            with np.load(path, allow_pickle=False) as npz:
                cols = {k: np.asarray(npz[k]) for k in npz.files}
        except (OSError, ValueError) as exc:
            raise LogFileError(f"{path}: not a readable .npz ({exc}).") from exc
        lengths = {k: v.shape[0] for k, v in cols.items() if v.ndim in (1, 2)}
        if not lengths:
            raise LogFileError(f"{path}: no (n,) or (n, k) arrays to read as columns.")
        if len(set(lengths.values())) > 1:
            raise LogFileError(f"{path}: its arrays have different lengths {lengths}; every "
                               "column needs one value per sample.")
        return {k: v for k, v in cols.items() if k in lengths}
    import csv

    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError) as exc:
        raise LogFileError(f"{path}: cannot read the CSV log ({exc}).") from exc
    rows = [r for r in rows if r and any(c.strip() for c in r)]
    if len(rows) < 2:
        raise LogFileError(f"{path}: needs a header line of column names and at least one "
                           "sample line.")
    header = [h.strip() for h in rows[0]]
    if len(set(header)) != len(header):
        raise LogFileError(f"{path}: repeated column names in the header {header}.")
    for i, r in enumerate(rows[1:], start=2):
        if len(r) != len(header):
            raise LogFileError(f"{path}: line {i} has {len(r)} values but the header names "
                               f"{len(header)} columns; repair or drop that line.")
    data = np.array([[c.strip() for c in r] for r in rows[1:]], dtype=str)
    return {h: data[:, j] for j, h in enumerate(header)}


def _names(spec: str | Sequence[str] | None) -> list[str]:
    if spec is None:
        return []
    if isinstance(spec, str):
        return [s.strip() for s in spec.split(",") if s.strip()]
    return [str(s) for s in spec]


def log_columns(table: dict[str, np.ndarray], spec: str | Sequence[str], path: Path,
                option: str) -> tuple[np.ndarray, list[str]]:
    """The float matrix ``(n, k)`` of the columns ``spec`` names (comma separated; ``name*``
    matches every column starting with ``name``, in file order; an ``.npz`` array of shape
    ``(n, k)`` gives its ``k`` columns), and their names."""
    out, names = [], []
    for name in _names(spec):
        if name.endswith("*"):
            hits = [c for c in table if c.startswith(name[:-1])]
        else:
            hits = [name] if name in table else []
        if not hits:
            raise LogFileError(
                f"{path}: no column {name!r} ({option}); its columns are {sorted(table)}. Name "
                f"the right ones with {option} a,b,c (or a prefix such as g*).")
        for c in hits:
            col = table[c]
            try:
                values = col.astype(float)
            except ValueError as exc:
                bad = next(i for i, v in enumerate(col) if not _is_number(v))
                raise LogFileError(
                    f"{path}: column {c!r} ({option}) holds '{col[bad]}' on sample {bad + 1}, "
                    "not a number; repair or drop that sample.") from exc
            if not np.all(np.isfinite(values)):
                bad = np.flatnonzero(~np.isfinite(values.reshape(len(values), -1)).all(axis=1))
                raise LogFileError(
                    f"{path}: column {c!r} ({option}) has NaN/inf on sample(s) "
                    f"{(bad[:5] + 1).tolist()}; drop or repair those samples.")
            values = values.reshape(len(values), -1)
            out.append(values)
            names += [c] if values.shape[1] == 1 else [f"{c}[{j}]" for j in
                                                       range(values.shape[1])]
    return np.hstack(out), names


def _is_number(v: object) -> bool:
    try:
        float(v)
    except (TypeError, ValueError):
        return False
    return True


@dataclass(frozen=True)
class LogColumns:
    """Which columns of a log hold what: ``gauges`` the raw counts (required), ``trial`` a
    column whose values split a file into trials (default: one trial per file), ``arm`` three
    columns of the proof mass's moment arm (m, sensor frame; constant within a trial),
    ``mass`` its mass (kg), ``wrench`` 3 (forces) or 6 reference wrench columns (N, N·m) for
    least squares and for errors, ``force`` the known-loads file's force columns."""

    gauges: str | Sequence[str]
    trial: str | None = None
    arm: str | Sequence[str] | None = None
    mass: str | None = None
    wrench: str | Sequence[str] | None = None
    force: str | Sequence[str] = "fx,fy,fz"


def _per_trial_constant(values: np.ndarray, path: Path, what: str, label: str,
                        tol: float) -> np.ndarray:
    spread = np.ptp(values, axis=0)
    if np.any(spread > tol):
        raise LogFileError(
            f"{path}: {what} changes within {label} (spread {np.round(spread, 6).tolist()}); a "
            "trial holds one proof mass at one arm: split the file by trial (--trial-column).")
    return values.mean(axis=0)


def load_log_groups(paths: Sequence[str | os.PathLike], columns: LogColumns,
                    tool_mass: float | None = None, tool_com: Sequence[float] | None = None
                    ) -> tuple[list[TrialGroup], SensorInfo, dict[str, Any]]:
    """Trial groups from CSV/.npz logs (:func:`load_groups` for datasets); ``tool_mass`` (kg)
    at ``tool_com (3,)`` m: the tool side besides the proof mass (default none)."""
    from calibration.trials import ARM_TOLERANCE

    if not paths:
        raise TrialSetupError("no log files given; name at least one .csv or .npz log.")
    summary: dict[str, Any] = {"datasets": [], "saturated_dropped": 0}
    Zs, Ws, arms, masses, names = [], [], [], [], []
    n_gauges = None
    for name in paths:
        path = Path(name)
        table = read_log(path)
        Z, gauge_names = log_columns(table, columns.gauges, path, "--gauge-columns")
        if n_gauges is not None and Z.shape[1] != n_gauges:
            raise LogFileError(f"{path}: {Z.shape[1]} gauge columns but the first log has "
                               f"{n_gauges}; every log must come from the same sensor.")
        n_gauges = Z.shape[1]
        W = None
        if columns.wrench is not None:
            W, wnames = log_columns(table, columns.wrench, path, "--wrench-columns")
            if W.shape[1] not in (3, 6):
                raise LogFileError(f"{path}: --wrench-columns names {len(wnames)} columns "
                                   f"{wnames}; give 3 forces (fx,fy,fz) or 6 (and tx,ty,tz).")
            if W.shape[1] == 3:
                W = np.c_[W, np.zeros_like(W)]
        A = None
        if columns.arm is not None:
            A, anames = log_columns(table, columns.arm, path, "--arm-columns")
            if A.shape[1] != 3:
                raise LogFileError(f"{path}: --arm-columns names {anames}; give the 3 columns "
                                   "of the moment arm (x, y, z in m).")
        M = None if columns.mass is None else log_columns(table, columns.mass, path,
                                                           "--mass-column")[0][:, 0]
        if columns.trial is None:
            splits = [("", np.arange(Z.shape[0]))]
        else:
            if columns.trial not in table:
                raise LogFileError(f"{path}: no column {columns.trial!r} (--trial-column); its "
                                   f"columns are {sorted(table)}.")
            key = np.asarray(table[columns.trial]).astype(str)
            _, first = np.unique(key, return_index=True)
            splits = [(f" trial {key[i]}", np.flatnonzero(key == key[i]))
                      for i in sorted(first)]
        for label, idx in splits:
            where = f"trial{label}" if label else "the file"
            arm = None if A is None else _per_trial_constant(A[idx], path, "the arm", where,
                                                             ARM_TOLERANCE)
            mass = None if M is None else float(_per_trial_constant(
                M[idx, None], path, "the mass", where, 1e-9)[0])
            Zs.append(Z[idx])
            Ws.append(None if W is None else W[idx])
            arms.append(arm)
            masses.append(mass)
            names.append(f"log {path}{label}")
        summary["datasets"].append({"id": str(path), "episodes": len(splits),
                                    "samples": int(Z.shape[0]), "env_id": "log",
                                    "kind": "log", "gauge_columns": gauge_names})
    groups = group_trials(Zs, arms, masses, Ws, names)
    info = SensorInfo(None, None, {}, tool_mass=float(tool_mass or 0.0),
                      tool_com=np.zeros(3) if tool_com is None else np.asarray(tool_com, float))
    set_tool_side(groups, info.tool_mass, info.tool_com)
    return groups, info, summary


def read_known_loads_log(path: str | os.PathLike, columns: LogColumns, n_gauges: int
                         ) -> KnownLoads:
    """Known loads from a CSV/.npz log: the same gauge columns, the force columns
    (``columns.force``) and, when ``columns.arm`` is set, the arm columns; one load a row
    (average each hold first)."""
    path = Path(path)
    table = read_log(path)
    Z, _ = log_columns(table, columns.gauges, path, "--gauge-columns")
    F, fnames = log_columns(table, columns.force, path, "--known-force-columns")
    if F.shape[1] != 3:
        raise LogFileError(f"{path}: --known-force-columns names {fnames}; give the 3 force "
                           "columns (N, sensor frame).")
    arm = None
    if columns.arm is not None:
        arm = log_columns(table, columns.arm, path, "--arm-columns")[0]
    return check_known_loads(Z, F, arm, n_gauges, source=str(path))


def calibrate_logs(
    paths: Sequence[str | os.PathLike],
    method: str = "sfm",
    *,
    columns: LogColumns,
    known_loads: str | os.PathLike | tuple | None = None,
    bias: bool = True,
    dof: str | int = "auto",
    reference_error_deg: float = 0.0,
    mass_error: float = 0.0,
    seed: int = 0,
    min_torque_excitation: float = MIN_TORQUE_EXCITATION,
    degree: int = 1,
    tool_mass: float | None = None,
    tool_com: Sequence[float] | None = None,
) -> CalibrationResult:
    """:func:`calibrate_datasets` for CSV/.npz logs of a real sensor (:class:`LogColumns` says
    which columns hold what). ``known_loads``: a known-loads ``.npz`` (``Z``, ``F``, ``arm``),
    a CSV/.npz log with the gauge and ``columns.force`` columns, or ``(Z, F[, arm])``. The
    trials' 6-DOF arm is the centre of mass of the proof mass and ``tool_mass`` at
    ``tool_com`` (default: no tool side); ``method="ls"`` needs ``columns.wrench``; ``degree``
    as for :func:`calibrate_datasets`."""
    _check_options(method, known_loads, reference_error_deg, mass_error, min_torque_excitation,
                   tool_mass, tool_com, degree, dof)
    if method == "ls" and columns.wrench is None:
        raise LogFileError("--method ls fits against a reference wrench: name its columns with "
                           "--wrench-columns fx,fy,fz[,tx,ty,tz].")
    groups, sensor, summary = load_log_groups(paths, columns, tool_mass, tool_com)

    def reader(known: Any, n_gauges: int) -> KnownLoads | None:
        if isinstance(known, str | os.PathLike) and Path(known).suffix.lower() == ".csv":
            return read_known_loads_log(known, columns, n_gauges)
        return _known(known, n_gauges)

    return _fit_groups(groups, sensor, summary, method, known_loads, bias, dof,
                       reference_error_deg, mass_error, seed, min_torque_excitation,
                       tool="sfm_toolkit.calibrate_logs", degree=degree, tool_from_env=False,
                       known_reader=reader)
