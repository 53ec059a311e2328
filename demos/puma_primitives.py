"""PUMA primitives end to end: record, extract, recognise, replay, transform (headless).

Run: ``python -m demos.puma_primitives [--out out/primitives] [--quick]``.

1. **Record** (Minari datasets in ``OUT/datasets``) demonstrations by the scripted damping
   operators of ``sfm_envs/PumaWrist-v0`` (reaction delay 80 ms, wander, white noise): guarded
   moves onto the table, and flat-plate matings on a tilted table (a guarded move that switches
   to rotational accommodation at contact; the operator's label is recorded in
   ``infos["label"]``).
2. **Extract** a primitive library from raw gauge counts (``primordial.SkillExtractor``) and
   compare each ``K_`` with the true controller (``sfm_toolkit.skills.true_controller``) on the
   sensor directions the demonstrations excited.
3. **Recognise** held-out matings: the segmentation over time against the recorded labels.
4. **Replay** the library's gate policy on random starts (guarded move, mating).
5. **Transform**: against a wall (``surface="wall"``), and onto another sensor (``sensor_seed``
   1) through both sensors' shape-from-motion calibrations, against the untransformed primitive.

Plots (matplotlib Agg) in ``OUT``: ``singular_values.png``, ``segmentation.png``; a summary is
printed and ``report.json`` written. A few minutes on one core (``--quick``: fewer episodes and a
shorter calibration wave).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

PUMA = "sfm_envs/PumaWrist-v0"
#: the proof-mass moment arms of the calibration waves (as demos/calibrate_wrist.py)
ARMS = ((0.0, 0.0, 0.10), (0.07, 0.0, 0.10), (0.0, 0.07, 0.10))


class _Quiet:
    def write(self, _text: str) -> int:
        return 0

    def flush(self) -> None:
        pass


def record_demonstrations(data_path: Path, dataset_id: str, kind: str, episodes: int, seed: int,
                          env_kwargs: dict[str, Any] | None = None,
                          overwrite: bool = False) -> str:
    """Record ``episodes`` demonstrations (``kind``: ``"guarded_move"``, ``"accommodate"`` or
    ``"mating"``) with the operator's white noise; an existing dataset is reused."""
    from sfm_envs.recording import dataset_location, record
    from sfm_toolkit.skills import mating_device

    if not overwrite and (dataset_location(dataset_id, data_path) / "data").is_dir():
        return dataset_id
    task = "accommodate" if kind == "mating" else kind
    device: Any = mating_device(seed=seed) if kind == "mating" else "scripted"
    record(PUMA, dataset_id, task=task, device=device, episodes=episodes, seed=seed,
           data_path=data_path, overwrite=True, stochastic=True, progress=False,
           env_kwargs=dict(env_kwargs or {}), stream=_Quiet())
    return dataset_id


@dataclass
class SensorCalibration:
    """A sensor's shape-from-motion calibration and what it cost."""

    sensor_seed: int
    calibration: Any  # calibration.Calibration
    wave_seconds: float
    force_rmse: float  # N, against the true wrench on the waves (evaluation only)
    torque_rmse: float  # N·m


def calibrate_sensor(sensor_seed: int, data_path: Path, sweep_time: float = 180.0,
                     seed: int = 0) -> SensorCalibration:
    """Shape from motion of one wrist sensor as ``demos/calibrate_wrist.py`` does it: three
    recorded waves of a 1 kg proof mass (moment arms :data:`ARMS`), oriented and scaled by three
    static holds per arm whose loads come from the robot's kinematics with realistic errors."""
    from calibration import ShapeFromMotionCalibrator
    from demos.calibrate_wrist import (
        Config,
        known_load_poses,
        record_holds,
        record_wave,
        reference_forces,
        tool_side,
    )

    cfg = Config(sensor_seed=sensor_seed, seed=seed, sweep_time=sweep_time)
    rng = np.random.default_rng(seed)
    offsets = np.radians(cfg.errors.joint_offset_deg) * rng.standard_normal(6)
    waves, known, arms_com = [], [], []
    for k, arm in enumerate(ARMS):
        m_tool, com = tool_side(cfg.proof_mass, arm)
        waves.append(record_wave(cfg, data_path, f"sfm/puma-s{sensor_seed}/wave-arm{k}-v0", arm,
                                 cfg.proof_mass, cfg.sweep_time, cfg.spin_speed,
                                 progress=False))
        holds = record_holds(cfg, data_path, f"sfm/puma-s{sensor_seed}/holds-arm{k}-v0", arm,
                             known_load_poses(), cfg.proof_mass)
        known.append((holds.Z, reference_forces(holds.q, m_tool, offsets, cfg.errors, rng)))
        arms_com.append(com)
    sfm = ShapeFromMotionCalibrator(bias=True).fit_trials(
        [w.Z for w in waves], moment_arms=arms_com, known_loads=known)
    Z = np.vstack([w.Z for w in waves])
    W = np.vstack([w.W for w in waves])
    err = sfm.predict(Z) - W
    return SensorCalibration(sensor_seed, sfm.calibration_, sum(w.seconds for w in waves),
                             float(np.sqrt(np.mean(err[:, :3] ** 2))),
                             float(np.sqrt(np.mean(err[:, 3:] ** 2))))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/primitives"))
    parser.add_argument("--quick", action="store_true",
                        help="fewer episodes and a 60 s calibration wave")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    data = args.out / "datasets"
    for seed in (0, 1):
        c = calibrate_sensor(seed, data, sweep_time=60.0 if args.quick else 180.0)
        print(seed, c.force_rmse, c.torque_rmse, time.perf_counter() - t0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
