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
printed and ``report.json`` written. A few minutes on one core (``--quick``: fewer episodes and
starts, shorter calibration waves).
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

PUMA = "sfm_envs/PumaWrist-v0"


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
           env_kwargs=dict(env_kwargs or {}), stream=io.StringIO())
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
    """Shape from motion of one wrist sensor as ``demos/calibrate_wrist.py`` does it
    (:mod:`sfm_toolkit.wrist_protocol`): three recorded waves of a 1 kg proof mass (moment arms
    ``MOMENT_ARMS``), oriented and scaled by three static holds per arm whose loads come from the
    robot's kinematics with realistic errors."""
    from calibration import ShapeFromMotionCalibrator
    from sfm_toolkit.wrist_protocol import MOMENT_ARMS, ReferenceErrors, Session, wave_default

    errors = ReferenceErrors()
    rng = np.random.default_rng(seed)
    offsets = errors.joint_offsets(rng)
    trials = Session(data_path, sensor_seed, seed).record_trials(
        f"sfm/puma-s{sensor_seed}", MOMENT_ARMS, 1.0, sweep_time, wave_default("spin_speed"),
        progress=False)
    waves = trials.waves
    known = trials.known_loads(offsets, errors, rng)
    sfm = ShapeFromMotionCalibrator(bias=True).fit_trials(
        [w.Z for w in waves], moment_arms=trials.coms, known_loads=known)
    Z = np.vstack([w.Z for w in waves])
    W = np.vstack([w.W for w in waves])
    err = sfm.predict(Z) - W
    return SensorCalibration(sensor_seed, sfm.calibration_, sum(w.seconds for w in waves),
                             float(np.sqrt(np.mean(err[:, :3] ** 2))),
                             float(np.sqrt(np.mean(err[:, 3:] ** 2))))


