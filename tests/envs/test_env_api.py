"""Gymnasium / Stable-Baselines3 conformance of every registered environment."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pybullet
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sfm_envs
from sfm_envs import ENV_IDS
from sfm_envs.envs.puma_wrist import TASKS

PUMA = "sfm_envs/PumaWrist-v0"
# every registered id with its defaults, and PumaWrist-v0 once per task
CASES = [(env_id, {}) for env_id in ENV_IDS if env_id != PUMA] + [
    (PUMA, {"task": task}) for task in TASKS
]
CASE_IDS = [f"{env_id}-{kw.get('task', 'default')}" for env_id, kw in CASES]


def make(env_id, task=None, **kwargs):
    if task is not None:
        kwargs["task"] = task
    return gym.make(env_id, **kwargs)


def flat(obs):
    if isinstance(obs, dict):
        return np.concatenate([np.ravel(obs[k]) for k in sorted(obs)])
    return np.ravel(obs)


def test_env_ids_are_registered_with_json_kwargs_and_time_limit():
    assert "sfm_envs/PumaWrist-v0" in ENV_IDS
    for env_id in ENV_IDS:
        spec = gym.spec(env_id)
        assert spec.max_episode_steps is not None and spec.max_episode_steps > 0
        json.dumps(spec.kwargs)


@pytest.mark.parametrize(("env_id", "kwargs"), CASES, ids=CASE_IDS)
def test_gymnasium_and_sb3_checkers_pass_without_warnings(env_id, kwargs):
    env = make(env_id, **kwargs)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            gym_check_env(env.unwrapped, skip_render_check=True)
            sb3_check_env(env.unwrapped, warn=True)
        messages = [str(w.message) for w in caught]
        assert messages == [], messages
    finally:
        env.close()


@pytest.mark.parametrize("task, kwargs", [
    ("guarded_move", {"control": "twist"}),
    ("guarded_move", {"control": "joint_velocity"}),
    ("accommodate", {"surface": "wall"}),
], ids=["twist", "joint_velocity", "wall"])
def test_puma_variants_pass_the_checkers(task, kwargs):
    env = make("sfm_envs/PumaWrist-v0", task, **kwargs)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            gym_check_env(env.unwrapped, skip_render_check=True)
        assert [str(w.message) for w in caught] == []
    finally:
        env.close()


@pytest.mark.parametrize(("env_id", "kwargs"), CASES, ids=CASE_IDS)
def test_same_seed_same_observations_for_200_steps(env_id, kwargs):
    envs = [make(env_id, **kwargs) for _ in range(2)]
    try:
        space = envs[0].action_space
        space.seed(0)
        actions = [space.sample() for _ in range(200)]
        obs = [e.reset(seed=123)[0] for e in envs]
        for a in actions:
            np.testing.assert_array_equal(flat(obs[0]), flat(obs[1]))
            steps = [e.step(a) for e in envs]
            obs = [s[0] for s in steps]
            assert steps[0][1] == steps[1][1] and steps[0][2] == steps[1][2]
            if steps[0][2] or steps[0][3]:
                obs = [e.reset()[0] for e in envs]
        # and a different seed differs
        o3 = envs[1].reset(seed=124)[0]
        o1 = envs[0].reset(seed=123)[0]
        assert not np.array_equal(flat(o1), flat(o3))
    finally:
        for e in envs:
            e.close()


@pytest.mark.parametrize(("env_id", "kwargs"), CASES, ids=CASE_IDS)
def test_close_twice(env_id, kwargs):
    env = make(env_id, **kwargs)
    env.reset(seed=0)
    server = env.unwrapped.sim.client._client  # the PyBullet physics server id
    assert pybullet.isConnected(physicsClientId=server)
    env.close()
    assert env.unwrapped.sim.client is None
    assert not pybullet.isConnected(physicsClientId=server)
    env.close()  # a second close is a no-op, not an error
    assert env.unwrapped.sim.client is None


def test_puma_use_after_close_is_a_clear_error():
    env = make(PUMA, "calibrate")
    env.reset(seed=0)
    env.close()
    with pytest.raises(RuntimeError, match="closed"):
        env.unwrapped.sim.step()
    with pytest.raises(RuntimeError, match="closed"):
        env.step(np.zeros(6, dtype=np.float32))


@pytest.mark.parametrize(("env_id", "kwargs"), CASES, ids=CASE_IDS)
def test_rgb_array_render(env_id, kwargs):
    env = make(env_id, render_mode="rgb_array", **kwargs)
    try:
        env.reset(seed=0)
        img = env.render()
        assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
        assert img.shape[0] >= 64 and img.shape[1] >= 64
        assert img.std() > 5  # not a blank frame: the scene is in view
    finally:
        env.close()


@pytest.mark.parametrize(("env_id", "kwargs"), CASES, ids=CASE_IDS)
@pytest.mark.parametrize("kind", ["random", "extreme"])
def test_random_and_extreme_actions_never_crash_or_nan(env_id, kwargs, kind):
    env = make(env_id, **kwargs)
    try:
        space = env.action_space
        space.seed(5)
        obs, _ = env.reset(seed=5)
        rng = np.random.default_rng(5)
        for _ in range(1000):
            if kind == "random":
                a = space.sample()
            else:  # bang-bang at the corners of the action box
                a = np.where(rng.random(space.shape) < 0.5, space.low, space.high)
                a = a.astype(space.dtype)
            obs, reward, terminated, truncated, info = env.step(a)
            assert env.observation_space.contains(obs)
            assert np.all(np.isfinite(flat(obs)))
            assert isinstance(reward, float) and np.isfinite(reward)
            assert isinstance(terminated, bool) and isinstance(truncated, bool)
            if terminated or truncated:
                obs, _ = env.reset()
    finally:
        env.close()


@pytest.mark.parametrize("task", TASKS)
def test_puma_actions_beyond_the_box_in_joint_velocity_control(task):
    env = make(PUMA, task, control="joint_velocity")
    try:
        env.reset(seed=9)
        rng = np.random.default_rng(9)
        for _ in range(1000):
            a = rng.choice([-10.0, 10.0], size=6).astype(np.float32)  # clipped to [-1, 1]
            obs, reward, terminated, truncated, info = env.step(a)
            assert env.observation_space.contains(obs)
            assert np.all(np.isfinite(info["wrench"]))
            if terminated or truncated:
                env.reset()
    finally:
        env.close()


@pytest.mark.parametrize(("env_id", "kwargs"), CASES, ids=CASE_IDS)
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_nan_action_is_a_clear_error(env_id, kwargs, bad):
    env = make(env_id, **kwargs)
    try:
        env.reset(seed=0)
        a = np.array(env.action_space.sample(), dtype=np.float64)
        a.flat[0] = bad
        with pytest.raises(ValueError, match="NaN"):
            env.step(a.astype(env.action_space.dtype))
    finally:
        env.close()


def test_puma_wrong_action_shape_is_a_clear_error():
    env = make(PUMA, "calibrate")
    try:
        env.reset(seed=0)
        with pytest.raises(ValueError, match="shape"):
            env.step(np.zeros(5, dtype=np.float32))
    finally:
        env.close()


@pytest.mark.filterwarnings("ignore:.*render_mode='ascii'.*:UserWarning")
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"task": "juggle"}, "task="), ({"control": "torque"}, "control="),
     ({"render_mode": "ascii"}, "render_mode="), ({"payload_mass": -1.0}, "payload_mass"),
     ({"payload_offset": (0.0, 0.0)}, "payload_offset"), ({"max_linear_speed": 0.0},
                                                          "max_linear_speed")],
)
def test_bad_kwargs_are_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("sfm_envs/PumaWrist-v0", **kwargs)


def test_step_before_reset_is_an_error():
    env = sfm_envs.envs.PumaWristEnv()
    try:
        with pytest.raises(RuntimeError, match="reset"):
            env.step(np.zeros(6, dtype=np.float32))
    finally:
        env.close()


def test_reset_restores_state_without_reloading_and_obs_are_copies():
    env = make("sfm_envs/PumaWrist-v0", "guarded_move")
    try:
        c = env.unwrapped.sim.client
        n_bodies = c.getNumBodies()
        o1, _ = env.reset(seed=4)
        for _ in range(30):
            env.step(env.action_space.sample())
        o2, _ = env.reset(seed=4)
        assert c.getNumBodies() == n_bodies
        for key in o1:
            np.testing.assert_array_equal(o1[key], o2[key])
        o2["gauges"][:] = 0
        o3, *_ = env.step(np.zeros(6, dtype=np.float32))
        assert np.abs(o3["gauges"]).max() > 0
    finally:
        env.close()


def test_payload_kwargs_change_the_reading():
    envs = [make("sfm_envs/PumaWrist-v0", "calibrate", payload_mass=m, payload_offset=r,
                 sensor_kwargs={"noise_std": 0.0})
            for m, r in [(1.0, (0, 0, 0.1)), (2.0, (0, 0, 0.1)), (1.0, (0.08, 0, 0.1))]]
    try:
        infos = [e.reset(seed=0)[1] for e in envs]
        w = [i["wrench"] for i in infos]
        assert w[1][2] == pytest.approx(w[0][2] * 2.1 / 1.1, rel=1e-3)
        assert abs(w[2][4] - w[0][4]) > 0.5  # 0.08 m arm under ~10 N: ~0.8 N m more about y
    finally:
        for e in envs:
            e.close()


def test_many_envs_in_one_process_and_a_vector_env():
    vec = gym.vector.SyncVectorEnv(
        [lambda: gym.make("sfm_envs/PumaWrist-v0", task="guarded_move") for _ in range(3)]
    )
    try:
        obs, _ = vec.reset(seed=0)
        assert obs["gauges"].shape == (3, 8)
        for _ in range(10):
            obs, r, te, tr, info = vec.step(vec.action_space.sample())
        assert np.all(np.isfinite(obs["joint_pos"]))
        # the three worlds are distinct physics clients
        ids = {e.unwrapped.sim.client._client for e in vec.envs}
        assert len(ids) == 3
    finally:
        vec.close()


def test_sfm_envs_imports_neither_calibration_nor_primordial():
    code = ("import sys, sfm_envs, sfm_envs.operators, sfm_envs.envs, sfm_envs.robots;"
            "bad = [m for m in sys.modules if m.split('.')[0] in ('calibration', 'primordial')];"
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("task", TASKS)
def test_tool_pose_observation_is_the_fresh_forward_kinematics(task):
    env = make("sfm_envs/PumaWrist-v0", task)
    try:
        env.reset(seed=2)
        robot = env.unwrapped.robot
        for _ in range(20):
            obs, *_ = env.step(env.action_space.sample())
            tcp, quat, _ = robot.tcp_pose(fresh=True)
            np.testing.assert_allclose(obs["tool_pose"], np.r_[tcp, quat], atol=1e-6)
    finally:
        env.close()
