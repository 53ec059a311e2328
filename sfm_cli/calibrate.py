"""``sfm-calibrate``: calibrate a wrist force/torque sensor from recorded Minari datasets.

::

    sfm-calibrate DATASET_ID [DATASET_ID ...] --method sfm|ls [--bias|--no-bias]
                  [--known-loads FILE.npz] [-o wrist.json] [--overwrite] [--data-path DIR]
                  [--dof auto|3|6] [--reference-error-deg X] [--mass-error FRAC] [--seed S]
                  [--json-report FILE] [--gauge-key gauges] [--degree 1|2]
    sfm-calibrate DATASET_ID [...] --method sfm --stream [--half-life S] [--bias-half-life S]
                  [--lag-compensation] [--chunk S] [--known-loads FILE.npz] [-o FILE.json]
    sfm-calibrate DATASET_ID [...] --method sfm --workers N | --ray [ADDRESS]
                  [--known-loads FILE.npz] [--bias|--no-bias] [--dof auto|3] [-o FILE.json] ...
    sfm-calibrate LOG.csv|LOG.npz [...] --gauge-columns g0,g1,...|g* [--trial-column NAME]
                  [--arm-columns rx,ry,rz] [--mass-column NAME] [--wrench-columns fx,fy,fz[,...]]
                  [--known-loads FILE.npz|FILE.csv [--known-force-columns fx,fy,fz]] ...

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

The work is done by ``sfm_toolkit.calibrate_datasets`` (datasets to a result) and the pure-numpy
``calibration.trials``, ``calibration.known_loads`` and ``calibration.trial_fits``; this module
parses the arguments, checks the output files and prints the report. Its former helpers are
re-exported here under their old names.

Logs of a real sensor (``*.csv`` with a header line, or ``*.npz`` of named arrays) are read by
column name (``sfm_toolkit.calibrate_logs``): a trial per file, or per value of
``--trial-column``; the same fits, report and output file.

``--degree 2`` fits a calibration quadratic in the counts (nonlinear sensors, ``docs/design.md``,
"Nonlinear sensors"), of datasets or logs: ``--method ls`` maps every monomial of degree <= 2 of
the counts (3- or 6-DOF); ``--method sfm`` refines the oriented 3-DOF solution of one moment arm
into a map quadratic in the load coordinates (``ShapeFromMotionCalibrator(degree=2)``), fitted to
the magnitudes and ``--known-loads`` together, which it requires (at least 8, in different
directions, at that arm). Shape from motion of degree 2 has no 6-DOF form (``--dof 6``, or three
arms) and no streaming form (``--stream``); those are refused with the fix.

``--stream`` streams the samples in recorded order through ``partial_fit`` (3-DOF, one constant
load, constant memory; optional forgetting) and prints the estimate's error over time, each
chunk predicted before it is streamed (``sfm_toolkit.stream_calibration``, ``docs/insitu.md``).

``--workers N`` (N > 1, local processes) or ``--ray [ADDRESS]`` (``sfm_envs.parallel.run_tasks``,
``docs/scale-out.md``) shard ``--method sfm`` per dataset (:func:`calibrate_sharded`): each worker
accumulates its dataset's moment statistics (``calibration.streaming.MomentStatistics``), merged
exactly in the order given and solved once for the linear 3-DOF solution (``refine="none"``, as
``--stream`` without forgetting ends; ``--workers 1`` refines by maximum likelihood), oriented by
``--known-loads``; a second pass sums each dataset's errors against its recorded wrench. The same
report and output file; the result does not depend on the workers or the engine. One proof mass
at one arm, datasets only: ``--method ls``, ``--dof 6``, ``--degree 2``, ``--stream`` and logs are
refused with the fix. ``--workers 1`` without ``--ray`` (the default) is the path above, unchanged.
"""

from __future__ import annotations

import argparse
import json
import sys
import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from calibration import KnownLoadsFileError
from calibration import known_loads as _known_loads
from calibration.known_loads import save_known_loads
from calibration.model import jsonable
from calibration.trials import (
    ARM_TOLERANCE,
    MIN_TORQUE_EXCITATION,
    TrialGroup,
    perturb_reference,
    torque_excitation,
)
from sfm_cli.errors import run_reporting_errors
from sfm_envs.parallel import add_engine_arguments, check_engine
from sfm_toolkit import calibrate_datasets, format_report
from sfm_toolkit.calibrate import LogColumns, calibrate_logs, is_log

