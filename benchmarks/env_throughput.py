"""Environment throughput in DIRECT mode, beside the bare physics it runs.

For each task of ``sfm_envs/PumaWrist-v0`` (default control rate: 50 Hz, 10 substeps at 500 Hz):

* **env steps/s**: ``env.step`` through ``gymnasium.make`` (with its default wrappers), replaying
  actions recorded from the scripted operator (so the operator's own cost is not counted and the
  contact tasks really are in contact); resets are timed separately and excluded;
* **bare**: the ``stepSimulation`` calls alone, on the same world with the same substeps,
  replaying the joint-velocity commands the environment sent to the motors (so the bare run
  goes through the same motion and contacts), per call and per control step;
* **overhead** = env time per step / bare time per control step - 1 (target <= 25 %).

The best of ``--repeats`` interleaved runs is kept for each figure (the machine may be shared).
The process is pinned to one CPU when the OS allows it.

Usage: ``python benchmarks/env_throughput.py [--steps 3000] [--repeats 5]``
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import gymnasium as gym
import numpy as np

import sfm_envs  # noqa: F401
from sfm_envs.envs.puma_wrist import TASKS
from sfm_envs.operators import make_operator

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000, help="env steps per run")
    parser.add_argument("--repeats", type=int, default=5, help="interleaved runs; best kept")
    parser.add_argument("--cpu", type=int, default=None,
                        help="pin to this CPU (default: the lowest one allowed)")
    parser.add_argument("--substeps", type=int, default=None,
                        help="override the environment's physics substeps per step")
    args = parser.parse_args()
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

    print(f"# {ENV_ID}, DIRECT, python {platform.python_version()}, "
          f"pybullet API {pybullet.getAPIVersion()}, pinned: {pinned}")
    print(f"# {args.steps} env steps per run, best of {args.repeats} interleaved runs, "
          f"env kwargs {ENV_KWARGS or 'default'}")
    header = (f"{'task':<13} {'env steps/s':>11} {'bare ctrl-steps/s':>17} "
              f"{'bare stepSim/s':>14} {'substeps':>8} {'overhead':>9} {'resets':>6}")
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


if __name__ == "__main__":
    main()
