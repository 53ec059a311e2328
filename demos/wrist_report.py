"""The wrist demo's outputs: plots and the one-screen summary (:mod:`demos.calibrate_wrist`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from calibration import ShapeFromMotionCalibrator

PAPER_TABLE1 = {  # load N: method: (mean N, error %, acc N, time min)
    9.26: {"ls": (9.09, 1.8, 0.084, 69), "sfm": (9.09, 1.8, 0.058, 34)},
    25.24: {"ls": (25.53, 1.7, 0.157, None), "sfm": (25.41, 0.7, 0.062, None)},
}


def save_plots(out: Path, waves: Sequence[Any], sfm: ShapeFromMotionCalibrator,
               traces: dict[float, dict[str, np.ndarray]], smooth_window: int) -> list[Path]:
    """Singular values per trial, the recovered motion on the sphere, the Table-1 traces (PNG).

    ``waves``: the recorded trials (each with ``Z (n, p)``); ``traces``: per validation load and
    method the smoothed magnitude ``(n - w + 1,)`` of ``smooth_window`` samples.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for k, w in enumerate(waves):
        s = np.linalg.svd(w.Z - w.Z.mean(axis=0), compute_uv=False)
        ax.semilogy(np.arange(1, s.size + 1), s / s[0], "o-", label=f"trial {k + 1}")
    ax.set_xlabel("index")
    ax.set_ylabel("singular value / σ₁ (centred counts)")
    ax.set_title("Singular values: rank 3 per trial")
    ax.legend()
    fig.tight_layout()
    paths.append(out / "singular_values.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig = plt.figure(figsize=(5, 5))
    ax = fig.add_subplot(projection="3d")
    F = sfm.predict(waves[0].Z)[:, :3]
    u = F / np.linalg.norm(F, axis=1, keepdims=True)
    ax.plot(u[:, 0], u[:, 1], u[:, 2], lw=0.6)
    ax.set_title("Recovered motion of the load on the sphere (trial 1)")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    fig.tight_layout()
    paths.append(out / "motion_sphere.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(len(traces), 1, figsize=(7, 2.6 * len(traces)), squeeze=False)
    for ax, (load, tr) in zip(axes[:, 0], traces.items(), strict=True):
        for key, label in (("ls", "least squares"), ("sfm", "shape from motion"),
                           ("sfm_comp", "SfM, inertia compensated")):
            smooth = tr[key]  # the Table-1 smoothed magnitude (full windows only)
            t = (np.arange(smooth.size) + smooth_window / 2) * 0.02
            ax.plot(t, smooth, lw=0.8, label=label)
        ax.axhline(load, color="k", lw=0.8, ls="--", label=f"{load} N (true)")
        ax.set_ylabel("|F| smoothed (N)")
        ax.legend(loc="upper right", fontsize=7, ncol=2)
    axes[-1, 0].set_xlabel("time (s)")
    axes[0, 0].set_title("Table 1 protocol: a known load slowly reoriented (0.5 s average)")
    fig.tight_layout()
    paths.append(out / "table1_traces.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


LABELS = {"ls": "LS", "sfm": "SFM", "sfm_comp": "SFM+comp", "true": "true cal."}


def print_summary(report: dict[str, Any], validation_loads: Sequence[float]) -> None:
    """The one-screen summary: Table 1 beside the paper's, held-out RMSE, the speed study."""
    t = report["time_s"]
    print("\nTable 1 (PUMA 560 wrist sensor, simulated; paper's figures beside; SFM+comp: the "
          "wave's inertial force compensated from the robot's motion)")
    print("  load (N) | method   | mean (N) error (%)   acc (N) time (min) | paper: mean error "
          "acc time")
    for load in validation_loads:
        for method in ("ls", "sfm", "sfm_comp"):
            row = report["table1"][str(load)][method]
            minutes = (t["ls"] if method == "ls" else t["sfm"]) / 60
            pm, pe, pa, pt = PAPER_TABLE1.get(load, {}).get(method, (np.nan,) * 4)
            tt = f"{minutes:6.1f}" if load == validation_loads[0] else "      "
            paper = (f"{pm:6.2f} {pe:4.1f} {pa:6.3f} {pt if pt else ''}"
                     if method != "sfm_comp" else "")
            print(f"  {load:8.2f} | {LABELS[method]:8s} | {row['mean']:8.3f} "
                  f"{row['error_pct']:8.2f} {row['acc']:9.4f} {tt}     | {paper}")
    print(f"  time: SfM {t['sfm'] / 60:.1f} min (3 waves, 9 holds, 3 mounts); least squares "
          f"{t['ls'] / 60:.1f} min ({t['ls_poses']} poses, 3 mounts)")
    print("\nHeld-out RMSE over both validation runs, noisy readings (fx fy fz N, tx ty tz N·m; "
          "% of full scale); 'true cal.' is the sensor's noise floor")
    for name in ("sfm", "sfm_comp", "ls", "true"):
        vals = "  ".join(f"{v:.4f}" for v in report["rmse"][name])
        pct = "  ".join(f"{v:.3f}" for v in report["rmse_pct_fs"][name])
        print(f"  {LABELS[name]:9s} {vals}  | % FS {pct}")
    print("\nDynamics: waving speed at a 7 cm side arm (3-DOF; frame-free RMSE on noise-free "
          "readings of a slow validation)")
    print("  spin (rad/s) sweep (s) inertial max/rms (% of weight)  plain (N)  compensated (N)")
    for row in report["dynamics"]:
        print(f"  {row['spin_speed']:12.1f} {row['seconds']:9.1f} {row['inertial_max_pct']:11.2f}"
              f" / {row['inertial_rms_pct']:5.2f}            {row['frame_free_plain']:.5f}"
              f"    {row['frame_free_compensated']:.5f}")
    print(f"\nFiles: {report['files']['calibration']}; plots "
          f"{', '.join(Path(p).name for p in report['files']['plots'])} "
          f"(in {Path(report['files']['calibration']).parent}); report.json")
    print(f"Total {report['seconds']:.0f} s")
