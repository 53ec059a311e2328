"""PUMA primitives: the true raw-count controller, extraction and recognition on recorded
PumaWrist-v0 demonstrations (real PyBullet DIRECT, real Minari datasets on disk)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import sfm_envs  # noqa: F401 - registers the environments
from sfm_envs.operators import make_operator
from sfm_toolkit.skills import MatingOperator, true_controller

PUMA = "sfm_envs/PumaWrist-v0"


def run_episode(env, operator, seed):
    obs, _ = env.reset(seed=seed)
    operator.reset()
    Z, A, labels = [], [], []
    while True:
        action, _ = operator.predict(obs)
        Z.append(obs["gauges"].astype(float))
        A.append(action.astype(float))
        labels.append(operator.label)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return np.array(Z), np.array(A), labels, info


@pytest.mark.parametrize("task", ["guarded_move", "accommodate"])
def test_true_controller_reproduces_the_operator(task):
    env = gym.make(PUMA, task=task, surface="wall" if task == "accommodate" else "table")
    try:
        op = make_operator(env, seed=1, wander_std=0.0)  # deterministic: no white noise either
        Z, A, _, info = run_episode(env, op, seed=4)
        assert info["is_success"]
        tc = true_controller(env)
        assert tc.delay_steps == op.delay_steps == 4
        assert np.linalg.matrix_rank(tc.K, tol=1e-9) == (3 if task == "guarded_move" else 6)
        # float32 actions: round-off only
        np.testing.assert_allclose(tc.actions(Z), A, rtol=0, atol=1e-7 * np.abs(A).max() + 1e-8)
        # the delay matters: acting on the current reading is clearly wrong in contact
        undelayed = Z @ tc.K.T + tc.bias(Z[0])
        assert np.abs(undelayed - A).max() > 100 * np.abs(tc.actions(Z) - A).max()
    finally:
        env.close()


def test_mating_operator_switches_label_at_contact():
    env = gym.make(PUMA, task="accommodate")
    try:
        op = MatingOperator(env, seed=2, wander_std=0.0)
        Z, A, labels, info = run_episode(env, op, seed=6)
        assert info["is_success"]
        k = labels.index("accommodate")
        assert set(labels[:k]) == {"guarded_move"} and set(labels[k:]) == {"accommodate"}
        assert 10 < k < len(labels) - 10
        guarded, accommodate = true_controller(env, "guarded_move"), true_controller(env)
        expected = np.r_[guarded.actions(Z)[:k], accommodate.actions(Z)[k:]]
        np.testing.assert_allclose(expected, A, rtol=0, atol=1e-7)
    finally:
        env.close()


def test_true_controller_refuses_joint_velocity_control():
    env = gym.make(PUMA, task="guarded_move", control="joint_velocity")
    try:
        with pytest.raises(ValueError, match="control='twist'"):
            true_controller(env)
    finally:
        env.close()
