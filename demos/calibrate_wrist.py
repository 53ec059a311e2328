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
import io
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
from calibration.trials import load_centre_of_mass
from demos.wrist_report import print_summary, save_plots

G = 9.81
SMOOTH_WINDOW = 25  # samples (0.5 s at 50 Hz) averaged for the Table-1 "acc"


@dataclass(frozen=True)
class ReferenceErrors:
    """Errors of every reference load computed from the robot's kinematics (both methods).

    ``joint_offset_deg``: each joint's zero offset, drawn once per session (a calibrated PUMA is
    good to about 0.1°); ``joint_noise_deg``: reading noise per pose; ``mass_error``: one
    weighing error of the proof mass (+0.5 %), shared by both methods since both weigh it.
    """

    joint_offset_deg: float = 0.1
    joint_noise_deg: float = 0.02
    mass_error: float = 0.005


@dataclass(frozen=True)
class TimeModel:
    """Seconds of operator time (the robot works alone once the mass is mounted)."""

    mount: float = 60.0  # (re)mount the proof mass at a new moment arm, both methods
    move: float = 2.0  # robot moves to a static pose
    settle: float = 1.0  # vibrations die out
    measure: float = 1.0  # averaged samples of a static hold

    @property
    def per_pose(self) -> float:
        return self.move + self.settle + self.measure


def _operator_default(name: str) -> float:
    """A default of the scripted calibrate operator (its waving speed)."""
    import inspect

    from sfm_envs.operators import CalibrateOperator

    return float(inspect.signature(CalibrateOperator).parameters[name].default)


@dataclass
class Config:
    sensor_seed: int = 0
    proof_mass: float = 1.0  # kg
    arms: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, 0.10), (0.07, 0.0, 0.10),
                                                    (0.0, 0.07, 0.10))
    sweep_time: float = field(default_factory=lambda: _operator_default("sweep_time"))  # s
    spin_speed: float = field(default_factory=lambda: _operator_default("spin_speed"))  # rad/s
    validation_loads: tuple[float, ...] = (9.26, 25.24)  # N, total static load on the sensor
    speeds: tuple[float, ...] = (0.5, 1.0, 2.0, 3.0)  # rad/s, for the dynamics study
    errors: ReferenceErrors = field(default_factory=ReferenceErrors)
    times: TimeModel = field(default_factory=TimeModel)
    seed: int = 0


# ------------------------------------------------------------------------------------------
# kinematics the operator's software would use (independent of the simulator)
# ------------------------------------------------------------------------------------------
def sensor_rotation(q: np.ndarray) -> np.ndarray:
    """``R (3, 3)``: sensor frame (axes of DH frame {6}) in the base frame, standard DH."""
    from sfm_envs.assets import make_puma_urdf as spec

    R = np.eye(3)
    for qi, alpha in zip(q, spec.DH_ALPHA, strict=True):
        ct, st, ca, sa = np.cos(qi), np.sin(qi), np.cos(alpha), np.sin(alpha)
        R = R @ np.array([[ct, -st * ca, st * sa], [st, ct * ca, -ct * sa], [0.0, sa, ca]])
    return R


def gravity_in_sensor(q: np.ndarray) -> np.ndarray:
    """Gravity (3,) m/s² in the sensor frame at joint angles ``q (6,)`` rad."""
    return sensor_rotation(q).T @ np.array([0.0, 0.0, -G])


def tool_side(mass: float, arm: tuple[float, float, float]) -> tuple[float, np.ndarray]:
    """Mass (kg) and centre of mass (3,) m of everything beyond the sensor: the adapter plate and
    the proof mass, from their known masses and positions (what a user computes for the moment
    arm; ``sfm-calibrate`` computes it the same way)."""
    from sfm_envs.assets.make_puma_urdf import ADAPTER_COM, ADAPTER_MASS

    return load_centre_of_mass(mass, np.asarray(arm, dtype=float), ADAPTER_MASS,
                               np.asarray(ADAPTER_COM, dtype=float))


# ------------------------------------------------------------------------------------------
# recording
# ------------------------------------------------------------------------------------------
def _hold_device_factory(targets: list[np.ndarray], gain: float = 3.0):
    """A device that drives the arm to ``targets[k]`` in episode ``k`` and holds it there."""
    from sfm_envs.operators import ScriptedOperator
    from sfm_envs.teleop.base import ScriptedDevice

    class HoldPose(ScriptedOperator):
        label = "hold"

        def __init__(self, env: Any) -> None:
            super().__init__(env, seed=0, delay_steps=0, wander_std=0.0, noise_std=0.0)
            self.episode = -1

        def reset(self) -> None:
            super().reset()
            self.episode += 1

        def _command(self, obs: dict[str, np.ndarray]) -> tuple[np.ndarray, str]:
            target = targets[self.episode]
            return np.clip(gain * (target - obs["joint_pos"]), -1.0, 1.0), "joint"

    return lambda env: ScriptedDevice(env, operator=HoldPose(env))


