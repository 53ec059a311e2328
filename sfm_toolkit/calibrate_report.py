"""The human-readable report of a calibration from recorded datasets (``sfm-calibrate``'s
stdout, ``CalibrationResult.report()``)."""

from __future__ import annotations

from typing import Any

from calibration.trial_fits import format_values
from calibration.trials import format_vector

__all__ = ["format_report"]


def format_report(rep: dict[str, Any], prog: str = "calibrate_datasets") -> str:
    """The human-readable report of :meth:`CalibrationResult.to_dict` ``rep`` (plus
    ``rep["output"]``, the file written, when set); ``prog`` opens the first line."""
    lines = [f"{prog}: {rep['method_name']}, bias {'on' if rep['bias'] else 'off'}, "
             f"{rep['dof']}-DOF ({', '.join(rep['axes'])})"]
    logs = any(ds.get("kind") == "log" for ds in rep["datasets"])
    for ds in rep["datasets"]:
        if ds.get("kind") == "log":
            lines.append(f"  log {ds['id']}: {ds['episodes']} trial(s), {ds['samples']} samples "
                         f"(gauge columns {', '.join(ds['gauge_columns'])})")
        else:
            lines.append(f"  dataset {ds['id']}: {ds['episodes']} episode(s), {ds['samples']} "
                         f"samples ({ds['env_id']})")
    if rep["saturated_dropped"]:
        lines.append(f"  {rep['saturated_dropped']} saturated sample(s) dropped")
    lines.append(f"  trials by moment arm ({len(rep['groups'])}):")
    for k, g in enumerate(rep["groups"]):
        lines.append(f"    [{k}] {g['describe']}: {g['samples']} samples from "
                     f"{g['episodes']} {'trial' if logs else 'episode'}(s); "
                     f"{g['describe_load']}")
    lines.append(f"  tool side besides the proof mass: {rep['tool']['mass']:g} kg at "
                 f"{format_vector(rep['tool']['com'])} m" + (" (from the environment's model)"
                                                   if rep['tool']['from_env'] else ""))
    diag = rep["diagnostics"]
    lines.append("diagnostics:")
    if rep["method"] == "sfm":
        for k, t in enumerate(diag["trials"]):
            label = f"trial {k}" if len(diag["trials"]) > 1 else "all samples"
            lines.append(f"  {label}: n={t['samples']}, singular values / σ1 "
                         f"{format_values(t['singular_values_rel'])}, gap σ3/σ4 {t['gap']:.3g}")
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
        quad = diag.get("degree", 1) == 2
        lines.append(f"  n={diag['samples']}, rank {diag['rank']}"
                     + (" of the monomials of degree <= 2 (scaled)" if quad else "")
                     + f", singular values / σ1 {format_values(diag['singular_values_rel'])}")
        lines.append(f"  force direction coverage {diag['direction_coverage']:.3f} (sphere "
                     f"0.333), torque excitation {diag['torque_excitation']:.3g} N·m "
                     f"(6-DOF from {rep['min_torque_excitation']:g}), fit residual rms "
                     f"{format_values(diag['residual_rms'])}")
    for note in rep["notes"]:
        lines.append(f"note: {note}")
    gt = rep.get("ground_truth")
    if gt is None:
        lines.append("ground truth: none in the logs (no --wrench-columns); no errors reported"
                     if logs else "ground truth: none in the dataset (no 'wrench' info); no "
                     "errors reported")
    else:
        what = "the logs' reference wrench" if logs else "recorded true wrench"
        lines.append(f"vs ground truth ({what}, on the {gt['samples']} calibration samples):")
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