def _plots(out: Path, lib: Any, names: list[str], test: list[Any], rec: Any,
           gate: list[np.ndarray]) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for k, p in enumerate(lib):
        sv = p.singular_values_
        ax.semilogy(np.arange(1, len(sv) + 1), sv / sv[0], "o-",
                    label=f"{names[k]} (rank {p.rank_})")
    ax.axvline(lib.d_s * len(lib.lags) + 0.5, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("index (scaled, centred [s_(t-d); a_t])")
    ax.set_ylabel("singular value / largest")
    ax.set_title("Singular values of each primitive's steps")
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "singular_values.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)

    n = min(3, len(test))
    fig, axes = plt.subplots(n, 1, figsize=(8, 1.6 * n + 0.8), sharex=False, squeeze=False)
    code = {name: k for k, name in enumerate(names)}
    for i in range(n):
        ax = axes[i, 0]
        t = np.arange(len(test[i].actions)) * 0.02
        truth = np.array([code.get(str(v), -1) for v in test[i].labels])
        ax.step(t, truth + 0.1, where="post", color="k", lw=2, label="operator (truth)")
        ax.step(t, rec.segmentations[i].labels - 0.1, where="post", color="tab:red",
                label="recognised (-1 = novel)")
        ax.step(t, gate[i], where="post", color="tab:blue", lw=0.8, ls="--",
                label="gate (observations only)")
        ax.set_yticks([-1] + list(range(len(names))), ["novel"] + names, fontsize=8)
        ax.set_ylabel(f"episode {i}", fontsize=8)
        if i == 0:
            ax.set_title("Recognised segmentation of held-out matings against the operator's "
                         "label", fontsize=9)
            ax.legend(fontsize=7, loc="lower right")
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    paths.append(out / "segmentation.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    return paths


def run(out: Path, quick: bool = False) -> dict[str, Any]:
    """The whole job; returns the report (also written to ``out/report.json``)."""
    import gymnasium as gym

    import sfm_envs  # noqa: F401 - registers the environments
    from calibration.model import jsonable
    from sfm_envs.operators import make_operator
    from sfm_toolkit.skills import (
        MatingOperator,
        TaredPolicy,
        carry_to_sensor,
        extract,
        load_demonstrations,
        recognize,
        run_policy,
        true_controller,
    )

    t_start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    data = out / "datasets"
    n_train, n_test, starts = (10, 3, range(1000, 1010)) if quick else (20, 5, range(1000, 1030))
    report: dict[str, Any] = {}

    def step(text: str) -> None:
        print(f"[{time.perf_counter() - t_start:6.1f} s] {text}", flush=True)

    step(f"recording {n_train} guarded moves and {n_train} matings (+{n_test} held out) in "
         f"{data}")
    ids = {k: record_demonstrations(data, f"sfm/demo-{k}/train-v0", k, n_train, seed=0)
           for k in ("guarded_move", "mating")}
    test_id = record_demonstrations(data, "sfm/demo-mating/test-v0", "mating", n_test, seed=500)
    guarded_test = record_demonstrations(data, "sfm/demo-guarded_move/test-v0", "guarded_move",
                                         n_test, seed=500)

    step("extracting (raw gauges, reaction delay estimated from the data)")
    guarded = extract(ids["guarded_move"], use_labels=True, data_path=data)
    mating = extract(ids["mating"], use_labels=True, data_path=data)
    unsup = extract(ids["mating"], lags=mating.delay, data_path=data)
    print(guarded.summary())
    print(mating.summary())
    print("unsupervised on the matings:\n"
          + "\n".join(unsup.summary().splitlines()[-len(unsup.library) - 1:]))
    env = gym.make(PUMA, task="guarded_move")
    tc = true_controller(env)
    held_out = load_demonstrations(guarded_test, data_path=data)
    d = guarded.delay
    S = [sq.sensors[np.maximum(np.arange(len(sq.sensors)) - d, 0)] for sq in held_out]
    Sc = np.concatenate([x - x.mean(0) for x in S])
    err = float(np.linalg.norm(Sc @ (guarded.library[0].K_ - tc.K).T)
                / np.linalg.norm(Sc @ tc.K.T))
    print(f"guarded move K_ against the true controller K = D^-1 K_d T C on the excited "
          f"directions of {len(held_out)} held-out demonstrations: {100 * err:.1f} % (delay "
          f"{d} steps, operator 4)")
    test = load_demonstrations(test_id, data_path=data)
    env.close()
    report["extraction"] = {"delay": guarded.delay, "K_error": err,
                            "ranks": [p.rank_ for p in mating.library]}

    step("recognising the held-out matings")
    rec = recognize(test_id, mating.library, data_path=data)
    print(rec.summary())
    gate = [mating.library.gate({"gauges": sq.sensors}) for sq in test]
    report["recognition"] = {"agreement": rec.agreement}

    step(f"replaying on {len(starts)} random starts")
    rows = {}
    for kind, lib in (("guarded_move", guarded.library), ("mating", mating.library)):
        e = gym.make(PUMA, task="accommodate" if kind == "mating" else kind)
        op = MatingOperator(e, seed=7) if kind == "mating" else make_operator(e, seed=7)
        for name, pol, det in (("primitives", lib.policy(e), True), ("operator", op, False)):
            s = run_policy(e, pol, starts, deterministic=det, name=f"{kind}: {name}")
            print("  " + s.describe())
            rows[f"{kind}/{name}"] = s.success_rate
        e.close()
    report["replay"] = rows

    step("transforming: the table's guarded move against the wall (re-tared)")
    e = gym.make(PUMA, task="guarded_move", surface="wall", payload_mass=0.5,
                 payload_offset=[0.0, 0.0, 0.04])
    tool = extract(record_demonstrations(data, "sfm/demo-tool/train-v0", "guarded_move",
                                         n_train, seed=0,
                                         env_kwargs={"payload_mass": 0.5,
                                                     "payload_offset": [0.0, 0.0, 0.04]}),
                   use_labels=True, data_path=data).library
    for name, pol in (("untransformed", tool.policy(e)), ("re-tared", TaredPolicy(tool, e))):
        s = run_policy(e, pol, starts, name=f"wall, 0.5 kg tool: {name}")
        print("  " + s.describe())
        rows[f"wall/{name}"] = s.success_rate
    e.close()

    step("transforming: sensor A (seed 0) -> sensor B (seed 1) through SfM calibrations")
    sweep = 60.0 if quick else 90.0
    cal = {seed: calibrate_sensor(seed, data, sweep_time=sweep) for seed in (0, 1)}
    for seed, c in cal.items():
        print(f"  sensor {seed}: {c.wave_seconds:.0f} s of waving, force RMSE "
              f"{c.force_rmse:.3f} N, torque RMSE {c.torque_rmse:.4f} N·m")
    lib_b = carry_to_sensor(guarded.library, cal[0].calibration, cal[1].calibration)
    e = gym.make(PUMA, task="guarded_move", sensor_seed=1)
    for name, lib in (("untransformed", guarded.library), ("transformed", lib_b)):
        s = run_policy(e, lib.policy(e), starts, name=f"sensor B: {name}")
        print("  " + s.describe())
        rows[f"sensor_b/{name}"] = s.success_rate
    e.close()

    paths = _plots(out, mating.library, mating.library.metadata["primitive_labels"], test, rec,
                   gate)
    report["seconds"] = time.perf_counter() - t_start
    (out / "report.json").write_text(json.dumps(jsonable(report), indent=1))
    step("plots: " + ", ".join(str(p) for p in paths) + f"; report {out / 'report.json'}")
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/primitives"))
    parser.add_argument("--quick", action="store_true",
                        help="fewer episodes and starts, 60 s calibration waves")
    args = parser.parse_args(argv)
    run(args.out, quick=args.quick)
    return 0


if __name__ == "__main__":
    sys.exit(main())