def _wave_device_factory(sweep_time: float, spin_speed: float, seed: int):
    from sfm_envs.operators import CalibrateOperator
    from sfm_envs.teleop.base import ScriptedDevice

    return lambda env: ScriptedDevice(
        env, operator=CalibrateOperator(env, seed=seed, sweep_time=sweep_time,
                                        spin_speed=spin_speed))


def pose_grid(n: int) -> list[np.ndarray]:
    """``n`` joint configurations whose gravity directions in the sensor frame spread over the
    sphere (a spiral in wrist tilt ``q5`` and spin ``q6``)."""
    from sfm_envs.envs.puma_wrist import HOME_Q

    out = []
    for k in range(n):
        t = (k + 0.5) / n
        q = HOME_Q.copy()
        q[4] = np.arcsin(2 * t - 1)  # the tool axis from pointing down to up, area-uniform
        q[5] = np.pi * ((k * 0.618034) % 1.0) * 2 - np.pi  # golden-angle spin
        out.append(q)
    return out


def known_load_poses() -> list[np.ndarray]:
    """The three static holds of shape from motion: tool down; horizontal; horizontal spun a
    quarter turn (gravity along three orthogonal sensor axes)."""
    from sfm_envs.envs.puma_wrist import HOME_Q

    down, side, quarter = HOME_Q.copy(), HOME_Q.copy(), HOME_Q.copy()
    side[4] = 0.0
    quarter[4], quarter[5] = 0.0, np.pi / 2
    return [down, side, quarter]


@dataclass
class Holds:
    """Static holds: averaged readings ``Z (k, p)``, encoder readings ``q (k, 6)``, true wrench
    ``W (k, 6)`` (for evaluation only)."""

    Z: np.ndarray
    q: np.ndarray
    W: np.ndarray


def record_holds(cfg: Config, data_path: Path, dataset_id: str, arm: tuple, poses: list,
                 mass: float) -> Holds:
    from sfm_envs.recording import load_dataset, record

    tm = cfg.times
    dt = 0.02
    steps = int(round((tm.move + tm.settle + tm.measure) / dt))
    n_measure = int(round(tm.measure / dt))
    record("sfm_envs/PumaWrist-v0", dataset_id, task="calibrate",
           device=_hold_device_factory(poses), episodes=len(poses), seed=cfg.seed,
           data_path=data_path, overwrite=True, max_episode_steps=steps, progress=False,
           env_kwargs={"sensor_seed": cfg.sensor_seed, "payload_mass": mass,
                       "payload_offset": list(arm), "control": "joint_velocity"},
           stream=io.StringIO())
    ds = load_dataset(dataset_id, data_path=data_path)
    Z, q, W = [], [], []
    for ep in ds.iterate_episodes():
        Z.append(np.asarray(ep.observations["gauges"][-n_measure:], float).mean(axis=0))
        q.append(np.asarray(ep.observations["joint_pos"][-n_measure:], float).mean(axis=0))
        W.append(np.asarray(ep.infos["wrench"][-n_measure:], float).mean(axis=0))
    return Holds(np.array(Z), np.array(q), np.array(W))


@dataclass
class Wave:
    """A waving trial: readings ``Z (n, p)``, true wrench ``W (n, 6)``, tool poses ``(n, 7)``."""

    Z: np.ndarray
    W: np.ndarray
    tool_pose: np.ndarray
    seconds: float


def record_wave(cfg: Config, data_path: Path, dataset_id: str, arm: tuple, mass: float,
                sweep_time: float, spin_speed: float, progress: bool = True) -> Wave:
    from sfm_envs.recording import load_dataset, record

    steps = int(round(sweep_time / 0.02))
    record("sfm_envs/PumaWrist-v0", dataset_id, task="calibrate",
           device=_wave_device_factory(sweep_time, spin_speed, cfg.seed), episodes=1,
           seed=cfg.seed, data_path=data_path, overwrite=True, max_episode_steps=steps,
           progress=progress, env_kwargs={"sensor_seed": cfg.sensor_seed,
                                          "payload_mass": mass, "payload_offset": list(arm)},
           stream=io.StringIO())
    ep = next(load_dataset(dataset_id, data_path=data_path).iterate_episodes())
    return Wave(Z=np.asarray(ep.observations["gauges"], float),
                W=np.asarray(ep.infos["wrench"], float),
                tool_pose=np.asarray(ep.observations["tool_pose"], float),
                seconds=steps * 0.02)




