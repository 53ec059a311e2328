"""Building the environment to record, and what of it a dataset keeps (spec, settings)."""

from __future__ import annotations

import copy
import inspect
from typing import Any

import gymnasium as gym
import numpy as np

# env attributes worth keeping as ground truth when an environment has them
ENV_ATTRS = ("task", "control", "sensor_seed", "payload_mass", "payload_offset", "n_rays",
             "max_range", "fixed_arena_seed")


def _accepts(env_id: str, name: str) -> bool:
    from gymnasium.envs.registration import load_env_creator

    spec = gym.spec(env_id)
    entry = spec.entry_point
    creator = load_env_creator(entry) if isinstance(entry, str) else entry
    try:
        return name in inspect.signature(creator).parameters
    except (TypeError, ValueError):  # pragma: no cover - builtins
        return False


def make_env(
    env_id: str,
    task: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
    max_episode_steps: int | None = None,
    render_mode: str | None = None,
) -> gym.Env:
    """``gym.make`` with ``task`` passed as a kwarg when the environment takes one."""
    import sfm_envs  # noqa: F401 - registers the ids

    if env_id not in gym.registry:
        raise ValueError(f"environment {env_id!r} is not registered; sfm_envs has "
                         f"{list(sfm_envs.ENV_IDS)}.")
    kwargs = dict(env_kwargs or {})
    if task is not None and _accepts(env_id, "task"):
        if kwargs.get("task", task) != task:
            raise ValueError(f"task={task!r} contradicts env_kwargs['task']={kwargs['task']!r}.")
        kwargs["task"] = task
    if max_episode_steps is not None:
        if int(max_episode_steps) < 1:
            raise ValueError(f"max_episode_steps={max_episode_steps!r} must be >= 1.")
        kwargs["max_episode_steps"] = int(max_episode_steps)
    env = gym.make(env_id, render_mode=render_mode, **kwargs)
    own_task = getattr(env.unwrapped, "task", None)
    if task is not None and own_task is not None and own_task != task:
        env.close()
        raise ValueError(f"{env_id} runs task {own_task!r}; --task {task!r} does not apply.")
    return env


def env_attrs(env: gym.Env) -> dict[str, Any]:
    """The resolved settings of ``env`` named in :data:`ENV_ATTRS` (JSON-ready)."""
    base = env.unwrapped
    out: dict[str, Any] = {}
    for name in ENV_ATTRS:
        if hasattr(base, name):
            v = getattr(base, name)
            out[name] = np.asarray(v).tolist() if isinstance(v, np.ndarray) else v
    return out


class SpecOverride(gym.Wrapper):
    """Reports a cleaned spec (no ``render_mode``) so the dataset recovers a headless env."""

    def __init__(self, env: gym.Env, spec: Any) -> None:
        super().__init__(env)
        self._clean_spec = spec

    @property
    def spec(self) -> Any:  # noqa: D102 - gym.Wrapper API
        return self._clean_spec


def clean_spec(env: gym.Env) -> Any:
    """A copy of ``env.spec`` without ``render_mode`` (``None`` if the env has no spec)."""
    spec = copy.deepcopy(env.spec)
    if spec is None:
        return None
    spec.kwargs = {k: v for k, v in spec.kwargs.items() if k != "render_mode"}
    return spec
