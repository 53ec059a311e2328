"""FingerPress-v0: the pressing primitive extracted with the defaults, against the operator.

Run: ``python benchmarks/finger_skill.py [--demo-seeds 0,100,200] [--episodes 4]
[--replay-seeds 5] [--windows 4] [--smoke] [--results-dir DIR]``.

Per demonstration seed: ``--episodes`` scripted ``press`` episodes of 8 presses (1200 steps,
12 s; ``sfm_envs.recording.record`` with ``--stochastic``, as ``sfm-record`` does), the library
``sfm_toolkit.skills.extract(dataset)`` with no options (the FingerPress defaults of
``sfm_toolkit.finger_skills``), replayed from ``--replay-seeds`` starts (seeds 1000, 1001, ...;
never demonstrated) for ``--windows`` press windows of 150 steps; the scripted operator (its own
seed = the start seed, with its white noise) from the same starts for as long. Per window the
peak normal contact force and the mean over the steps in contact
(``sfm_toolkit.finger_skills.press_stats``). Printed: per demonstration, then mean ± std over
the demonstrations of the per-demonstration means. Saved with
``benchmarks._results.save_result`` to ``benchmarks/results/finger_skill.json`` (``--results-dir``;
``--out FILE`` for another file): the figures under ``data``, the commit, machine, command line
and hashes of the code measured (``DEPENDS_ON``) under ``provenance``. ``--smoke``: one
demonstration of one 2-press episode, one start, one window (seconds; saved only with
``--results-dir``).
"""

from __future__ import annotations

import argparse
import io
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import sfm_envs  # noqa: E402, F401
from benchmarks._results import Capture, add_arguments, save_result  # noqa: E402
from sfm_envs.operators import make_operator  # noqa: E402
from sfm_envs.recording import record  # noqa: E402
from sfm_toolkit.finger_skills import ENV_ID, PRESS_STEPS, run_policy  # noqa: E402
from sfm_toolkit.skills import extract  # noqa: E402

# the code the figures measure (the benchmark itself is added by save_result)
DEPENDS_ON = ["sfm_envs/envs/finger_press.py", "sfm_envs/robots/finger.py", "sfm_envs/sensors.py",
              "sfm_envs/sim.py", "sfm_envs/operators", "sfm_envs/recording", "primordial",
              "sfm_toolkit/skills.py", "sfm_toolkit/finger_skills.py"]
EPISODE_STEPS = 8 * PRESS_STEPS
SMOKE_EPISODE_STEPS = 2 * PRESS_STEPS


def stats(summary: Any) -> dict[str, Any]:
    """Per-seed means of the window figures and the first contact step."""
    return {"peak_N": summary.per_seed("peak").tolist(),
            "mean_in_contact_N": summary.per_seed("mean").tolist(),
            "contact_share": summary.per_seed("contact").tolist(),
            "first_contact_step": summary.first_contact}


def one_demo(seed: int, args: argparse.Namespace) -> dict[str, Any]:
    ds = f"sfm/bench-finger/press-s{seed}-v0"
    record(ENV_ID, ds, task="press", episodes=args.episodes, seed=seed, data_path=args.data,
           max_episode_steps=args.episode_steps, stochastic=True, overwrite=True, progress=False,
           stream=io.StringIO())
    t0 = time.perf_counter()
    res = extract(ds, data_path=args.data)
    fit_s = time.perf_counter() - t0
    print(res.summary(), flush=True)
    seeds = range(1000, 1000 + args.replay_seeds)
    steps = args.windows * PRESS_STEPS
    env = gym.make(ENV_ID)
    try:
        skill = run_policy(env, res.library.policy(env), seeds, steps=steps, name="skill")
        ops = [run_policy(env, make_operator(env, "press", seed=s), [s], deterministic=False,
                          steps=steps, name="operator") for s in seeds]
    finally:
        env.close()
    op = ops[0]
    for o in ops[1:]:
        op.seeds += o.seeds
        op.windows += o.windows
        op.first_contact += o.first_contact
    print("  " + skill.describe(), flush=True)
    print("  " + op.describe(), flush=True)
    p = res.library[0]
    return {"dataset": ds, "demo_seconds": sum(len(sq.actions) for sq in res.sequences) * 0.01,
            "fit_wall_s": fit_s, "force_gain_per_count": np.asarray(p.K_)[0].tolist(),
            "force_offset": float(np.asarray(p.b_)[0]), "skill": stats(skill),
            "operator": stats(op)}


