"""``sfm-calibrate``: calibrate a wrist force/torque sensor from recorded Minari datasets.

::

    sfm-calibrate DATASET_ID [DATASET_ID ...] --method sfm|ls [--bias|--no-bias]
                  [--known-loads FILE.npz] [-o wrist.json] [--overwrite] [--data-path DIR]
                  [--dof auto|3|6] [--reference-error-deg X] [--mass-error FRAC] [--seed S]
                  [--json-report FILE] [--gauge-key gauges]

Every episode of every dataset is a trial. Trials are grouped by the moment arm of their proof
mass (``payload_offset``, sensor frame) and its mass; with at least three distinct arms whose end
points are not collinear the 6-DOF shape-from-motion fit of the paper (``fit_trials``) is used,
with a single arm the 3-DOF force calibration of all samples stacked. The 6-DOF moment arm of a
trial is the centre of mass of the whole load, proof mass plus the tool side (PumaWrist-v0: its
0.1 kg adapter; ``--tool-mass``/``--tool-com``), since the sensor carries both.
``--method ls`` is the least-squares baseline against the dataset's recorded true wrench
(optionally perturbed like a real reference: an orientation error per sample and a mass error).

The report (stdout) gives the datasets, trials and samples, the diagnostics of the fit (relative
singular values, the gap ``σ_3/σ_4``, direction coverage, conditioning) and, where the dataset
holds ground truth (the ``wrench`` info), the errors against it on the calibration data. Bad
input ends with a one-line error on stderr and exit code 2. See ``docs/calibrate.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import textwrap
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from calibration import (
    Calibration,
    CalibrationError,
    LeastSquaresCalibrator,
    ShapeFromMotionCalibrator,
)
from calibration.metrics import frame_free_rmse, percent_of_full_scale, rmse_per_axis
from calibration.model import jsonable

__all__ = ["main", "build_parser", "run", "save_known_loads", "load_known_loads",
           "CLIError", "TrialGroup", "perturb_reference", "torque_excitation",
           "ARM_TOLERANCE", "MIN_TORQUE_EXCITATION"]

PROG = "sfm-calibrate"

#: Two moment arms closer than this (m) are the same arm (trial grouping, known-load matching).
ARM_TOLERANCE = 1e-3

#: ``--method ls`` fits torques (6-DOF) when the torque not explained linearly by the force has at
#: least this rms (N·m) in its weakest direction: a single arm gives ``τ = r × f`` exactly (measured
#: 1e-6..4e-5 N·m, inertial torques only), three arms 6 cm apart give 0.145 N·m.
MIN_TORQUE_EXCITATION = 0.01

KNOWN_LOADS_HELP = """\
known-loads file (numpy .npz, e.g. np.savez(path, Z=..., F=..., arm=...)):
  Z    (k, p)  raw gauge counts of k static known loads (e.g. each averaged over a hold)
  F    (k, 3)  the known forces, newtons, in the sensor frame
  arm  (k, 3)  optional: the moment arm (m, sensor frame) at which each force acts, i.e. the
               proof mass's payload_offset (or the load's centre of mass); it assigns each
               load to the trial group with that arm (within 1 mm). Required for 6-DOF, where
               every arm group needs >= 3 non-coplanar loads of its own.
Without known loads, --method sfm gives a 3-DOF calibration in an arbitrary frame with the
proof-mass magnitude as unit (errors are then reported frame-free).
"""


class CLIError(ValueError):
    """Bad input for ``sfm-calibrate``: reported as one line on stderr, exit code 2."""


# -- inputs --------------------------------------------------------------------------------------
@dataclass
class TrialGroup:
    """The episodes recorded with one proof mass at one moment arm, stacked.

    ``arm``/``mass``: the proof mass's position (``payload_offset``, m, sensor frame) and mass
    (kg) as recorded. ``load_arm``/``load_mass``: the whole load the sensor carries, proof mass
    plus the tool side (adapter, plate): its centre of mass and mass. The torque of the load is
    ``load_arm × f``, so ``load_arm`` is the moment arm of the 6-DOF fit.
    """

    arm: np.ndarray | None
    mass: float | None
    Z: np.ndarray
    wrench: np.ndarray | None
    sources: list[str] = field(default_factory=list)
    load_arm: np.ndarray | None = None
    load_mass: float | None = None

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.Z.shape[0])

    def describe(self) -> str:
        """``arm (x, y, z) m, mass m kg`` (proof mass) for the report."""
        mass = "unknown" if self.mass is None else f"{self.mass:g} kg"
        return f"arm {_vec(self.arm)} m, mass {mass}"

    def describe_load(self) -> str:
        """The whole load's centre of mass and mass, for the report."""
        mass = "unknown" if self.load_mass is None else f"{self.load_mass:.4g} kg"
        return f"load centre of mass {_vec(self.load_arm, '.4g')} m, {mass}"


def _vec(v: np.ndarray | None, spec: str = "g") -> str:
    return "unknown" if v is None else "(" + ", ".join(format(float(x), spec) for x in v) + ")"


