"""Environment throughput in DIRECT mode, beside the bare physics it runs.

For each task of ``sfm_envs/PumaWrist-v0`` (default control rate: 50 Hz, 10 substeps at 500 Hz):

* **env steps/s**: ``env.step`` through ``gymnasium.make`` (with its default wrappers), replaying
  actions recorded from the scripted operator (so the operator's own cost is not counted and the
  contact tasks really are in contact); resets are timed separately and excluded;
* **bare**: the ``stepSimulation`` calls alone, on the same world with the same substeps,
  replaying the joint-velocity commands the environment sent to the motors (so the bare run
  goes through the same motion and contacts), per call and per control step;
* **overhead** = env time per step / bare time per control step - 1 (target <= 25 %).

For ``sfm_envs/Wander-v0`` (20 Hz, 5 substeps at 100 Hz; 16 rays by default, also 32):

* **env steps/s** as above, replaying the teacher's actions in arena 0 (in contact with walls
  and objects at times, backing up and turning);
* **bare**: the ``stepSimulation`` calls alone replaying the same wheel-motor targets, and
  **bare + rays**: the same plus the same ``rayTestBatch`` per step (ray end points computed
  outside the timed region); the env's overhead is given against bare + rays (target:
  >= 3000 env steps/s with 16 rays).

The best of ``--repeats`` interleaved runs is kept for each figure (the machine may be shared).
The process is pinned to one CPU when the OS allows it.

Usage: ``python benchmarks/env_throughput.py [--steps 3000] [--repeats 5] [--env all|puma|wander]``
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import sfm_envs  # noqa: F401
from sfm_envs.envs.puma_wrist import TASKS
from sfm_envs.operators import make_operator

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks._results import Capture, add_arguments, save_result  # noqa: E402

DEPENDS_ON = ["sfm_envs"]

ENV_ID = "sfm_envs/PumaWrist-v0"


ENV_KWARGS: dict[str, object] = {}


def record_actions(task: str, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The scripted operator's actions for ``n`` steps, the joint-velocity commands the
    environment sent to the motors for them, and the steps after which it reset."""
    env = gym.make(ENV_ID, task=task, **ENV_KWARGS)
    op = make_operator(env, seed=seed)
    obs, _ = env.reset(seed=seed)
    actions = np.zeros((n, 6), dtype=np.float32)
    commands = np.zeros((n, 6))
    resets = np.zeros(n, dtype=bool)
    for k in range(n):
        a, _ = op.predict(obs, deterministic=False)
        actions[k] = a
        obs, _, terminated, truncated, _ = env.step(a)
        commands[k] = env.unwrapped.robot.last_command
        if terminated or truncated:
            resets[k] = True
            obs, _ = env.reset(seed=seed + int(resets.sum()))
            op.reset()
    env.close()
    return actions, commands, resets


def time_env(task: str, actions: np.ndarray, seed: int) -> tuple[float, int]:
    """Seconds spent in ``env.step`` for all ``actions``, and the number of resets."""
    env = gym.make(ENV_ID, task=task, **ENV_KWARGS)
    env.reset(seed=seed)
    step = env.step
    spent = 0.0
    resets = 0
    for a in actions:
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = step(a)
        spent += time.perf_counter() - t0
        if terminated or truncated:
            resets += 1
            env.reset(seed=seed + resets)
    env.close()
    return spent, resets


def time_bare(task: str, commands: np.ndarray, resets: np.ndarray, seed: int
              ) -> tuple[float, int]:
    """Seconds spent in the bare ``stepSimulation`` calls (``substeps`` per control step) of
    the same world replaying the same motor commands, so that it goes through the same motion
    and the same contacts. Only the ``stepSimulation`` calls are timed."""
    env = gym.make(ENV_ID, task=task, **ENV_KWARGS)
    env.reset(seed=seed)
    u = env.unwrapped
    step = u.sim.client.stepSimulation
    substeps = u.sim.substeps
    calls = range(substeps)
    spent = 0.0
    episodes = 0
    for qd, reset in zip(commands, resets, strict=True):
        u.robot.command_joint_velocities(qd)
        t0 = time.perf_counter()
        for _ in calls:
            step()
        spent += time.perf_counter() - t0
        if reset:  # the same seeds as the recording: the same table poses
            episodes += 1
            env.reset(seed=seed + episodes)
    env.close()
    return spent, substeps


# -- Wander-v0 --------------------------------------------------------------------------------
WANDER_ID = "sfm_envs/Wander-v0"


