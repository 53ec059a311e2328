"""Wander-v0: record 5 minutes of the teacher, extract the wandering skill, replay it, plot.

1. Record the demonstration with ``sfm-record``'s API: one 5-min episode by the scripted
   teacher (``--stochastic``: its human noise), seed ``DEMO_SEED`` (a new arena; not
   an evaluation arena).
2. Extract with ``sfm-skills extract DEMO -o skills.json`` (its ``main``) and no options: the
   environment's defaults (``sfm_toolkit.wander_skills``), printed first.
3. Correct: ``sfm-record --policy skills.json --device scripted`` lets the skill drive for
   ``--correct-minutes`` in an arena of its own while the teacher takes over by its rules (it
   would escape, or a collision is imminent) and hands back once clear; every step records who
   acted. Re-extract from both: ``sfm-skills extract DEMO CORRECTIONS -o corrected.json``.
4. Replay the teacher, the skill and the corrected skill from the same start in an arena never
   seen in the demonstration or the corrections, and plot the three trajectories from above with
   the stalls and jam onsets marked (``out/wander_skills/trajectories.png``).
5. Plot PPO's learning curve against the skill's and the teacher's level, from the saved
   benchmark results (``benchmarks/results/wander_ppo.json`` and ``wander_skill.json``; run
   ``benchmarks/wander_ppo.py`` and ``benchmarks/wander_skill.py`` to make them), as
   ``out/wander_skills/ppo_curve.png``.

Usage: ``python demos/wander_skills.py [--arena 3] [--minutes 2] [--correct-minutes 2]
[--out out/wander_skills]``
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import sfm_envs  # noqa: E402, F401
from primordial import PrimitiveLibrary  # noqa: E402
from sfm_cli.skills import main as skills_main  # noqa: E402
from sfm_envs.envs.wander.arena import generate_arena  # noqa: E402
from sfm_envs.envs.wander.metrics import episode_metrics  # noqa: E402
from sfm_envs.operators import make_operator  # noqa: E402
from sfm_envs.recording import record  # noqa: E402
from sfm_envs.recording.cli import record_main  # noqa: E402
from sfm_toolkit.corrections import correction_stats  # noqa: E402
from sfm_toolkit.wander_skills import (  # noqa: E402
    DEMO_EPISODES,
    DEMO_SEED,
    DEMO_STEPS,
    ENV_ID,
    run_arena,
    steps_for_minutes,
)


def record_demo(root: Path) -> list[str]:
    ds = "sfm/wander/teacher-v0"
    with open(os.devnull, "w") as quiet:
        record(ENV_ID, ds, task="wander", device="scripted", episodes=DEMO_EPISODES,
               seed=DEMO_SEED, data_path=root, max_episode_steps=DEMO_STEPS, stochastic=True,
               overwrite=True, progress=False, stream=quiet)
    return [ds]


CORRECTION_SEED = 9500  # the corrections' arena: neither the demonstration's nor an evaluation one


def record_corrections(skills: Path, root: Path, minutes: float) -> str:
    """``sfm-record --policy skills.json --device scripted``: the skill drives, the teacher takes
    over when it would escape or a collision is imminent."""
    ds = "sfm/wander/corrections-v0"
    code = record_main([ENV_ID, "--policy", str(skills), "--device", "scripted", "--stochastic",
                        "--seed", str(CORRECTION_SEED), "--max-episode-steps",
                        str(steps_for_minutes(minutes)), "--dataset-id", ds, "--data-path",
                        str(root), "--overwrite", "--no-progress"])
    if code:
        raise SystemExit(code)
    return ds


def extract(ids: list[str], out: Path, root: Path) -> PrimitiveLibrary:
    """``sfm-skills extract IDS -o OUT`` with the environment's defaults."""
    code = skills_main(["extract", *ids, "-o", str(out), "--overwrite", "--data-path", str(root)])
    if code:
        raise SystemExit(code)
    return PrimitiveLibrary.load(out)


def draw_arena(ax: plt.Axes, arena_seed: int) -> None:
    arena = generate_arena(arena_seed)
    for b in list(arena.walls) + list(getattr(arena, "movables", [])):
        c, s = np.cos(b.yaw), np.sin(b.yaw)
        corners = np.array([[-b.hx, -b.hy], [b.hx, -b.hy], [b.hx, b.hy], [-b.hx, b.hy],
                            [-b.hx, -b.hy]]) @ np.array([[c, s], [-s, c]]) + [b.x, b.y]
        ax.fill(corners[:, 0], corners[:, 1], color="0.35")


