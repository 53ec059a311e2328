"""Gymnasium's reset contract: ``reset(seed=s)`` gives the same episode whatever came before.

For every registered environment (PumaWrist-v0 for each of its tasks and surfaces, Wander-v0
also with a fixed arena) and its scripted operator, episode ``s`` is run, then two episodes with
other seeds, then ``s`` again on the same instance: the observations and rewards must be exactly
equal, and equal to those of episode ``s`` in a fresh instance. A fresh
operator with the same seed drives each episode, with its white noise on
(``deterministic=False``), so the actions repeat when the observations do.

Wander-v0 with a fixed ``arena_seed`` used to fail this (episodes went through PyBullet's
``restoreState``, which does not restore the movable boxes' sleeping state).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import sfm_envs
from sfm_envs.envs.puma_wrist import TASKS
from sfm_envs.operators import make_operator

PUMA = "sfm_envs/PumaWrist-v0"
WANDER = "sfm_envs/Wander-v0"

#: (id, kwargs, steps per episode): a few seconds per environment
CASES = [(env_id, {}, 400) for env_id in sfm_envs.ENV_IDS if env_id != PUMA]
CASES += [(PUMA, {"task": task}, 250) for task in TASKS]
CASES += [(PUMA, {"task": "guarded_move", "surface": "wall"}, 250)]
CASES += [(WANDER, {"arena_seed": 4}, 600)]


def _episode(env: gym.Env, seed: int, steps: int) -> tuple[list[dict[str, np.ndarray]], list]:
    operator = make_operator(env, seed=3)
    obs, _ = env.reset(seed=seed)
    observations, rewards = [obs], []
    for _ in range(steps):
        action, _ = operator.predict(obs, deterministic=False)
        obs, reward, terminated, truncated, _ = env.step(action)
        observations.append(obs)
        rewards.append(reward)
        if terminated or truncated:
            break
    return observations, rewards


def test_every_environment_is_covered():
    assert {c[0] for c in CASES} == set(sfm_envs.ENV_IDS)


@pytest.mark.parametrize(("env_id", "kwargs", "steps"), CASES,
                         ids=[f"{c[0].split('/')[1]}-{c[1]}" for c in CASES])
def test_same_seed_same_episode_after_other_episodes(env_id, kwargs, steps):
    env = gym.make(env_id, **kwargs)
    try:
        first_obs, first_rewards = _episode(env, 7, steps)
        for seed in (8, 9):
            _episode(env, seed, steps)
        again_obs, again_rewards = _episode(env, 7, steps)
    finally:
        env.close()
    fresh = gym.make(env_id, **kwargs)
    try:
        fresh_obs, fresh_rewards = _episode(fresh, 7, steps)
    finally:
        fresh.close()
    for other_obs, other_rewards in ((again_obs, again_rewards), (fresh_obs, fresh_rewards)):
        assert len(other_obs) == len(first_obs)  # the contact tasks end on success
        for t, (a, b) in enumerate(zip(first_obs, other_obs, strict=True)):
            for key in a:
                assert np.array_equal(a[key], b[key]), f"step {t}: {key} differs"
        assert other_rewards == first_rewards
