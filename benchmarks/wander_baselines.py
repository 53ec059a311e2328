"""Teacher vs naive controller on ``sfm_envs/Wander-v0``: coverage, collisions, stalls, jams.

Over ``--arenas`` seeded arenas (arena seed k, reset seed k, k = 0..arenas-1) of ``--minutes``
simulated minutes each (default 20 x 5 min), runs

* the **teacher**, ``make_operator(env, "wander", seed=k)`` with its human imperfection on
  (``deterministic=False``: reaction delay, meander and noise), and
* the **naive** reactive avoider (``make_naive_controller``), which never backs up,

from the same start pose in each arena, and prints per-episode rows and the summary of
``sfm_envs.envs.wander.metrics`` (definitions there: a jam starts at a stall or after 3 s within
0.15 m, and ends when the robot is 0.5 m away and not stalled).

Usage: ``python benchmarks/wander_baselines.py [--arenas 20] [--minutes 5] [--quiet]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import sfm_envs  # noqa: F401
from sfm_envs.envs.wander.metrics import EpisodeMetrics, EpisodeRecorder, summarize
from sfm_envs.operators import make_naive_controller, make_operator

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks._results import Capture, add_arguments, save_result  # noqa: E402

DEPENDS_ON = ["sfm_envs/envs/wander", "sfm_envs/operators", "sfm_envs/sim.py"]

ENV_ID = "sfm_envs/Wander-v0"


def run_episode(kind: str, arena: int, steps: int
                ) -> tuple[EpisodeMetrics, float, list[tuple[str, float]]]:
    """One episode of ``steps`` steps in arena ``arena``: its metrics, wall-clock seconds, and
    for each jam the kind of the nearest wall (``"... (end)"`` when met end-on beyond the end
    of a thin wall; ``"open"`` beyond 0.5 m: a movable object or nothing static) and the jam's
    duration."""
    env = gym.make(ENV_ID, arena_seed=arena, max_episode_steps=steps)
    ctrl = make_operator(env, "wander", seed=arena) if kind == "teacher" \
        else make_naive_controller(env)
    obs, _ = env.reset(seed=arena)
    rec = EpisodeRecorder(env.unwrapped.dt)
    t0 = time.perf_counter()
    for _ in range(steps):
        action, _ = ctrl.predict(obs, deterministic=False)
        obs, _, terminated, truncated, info = env.step(action)
        rec.record(info)
        if terminated or truncated:
            break
    elapsed = time.perf_counter() - t0
    m = rec.metrics()
    places = []
    for (x, y), length in zip(m.jam_xy, m.jam_durations, strict=True):
        wall, dist, at_end = env.unwrapped.arena.nearest_wall(float(x), float(y))
        place = "open" if dist >= 0.5 else (f"{wall} (end)" if at_end else wall)
        places.append((place, float(length)))
    env.close()
    return m, elapsed, places


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arenas", type=int, default=20)
    parser.add_argument("--minutes", type=float, default=5.0)
    parser.add_argument("--quiet", action="store_true", help="summary only")
    add_arguments(parser)
    args = parser.parse_args()
    if args.smoke:
        args.arenas, args.minutes = 1, 0.1
    cap = Capture.start()
    dt = gym.make(ENV_ID).unwrapped.dt
    steps = int(round(args.minutes * 60 / dt))
    print(f"# {ENV_ID}: {args.arenas} arenas x {args.minutes:g} simulated min "
          f"({steps} steps at {1 / dt:g} Hz), teacher (deterministic=False) vs naive")
    results: dict[str, list[EpisodeMetrics]] = {"teacher": [], "naive": []}
    wall = {"teacher": 0.0, "naive": 0.0}
    places: dict[str, list[tuple[str, float]]] = {"teacher": [], "naive": []}
    if not args.quiet:
        print(f"{'arena':>5} {'ctrl':<8} {'cover':>6} {'coll/min':>8} {'stalled':>7} "
              f"{'stuck':>6} {'jams':>4} {'unesc':>5} {'esc med s':>9} {'longest s':>9}")
    for arena in range(args.arenas):
        for kind in results:
            m, elapsed, where = run_episode(kind, arena, steps)
            results[kind].append(m)
            places[kind] += where
            wall[kind] += elapsed
            if not args.quiet:
                med = float(np.median(m.escape_times)) if len(m.escape_times) else float("nan")
                print(f"{arena:>5} {kind:<8} {m.coverage:>6.3f} {m.collisions_per_minute:>8.2f} "
                      f"{m.stalled_fraction:>7.3f} {m.stuck_fraction:>6.3f} {m.n_jams:>4d} "
                      f"{m.n_unescaped:>5d} {med:>9.1f} {m.longest_stuck:>9.1f}", flush=True)
    print()
    print("summary (means over episodes; escape times pooled over all episodes)")
    sums = {k: summarize(v) for k, v in results.items()}
    rows = [("coverage (fraction of free cells)", "coverage", "{:.3f}"),
            ("collisions per minute", "collisions_per_minute", "{:.2f}"),
            ("fraction of time stalled", "stalled_fraction", "{:.3f}"),
            ("fraction of time stuck", "stuck_fraction", "{:.3f}"),
            ("jams per episode", "jams_per_episode", "{:.1f}"),
            ("jams never escaped (total)", "unescaped", "{:d}"),
            ("escapes (total)", "escapes", "{:d}"),
            ("escape time median, s", "escape_median", "{:.1f}"),
            ("escape time 90th pct, s", "escape_p90", "{:.1f}"),
            ("escape time max, s", "escape_max", "{:.1f}"),
            ("longest time stuck, mean of episodes, s", "longest_stuck_mean", "{:.1f}"),
            ("longest time stuck, all episodes, s", "longest_stuck", "{:.1f}")]
    print(f"{'metric':<42} {'teacher':>10} {'naive':>10}")
    for label, key, fmt in rows:
        print(f"{label:<42} {fmt.format(sums['teacher'][key]):>10} "
              f"{fmt.format(sums['naive'][key]):>10}")
    print()
    edges = [0, 2, 5, 10, 20, 60, 120, np.inf]
    labels = [f"{a:g}-{b:g} s" if np.isfinite(b) else f">{a:g} s" for a, b in
              zip(edges[:-1], edges[1:], strict=True)]
    print("distribution of jam durations (escaped and, censored at the end, unescaped): count")
    print(f"{'duration':<12} {'teacher':>10} {'naive':>10}")
    durations = {k: np.concatenate([m.jam_durations for m in v]) for k, v in results.items()}
    counts = {k: np.histogram(d, bins=edges)[0] for k, d in durations.items()}
    for i, label in enumerate(labels):
        print(f"{label:<12} {counts['teacher'][i]:>10d} {counts['naive'][i]:>10d}")
    print()
    print("where the jams started (feature of the nearest wall within 0.5 m; '(end)': beyond the "
          "end of a thin wall): count / total s stuck")
    kinds = sorted({k for v in places.values() for k, _ in v})
    print(f"{'place':<16} {'teacher':>16} {'naive':>16}")
    for place in kinds:
        cells = []
        for kind in ("teacher", "naive"):
            ds = [d for k, d in places[kind] if k == place]
            cells.append(f"{len(ds):d} / {sum(ds):.0f} s")
        print(f"{place:<16} {cells[0]:>16} {cells[1]:>16}")
    total_steps = steps * args.arenas
    print(f"# wall clock: teacher {wall['teacher']:.0f} s, naive {wall['naive']:.0f} s "
          f"({total_steps / wall['teacher']:.0f} and {total_steps / wall['naive']:.0f} "
          "steps/s including the controller)")
    save_result("wander_baselines", {"arguments": vars(args), "summary": sums,
                                     "stdout": cap.stop()}, DEPENDS_ON, args)


if __name__ == "__main__":
    main()