def spread(rows: list[dict[str, Any]], who: str, key: str) -> tuple[float, float]:
    """Mean ± std over demonstrations of each demonstration's mean over replay seeds."""
    v = np.array([np.nanmean(np.array(r[who][key], dtype=float)) for r in rows])
    return float(np.nanmean(v)), float(np.nanstd(v))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demo-seeds", default="0,100,200")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--replay-seeds", type=int, default=5)
    parser.add_argument("--windows", type=int, default=4)
    parser.add_argument("--data", type=Path, default=None,
                        help="where the demonstrations go (default out/bench_finger; a "
                             "temporary folder with --smoke)")
    parser.add_argument("--out", type=Path, default=None,
                        help="the result file (default RESULTS_DIR/finger_skill.json)")
    add_arguments(parser)
    args = parser.parse_args(argv)
    args.episode_steps = EPISODE_STEPS
    if args.smoke:
        args.demo_seeds, args.episodes, args.replay_seeds, args.windows = "0", 1, 1, 1
        args.episode_steps = SMOKE_EPISODE_STEPS
    if args.data is None:
        args.data = (Path(tempfile.mkdtemp(prefix="finger_skill")) if args.smoke
                     else Path("out/bench_finger"))
    cap = Capture.start()
    load0 = os.getloadavg()[0]
    t0 = time.time()
    rows = {}
    for s in (int(v) for v in args.demo_seeds.split(",")):
        print(f"# demonstration seed {s}: {args.episodes} x {args.episode_steps} steps",
              flush=True)
        rows[str(s)] = one_demo(s, args)
    table = list(rows.values())
    summary = {f"{who}_{key}": spread(table, who, key) for who in ("skill", "operator")
               for key in ("peak_N", "mean_in_contact_N", "contact_share")}
    touched = sum(c is not None for r in table for c in r["skill"]["first_contact_step"])
    n = sum(len(r["skill"]["first_contact_step"]) for r in table)
    print(f"\n# over {len(table)} demonstrations x {args.replay_seeds} starts x {args.windows} "
          f"windows of {PRESS_STEPS} steps (mean ± std over demonstrations)")
    print(f"skill reached contact in {touched}/{n} replays")
    for key, label in (("peak_N", "peak normal force per window, N"),
                       ("mean_in_contact_N", "mean normal force in contact, N"),
                       ("contact_share", "share of steps in contact")):
        (sm, ss), (om, os_) = summary[f"skill_{key}"], summary[f"operator_{key}"]
        print(f"{label:<36} skill {sm:6.2f} ± {ss:5.2f}   operator {om:6.2f} ± {os_:5.2f}")
    # command, commit and machine are in save_result's provenance
    data = {"arguments": vars(args),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(t0)),
            "wall_s": time.time() - t0, "load_before": load0, "load_after": os.getloadavg()[0],
            "press_steps": PRESS_STEPS, "episode_steps": args.episode_steps,
            "windows": args.windows, "summary_mean_std_over_demos": summary,
            "skill_contact_replays": [touched, n], "demos": rows}
    data["stdout"] = cap.stop()
    if args.out is not None:
        save_result(args.out.stem, data, DEPENDS_ON, args, out=args.out.parent)
    else:
        save_result("finger_skill", data, DEPENDS_ON, args)


if __name__ == "__main__":
    main()
