"""Gymnasium / Stable-Baselines3 conformance of every registered environment."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sfm_envs
from sfm_envs import ENV_IDS
from sfm_envs.envs.puma_wrist import TASKS

CASES = [(env_id, task) for env_id in ENV_IDS for task in TASKS]


def make(env_id, task, **kwargs):
    return gym.make(env_id, task=task, **kwargs)


def test_env_ids_are_registered_with_json_kwargs_and_time_limit():
    assert "sfm_envs/PumaWrist-v0" in ENV_IDS
    for env_id in ENV_IDS:
        spec = gym.spec(env_id)
        assert spec.max_episode_steps is not None and spec.max_episode_steps > 0
        json.dumps(spec.kwargs)


@pytest.mark.parametrize(("env_id", "task"), CASES)
def test_gymnasium_and_sb3_checkers_pass_without_warnings(env_id, task):
    env = make(env_id, task)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            gym_check_env(env.unwrapped, skip_render_check=True)
            sb3_check_env(env.unwrapped, warn=True)
        messages = [str(w.message) for w in caught]
        assert messages == [], messages
    finally:
        env.close()


@pytest.mark.parametrize("control", ["twist", "joint_velocity"])
def test_joint_velocity_control_passes_the_checkers(control):
    env = make("sfm_envs/PumaWrist-v0", "guarded_move", control=control)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            gym_check_env(env.unwrapped, skip_render_check=True)
        assert [str(w.message) for w in caught] == []
    finally:
        env.close()


@pytest.mark.parametrize(("env_id", "task"), CASES)
def test_same_seed_same_observations_for_200_steps(env_id, task):
    envs = [make(env_id, task) for _ in range(2)]
    try:
        rng = np.random.default_rng(0)
        actions = rng.uniform(-0.3, 0.3, size=(200, 6)).astype(np.float32)
        obs = [e.reset(seed=123)[0] for e in envs]
        for a in actions:
            for key in obs[0]:
                np.testing.assert_array_equal(obs[0][key], obs[1][key])
            steps = [e.step(a) for e in envs]
            obs = [s[0] for s in steps]
            assert steps[0][1] == steps[1][1] and steps[0][2] == steps[1][2]
            if steps[0][2] or steps[0][3]:
                obs = [e.reset()[0] for e in envs]
        # and a different seed differs
        o3 = envs[1].reset(seed=124)[0]
        o1 = envs[0].reset(seed=123)[0]
        assert not np.array_equal(o1["gauges"], o3["gauges"])
    finally:
        for e in envs:
            e.close()


def test_close_twice_and_use_after_close_is_clear():
    env = make("sfm_envs/PumaWrist-v0", "calibrate")
    env.reset(seed=0)
    env.close()
    env.close()
    with pytest.raises(RuntimeError, match="closed"):
        env.unwrapped.sim.step()
    with pytest.raises(RuntimeError, match="closed"):
        env.step(np.zeros(6, dtype=np.float32))


@pytest.mark.parametrize("task", TASKS)
def test_rgb_array_render(task):
    env = make("sfm_envs/PumaWrist-v0", task, render_mode="rgb_array")
    try:
        env.reset(seed=0)
        img = env.render()
        assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
        assert img.shape[:2] == (240, 320)
        assert img.std() > 5  # not a blank frame: the arm is in view
    finally:
        env.close()


@pytest.mark.parametrize(("env_id", "task"), CASES)
@pytest.mark.parametrize("kind", ["random", "extreme"])
def test_random_and_extreme_actions_never_crash_or_nan(env_id, task, kind):
    env = make(env_id, task, control="twist" if kind == "random" else "joint_velocity")
    try:
        env.action_space.seed(5)
        obs, _ = env.reset(seed=5)
        rng = np.random.default_rng(5)
        for _ in range(1000):
            if kind == "random":
                a = env.action_space.sample()
            else:
                a = rng.choice([-1.0, 1.0], size=6).astype(np.float32) * 10  # beyond the box
            obs, reward, terminated, truncated, info = env.step(a)
            assert env.observation_space.contains(obs)
            assert isinstance(reward, float) and np.isfinite(reward)
            assert isinstance(terminated, bool) and isinstance(truncated, bool)
            assert np.all(np.isfinite(info["wrench"]))
            if terminated or truncated:
                obs, _ = env.reset()
    finally:
        env.close()


def test_extreme_twist_actions_never_crash():
    env = make("sfm_envs/PumaWrist-v0", "accommodate")
    try:
        env.reset(seed=9)
        rng = np.random.default_rng(9)
        for _ in range(1000):
            a = rng.choice([-1.0, 1.0], size=6).astype(np.float32)
            obs, reward, terminated, truncated, info = env.step(a)
            assert env.observation_space.contains(obs)
            assert np.all(np.isfinite(info["wrench"]))
            if terminated or truncated:
                env.reset()
    finally:
        env.close()


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_nan_action_is_a_clear_error(bad):
    env = make("sfm_envs/PumaWrist-v0", "calibrate")
    try:
        env.reset(seed=0)
        a = np.zeros(6, dtype=np.float32)
        a[3] = bad
        with pytest.raises(ValueError, match="NaN or inf"):
            env.step(a)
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
