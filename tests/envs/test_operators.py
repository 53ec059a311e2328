"""The scripted operators: they do their task, are damping controllers, and are human-like.

Measured with the defaults (see the report of issue 3): the calibrate sweep leaves every
direction of the sphere within ~16 degrees of a visited gravity direction, and the inertial
force (true wrench minus the static one) stays below 1 % of the proof mass's weight.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import sfm_envs  # noqa: F401
from sfm_envs.envs.puma_wrist import (
    CONTACT_HORIZON,
    FORCE_LIMIT,
    FORCE_TARGET,
    FORCE_TOLERANCE,
)
from sfm_envs.operators import (
    ACCOMMODATE_KD,
    GUARDED_MOVE_KD,
    CalibrateOperator,
    DampingOperator,
    make_operator,
)
from sfm_envs.robots.puma import TCP_OFFSET

ENV_ID = "sfm_envs/PumaWrist-v0"


def run(env, op, seed, deterministic=False, max_steps=CONTACT_HORIZON):
    obs, info = env.reset(seed=seed)
    op.reset()
    infos, actions, observations = [info], [], [obs]
    for _ in range(max_steps):
        a, _ = op.predict(obs, deterministic=deterministic)
        obs, _, terminated, truncated, info = env.step(a)
        actions.append(a)
        observations.append(obs)
        infos.append(info)
        if terminated or truncated:
            break
    return infos, np.array(actions), observations, terminated


@pytest.mark.parametrize("task", ["guarded_move", "accommodate"])
@pytest.mark.parametrize("control", ["twist", "joint_velocity"])
def test_damping_operator_succeeds_without_exceeding_the_limit(task, control):
    env = gym.make(ENV_ID, task=task, control=control)
    try:
        op = make_operator(env, task, seed=1)
        for seed in (0, 1, 2):
            infos, _, _, terminated = run(env, op, seed)
            forces = [i["contact_force"] for i in infos]
            assert terminated and infos[-1]["is_success"], (seed, forces[-5:])
            assert max(forces) < FORCE_LIMIT
            assert abs(forces[-1] - FORCE_TARGET) <= FORCE_TOLERANCE
            if task == "accommodate":
                assert infos[0]["tilt_error"] > np.deg2rad(2.5)
                assert infos[-1]["tilt_error"] < np.deg2rad(1.0)
    finally:
        env.close()


@pytest.mark.parametrize("task", ["guarded_move", "accommodate"])
def test_damping_operator_is_linear_in_the_raw_counts_with_the_documented_gain(task):
    """a_k = S^-1 K_d (T C (z_{k-d} - z_0) - w_ref): an exact linear map of delayed counts."""
    env = gym.make(ENV_ID, task=task)
    try:
        op = make_operator(env, task, seed=0, wander_std=0.0)
        assert isinstance(op, DampingOperator)
        np.testing.assert_array_equal(op.K_d, GUARDED_MOVE_KD if task == "guarded_move"
                                      else ACCOMMODATE_KD)
        _, actions, observations, _ = run(env, op, seed=3, deterministic=True)
        d = op.delay_steps
        z = np.array([o["gauges"] for o in observations], dtype=float)
        # the action at step k saw the counts of step max(k - d, 0)
        seen = z[np.maximum(np.arange(len(actions)) - d, 0)]
        design = np.hstack([seen, np.ones((len(seen), 1))])
        coef, *_ = np.linalg.lstsq(design, actions.astype(float), rcond=None)
        resid = actions - design @ coef
        assert np.abs(resid).max() < 1e-5
        # derived from the documented physics, not the operator's own matrices: the true
        # calibration gives [f; τ] at the sensor, the TCP sees τ - p × f (p = TCP_OFFSET), the
        # operator's damping K_d maps that to a twist, the env scales actions by its speed limits
        u = env.unwrapped
        W = u.sensor.true_calibration_matrix  # (6, 8): counts -> sensor wrench
        f, tau = W[:3], W[3:]
        wrench_tcp = np.r_[f, tau - np.cross(TCP_OFFSET, f.T).T]
        speed = np.array([u.max_linear_speed] * 3 + [u.max_angular_speed] * 3)
        expected = (op.K_d @ wrench_tcp / speed[:, None]).T
        np.testing.assert_allclose(coef[:-1], expected, atol=1e-6)
        # the same fit shifted by one step is clearly worse: the delay is real
        seen_wrong = z[np.maximum(np.arange(len(actions)) - d + 1, 0)]
        design_w = np.hstack([seen_wrong, np.ones((len(seen), 1))])
        coef_w, *_ = np.linalg.lstsq(design_w, actions.astype(float), rcond=None)
        assert np.abs(actions - design_w @ coef_w).max() > 100 * np.abs(resid).max()
    finally:
        env.close()


def test_reaction_delay_and_noise():
    env = gym.make(ENV_ID, task="guarded_move")
    try:
        obs, _ = env.reset(seed=0)
        op = make_operator(env, seed=0, delay_steps=3, wander_std=0.0, noise_std=0.0)
        base = op.predict(obs)[0]
        pushed = {k: v.copy() for k, v in obs.items()}
        cal = env.unwrapped.sensor.true_calibration_matrix
        pushed["gauges"] = obs["gauges"] + np.linalg.pinv(cal) @ [0, 0, -5.0, 0, 0, 0]
        outs = [op.predict(pushed)[0] for _ in range(5)]
        for a in outs[:2]:
            np.testing.assert_allclose(a, base, atol=1e-7)  # not yet seen
        assert abs(outs[3][2] - base[2]) > 1e-3  # seen after delay_steps = 3 steps
        noisy = make_operator(env, seed=0)
        a1 = noisy.predict(obs, deterministic=False)[0]
        noisy.reset()
        a2 = noisy.predict(obs, deterministic=True)[0]
        assert not np.allclose(a1, a2)
        assert np.all(np.abs(a1) <= 1.0) and a1.dtype == np.float32
    finally:
        env.close()


def test_sb3_evaluate_policy_scores_the_operator():
    env = Monitor(gym.make(ENV_ID, task="guarded_move"))
    try:
        op = make_operator(env, seed=0)
        rewards, lengths = evaluate_policy(op, env, n_eval_episodes=2,
                                           return_episode_rewards=True)
        assert len(rewards) == 2
        assert all(n < CONTACT_HORIZON for n in lengths)  # ended by success
        assert all(np.isfinite(rewards))
    finally:
        env.close()


def test_make_operator_rejects_unknown_tasks():
    env = gym.make(ENV_ID, task="calibrate")
    try:
        with pytest.raises(ValueError, match="task="):
            make_operator(env, "juggle")
        assert isinstance(make_operator(env), CalibrateOperator)
    finally:
        env.close()


def _fibonacci_sphere(n):
    i = np.arange(n) + 0.5
    polar = np.arccos(1 - 2 * i / n)
    azimuth = np.pi * (1 + 5**0.5) * i
    return np.stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar),
                     np.cos(polar)], axis=1)


@pytest.mark.slow
@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.1), (0.06, 0.0, 0.08)])
def test_calibrate_sweep_covers_the_sphere_with_small_inertial_forces(offset):
    env = gym.make(ENV_ID, task="calibrate", payload_offset=offset)
    try:
        op = make_operator(env, seed=0)
        u = env.unwrapped
        obs, _ = env.reset(seed=0)
        directions, inertial = [], []
        for _ in range(int(op.sweep_time / u.sim.control_dt)):
            a, _ = op.predict(obs, deterministic=False)
            obs, _, terminated, truncated, info = env.step(a)
            assert not (terminated or truncated)
            g = u.gravity_in_sensor()
            directions.append(g / np.linalg.norm(g))
            inertial.append(info["wrench"] - u.static_wrench())
        directions, inertial = np.array(directions), np.array(inertial)
        gaps = np.degrees(np.arccos(np.clip(_fibonacci_sphere(2000) @ directions.T, -1, 1)
                                    ).min(axis=1))
        assert gaps.max() < 20.0, gaps.max()
        weight = u.robot.distal_mass * 9.81
        force = np.linalg.norm(inertial[:, :3], axis=1)
        assert force.max() < 0.01 * weight
        assert np.sqrt(np.mean(force**2)) < 0.005 * weight
    finally:
        env.close()


# -- the shared plumbing (sfm_envs.operators.base), the same for every environment's operator ---
_ALL = [("sfm_envs/PumaWrist-v0", {"task": "calibrate"}, "calibrate", 6),
        ("sfm_envs/PumaWrist-v0", {"task": "accommodate"}, "accommodate", 6),
        ("sfm_envs/Wander-v0", {"arena_seed": 1}, "wander", 2),
        ("sfm_envs/FingerPress-v0", {}, "press", 7)]


@pytest.mark.parametrize(("env_id", "kwargs", "task", "dim"), _ALL)
def test_every_operator_shares_the_predict_plumbing(env_id, kwargs, task, dim):
    from sfm_envs.operators import Operator

    env = gym.make(env_id, **kwargs)
    try:
        op = make_operator(env, task, seed=5)
        assert isinstance(op, Operator) and op.label == task
        obs, _ = env.reset(seed=0)
        first = [op.predict(obs, deterministic=False)[0] for _ in range(30)]
        assert all(a.shape == (dim,) and a.dtype == np.float32 and np.all(np.abs(a) <= 1)
                   for a in first)
        assert op.steps == 30
        # episode_start resets; a batch of one is answered with a batch of one; state passes
        batch = {k: v[None] for k, v in obs.items()}
        a, state = op.predict(batch, state="s", episode_start=np.array([True]))
        assert a.shape == (1, dim) and state == "s" and op.steps == 1
        # the same seed repeats the episode (with noise); another seed does not
        for seed, same in ((5, True), (6, False)):
            other = make_operator(env, task, seed=seed)
            again = [other.predict(obs, deterministic=False)[0] for _ in range(30)]
            assert np.array_equal(np.array(again), np.array(first)) == same
        with pytest.raises(ValueError, match="batch of 2"):
            op.predict({k: np.stack([v, v]) for k, v in obs.items()})
    finally:
        env.close()


def test_operators_refuse_other_environments_naming_the_one_they_need():
    from sfm_envs.operators import NaiveAvoider, PressOperator, WanderTeacher

    env = gym.make("sfm_envs/Wander-v0", arena_seed=1)
    puma = gym.make(ENV_ID)
    try:
        for cls, other, needed in ((CalibrateOperator, env, "PumaWrist-v0"),
                                   (WanderTeacher, puma, "Wander-v0"),
                                   (NaiveAvoider, puma, "Wander-v0"),
                                   (PressOperator, env, "FingerPress-v0")):
            with pytest.raises(ValueError, match=needed):
                cls(other)
        with pytest.raises(ValueError, match="delay_steps"):
            WanderTeacher(env, delay_steps=-1)
    finally:
        env.close()
        puma.close()
