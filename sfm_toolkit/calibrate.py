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
recorded true wrench (``calibration.trial_fits``). Errors are reported against the recorded true
wrench on the calibration samples. Bad input raises ``ValueError`` subclasses of
``calibration`` (and ``sfm_envs.recording.DatasetError`` for a missing or malformed dataset).
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from calibration import CalibrationError, TrialSetupError
from calibration.known_loads import KnownLoads, check_known_loads, load_known_loads
from calibration.model import Calibration
from calibration.trial_fits import fit_ls_groups, fit_sfm_groups, ground_truth_errors
from calibration.trials import (
    MIN_TORQUE_EXCITATION,
    TrialGroup,
    choose_sfm_dof,
    drop_saturated,
    group_trials,
    set_tool_side,
)
from sfm_toolkit.calibrate_report import format_report

__all__ = ["SensorInfo", "CalibrationResult", "load_groups", "calibrate_datasets"]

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
        elif (info.env_id, info.sensor_seed, info.sensor_kwargs) != (
                sensor.env_id, sensor.sensor_seed, sensor.sensor_kwargs):
            raise TrialSetupError(
                f"dataset {dataset_id!r} was recorded with another sensor (env {info.env_id}, "
                f"sensor_seed {info.sensor_seed}, sensor_kwargs {info.sensor_kwargs}) than the "
                f"first (env {sensor.env_id}, sensor_seed {sensor.sensor_seed}, sensor_kwargs "
                f"{sensor.sensor_kwargs}); calibrate one sensor at a time.")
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
            "bias": bool(self.bias), "dof": self.dof, "axes": list(cal.axes),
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
) -> CalibrationResult:
    """Calibrate the sensor of recorded datasets: ``method`` ``"sfm"`` or ``"ls"``.

    ``known_loads``: a known-loads ``.npz`` (``Z (k, p)``, ``F (k, 3)``, optional ``arm (k, 3)``,
    see ``calibration.known_loads``) or the tuple ``(Z, F[, arm])``; orients and scales shape from
    motion (required for 6-DOF, with ``arm``). ``dof``: ``"auto"``, 3 or 6. ``reference_error_deg``
    / ``mass_error`` / ``seed`` perturb the least-squares reference like a real one.
    ``tool_mass``/``tool_com``: the tool side besides the proof mass (default from the
    environment). ``min_torque_excitation`` (N·m): least squares fits torques from there.
    Warnings of the fit are caught into ``notes``."""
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
    if not mass_error > -1:
        raise CalibrationError(f"mass_error={mass_error} must be > -1 (a fraction, e.g. 0.01).")
    if tool_mass is not None and not (np.isfinite(tool_mass) and tool_mass >= 0):
        raise CalibrationError(f"tool_mass={tool_mass} must be a finite mass >= 0 (kg).")
    if tool_com is not None and (np.shape(tool_com) != (3,) or not np.all(np.isfinite(tool_com))):
        raise CalibrationError("tool_com must be 3 finite numbers (m, sensor frame).")
    groups, sensor, summary = load_groups(dataset_ids, data_path, gauge_key, tool_mass, tool_com)
    known = _known(known_loads, groups[0].Z.shape[1])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if method == "sfm":
            fit = fit_sfm_groups(groups, choose_sfm_dof(groups, dof), bias, known)
        else:
            fit = fit_ls_groups(groups, dof, bias, reference_error_deg, mass_error, seed,
                                min_torque_excitation)
    cal = fit.calibration
    cal.metadata.update({
        "tool": "sfm_toolkit.calibrate_datasets",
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
        tool_from_env=tool_mass is None and tool_com is None,
        min_torque_excitation=float(min_torque_excitation))