# ------------------------------------------------------------------------------------------
# reference loads and inertial compensation
# ------------------------------------------------------------------------------------------
def reference_forces(q: np.ndarray, mass: float, offsets: np.ndarray, errors: ReferenceErrors,
                     rng: np.random.Generator) -> np.ndarray:
    """Believed static forces ``(k, 3)`` N in the sensor frame from encoder readings ``q (k, 6)``,
    the session's joint offsets (rad) and reading noise, and the nominal (mis-weighed) mass."""
    noise = np.radians(errors.joint_noise_deg) * rng.standard_normal(q.shape)
    m_believed = mass * (1.0 + errors.mass_error)
    return np.array([m_believed * gravity_in_sensor(qi + offsets + ni)
                     for qi, ni in zip(q, noise, strict=True)])


def wrenches(F: np.ndarray, arm: np.ndarray) -> np.ndarray:
    """``[f; r x f] (k, 6)`` for forces ``F (k, 3)`` at the moment arm ``r (3,)``."""
    return np.c_[F, np.cross(arm, F)]


def inertial_magnitudes(tool_pose: np.ndarray, com: np.ndarray, dt: float = 0.02) -> np.ndarray:
    """``‖g - a_i‖ / g (n,)``: the load magnitude relative to the static weight, from the recorded
    tool poses (TCP position and quaternion, ``(n, 7)``): the acceleration of the tool side's
    centre of mass (``com``, sensor frame) by a Savitzky-Golay second derivative (9 samples,
    cubic), which averages the within-step jerks of the velocity controller that 50 Hz poses do
    not resolve (a plain central difference doubles the error)."""
    from scipy.signal import savgol_filter

    from sfm_envs.robots.puma import TCP_OFFSET, quat_to_matrix

    p = np.array([pose[:3] + quat_to_matrix(pose[3:]) @ (com - TCP_OFFSET) for pose in tool_pose])
    a = savgol_filter(p, 9, 3, deriv=2, delta=dt, axis=0, mode="interp")
    return np.linalg.norm(np.array([0.0, 0.0, -G]) - a, axis=1) / G


# ------------------------------------------------------------------------------------------
# the job
# ------------------------------------------------------------------------------------------
def run(cfg: Config, out: Path, quick: bool = False) -> dict[str, Any]:
    t_start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    data = out / "datasets"
    rng = np.random.default_rng(cfg.seed)
    offsets = np.radians(cfg.errors.joint_offset_deg) * rng.standard_normal(6)
    tm = cfg.times
    report: dict[str, Any] = {"config": jsonable(asdict(cfg))}
    say = _Printer()

    # 1. record the SfM trials and their holds
    say.step("recording: 3 waving trials + 3 static holds each (Minari datasets in "
             f"{data})")
    waves, holds, arms_com, masses = [], [], [], []
    for k, arm in enumerate(cfg.arms):
        m_tool, com = tool_side(cfg.proof_mass, arm)
        waves.append(record_wave(cfg, data, f"sfm/puma-wrist/wave-arm{k}-v0", arm,
                                 cfg.proof_mass, cfg.sweep_time, cfg.spin_speed))
        holds.append(record_holds(cfg, data, f"sfm/puma-wrist/holds-arm{k}-v0", arm,
                                  known_load_poses(), cfg.proof_mass))
        arms_com.append(com)
        masses.append(m_tool)
    t_sfm = (len(cfg.arms) * tm.mount + sum(w.seconds for w in waves)
             + sum(len(h.Z) for h in holds) * tm.per_pose)

    # 2. shape from motion, 6-DOF; plain (the paper's) and with the inertial force of the
    #    wave compensated from the robot's recorded motion (a known relative magnitude)
    known = [(h.Z, reference_forces(h.q, m, offsets, cfg.errors, rng))
             for h, m in zip(holds, masses, strict=True)]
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
        h = record_holds(cfg, data, f"sfm/puma-wrist/ls-poses-arm{k}-v0", arm,
                         pose_grid(n_k), cfg.proof_mass)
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
        wave = record_wave(cfg, data, f"sfm/puma-wrist/validation-{j}-v0", (0.0, 0.0, 0.1),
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
    val = record_wave(cfg, data, "sfm/puma-wrist/validation-slow-v0", arm, cfg.proof_mass,
                      cfg.sweep_time, cfg.spin_speed / 2, progress=False)
    Z_clean = sensor.noise_free(val.W)  # calibration error alone, without the sensor's noise
    dyn = []
    for s in speeds:
        sweep = cfg.sweep_time * cfg.spin_speed / s
        w = record_wave(cfg, data, "sfm/puma-wrist/speed-v0", arm, cfg.proof_mass, sweep, s,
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
