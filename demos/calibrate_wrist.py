"""Calibrating the PUMA's simulated wrist sensor end to end: the paper's experiment (``make demo``).

Run: ``python -m demos.calibrate_wrist [--out out/wrist] [--quick]``.

1. **Record** (Minari datasets, with the scripted operators): for each of three proof-mass moment
   arms, one slow wave of the mass through all orientations (``CalibrateOperator``) and three
   static holds whose load the robot's kinematics predict (the known loads of shape from motion).
   For least squares, static poses on the same robot within the same operator-time budget.
2. **Shape from motion** with bias, 6-DOF from the three trials (paper eq. 11-12), oriented and
   scaled by each trial's three holds.
3. **Least squares** from the static poses. Every reference load, for both methods, comes from the
   kinematics with realistic errors (see :class:`ReferenceErrors`).
4. **Validation** as in the paper's Table 1: a known load of 9.26 N and of 25.24 N slowly
   reoriented; mean magnitude, error %, ``acc`` (std of the smoothed magnitude) and operator time,
   plus held-out force/torque RMSE per axis against the true wrench, in N, N·m and % of full scale.
5. **Dynamics**: accuracy against waving speed, with and without compensating the inertial force
   from the robot's own (recorded) motion; the operator's default speed is checked on that curve.
6. **Outputs**: the calibration (JSON), PNG plots (singular values per trial, recovered motion on
   the sphere, Table-1 magnitude traces) and a one-screen summary.

Operator-time model (:class:`TimeModel`): waving time for SfM and, for every static pose or hold,
moving there, settling and measuring; both methods pay the same proof-mass remounting. Least
squares gets as many poses as fit in the time shape from motion took. The paper's figures
(69 min for least squares against 34 min for SfM) came from a human placing loads by hand.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from calibration import LeastSquaresCalibrator, ShapeFromMotionCalibrator
from calibration.metrics import (
    frame_free_rmse,
    percent_of_full_scale,
    smoothed_magnitude,
    table1,
)
from calibration.model import jsonable
from demos.wrist_report import print_summary, save_plots
from sfm_toolkit.provenance import provenance
from sfm_toolkit.wrist_protocol import (
    MOMENT_ARMS,
    G,
    ReferenceErrors,
    Session,
    TimeModel,
    inertial_magnitudes,
    pose_grid,
    reference_forces,
    tool_side,
    wave_default,
    wrenches,
)

#: the code report.json's figures (the README's Table 1, waving speed) come from (its provenance)
DEPENDS_ON = ["calibration", "demos/calibrate_wrist.py", "sfm_toolkit/wrist_protocol.py",
              "sfm_envs/envs/puma_wrist.py", "sfm_envs/sensors.py", "sfm_envs/robots",
              "sfm_envs/sim.py"]

SMOOTH_WINDOW = 25  # samples (0.5 s at 50 Hz) averaged for the Table-1 "acc"


@dataclass
class Config:
    sensor_seed: int = 0
    proof_mass: float = 1.0  # kg
    arms: tuple[tuple[float, float, float], ...] = MOMENT_ARMS
    sweep_time: float = field(default_factory=lambda: wave_default("sweep_time"))  # s
    spin_speed: float = field(default_factory=lambda: wave_default("spin_speed"))  # rad/s
    validation_loads: tuple[float, ...] = (9.26, 25.24)  # N, total static load on the sensor
    speeds: tuple[float, ...] = (0.5, 1.0, 2.0, 3.0)  # rad/s, for the dynamics study
    errors: ReferenceErrors = field(default_factory=ReferenceErrors)
    times: TimeModel = field(default_factory=TimeModel)
    seed: int = 0


# ------------------------------------------------------------------------------------------
# the job
# ------------------------------------------------------------------------------------------
def run(cfg: Config, out: Path, quick: bool = False) -> dict[str, Any]:
    t_start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    data = out / "datasets"
    rng = np.random.default_rng(cfg.seed)
    offsets = cfg.errors.joint_offsets(rng)
    tm = cfg.times
    session = Session(data, cfg.sensor_seed, cfg.seed, tm)
    report: dict[str, Any] = {"config": jsonable(asdict(cfg))}
    say = _Printer()

    # 1. record the SfM trials and their holds
    say.step("recording: 3 waving trials + 3 static holds each (Minari datasets in "
             f"{data})")
    trials = session.record_trials("sfm/puma-wrist", cfg.arms, cfg.proof_mass, cfg.sweep_time,
                                   cfg.spin_speed)
    waves, holds, arms_com, masses = trials.waves, trials.holds, trials.coms, trials.masses
    t_sfm = (len(cfg.arms) * tm.mount + sum(w.seconds for w in waves)
             + sum(len(h.Z) for h in holds) * tm.per_pose)

    # 2. shape from motion, 6-DOF; plain (the paper's) and with the inertial force of the
    #    wave compensated from the robot's recorded motion (a known relative magnitude)
    known = trials.known_loads(offsets, cfg.errors, rng)
    sfm = ShapeFromMotionCalibrator(bias=True).fit_trials(
        [w.Z for w in waves], moment_arms=arms_com, known_loads=known)
    sfm_comp = ShapeFromMotionCalibrator(bias=True).fit_trials(
        [w.Z for w in waves], moment_arms=arms_com, known_loads=known,
        magnitudes=[inertial_magnitudes(w.tool_pose, c) for w, c in
                    zip(waves, arms_com, strict=True)])

    # 3. least squares within the same time budget
    n_poses = int((t_sfm - len(cfg.arms) * tm.mount) // tm.per_pose)
    per_arm = [n_poses // len(cfg.arms) + (1 if k < n_poses % len(cfg.arms) else 0)
               for k in range(len(cfg.arms))]
    say.step(f"recording: {n_poses} static poses for least squares (same operator time)")
    Z_ls, W_ls = [], []
    for k, (arm, n_k) in enumerate(zip(cfg.arms, per_arm, strict=True)):
        h = session.record_holds(f"sfm/puma-wrist/ls-poses-arm{k}-v0", arm, pose_grid(n_k),
                                 cfg.proof_mass)
        F = reference_forces(h.q, masses[k], offsets, cfg.errors, rng)
        Z_ls.append(h.Z)
        W_ls.append(wrenches(F, arms_com[k]))
    ls = LeastSquaresCalibrator(bias=True).fit(np.vstack(Z_ls), np.vstack(W_ls))
    t_ls = len(cfg.arms) * tm.mount + n_poses * tm.per_pose

    # 4. validation: known loads slowly reoriented
    say.step("validation: 9.26 N and 25.24 N slowly reoriented")
    sensor = _true_sensor(cfg)
    models = {"sfm": sfm, "sfm_comp": sfm_comp, "ls": ls}
    table: dict[float, dict[str, dict[str, float]]] = {}
    traces: dict[float, dict[str, np.ndarray]] = {}
    fs = np.array([sensor.force_range] * 3 + [sensor.torque_range] * 3)
    sq = {name: np.zeros(6) for name in [*models, "true"]}
    n_val = 0
    for j, load in enumerate(cfg.validation_loads):
        m_adapter, _ = tool_side(0.0, (0.0, 0.0, 0.1))
        wave = session.record_wave(f"sfm/puma-wrist/validation-{j}-v0", (0.0, 0.0, 0.1),
                                   load / G - m_adapter, cfg.sweep_time, cfg.spin_speed)
        table[load], traces[load] = {}, {}
        preds = {name: model.predict(wave.Z) for name, model in models.items()}
        preds["true"] = (wave.Z - sensor.true_bias) @ sensor.true_calibration_matrix.T
        for name, pred in preds.items():
            table[load][name] = table1(pred[:, :3], load, window=SMOOTH_WINDOW)
            traces[load][name] = smoothed_magnitude(pred[:, :3], SMOOTH_WINDOW)
            sq[name] += np.sum((pred - wave.W) ** 2, axis=0)
        n_val += len(wave.Z)
    rmse = {name: np.sqrt(v / n_val) for name, v in sq.items()}

    # 5. dynamics: accuracy against waving speed at a side arm (where the wave's centripetal
    #    and tangential accelerations load the sensor), with and without compensation
    speeds = cfg.speeds[:2] if quick else cfg.speeds
    say.step(f"dynamics: waving speed {', '.join(f'{s:g}' for s in speeds)} rad/s")
    arm = cfg.arms[1]
    m_tool, com = tool_side(cfg.proof_mass, arm)
    val = session.record_wave("sfm/puma-wrist/validation-slow-v0", arm, cfg.proof_mass,
                              cfg.sweep_time, cfg.spin_speed / 2, progress=False)
    Z_clean = sensor.noise_free(val.W)  # calibration error alone, without the sensor's noise
    dyn = []
    for s in speeds:
        sweep = cfg.sweep_time * cfg.spin_speed / s
        w = session.record_wave("sfm/puma-wrist/speed-v0", arm, cfg.proof_mass, sweep, s,
                                progress=False)
        inertial = np.linalg.norm(w.W[:, :3], axis=1) / (m_tool * G) - 1.0
        row = {"spin_speed": s, "seconds": w.seconds,
               "inertial_max_pct": 100 * float(np.abs(inertial).max()),
               "inertial_rms_pct": 100 * float(np.sqrt(np.mean(inertial**2)))}
        mags = inertial_magnitudes(w.tool_pose, com)
        for label, kw in (("plain", {}), ("compensated", {"magnitudes": mags})):
            fit = ShapeFromMotionCalibrator().fit(w.Z, **kw)
            row[f"frame_free_{label}"] = frame_free_rmse(fit.predict(Z_clean), val.W[:, :3])
        dyn.append(row)

    # 6. outputs
    cal_path = out / "wrist_calibration.json"
    for model in (sfm, sfm_comp, ls):
        model.calibration_.metadata.update({"sensor_seed": cfg.sensor_seed, "demo": __name__})
    sfm.calibration_.save(cal_path)
    sfm_comp.calibration_.save(out / "wrist_calibration_compensated.json")
    ls.calibration_.save(out / "wrist_calibration_least_squares.json")
    plots = save_plots(out, waves, sfm, traces, SMOOTH_WINDOW)
    report.update({
        "table1": {str(k): v for k, v in table.items()},
        "time_s": {"sfm": t_sfm, "ls": t_ls, "ls_poses": n_poses},
        "rmse": {k: v.tolist() for k, v in rmse.items()},
        "rmse_pct_fs": {k: percent_of_full_scale(v, fs).tolist() for k, v in rmse.items()},
        "dynamics": dyn,
        "sfm_diagnostics": jsonable(sfm.diagnostics_),
        "files": {"calibration": str(cal_path), "plots": [str(p) for p in plots]},
        "seconds": time.perf_counter() - t_start,
        "provenance": provenance(DEPENDS_ON),
    })
    (out / "report.json").write_text(json.dumps(jsonable(report), indent=2) + "\n")
    print_summary(report, cfg.validation_loads)
    return report


def _true_sensor(cfg: Config) -> Any:
    """The hidden sensor (ground truth, for evaluation only)."""
    import gymnasium as gym

    import sfm_envs  # noqa: F401  (registers the environments)

    env = gym.make("sfm_envs/PumaWrist-v0", sensor_seed=cfg.sensor_seed)
    try:
        return env.unwrapped.sensor
    finally:
        env.close()


class _Printer:
    def __init__(self) -> None:
        self.t0 = time.perf_counter()

    def step(self, text: str) -> None:
        print(f"[{time.perf_counter() - self.t0:6.1f} s] {text}", flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/wrist"))
    parser.add_argument("--quick", action="store_true", help="fewer speeds in the dynamics study")
    parser.add_argument("--sensor-seed", type=int, default=0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    run(Config(sensor_seed=args.sensor_seed, seed=args.seed), args.out, quick=args.quick)
    return 0


if __name__ == "__main__":
    sys.exit(main())
