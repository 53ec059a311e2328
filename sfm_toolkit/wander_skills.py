"""Wander-v0 skill evaluation: run any SB3-style controller in seeded arenas and score it.

A *controller factory* ``make(env) -> controller`` builds, for one environment, anything with
SB3's ``predict(obs, state=None, episode_start=None, deterministic=True) -> (action, state)``
(the scripted teacher, the naive avoider, ``PrimitiveLibrary.policy(env)``, an SB3 model).
:func:`run_arena` drives it for ``steps`` steps in arena ``k`` from ``reset(seed=k)`` (the same
start pose as ``benchmarks/wander_baselines.py``) and returns the
:class:`sfm_envs.envs.wander.metrics.EpisodeMetrics`; :func:`evaluate` pools several arenas
with :func:`sfm_envs.envs.wander.metrics.summarize`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

import sfm_envs  # noqa: F401
from sfm_envs.envs.wander.metrics import EpisodeMetrics, EpisodeRecorder, summarize

__all__ = ["ENV_ID", "run_arena", "evaluate", "steps_for_minutes"]

ENV_ID = "sfm_envs/Wander-v0"
ControllerFactory = Callable[[gym.Env], Any]


def steps_for_minutes(minutes: float, dt: float = 0.05) -> int:
    """Number of ``dt``-s steps in ``minutes`` simulated minutes."""
    return int(round(minutes * 60.0 / dt))


def run_arena(make: ControllerFactory, arena: int, steps: int, *, deterministic: bool = True,
              keep_trajectory: bool = False, env_kwargs: dict[str, Any] | None = None
              ) -> tuple[EpisodeMetrics, dict[str, Any]]:
    """One episode of ``steps`` steps in arena ``arena`` (reset seed ``arena``).

    Returns the metrics and a dict with ``wall_s`` (wall-clock seconds of the loop) and, when
    ``keep_trajectory``, ``xy (steps, 2)`` m, ``stalled (steps,)`` and ``bump (steps,)`` bool.
    The controller is reset between episodes through ``episode_start`` on the first step.
    """
    env = gym.make(ENV_ID, arena_seed=int(arena), max_episode_steps=int(steps),
                   **(env_kwargs or {}))
    try:
        ctrl = make(env)
        obs, _ = env.reset(seed=int(arena))
        rec = EpisodeRecorder(env.unwrapped.dt)
        bumps: list[bool] = []
        state = None
        start = np.ones(1, dtype=bool)
        t0 = time.perf_counter()
        for _ in range(int(steps)):
            action, state = ctrl.predict(obs, state=state, episode_start=start,
                                         deterministic=deterministic)
            start = np.zeros(1, dtype=bool)
            obs, _, terminated, truncated, info = env.step(np.asarray(action).reshape(2))
            rec.record(info)
            bumps.append(bool(info["bump"]))
            if terminated or truncated:
                break
        extra: dict[str, Any] = {"wall_s": time.perf_counter() - t0}
        if keep_trajectory:
            extra.update(xy=np.array(rec.xy), stalled=np.array(rec.stalled),
                         bump=np.array(bumps))
        return rec.metrics(), extra
    finally:
        env.close()


def evaluate(make: ControllerFactory, arenas: Sequence[int], steps: int, *,
             deterministic: bool = True) -> tuple[dict[str, float], list[EpisodeMetrics], float]:
    """:func:`run_arena` in each of ``arenas``: the :func:`summarize` dict, the episodes and the
    total wall-clock seconds."""
    episodes, wall = [], 0.0
    for k in arenas:
        m, extra = run_arena(make, k, steps, deterministic=deterministic)
        episodes.append(m)
        wall += extra["wall_s"]
    return summarize(episodes), episodes, wall