def plot_trajectories(runs: dict[str, dict], arena: int, path: Path) -> None:
    fig, axes = plt.subplots(1, len(runs), figsize=(6 * len(runs), 5.5))
    for ax, (name, run) in zip(np.atleast_1d(axes), runs.items(), strict=True):
        draw_arena(ax, arena)
        xy, m = run["xy"], run["metrics"]
        ax.plot(xy[:, 0], xy[:, 1], lw=0.8, color="tab:blue", label="path")
        ax.plot(*xy[0], "go", label="start")
        st = run["stalled"]
        ax.plot(xy[st, 0], xy[st, 1], "r.", ms=4, label="stalled")
        if len(m.jam_xy):
            ax.plot(m.jam_xy[:, 0], m.jam_xy[:, 1], "kx", ms=9, mew=2, label="jam onset")
        ax.set_title(f"{name}: coverage {m.coverage:.2f}, {m.collisions} collisions, stuck "
                     f"{100 * m.stuck_fraction:.0f} %, {m.n_jams} jams")
        ax.set_aspect("equal")
        ax.legend(loc="lower left", fontsize=7)
    fig.suptitle(f"Wander-v0 arena {arena} (not in the demonstration), same start")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_curve(curve_path: Path, skill_path: Path, path: Path) -> bool:
    if not curve_path.exists():
        print(f"no {curve_path}: run benchmarks/wander_ppo.py for the PPO curve")
        return False
    curve = json.loads(curve_path.read_text())
    pts = curve["curve"]
    steps = np.array([p["steps"] for p in pts])
    levels = dict(curve.get("reference", {}))
    if skill_path.exists():
        ms = json.loads(skill_path.read_text())["methods"]
        for name, label in (("skill", "skill"), ("bc", "bc"), ("skill_v1", "first recipe")):
            if "on_ppo_eval_protocol" in ms.get(name, {}):
                levels[label] = ms[name]["on_ppo_eval_protocol"]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for ax, (key, label) in zip(axes, [("coverage", "coverage"),
                                       ("collisions_per_minute", "collisions / min"),
                                       ("stuck_fraction", "fraction of time stuck")],
                                strict=True):
        ax.plot(steps, [p[key] for p in pts], "o-", label="PPO")
        for (name, lvl), color in zip(levels.items(), ["k", "tab:green", "tab:olive", "tab:orange"],
                                      strict=False):
            ax.axhline(lvl[key], ls="--", color=color, label=name)
        ax.set_xlabel("environment steps")
        ax.set_ylabel(label)
        ax.legend(fontsize=8)
    fig.suptitle(f"PPO on Wander-v0 (eval: arenas {curve['eval_arenas']} x "
                 f"{curve['eval_minutes']:g} min, every {curve['eval_every']} steps; "
                 f"{pts[-1]['train_wall_s'] / 60:.0f} min training wall clock)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arena", type=int, default=3)
    parser.add_argument("--minutes", type=float, default=2.0)
    parser.add_argument("--correct-minutes", type=float, default=2.0)
    parser.add_argument("--out", type=Path, default=Path("out/wander_skills"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    root = args.out / "datasets"
    t0 = time.perf_counter()
    ids = record_demo(root)
    print(f"recorded {DEMO_EPISODES} x {DEMO_STEPS} steps "
          f"({DEMO_EPISODES * DEMO_STEPS * 0.05 / 60:g} min) in {time.perf_counter() - t0:.0f} s")
    skills = args.out / "skills.json"
    lib = extract(ids, skills, root)
    corrections = record_corrections(skills, root, args.correct_minutes)
    st = correction_stats(corrections, root)
    print(f"corrections: {args.correct_minutes:g} min watched, the teacher drove "
          f"{st.operator_steps} of {st.steps} steps in {st.takeovers} takeovers")
    corrected = extract([*ids, corrections], args.out / "corrected.json", root)
    steps = steps_for_minutes(args.minutes)
    runs = {}
    for name, make, det in [
        ("teacher", lambda env: make_operator(env, "wander", seed=args.arena), False),
        ("skill", lambda env: lib.policy(env), True),
        ("corrected skill", lambda env: corrected.policy(env), True),
    ]:
        m, extra = run_arena(make, args.arena, steps, deterministic=det, keep_trajectory=True)
        runs[name] = {"metrics": episode_metrics(extra["xy"], extra["stalled"], 0.05,
                                                 m.collisions, m.coverage), **extra}
        print(f"{name:<15} coverage {m.coverage:.3f}, collisions/min "
              f"{m.collisions_per_minute:.2f}, stalled {m.stalled_fraction:.3f}, stuck "
              f"{m.stuck_fraction:.3f}, jams {m.n_jams}")
    plot_trajectories(runs, args.arena, args.out / "trajectories.png")
    print(f"wrote {args.out / 'trajectories.png'}")
    if plot_curve(Path("benchmarks/results/wander_ppo.json"),
                  Path("benchmarks/results/wander_skill.json"), args.out / "ppo_curve.png"):
        print(f"wrote {args.out / 'ppo_curve.png'}")
    print(f"done in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