def wander_record(n: int, n_rays: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The teacher's actions for ``n`` steps in arena ``seed`` and the wheel-motor targets (rad/s)
    the environment sent for them."""
    env = gym.make(WANDER_ID, arena_seed=seed, n_rays=n_rays, max_episode_steps=n + 1)
    op = make_operator(env, "wander", seed=seed)
    obs, _ = env.reset(seed=seed)
    actions = np.zeros((n, 2), dtype=np.float32)
    commands = np.zeros((n, 2))
    for k in range(n):
        actions[k], _ = op.predict(obs, deterministic=False)
        obs, *_ = env.step(actions[k])
        commands[k] = env.unwrapped.robot.last_command
    env.close()
    return actions, commands


def wander_time_env(actions: np.ndarray, n_rays: int, seed: int = 0) -> float:
    """Seconds in ``env.step`` (through ``gymnasium.make``) replaying ``actions``."""
    env = gym.make(WANDER_ID, arena_seed=seed, n_rays=n_rays,
                   max_episode_steps=len(actions) + 1)
    env.reset(seed=seed)
    step = env.step
    t0 = time.perf_counter()
    for a in actions:
        step(a)
    spent = time.perf_counter() - t0
    env.close()
    return spent


def wander_time_bare(commands: np.ndarray, n_rays: int, rays: bool, seed: int = 0
                     ) -> tuple[float, int]:
    """Seconds in the bare ``stepSimulation`` calls (and, with ``rays``, the same
    ``rayTestBatch`` per step) of the same world replaying the same wheel-motor targets."""
    env = gym.make(WANDER_ID, arena_seed=seed, n_rays=n_rays)
    env.reset(seed=seed)
    u = env.unwrapped
    robot, c = u.robot, u.sim.client
    step, cast = c.stepSimulation, c.rayTestBatch
    substeps = u.sim.substeps
    spent = 0.0
    for cmd in commands:
        robot.command(cmd)
        robot.read_pose()
        rot, pos = robot._rot, robot._pos
        start = (robot.ray_from_local @ rot.T + pos).tolist()
        end = (robot.ray_to_local @ rot.T + pos).tolist()
        t0 = time.perf_counter()
        for _ in range(substeps):
            step()
        if rays:
            cast(start, end)
        spent += time.perf_counter() - t0
    env.close()
    return spent, substeps


def wander_section(steps: int, repeats: int) -> None:
    """Print the Wander-v0 rows (see the module docstring)."""
    print(f"# {WANDER_ID}: {steps} env steps per run, best of {repeats} interleaved runs")
    print(f"{'rays':<5} {'env steps/s':>11} {'bare ctrl-steps/s':>17} "
          f"{'bare+rays ctrl-steps/s':>22} {'substeps':>8} {'overhead vs bare+rays':>21}")
    rate16 = 0.0
    for n_rays in (16, 32):
        actions, commands = wander_record(steps, n_rays)
        t_env, t_bare, t_rays = [], [], []
        substeps = 0
        for _ in range(repeats):
            t_env.append(wander_time_env(actions, n_rays))
            t_b, substeps = wander_time_bare(commands, n_rays, rays=False)
            t_bare.append(t_b)
            t_rays.append(wander_time_bare(commands, n_rays, rays=True)[0])
        env_rate = steps / min(t_env)
        if n_rays == 16:
            rate16 = env_rate
        print(f"{n_rays:<5d} {env_rate:>11.0f} {steps / min(t_bare):>17.0f} "
              f"{steps / min(t_rays):>22.0f} {substeps:>8d} "
              f"{100 * (min(t_env) / min(t_rays) - 1):>20.1f}%")
    print(f"# target: >= 3000 env steps/s with 16 rays (measured {rate16:.0f})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000, help="env steps per run")
    parser.add_argument("--repeats", type=int, default=5, help="interleaved runs; best kept")
    parser.add_argument("--cpu", type=int, default=None,
                        help="pin to this CPU (default: the lowest one allowed)")
    parser.add_argument("--substeps", type=int, default=None,
                        help="override the environment's physics substeps per step")
    parser.add_argument("--env", choices=("all", "puma", "wander"), default="all",
                        help="which environments to time")
    add_arguments(parser)
    args = parser.parse_args()
    if args.smoke:
        args.steps, args.repeats = 50, 1
    cap = Capture.start()
    try:
        _run(args)
    finally:
        text = cap.stop()
    save_result("env_throughput", {"arguments": vars(args), "stdout": text}, DEPENDS_ON, args)


def _run(args: argparse.Namespace) -> None:
    if args.substeps is not None:
        ENV_KWARGS["substeps"] = args.substeps
    pinned = "no"
    if hasattr(os, "sched_setaffinity"):
        try:
            cpu = min(os.sched_getaffinity(0)) if args.cpu is None else args.cpu
            os.sched_setaffinity(0, {cpu})
            pinned = f"cpu {cpu}"
        except OSError:
            pass
    import pybullet

    timed = {"all": f"{ENV_ID}, {WANDER_ID}", "puma": ENV_ID, "wander": WANDER_ID}[args.env]
    print(f"# {timed}, DIRECT, python {platform.python_version()}, "
          f"pybullet API {pybullet.getAPIVersion()}, pinned: {pinned}")
    print(f"# {args.steps} env steps per run, best of {args.repeats} interleaved runs, "
          f"env kwargs {ENV_KWARGS or 'default'}")
    header = (f"{'task':<13} {'env steps/s':>11} {'bare ctrl-steps/s':>17} "
              f"{'bare stepSim/s':>14} {'substeps':>8} {'overhead':>9} {'resets':>6}")
    if args.env == "wander":
        wander_section(args.steps, args.repeats)
        return
    print(header)
    worst_overhead, slowest = 0.0, np.inf
    for task in TASKS:
        actions, commands, reset_at = record_actions(task, args.steps, seed=0)
        env_times, bare_times, resets, substeps = [], [], 0, 0
        for _ in range(args.repeats):
            t_env, resets = time_env(task, actions, seed=0)
            t_bare, substeps = time_bare(task, commands, reset_at, seed=0)
            env_times.append(t_env)
            bare_times.append(t_bare)
        t_env, t_bare = min(env_times), min(bare_times)
        env_rate = args.steps / t_env
        bare_rate = args.steps / t_bare
        overhead = t_env / t_bare - 1.0
        worst_overhead, slowest = max(worst_overhead, overhead), min(slowest, env_rate)
        print(f"{task:<13} {env_rate:>11.0f} {bare_rate:>17.0f} {bare_rate * substeps:>14.0f} "
              f"{substeps:>8d} {100 * overhead:>8.1f}% {resets:>6d}")
    print(f"# targets: overhead <= 25 % (worst {100 * worst_overhead:.1f} %), "
          f">= 1500 env steps/s (slowest {slowest:.0f})")
    if args.env == "all":
        wander_section(args.steps, args.repeats)


if __name__ == "__main__":
    main()