__all__ = ["main", "build_parser", "run", "save_known_loads", "load_known_loads",
           "CLIError", "TrialGroup", "perturb_reference", "torque_excitation",
           "ARM_TOLERANCE", "MIN_TORQUE_EXCITATION"]

PROG = "sfm-calibrate"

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
    """Bad command-line input for ``sfm-calibrate``: reported as one line on stderr, exit 2."""


def load_known_loads(path: str | Path, n_gauges: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """:func:`calibration.known_loads.load_known_loads`, raising :class:`CLIError` as it did
    here: ``Z (k, p)``, ``F (k, 3)``, ``arm (k, 3)`` or ``None``."""
    try:
        return _known_loads.load_known_loads(path, n_gauges)
    except KnownLoadsFileError as exc:
        raise CLIError(str(exc)) from exc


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
    p.add_argument("dataset_ids", nargs="+", metavar="DATASET_ID|LOG",
                   help="Minari dataset id(s), e.g. sfm/puma-calibrate/scripted-v0, or log "
                        "files (.csv with a header line, .npz of named arrays)")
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
    p.add_argument("--degree", type=int, choices=(1, 2), default=1,
                   help="1 (linear in the counts, default) or 2 (nonlinear sensors): ls fits "
                        "every monomial of degree <= 2, cross terms included; sfm refines its "
                        "3-DOF solution of one arm into a map quadratic in the load, needs "
                        "--known-loads (>= 8 loads at that arm); not with --dof 6 or --stream")
    g = p.add_argument_group("logs (.csv / .npz files instead of datasets, docs/calibrate.md)")
    g.add_argument("--gauge-columns", default=None, metavar="NAMES",
                   help="the raw gauge columns, comma separated (g0,g1,...) or a prefix (g*)")
    g.add_argument("--trial-column", default=None, metavar="NAME",
                   help="a trial per value of this column (default: a trial per file)")
    g.add_argument("--arm-columns", default=None, metavar="X,Y,Z",
                   help="the proof mass's moment arm, m, sensor frame (constant per trial; "
                        "6-DOF needs >= 3 non-collinear arms); also read from CSV known loads")
    g.add_argument("--mass-column", default=None, metavar="NAME",
                   help="the proof mass, kg (constant per trial)")
    g.add_argument("--wrench-columns", default=None, metavar="NAMES",
                   help="reference wrench: fx,fy,fz[,tx,ty,tz] (N, N·m); required by --method "
                        "ls, else used for the errors")
    g.add_argument("--known-force-columns", default="fx,fy,fz", metavar="NAMES",
                   help="the force columns of a CSV --known-loads file (default fx,fy,fz); its "
                        "gauge columns are --gauge-columns")
    s = p.add_argument_group("streaming (--stream, docs/insitu.md)")
    s.add_argument("--stream", action="store_true",
                   help="stream the samples in recorded order (partial_fit, 3-DOF, one load) "
                        "and print the estimate's error over time")
    s.add_argument("--half-life", type=float, default=None, metavar="S",
                   help="forget old data with this half-life, seconds (default: none)")
    s.add_argument("--bias-half-life", type=float, default=None, metavar="S",
                   help="a shorter half-life for the bias, seconds (tracks bias drift)")
    s.add_argument("--lag-compensation", action="store_true",
                   help="remove the forgetting lag behind a linear drift (2 z0(h) - z0(2h))")
    s.add_argument("--chunk", type=float, default=5.0, metavar="S",
                   help="seconds per streamed chunk (default 5)")
    e = p.add_argument_group("scale-out (--workers/--ray, docs/scale-out.md): --method sfm, "
                             "3-DOF, linear, datasets")
    add_engine_arguments(e, what="per-dataset moment statistics (merged exactly)")
    p.add_argument("--min-torque-excitation", type=float, default=MIN_TORQUE_EXCITATION,
                   metavar="NM", help="ls: torque rms (N·m) not explained by force above which "
                                      f"torques are fitted (default {MIN_TORQUE_EXCITATION})")
    return p


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Calibrate as ``args`` say; returns the report (also printed and written as asked)."""
    check_engine(args.workers, args.ray)
    # the options' own checks, worded with their flags (calibrate_datasets names its kwargs)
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
    if args.tool_mass is not None and not (np.isfinite(args.tool_mass) and args.tool_mass >= 0):
        raise CLIError(f"--tool-mass {args.tool_mass} must be a finite mass >= 0 (kg).")
    if args.tool_com is not None and not np.all(np.isfinite(args.tool_com)):
        raise CLIError("--tool-com must be 3 finite numbers (m, sensor frame).")
    stream_only = [f for f, v in (("--half-life", args.half_life),
                                  ("--bias-half-life", args.bias_half_life),
                                  ("--lag-compensation", args.lag_compensation),
                                  ("--chunk", args.chunk != 5.0)) if v]
    if stream_only and not args.stream:
        raise CLIError(f"{', '.join(stream_only)} apply to --stream only.")
    if args.stream and (args.method != "sfm" or args.dof == "6"):
        raise CLIError("--stream streams shape from motion, 3-DOF force: use --method sfm "
                       "(and --dof auto or 3).")
    out = _check_output(args.output, args.overwrite, "output")
    json_out = _check_output(args.json_report, args.overwrite, "JSON report")
    if out is not None and json_out is not None and out.resolve() == json_out.resolve():
        raise CLIError("--output and --json-report name the same file.")
    logs = [is_log(x) for x in args.dataset_ids]
    log_flags = [f for f, v in (("--gauge-columns", args.gauge_columns),
                                ("--trial-column", args.trial_column),
                                ("--arm-columns", args.arm_columns),
                                ("--mass-column", args.mass_column),
                                ("--wrench-columns", args.wrench_columns)) if v]
    if any(logs) and not all(logs):
        raise CLIError("give either dataset ids or log files (.csv/.npz), not both: "
                       f"{[x for x, lg in zip(args.dataset_ids, logs, strict=True) if lg]} are "
                       "logs, the others dataset ids.")
    sharded = args.workers > 1 or args.ray is not None
    if sharded:
        _check_sharded(args, logs)
    if args.degree == 2 and args.method == "sfm":
        if args.stream:
            raise CLIError("--stream streams the linear solution (partial_fit); --method sfm "
                           "--degree 2 fits the whole recording at once: drop --stream, or "
                           "stream with --degree 1.")
        if args.dof == "6":
            raise CLIError("--method sfm --degree 2 is a 3-DOF force fit at one moment arm (the "
                           "6-DOF fit over several arms is linear only): use --dof 3 (or auto) "
                           "with one arm's data, or --degree 1 for 6-DOF.")
        if not args.known_loads:
            raise CLIError("--method sfm --degree 2 fits the quadratic map to the magnitudes "
                           "and known loads together: give --known-loads FILE (at least 8 "
                           "loads in different directions at the trials' arm), or use "
                           "--degree 1.")
    if not any(logs) and log_flags:
        raise CLIError(f"{', '.join(log_flags)} name columns of log files; the inputs are "
                       "dataset ids (give .csv/.npz files to read logs).")
    if args.stream:
        if any(logs):
            raise CLIError("--stream reads recorded datasets; for logs drop --stream.")
        return _run_stream(args, out, json_out)
    if any(logs):
        if not args.gauge_columns:
            raise CLIError("log files need --gauge-columns: the raw gauge columns, e.g. "
                           "--gauge-columns g0,g1,g2,g3,g4,g5,g6,g7 or --gauge-columns 'g*'.")
        if args.data_path:
            raise CLIError("--data-path locates datasets; logs are read from the paths given.")
        columns = LogColumns(gauges=args.gauge_columns, trial=args.trial_column,
                             arm=args.arm_columns, mass=args.mass_column,
                             wrench=args.wrench_columns, force=args.known_force_columns)
        result = calibrate_logs(
            args.dataset_ids, args.method, columns=columns, known_loads=args.known_loads,
            bias=args.bias, dof=args.dof, reference_error_deg=args.reference_error_deg,
            mass_error=args.mass_error, seed=args.seed, tool_mass=args.tool_mass,
            tool_com=args.tool_com, min_torque_excitation=args.min_torque_excitation,
            degree=args.degree)
    elif sharded:
        result = calibrate_sharded(
            args.dataset_ids, known_loads=args.known_loads, bias=args.bias, dof=args.dof,
            data_path=args.data_path, gauge_key=args.gauge_key, tool_mass=args.tool_mass,
            tool_com=args.tool_com, workers=args.workers, ray=args.ray)
    else:
        result = calibrate_datasets(
            args.dataset_ids, args.method, known_loads=args.known_loads, bias=args.bias,
            dof=args.dof, data_path=args.data_path, gauge_key=args.gauge_key,
            reference_error_deg=args.reference_error_deg, mass_error=args.mass_error,
            seed=args.seed, tool_mass=args.tool_mass, tool_com=args.tool_com,
            min_torque_excitation=args.min_torque_excitation, degree=args.degree)
    cal = result.calibration
    cal.metadata["tool"] = PROG
    rep = result.to_dict()
    rep["output"] = None if out is None else str(out)
    if out is not None:
        cal.save(out)
    print(format_report(rep, prog=PROG), flush=True)
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(jsonable(rep), indent=2) + "\n", encoding="utf-8")
    return rep


def _run_stream(args: argparse.Namespace, out: Path | None, json_out: Path | None
                ) -> dict[str, Any]:
    from sfm_toolkit.stream_calibration import stream_datasets

    result = stream_datasets(
        args.dataset_ids, known_loads=args.known_loads, bias=args.bias,
        half_life=args.half_life, bias_half_life=args.bias_half_life,
        lag_compensation=args.lag_compensation, chunk_seconds=args.chunk,
        data_path=args.data_path, gauge_key=args.gauge_key)
    rep = result.to_dict()
    rep["output"] = None if out is None else str(out)
    print(f"{PROG} --stream: datasets " + ", ".join(d["id"] for d in result.datasets))
    print(result.report(), flush=True)
    if out is not None:
        if result.calibration is None:
            raise CLIError("no calibration to write: the data never excited the sensor enough "
                           "(see the hold reasons above).")
        result.calibration.metadata["tool"] = f"{PROG} --stream"
        result.calibration.save(out)
        print(f"calibration written to {out}")
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(jsonable(rep), indent=2) + "\n", encoding="utf-8")
    return rep


# -- --workers N / --ray: shape from motion's statistics, sharded per dataset ----------------------
#: what the sharded path solves, for the refusals
SHARDED = ("--workers/--ray merge per-dataset moment statistics into the linear 3-DOF "
           "shape-from-motion solution")


def _check_sharded(args: argparse.Namespace, logs: list[bool]) -> None:
    """Refuse what the sharded statistics cannot do, one line naming the fix."""
    drop = "or drop --workers/--ray (one process)"
    if args.stream:
        raise CLIError(f"{SHARDED}; --stream streams one process's samples in order: drop "
                       "--stream, or drop --workers/--ray.")
    if any(logs):
        raise CLIError(f"{SHARDED} of recorded datasets; for log files drop --workers/--ray.")
    if args.method != "sfm":
        raise CLIError(f"{SHARDED}: use --method sfm, {drop} for --method ls.")
    if args.dof == "6":
        raise CLIError(f"{SHARDED}: use --dof 3 (or auto) with one arm's datasets, {drop} for "
                       "the 6-DOF fit over several arms.")
    if args.degree != 1:
        raise CLIError(f"{SHARDED}: use --degree 1, {drop} for --method sfm --degree 2.")


def _shard_summary(dataset_id: str, data_path: str | None, gauge_key: str,
                   tool_mass: float | None, tool_com: Sequence[float] | None) -> dict[str, Any]:
    """A worker's task: one dataset's moment statistics (as ``dataset_statistics``'s shards)
    and what the report says of it (summary, sensor, its trial groups without their samples)."""
    from calibration.streaming import MomentStatistics
    from sfm_toolkit.calibrate import load_groups

    groups, sensor, summary = load_groups([dataset_id], data_path, gauge_key, tool_mass,
                                          tool_com)
    stats = MomentStatistics(groups[0].Z.shape[1])
    for g in groups:
        stats.update(g.Z)
    return {"stats": stats, "sensor": sensor, "dataset": summary["datasets"][0],
            "saturated_dropped": summary["saturated_dropped"],
            "groups": [(g.arm, g.mass, g.n, list(g.sources), g.load_arm, g.load_mass,
                        g.wrench is not None) for g in groups]}


def _shard_errors(dataset_id: str, cal: Any, data_path: str | None, gauge_key: str
                  ) -> dict[str, Any] | None:
    """A worker's task: the sums of one dataset's errors of ``cal`` against its recorded true
    force, from which :func:`_merged_errors` forms ``ground_truth_errors``'s figures exactly."""
    from sfm_toolkit.calibrate import load_groups

    groups, _, _ = load_groups([dataset_id], data_path, gauge_key)
    if any(g.wrench is None for g in groups):
        return None
    Z = np.vstack([g.Z for g in groups])
    T = np.vstack([g.wrench for g in groups])[:, :3]
    P = cal.apply(Z)
    return {"n": int(Z.shape[0]), "TP": T.T @ P, "PP": float(np.sum(P * P)),
            "TT": float(np.sum(T * T)), "sq": np.sum((P - T) ** 2, axis=0),
            "mag": float(np.sum(np.linalg.norm(P, axis=1) - np.linalg.norm(T, axis=1)))}


def _merged_errors(parts: list[dict[str, Any] | None], cal: Any, sensor: Any
                   ) -> dict[str, Any] | None:
    """``calibration.trial_fits.ground_truth_errors`` of all shards from their sums: per-axis
    RMSE and mean force-magnitude error, or the frame-free RMSE (best rotation/mirror and scale:
    ``Σ|t|² - (Σσ)²/Σ|p|²`` with ``σ`` the singular values of ``Σ t pᵀ``)."""
    from calibration.metrics import percent_of_full_scale

    if any(p is None for p in parts):
        return None
    n = sum(p["n"] for p in parts)
    fs = None
    if sensor.force_range is not None and sensor.torque_range is not None:
        fs = np.array([sensor.force_range] * 3)
    out: dict[str, Any] = {"samples": int(n), "axes": list(cal.axes)}
    if cal.frame == "arbitrary":
        sv = np.linalg.svd(sum(p["TP"] for p in parts), compute_uv=False)
        resid = sum(p["TT"] for p in parts) - sv.sum() ** 2 / sum(p["PP"] for p in parts)
        rmse = float(np.sqrt(max(resid, 0.0) / (3 * n)))
        out["frame_free_rmse"] = rmse
        if fs is not None:
            out["frame_free_rmse_pct_fs"] = float(percent_of_full_scale(rmse, fs[0]))
    else:
        rmse_axes = np.sqrt(sum(p["sq"] for p in parts) / n)
        out["rmse"] = rmse_axes.tolist()
        if fs is not None:
            out["rmse_pct_fs"] = percent_of_full_scale(rmse_axes, fs).tolist()
        out["force_magnitude_error_mean"] = float(sum(p["mag"] for p in parts) / n)
    if fs is not None:
        out["full_scale"] = fs.tolist()
    return out


def calibrate_sharded(dataset_ids: Sequence[str], *, known_loads: str | None = None,
                      bias: bool = True, dof: str = "auto", data_path: str | None = None,
                      gauge_key: str = "gauges", tool_mass: float | None = None,
                      tool_com: Sequence[float] | None = None, workers: int = 1,
                      ray: str | None = None) -> Any:
    """``--method sfm`` (3-DOF, linear) over the datasets sharded per dataset: each worker
    accumulates its dataset's moment statistics (``calibration.streaming.MomentStatistics``,
    the shards of ``sfm_toolkit.calibrate.dataset_statistics``), they are merged in the order
    given and solved once (``ShapeFromMotionCalibrator(refine="none").merge``), oriented by the
    known loads; a second pass of the workers sums each dataset's errors against its recorded
    true force. Returns a ``sfm_toolkit.calibrate.CalibrationResult`` whose ``groups`` hold no
    samples (their ``Z`` is a zero-size placeholder of the right shape). The same result for any
    ``workers`` and engine (``sfm_envs.parallel.run_tasks``), to round-off."""
    from functools import partial

    from calibration import (
        InsufficientExcitationError,
        ShapeFromMotionCalibrator,
        TrialSetupError,
    )
    from calibration.known_loads import known_loads_at_arm
    from calibration.trial_fits import _sfm_trial_diag
    from calibration.trials import choose_sfm_dof
    from sfm_envs.parallel import run_tasks
    from sfm_envs.recording import load_dataset
    from sfm_toolkit.calibrate import CalibrationResult, _known, check_same_sensor

    ids = list(dataset_ids)
    if not ids:
        raise TrialSetupError("no dataset ids given; name at least one recorded dataset.")
    if len(set(ids)) != len(ids):
        raise TrialSetupError(f"dataset ids {ids} repeat a dataset; give each once.")
    for dataset_id in ids:  # a missing dataset: the one-line error, before any work starts
        load_dataset(dataset_id, data_path=data_path)
    shards = run_tasks(partial(_shard_summary, data_path=data_path, gauge_key=gauge_key,
                               tool_mass=tool_mass, tool_com=tool_com),
                       ids, workers=workers, ray=ray)
    sensor = shards[0]["sensor"]
    groups: dict[tuple, TrialGroup] = {}
    p = shards[0]["stats"].n_gauges
    for dataset_id, shard in zip(ids, shards, strict=True):
        check_same_sensor(dataset_id, shard["sensor"], sensor)
        for arm, mass, n, sources, load_arm, load_mass, _ in shard["groups"]:
            key = (None if arm is None else tuple(np.round(arm / ARM_TOLERANCE).astype(int)),
                   None if mass is None else round(mass, 9))
            g = groups.get(key)
            if g is None:
                groups[key] = TrialGroup(arm, mass, np.broadcast_to(np.zeros(()), (n, p)),
                                         None, list(sources), load_arm, load_mass)
            else:
                g.Z = np.broadcast_to(np.zeros(()), (g.n + n, p))
                g.sources += sources
    trial_groups = list(groups.values())
    if choose_sfm_dof(trial_groups, dof) == 6:
        raise CLIError(f"the datasets hold {len(trial_groups)} non-collinear moment arms, "
                       f"6-DOF; {SHARDED}: give --dof 3 with one arm's datasets, or drop "
                       "--workers/--ray for the 6-DOF fit.")
    masses = sorted({g.load_mass for g in trial_groups}, key=lambda m: (m is None, m))
    if len(masses) > 1:
        raise CLIError(f"the datasets hold load masses {masses} kg; the merged statistics "
                       "solve one constant load (the relative magnitudes of several enter the "
                       "refinement): calibrate one mass's datasets, or drop --workers/--ray.")
    stats = shards[0]["stats"]  # merged in the order given, as dataset_statistics does
    for shard in shards[1:]:
        stats.merge(shard["stats"])
    est = ShapeFromMotionCalibrator(bias=bias, refine="none").merge(stats)
    if est.diagnostics_.get("held") or not hasattr(est, "calibration_"):
        reason = str(est.diagnostics_.get("hold_reason") or "no solution")
        raise InsufficientExcitationError(reason.split(": ", 1)[-1])
    notes = []
    known = _known(known_loads, p)
    if known is not None:
        est.align(*known_loads_at_arm(trial_groups[0], known))
    else:
        notes.append("no known loads: the result is a 3-DOF calibration in an ARBITRARY frame "
                     "(a rotation or mirror away from the sensor frame) with the proof-mass "
                     "magnitude as unit; pass known loads to orient and scale it")
    notes.append(f"sharded per dataset ({len(ids)} shard(s)): the linear (moment) solution "
                 "of the merged statistics, refine none (--workers 1 refines it by maximum "
                 "likelihood up to 200,000 samples)")
    cal = est.calibration_
    summary = {"datasets": [s["dataset"] for s in shards],
               "saturated_dropped": sum(s["saturated_dropped"] for s in shards)}
    cal.metadata.update({
        "tool": PROG,
        "datasets": [d["id"] for d in summary["datasets"]],
        "trial_groups": [g.describe() for g in trial_groups],
        "samples": int(sum(g.n for g in trial_groups)),
        "sensor": {"env_id": sensor.env_id, "sensor_seed": sensor.sensor_seed,
                   "sensor_kwargs": sensor.sensor_kwargs},
        "statistics": "merged per dataset",
    })
    diag: dict[str, Any] = {"trials": [_sfm_trial_diag(est.diagnostics_)], "degree": 1}
    if "alignment_rms" in est.diagnostics_:
        diag["alignment_rms"] = float(est.diagnostics_["alignment_rms"])
        diag["load_scale"] = float(est.diagnostics_["load_scale"])
    parts = run_tasks(partial(_shard_errors, cal=cal, data_path=data_path,
                              gauge_key=gauge_key), ids, workers=workers, ray=ray)
    return CalibrationResult(
        calibration=cal, estimator=est, method="sfm", dof=3, bias=bool(bias),
        diagnostics=diag, errors=_merged_errors(parts, cal, sensor), groups=trial_groups,
        notes=notes, sensor=sensor, datasets=summary["datasets"],
        saturated_dropped=summary["saturated_dropped"],
        tool_from_env=tool_mass is None and tool_com is None)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sfm-calibrate``; returns the exit code (0 ok, 2 bad input)."""
    args = build_parser().parse_args(argv)

    def command() -> None:
        run(args)

    return run_reporting_errors(PROG, command)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