@dataclass
class SensorInfo:
    """What the dataset tells about the sensor: identity, full scale and ADC limit."""

    env_id: str | None
    sensor_seed: int | None
    sensor_kwargs: dict[str, Any]
    force_range: float | None = None
    torque_range: float | None = None
    adc_limit: float | None = None
    tool_mass: float = 0.0
    tool_com: np.ndarray = field(default_factory=lambda: np.zeros(3))


def save_known_loads(path: str | Path, Z: np.ndarray, F: np.ndarray,
                     arm: np.ndarray | None = None) -> Path:
    """Write a ``--known-loads`` file: ``Z (k, p)`` counts, ``F (k, 3)`` N, ``arm (k, 3)`` m."""
    arrays = {"Z": np.asarray(Z, dtype=float), "F": np.asarray(F, dtype=float)}
    if arm is not None:
        arrays["arm"] = np.asarray(arm, dtype=float)
    path = Path(path)
    np.savez(path, **arrays)
    return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")


def load_known_loads(path: str | Path, n_gauges: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Read and check a ``--known-loads`` file; returns ``Z (k, p)``, ``F (k, 3)``, ``arm``."""
    path = Path(path)
    if not path.is_file():
        raise CLIError(f"known-loads file {path} does not exist.")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: np.asarray(data[k]) for k in data.files}
    except (OSError, ValueError, EOFError) as exc:
        raise CLIError(f"known-loads file {path} is not a readable .npz ({exc}); write it with "
                       "np.savez(path, Z=..., F=..., arm=...).") from exc
    missing = [k for k in ("Z", "F") if k not in arrays]
    if missing:
        raise CLIError(f"known-loads file {path} lacks array(s) {missing} (it has "
                       f"{sorted(arrays)}); it needs Z (k, p) counts and F (k, 3) newtons.")
    try:
        Z = np.asarray(arrays["Z"], dtype=float)
        F = np.asarray(arrays["F"], dtype=float)
        arm = np.asarray(arrays["arm"], dtype=float) if "arm" in arrays else None
    except (TypeError, ValueError) as exc:
        raise CLIError(f"known-loads file {path}: arrays must be numeric ({exc}).") from exc
    if Z.ndim != 2 or Z.shape[1] != n_gauges:
        raise CLIError(f"known-loads file {path}: Z has shape {Z.shape}; expected (k, "
                       f"{n_gauges}) raw counts, one row per known load.")
    k = Z.shape[0]
    if F.shape != (k, 3):
        raise CLIError(f"known-loads file {path}: F has shape {F.shape}; expected ({k}, 3) "
                       "forces in newtons, sensor frame, one row per row of Z.")
    if arm is not None and arm.shape != (k, 3):
        raise CLIError(f"known-loads file {path}: arm has shape {arm.shape}; expected ({k}, 3) "
                       "moment arms in metres, one per load.")
    for name, a in (("Z", Z), ("F", F), ("arm", arm)):
        if a is not None and not np.all(np.isfinite(a)):
            raise CLIError(f"known-loads file {path}: {name} contains NaN/inf.")
    return Z, F, arm


def _sensor_info(ds: Any, trial: Any) -> SensorInfo:
    env_id = ds.env_spec.id if ds.env_spec is not None else None
    kwargs = dict(trial.env_kwargs.get("sensor_kwargs") or {})
    info = SensorInfo(env_id, trial.sensor_seed, kwargs)
    if env_id == "sfm_envs/PumaWrist-v0":
        from sfm_envs.assets.make_puma_urdf import ADAPTER_COM, ADAPTER_MASS
        from sfm_envs.sensors import StrainGaugeSensor  # pure numpy

        # the tool side the sensor carries besides the proof mass (adapter and end plate)
        info.tool_mass, info.tool_com = float(ADAPTER_MASS), np.asarray(ADAPTER_COM, float)
        try:
            sensor = StrainGaugeSensor(seed=int(trial.sensor_seed or 0), **kwargs)
        except (TypeError, ValueError):
            return info
        info.force_range = float(sensor.force_range)
        info.torque_range = float(sensor.torque_range)
        info.adc_limit = float(sensor.adc_limit)
    return info


def load_groups(dataset_ids: Sequence[str], data_path: str | None, gauge_key: str,
                tool_mass: float | None = None, tool_com: Sequence[float] | None = None
                ) -> tuple[list[TrialGroup], SensorInfo, dict[str, Any]]:
    """Every episode of every dataset, grouped by (moment arm, mass); plus sensor information
    and a summary (episodes and samples per dataset, saturated samples dropped).

    ``tool_mass`` (kg) and ``tool_com`` (3,) m: the tool side besides the proof mass; default
    from the environment's model (PumaWrist-v0: its adapter), else none."""
    from sfm_envs.recording import calibration_trials, load_dataset

    if len(set(dataset_ids)) != len(dataset_ids):
        raise CLIError(f"dataset ids {list(dataset_ids)} repeat a dataset; give each once.")
    groups: dict[tuple, TrialGroup] = {}
    sensor: SensorInfo | None = None
    summary: dict[str, Any] = {"datasets": [], "saturated_dropped": 0}
    p = None
    for dataset_id in dataset_ids:
        ds = load_dataset(dataset_id, data_path=data_path)
        trials = calibration_trials(ds, gauge_key=gauge_key)
        if not trials:
            raise CLIError(f"dataset {dataset_id!r} has no episodes.")
        info = _sensor_info(ds, trials[0])
        if sensor is None:
            sensor = info
        elif (info.env_id, info.sensor_seed, info.sensor_kwargs) != (
                sensor.env_id, sensor.sensor_seed, sensor.sensor_kwargs):
            raise CLIError(
                f"dataset {dataset_id!r} was recorded with another sensor (env {info.env_id}, "
                f"sensor_seed {info.sensor_seed}, sensor_kwargs {info.sensor_kwargs}) than the "
                f"first (env {sensor.env_id}, sensor_seed {sensor.sensor_seed}, sensor_kwargs "
                f"{sensor.sensor_kwargs}); calibrate one sensor at a time."
            )
        n_ds = 0
        for tr in trials:
            where = f"dataset {dataset_id!r} episode {tr.episode}"
            Z = np.asarray(tr.Z, dtype=float)
            if Z.ndim != 2 or Z.shape[0] == 0:
                raise CLIError(f"{where}: gauges have shape {Z.shape}; expected (n, p), n > 0.")
            if p is None:
                p = Z.shape[1]
            elif Z.shape[1] != p:
                raise CLIError(f"{where} has {Z.shape[1]} gauges, earlier trials {p}; one "
                               "sensor at a time.")
            W = None if tr.wrench is None else np.asarray(tr.wrench, dtype=float)
            if W is not None and W.shape != (Z.shape[0], 6):
                raise CLIError(f"{where}: wrench has shape {W.shape}; expected ({Z.shape[0]}, "
                               "6) matching the gauges.")
            bad = ~np.isfinite(Z).all(axis=1)
            if W is not None:
                bad |= ~np.isfinite(W).all(axis=1)
            if bad.any():
                raise CLIError(f"{where}: {int(bad.sum())} sample(s) contain NaN/inf (first "
                               f"rows {np.flatnonzero(bad)[:5].tolist()}); repair or drop them.")
            if sensor.adc_limit is not None:
                sat = (np.abs(Z) >= sensor.adc_limit).any(axis=1)
                if sat.any():
                    summary["saturated_dropped"] += int(sat.sum())
                    Z, W = Z[~sat], (None if W is None else W[~sat])
            arm = None if tr.payload_offset is None else np.asarray(tr.payload_offset, float)
            key = (None if arm is None else tuple(np.round(arm / ARM_TOLERANCE).astype(int)),
                   None if tr.payload_mass is None else round(float(tr.payload_mass), 9))
            g = groups.get(key)
            if g is None:
                groups[key] = TrialGroup(arm, tr.payload_mass, Z, W, [where])
            else:
                g.Z = np.vstack([g.Z, Z])
                g.wrench = None if (g.wrench is None or W is None) else np.vstack([g.wrench, W])
                g.sources.append(where)
            n_ds += Z.shape[0]
        summary["datasets"].append({"id": dataset_id, "episodes": len(trials), "samples": n_ds,
                                    "env_id": info.env_id})
    assert sensor is not None
    if tool_mass is not None:
        sensor.tool_mass = float(tool_mass)
    if tool_com is not None:
        sensor.tool_com = np.asarray(tool_com, dtype=float)
    for g in groups.values():
        if g.arm is None or g.mass is None:
            g.load_arm, g.load_mass = g.arm, g.mass
            continue
        g.load_mass = g.mass + sensor.tool_mass
        g.load_arm = ((g.mass * g.arm + sensor.tool_mass * sensor.tool_com) / g.load_mass
                      if g.load_mass > 0 else g.arm)
    return list(groups.values()), sensor, summary


# -- helpers -------------------------------------------------------------------------------------
def distinct_arms(groups: Sequence[TrialGroup]) -> list[np.ndarray]:
    """The distinct moment arms (within :data:`ARM_TOLERANCE`) of the groups that have one."""
    arms: list[np.ndarray] = []
    for g in groups:
        if g.arm is not None and not any(np.linalg.norm(g.arm - a) < ARM_TOLERANCE
                                         for a in arms):
            arms.append(g.arm)
    return arms


def arms_span_plane(arms: Sequence[np.ndarray]) -> bool:
    """Whether the arms' end points are not collinear (at least 3 arms, differences of rank 2)."""
    if len(arms) < 3:
        return False
    D = np.array([a - arms[0] for a in arms[1:]])
    sv = np.linalg.svd(D, compute_uv=False)
    return bool(sv.size >= 2 and sv[1] > ARM_TOLERANCE)


def torque_excitation(W: np.ndarray) -> float:
    """The rms (N·m) of the torque not explained by an affine function of the force, in its
    weakest direction: ~0 for one moment arm (``τ = r × f``), large when arms vary."""
    f, t = W[:, :3], W[:, 3:]
    A = np.c_[f, np.ones(len(f))]
    coef, *_ = np.linalg.lstsq(A, t, rcond=None)
    R = t - A @ coef
    return float(np.linalg.svd(R, compute_uv=False)[-1] / np.sqrt(len(R)))


def direction_coverage(F: np.ndarray) -> float:
    """Smallest eigenvalue of the covariance of the unit force directions (sphere: 1/3)."""
    norm = np.linalg.norm(F, axis=1)
    keep = norm > 1e-9 * max(float(norm.max(initial=0.0)), 1e-300)
    if keep.sum() < 3:
        return 0.0
    u = F[keep] / norm[keep, None]
    return float(np.linalg.eigvalsh(np.cov(u.T))[0])


def _rotate(v: np.ndarray, axes: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: rotate each row of ``v`` by ``angle`` rad about the unit row of ``axes``."""
    c, s = np.cos(angle), np.sin(angle)
    dot = np.sum(axes * v, axis=1, keepdims=True)
    return v * c + np.cross(axes, v) * s + axes * dot * (1.0 - c)


def perturb_reference(W: np.ndarray, arms: np.ndarray | None, error_deg: float,
                      mass_error: float, rng: np.random.Generator) -> np.ndarray:
    """A realistic known-load reference from the true wrench ``W (n, 6)``.

    Each sample's force is rotated by ``error_deg`` degrees about its own uniformly random axis
    (an orientation error of the reference), and everything is scaled by ``1 + mass_error`` (a
    mass error). The torque stays consistent with the perturbed force at the sample's arm
    ``arms (n, 3)``: ``τ' = (1 + e)(τ + r × (R f - f))``; with no arm known, ``τ' = (1 + e) R τ``.
    """
    f, t = W[:, :3], W[:, 3:]
    axes = rng.normal(size=f.shape)
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angle = np.deg2rad(error_deg)
    f_rot = _rotate(f, axes, angle)
    t_new = t + np.cross(arms, f_rot - f) if arms is not None else _rotate(t, axes, angle)
    return (1.0 + mass_error) * np.c_[f_rot, t_new]


def _check_output(path: str | None, overwrite: bool, what: str) -> Path | None:
    if path is None:
        return None
    out = Path(path)
    if out.is_dir():
        raise CLIError(f"{what} {out} is a directory; give a file name, e.g. {out / 'wrist.json'}.")
    if out.exists() and not overwrite:
        raise CLIError(f"{what} {out} already exists; pass --overwrite to replace it or choose "
                       "another name.")
    return out


def _rel(sv: np.ndarray, k: int = 5) -> list[float]:
    sv = np.asarray(sv, dtype=float)
    return (sv[:k] / sv[0]).tolist() if sv.size and sv[0] > 0 else sv[:k].tolist()


def _fmt(values: Sequence[float], spec: str = ".3g") -> str:
    return "[" + ", ".join(format(float(v), spec) for v in values) + "]"


# -- the fits ------------------------------------------------------------------------------------
def _sfm_trial_diag(d: dict) -> dict[str, Any]:
    return {
        "samples": int(d["n_samples"]),
        "singular_values_rel": _rel(d["singular_values"]),
        "gap": float(d["gap"]),
        "direction_coverage": float(d["direction_coverage"]),
        "constraint_condition": d.get("constraint_condition"),
        "jacobian_condition": d.get("jacobian_condition"),
        "magnitude_residual_rms": float(d["magnitude_residual_rms"]),
        "relative_noise": float(d["relative_noise"]),
        "refinement": d.get("refinement"),
        "alignment_rms": d.get("alignment_rms"),
    }


def _at_arm(arm: np.ndarray, g: TrialGroup) -> np.ndarray:
    """Which known loads act at the group's arm: its proof-mass position or load centre."""
    hit = np.linalg.norm(arm - g.arm, axis=1) < ARM_TOLERANCE
    if g.load_arm is not None:
        hit |= np.linalg.norm(arm - g.load_arm, axis=1) < ARM_TOLERANCE
    return hit


def _assign_known_loads(groups: Sequence[TrialGroup], Zk: np.ndarray, Fk: np.ndarray,
                        arm: np.ndarray | None) -> list[tuple[np.ndarray, np.ndarray]]:
    if arm is None:
        raise CLIError("6-DOF calibration needs the moment arm of every known load: add an "
                       "'arm' (k, 3) array (m, sensor frame) to the --known-loads file.")
    out = []
    used = np.zeros(len(Fk), dtype=bool)
    for g in groups:
        assert g.arm is not None
        mine = _at_arm(arm, g)
        used |= mine
        out.append((Zk[mine], Fk[mine]))
    if not used.all():
        bad = np.flatnonzero(~used)
        raise CLIError(f"known load(s) {bad[:5].tolist()} act at arm(s) "
                       f"{np.round(arm[bad[:3]], 4).tolist()} m, which match no trial's arm "
                       f"{[np.round(g.arm, 4).tolist() for g in groups if g.arm is not None]}.")
    return out


def fit_sfm(groups: list[TrialGroup], dof: int, bias: bool,
            known: tuple[np.ndarray, np.ndarray, np.ndarray | None] | None
            ) -> tuple[Calibration, dict[str, Any], list[str]]:
    """Shape from motion: 6-DOF ``fit_trials`` over the arm groups or 3-DOF ``fit`` stacked."""
    notes: list[str] = []
    est = ShapeFromMotionCalibrator(bias=bias)
    if dof == 6:
        if known is None:
            raise CLIError("6-DOF shape from motion needs known loads to orient and scale each "
                           "trial (and the arms to combine them): pass --known-loads FILE.npz "
                           "with Z, F and arm (see --help), or --dof 3.")
        Zk, Fk, arm = known
        loads = _assign_known_loads(groups, Zk, Fk, arm)
        names = "; ".join(f"trial {k} = {g.describe()}" for k, g in enumerate(groups))
        try:
            est.fit_trials([g.Z for g in groups], [g.load_arm for g in groups], loads)
        except CalibrationError as exc:
            hint = "" if bias else "; with --no-bias the readings must already be bias-free"
            raise CLIError(f"{exc} ({names}{hint})") from exc
        diag = est.diagnostics_
        report = {
            "trials": [_sfm_trial_diag(d) for d in diag["trials"]],
            "moment_arm_condition": float(diag["moment_arm_condition"]),
            "bias_spread_counts": float(diag["bias_spread_counts"]),
            "known_loads_per_trial": [int(len(f)) for _, f in loads],
        }
        return est.calibration_, report, notes
    Z = np.vstack([g.Z for g in groups])
    magnitudes = None
    masses = {g.load_mass for g in groups}
    if len(masses) > 1:
        if None in masses:
            raise CLIError("some trials have no recorded payload mass and others do; the "
                           "unit-magnitude fit needs one proof mass (or all masses known).")
        ref = max(m for m in masses if m is not None)
        magnitudes = np.concatenate([np.full(g.n, g.load_mass / ref) for g in groups])
        notes.append(f"load masses differ ({sorted(masses)} kg with the tool): relative "
                     "magnitudes mass / max mass enter the fit")
    loads = None
    if known is not None:
        Zk, Fk, arm = known
        if arm is not None and groups[0].arm is not None:
            off = ~_at_arm(arm, groups[0])
            if off.any():
                raise CLIError(
                    f"known load(s) {np.flatnonzero(off)[:5].tolist()} act at arm(s) "
                    f"{np.round(arm[off][:3], 4).tolist()} m but the trials' arm is "
                    f"{np.round(groups[0].arm, 4).tolist()} m: a 3-DOF calibration holds only "
                    "at its own arm; use known loads taken at that arm."
                )
        loads = (Zk, Fk)
    try:
        est.fit(Z, known_loads=loads, magnitudes=magnitudes)
    except CalibrationError as exc:
        hint = ("" if bias else " (with --no-bias the readings must already be bias-free; "
                "the default --bias estimates the bias)")
        raise CLIError(f"{exc}{hint}") from exc
    if loads is None:
        notes.append("no known loads: the result is a 3-DOF calibration in an ARBITRARY frame "
                     "(a rotation or mirror away from the sensor frame) with the proof-mass "
                     "magnitude as unit; pass --known-loads to orient and scale it")
    d = est.diagnostics_
    report = {"trials": [_sfm_trial_diag(d)]}
    if "alignment_rms" in d:
        report["alignment_rms"] = float(d["alignment_rms"])
        report["load_scale"] = float(d["load_scale"])
    return est.calibration_, report, notes


def fit_ls(groups: list[TrialGroup], dof: str, bias: bool, error_deg: float,
           mass_error: float, seed: int, min_torque: float
           ) -> tuple[Calibration, dict[str, Any], list[str], int]:
    """Least squares against the recorded true wrench (perturbed when asked)."""
    if any(g.wrench is None for g in groups):
        raise CLIError("--method ls needs the reference wrench of every sample, but the "
                       "dataset has no 'wrench' info; record with an sfm_envs environment or "
                       "use --method sfm.")
    Z = np.vstack([g.Z for g in groups])
    W = np.vstack([g.wrench for g in groups])
    exc_t = torque_excitation(W)
    if dof == "auto":
        d = 6 if exc_t >= min_torque else 3
    else:
        d = int(dof)
        if d == 6 and exc_t < min_torque:
            raise CLIError(
                f"--dof 6: the recorded wrenches do not excite torque independently of force "
                f"(weakest unexplained torque {exc_t:.3g} N·m < {min_torque:g} N·m): record "
                "trials with at least three moment arms whose end points are not collinear."
            )
    notes: list[str] = []
    if error_deg or mass_error:
        has_arms = all(g.load_arm is not None for g in groups)
        arms = (np.vstack([np.tile(g.load_arm, (g.n, 1)) for g in groups]) if has_arms
                else None)
        ref = perturb_reference(W, arms, error_deg, mass_error, np.random.default_rng(seed))
        err = np.sqrt(np.mean((ref - W) ** 2, axis=0))
        notes.append(f"reference perturbed: {error_deg:g} deg orientation error per sample, "
                     f"mass error {mass_error:+g} (seed {seed}); reference rms error force "
                     f"{_fmt(err[:3])} N, torque {_fmt(err[3:])} N·m")
    else:
        ref = W
        err = np.zeros(6)
        notes.append("reference: the recorded true wrench, exact (an oracle; see "
                     "--reference-error-deg / --mass-error for a realistic one)")
    est = LeastSquaresCalibrator(bias=bias)
    try:
        est.fit(Z, ref[:, :d])
    except CalibrationError as exc:
        raise CLIError(str(exc)) from exc
    diag = est.diagnostics_
    report = {
        "samples": int(Z.shape[0]),
        "rank": int(diag["rank"]),
        "singular_values_rel": _rel(diag["singular_values"], 8),
        "residual_rms": np.asarray(diag["residual_rms"]).tolist(),
        "direction_coverage": direction_coverage(W[:, :3]),
        "torque_excitation": exc_t,
        "reference_rms_error": err[:d].tolist(),
    }
    return est.calibration_, report, notes, d


def ground_truth_errors(cal: Calibration, groups: Sequence[TrialGroup], sensor: SensorInfo
                        ) -> dict[str, Any] | None:
    """Errors of ``cal`` against the recorded true wrench on the calibration data (``None``
    when the dataset has no ground truth)."""
    if any(g.wrench is None for g in groups):
        return None
    Z = np.vstack([g.Z for g in groups])
    W = np.vstack([g.wrench for g in groups])
    P = cal.apply(Z)
    m = cal.n_outputs
    fs = None
    if sensor.force_range is not None and sensor.torque_range is not None:
        fs = np.array([sensor.force_range] * 3 + [sensor.torque_range] * 3)[:m]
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


# -- report --------------------------------------------------------------------------------------
def format_report(rep: dict[str, Any]) -> str:
    """The human-readable report printed to stdout."""
    lines = [f"{PROG}: {rep['method_name']}, bias {'on' if rep['bias'] else 'off'}, "
             f"{rep['dof']}-DOF ({', '.join(rep['axes'])})"]
    for ds in rep["datasets"]:
        lines.append(f"  dataset {ds['id']}: {ds['episodes']} episode(s), {ds['samples']} "
                     f"samples ({ds['env_id']})")
    if rep["saturated_dropped"]:
        lines.append(f"  {rep['saturated_dropped']} saturated sample(s) dropped")
    lines.append(f"  trials by moment arm ({len(rep['groups'])}):")
    for k, g in enumerate(rep["groups"]):
        lines.append(f"    [{k}] {g['describe']}: {g['samples']} samples from "
                     f"{g['episodes']} episode(s); {g['describe_load']}")
    lines.append(f"  tool side besides the proof mass: {rep['tool']['mass']:g} kg at "
                 f"{_vec(rep['tool']['com'])} m" + (" (from the environment's model)"
                                                   if rep['tool']['from_env'] else ""))
    diag = rep["diagnostics"]
    lines.append("diagnostics:")
    if rep["method"] == "sfm":
        for k, t in enumerate(diag["trials"]):
            label = f"trial {k}" if len(diag["trials"]) > 1 else "all samples"
            lines.append(f"  {label}: n={t['samples']}, singular values / σ1 "
                         f"{_fmt(t['singular_values_rel'])}, gap σ3/σ4 {t['gap']:.3g}")
            jac = t["jacobian_condition"]
            lines.append(f"    direction coverage {t['direction_coverage']:.3f} (sphere 0.333, "
                         f"hemisphere 0.083), constraint condition "
                         f"{t['constraint_condition']:.3g}, jacobian condition "
                         f"{'n/a' if jac is None else format(jac, '.3g')}")
            al = t.get("alignment_rms")
            lines.append(f"    magnitude residual rms {t['magnitude_residual_rms']:.3g} "
                         f"(relative), gauge noise / signal {t['relative_noise']:.2g}"
                         + ("" if al is None else f", known-load alignment rms {al:.3g} N"))
        if "moment_arm_condition" in diag:
            lines.append(f"  moment-arm condition {diag['moment_arm_condition']:.3g}, bias "
                         f"spread between trials {diag['bias_spread_counts']:.3g} counts, "
                         f"known loads per trial {diag['known_loads_per_trial']}")
        if "alignment_rms" in diag:
            lines.append(f"  known-load alignment rms {diag['alignment_rms']:.3g} N, scale "
                         f"{diag['load_scale']:.4g} N per unit")
    else:
        lines.append(f"  n={diag['samples']}, rank {diag['rank']}, singular values / σ1 "
                     f"{_fmt(diag['singular_values_rel'])}")
        lines.append(f"  force direction coverage {diag['direction_coverage']:.3f} (sphere "
                     f"0.333), torque excitation {diag['torque_excitation']:.3g} N·m "
                     f"(6-DOF from {rep['min_torque_excitation']:g}), fit residual rms "
                     f"{_fmt(diag['residual_rms'])}")
    for note in rep["notes"]:
        lines.append(f"note: {note}")
    gt = rep.get("ground_truth")
    if gt is None:
        lines.append("ground truth: none in the dataset (no 'wrench' info); no errors reported")
    else:
        lines.append(f"vs ground truth (recorded true wrench, on the {gt['samples']} calibration "
                     "samples):")
        if "frame_free_rmse" in gt:
            pct = gt.get("frame_free_rmse_pct_fs")
            lines.append(f"  frame-free force RMSE {gt['frame_free_rmse']:.4g} N (best rotation/"
                         "mirror and scale fitted on these samples)"
                         + ("" if pct is None else f", {pct:.3g} % of full scale"))
        else:
            units = ["N" if a.startswith("f") else "N·m" for a in gt["axes"]]
            lines.append("  RMSE      " + "  ".join(f"{a}={v:.4g} {u}" for a, v, u in
                                                  zip(gt["axes"], gt["rmse"], units,
                                                      strict=True)))
            if "rmse_pct_fs" in gt:
                lines.append("  % of FS   " + "  ".join(
                    f"{a}={v:.3g}" for a, v in zip(gt["axes"], gt["rmse_pct_fs"], strict=True))
                    + "   (full scale " + (f"{gt['full_scale'][0]:g} N" if len(gt["axes"]) < 6
                                               else f"{gt['full_scale'][0]:g} N, "
                                               f"{gt['full_scale'][3]:g} N·m") + ")")
            lines.append(f"  mean force-magnitude error {gt['force_magnitude_error_mean']:+.4g} N")
    if rep.get("output"):
        lines.append(f"wrote {rep['output']} (frame {rep['frame']}, units "
                     f"{', '.join(rep['units'])})")
    return "\n".join(lines)


# -- command -------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``sfm-calibrate``."""
    p = argparse.ArgumentParser(
        prog=PROG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=textwrap.fill(
            "Calibrate a force/torque sensor from recorded Minari datasets (every episode is a "
            "trial; trials are grouped by the proof mass's moment arm: >= 3 non-collinear arms "
            "give 6-DOF, one arm 3-DOF force). Reports the diagnostics and, where the dataset "
            "holds the true wrench, the errors against it. See docs/calibrate.md.", 79),
        epilog=KNOWN_LOADS_HELP,
    )
    p.add_argument("dataset_ids", nargs="+", metavar="DATASET_ID",
                   help="Minari dataset id(s), e.g. sfm/puma-calibrate/scripted-v0")
    p.add_argument("--method", choices=("sfm", "ls"), required=True,
                   help="sfm: shape from motion (raw gauges + known loads); ls: least squares "
                        "against the dataset's recorded wrench")
    p.add_argument("--bias", action=argparse.BooleanOptionalAction, default=True,
                   help="estimate the gauge bias z0 (default: on)")
    p.add_argument("--known-loads", default=None, metavar="FILE.npz",
                   help="static known loads that orient and scale the sfm result (format below)")
    p.add_argument("--dof", choices=("auto", "3", "6"), default="auto",
                   help="auto (default): 6 with >= 3 non-collinear arms (sfm) or torque "
                        "excited independently of force (ls), else 3")
    p.add_argument("-o", "--output", default=None, metavar="FILE.json",
                   help="write the calibration (JSON, calibration.Calibration.load reads it)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace existing --output / --json-report files")
    p.add_argument("--json-report", default=None, metavar="FILE",
                   help="also write the report as JSON")
    p.add_argument("--data-path", default=None,
                   help="datasets root (default: $MINARI_DATASETS_PATH or ~/.minari/datasets)")
    p.add_argument("--gauge-key", default="gauges",
                   help="observation key of the raw gauges (default: gauges)")
    p.add_argument("--reference-error-deg", type=float, default=0.0, metavar="X",
                   help="ls: rotate each sample's reference force by X degrees about a random "
                        "axis (orientation error of the reference)")
    p.add_argument("--mass-error", type=float, default=0.0, metavar="FRAC",
                   help="ls: scale the reference by 1 + FRAC (mass error)")
    p.add_argument("--seed", type=int, default=0, help="seed of the reference perturbation")
    p.add_argument("--tool-mass", type=float, default=None, metavar="KG",
                   help="mass of the tool side besides the proof mass (adapter, plate); default "
                        "from the environment's model (PumaWrist-v0: 0.1 kg), else 0")
    p.add_argument("--tool-com", type=float, nargs=3, default=None, metavar=("X", "Y", "Z"),
                   help="its centre of mass, m, sensor frame (PumaWrist-v0: 0 0 0.03); the "
                        "6-DOF moment arm of a trial is the centre of mass of tool + proof mass")
    p.add_argument("--min-torque-excitation", type=float, default=MIN_TORQUE_EXCITATION,
                   metavar="NM", help="ls: torque rms (N·m) not explained by force above which "
                                      f"torques are fitted (default {MIN_TORQUE_EXCITATION})")
    return p


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Calibrate as ``args`` say; returns the report (also printed and written as asked)."""
    for name in ("reference_error_deg", "mass_error", "min_torque_excitation"):
        if not np.isfinite(getattr(args, name)):
            raise CLIError(f"--{name.replace('_', '-')} must be a finite number.")
    if args.method == "sfm" and (args.reference_error_deg or args.mass_error):
        raise CLIError("--reference-error-deg and --mass-error perturb the least-squares "
                       "reference; they apply to --method ls only.")
    if args.method == "ls" and args.known_loads:
        raise CLIError("--known-loads orients shape from motion; --method ls uses the "
                       "dataset's recorded wrench as its reference.")
    if not args.mass_error > -1:
        raise CLIError(f"--mass-error {args.mass_error} must be > -1 (a fraction, e.g. 0.01).")
    out = _check_output(args.output, args.overwrite, "output")
    json_out = _check_output(args.json_report, args.overwrite, "JSON report")
    if out is not None and json_out is not None and out.resolve() == json_out.resolve():
        raise CLIError("--output and --json-report name the same file.")
    if args.tool_mass is not None and not (np.isfinite(args.tool_mass) and args.tool_mass >= 0):
        raise CLIError(f"--tool-mass {args.tool_mass} must be a finite mass >= 0 (kg).")
    if args.tool_com is not None and not np.all(np.isfinite(args.tool_com)):
        raise CLIError("--tool-com must be 3 finite numbers (m, sensor frame).")
    groups, sensor, summary = load_groups(args.dataset_ids, args.data_path, args.gauge_key,
                                          args.tool_mass, args.tool_com)
    p = groups[0].Z.shape[1]
    known = load_known_loads(args.known_loads, p) if args.known_loads else None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if args.method == "sfm":
            arms = distinct_arms(groups)
            six = arms_span_plane(arms) and all(g.arm is not None for g in groups)
            if args.dof == "6" and not six:
                raise CLIError(
                    f"--dof 6: too few trials: {len(arms)} distinct moment arm(s) "
                    f"{[np.round(a, 4).tolist() for a in arms]}; 6-DOF needs at least 3 whose "
                    "end points are not collinear (record one dataset per arm)."
                )
            dof = 6 if (six and args.dof != "3") else 3
            if dof == 3 and len(arms) > 1:
                raise CLIError(
                    f"{len(arms)} distinct moment arms {[np.round(a, 4).tolist() for a in arms]}"
                    f"{' are collinear' if len(arms) > 2 else ''}: a 3-DOF fit needs one arm "
                    "(the gauge data of different arms do not share one 3-D load subspace) and "
                    "6-DOF needs 3 non-collinear arms; calibrate one arm's datasets, or add arms."
                )
            cal, diag, notes = fit_sfm(groups, dof, args.bias, known)
        else:
            cal, diag, notes, dof = fit_ls(groups, args.dof, args.bias, args.reference_error_deg,
                                           args.mass_error, args.seed,
                                           args.min_torque_excitation)
    notes = notes + [f"warning: {w.message}" for w in caught]
    cal.metadata.update({
        "tool": PROG,
        "datasets": [d["id"] for d in summary["datasets"]],
        "trial_groups": [g.describe() for g in groups],
        "samples": int(sum(g.n for g in groups)),
        "sensor": {"env_id": sensor.env_id, "sensor_seed": sensor.sensor_seed,
                   "sensor_kwargs": sensor.sensor_kwargs},
    })
    if args.method == "ls":
        cal.metadata["reference"] = {"error_deg": args.reference_error_deg,
                                     "mass_error": args.mass_error, "seed": args.seed}
    rep: dict[str, Any] = {
        "method": args.method,
        "method_name": ("shape from motion" if args.method == "sfm" else "least squares"),
        "bias": bool(args.bias), "dof": dof, "axes": list(cal.axes), "units": list(cal.units),
        "frame": cal.frame, "datasets": summary["datasets"],
        "saturated_dropped": summary["saturated_dropped"],
        "groups": [{"describe": g.describe(), "describe_load": g.describe_load(),
                    "arm": None if g.arm is None else g.arm.tolist(), "mass": g.mass,
                    "load_arm": None if g.load_arm is None else g.load_arm.tolist(),
                    "load_mass": g.load_mass,
                    "samples": g.n, "episodes": len(g.sources)} for g in groups],
        "tool": {"mass": sensor.tool_mass, "com": sensor.tool_com.tolist(),
                 "from_env": args.tool_mass is None and args.tool_com is None},
        "diagnostics": diag, "notes": notes,
        "min_torque_excitation": args.min_torque_excitation,
        "ground_truth": ground_truth_errors(cal, groups, sensor),
        "output": None if out is None else str(out),
    }
    if out is not None:
        cal.save(out)
    print(format_report(rep), flush=True)
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(jsonable(rep), indent=2) + "\n", encoding="utf-8")
    return rep


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sfm-calibrate``; returns the exit code (0 ok, 2 bad input)."""
    args = build_parser().parse_args(argv)
    from sfm_envs.recording import DatasetError

    try:
        run(args)
    except (ValueError, DatasetError, OSError) as exc:
        # CLIError, CalibrationError (ValueError subclasses), a malformed dataset id, a missing
        # or malformed dataset (DatasetError), an unwritable output
        message = " ".join(str(exc).split())
        print(f"{PROG}: error: {message}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
