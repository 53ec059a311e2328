"""PUMA primitives: the true raw-count controller, extraction and recognition on recorded
PumaWrist-v0 demonstrations (real PyBullet DIRECT, real Minari datasets on disk)."""

from __future__ import annotations

import io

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


# -- on recorded datasets --------------------------------------------------------------------


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Guarded moves (12 + 4 held out) and matings (8 + 3 held out), with the operator's noise."""
    from sfm_envs.recording import record
    from sfm_toolkit.skills import mating_device

    root = tmp_path_factory.mktemp("puma_skills")
    common = {"data_path": root, "progress": False, "stochastic": True, "stream": io.StringIO()}
    record(PUMA, "sfm/p-guarded/train-v0", task="guarded_move", episodes=12, seed=0, **common)
    record(PUMA, "sfm/p-guarded/test-v0", task="guarded_move", episodes=4, seed=500, **common)
    record(PUMA, "sfm/p-mating/train-v0", task="accommodate", device=mating_device(seed=0),
           episodes=8, seed=0, **common)
    record(PUMA, "sfm/p-mating/test-v0", task="accommodate", device=mating_device(seed=9),
           episodes=3, seed=500, **common)
    return root


@pytest.fixture(scope="module")
def guarded_library(recorded):
    from sfm_toolkit.skills import extract

    return extract("sfm/p-guarded/train-v0", use_labels=True, data_path=recorded)


def test_extracted_guarded_move_matches_the_true_controller(recorded, guarded_library):
    from sfm_toolkit.skills import load_demonstrations

    result = guarded_library
    assert result.delay == 4  # estimated from the data: the operator's 80 ms
    assert min(result.delay_table, key=result.delay_table.get) == 4
    assert result.delay_table[4] < 0.9 * min(v for d, v in result.delay_table.items() if d != 4)
    prim = result.library[0]
    env = gym.make(PUMA, task="guarded_move")
    tc = true_controller(env)
    env.close()
    test = load_demonstrations("sfm/p-guarded/test-v0", data_path=recorded)
    S = [sq.sensors[np.maximum(np.arange(len(sq.sensors)) - 4, 0)] for sq in test]
    Sc = np.concatenate([s - s.mean(0) for s in S])
    k_err = np.linalg.norm(Sc @ (prim.K_ - tc.K).T) / np.linalg.norm(Sc @ tc.K.T)
    assert k_err < 0.12  # benchmark: 6.4 % from 12 demonstrations (34 s)
    a_hat = np.concatenate([prim.predict(sq.sensors)[0] for sq in test])
    a_true = np.concatenate([tc.actions(sq.sensors) for sq in test])
    assert np.linalg.norm(a_hat - a_true) / np.linalg.norm(a_true) < 0.08  # benchmark 4.4 %


def test_recognize_a_recorded_dataset(recorded):
    from sfm_toolkit.skills import extract, recognize

    lib = extract("sfm/p-mating/train-v0", use_labels=True, data_path=recorded).library
    assert lib.metadata["primitive_labels"] == ["guarded_move", "accommodate"]
    rec = recognize("sfm/p-mating/test-v0", lib, data_path=recorded)
    assert len(rec.segmentations) == 3
    assert all(len(p) == len(t) for p, t in zip(rec.predicted, rec.truth, strict=True))
    assert rec.agreement > 0.5
    # once in contact and rotating, the accommodation is told from the guarded move
    t, p = np.concatenate(rec.truth), np.concatenate(rec.predicted)
    assert np.mean(p[t == "accommodate"] == "guarded_move") < 0.2


def test_retared_guarded_move_works_against_the_wall(guarded_library):
    from sfm_toolkit.skills import TaredPolicy, run_policy

    lib = guarded_library.library
    env = gym.make(PUMA, task="guarded_move", surface="wall")
    try:
        plain = run_policy(env, lib.policy(env), [1000, 1001])
        tared = run_policy(env, TaredPolicy(lib, env), [1000, 1001])
    finally:
        env.close()
    assert all(e.success for e in tared.episodes)
    f_plain = np.mean([e.final_force for e in plain.episodes])
    f_tared = np.mean([e.final_force for e in tared.episodes])
    # the table's gravity tare (the 0.1 kg adapter along the tool axis) biases the plain one
    assert abs(f_tared - 10.0) < 0.5 < abs(f_plain - 10.0)


def test_sensor_change_through_true_calibrations(guarded_library):
    from sfm_toolkit.skills import carry_to_sensor, run_policy

    class TrueCalibration:
        def __init__(self, env):
            s = env.unwrapped.sensor
            self.matrix_, self.bias_, self.metadata = s.true_calibration_matrix, s.true_bias, {}

    lib = guarded_library.library
    env_a = gym.make(PUMA, task="guarded_move", sensor_seed=0)
    env_b = gym.make(PUMA, task="guarded_move", sensor_seed=1)
    try:
        lib_b = carry_to_sensor(lib, TrueCalibration(env_a), TrueCalibration(env_b))
        # the carried controller is the learned load-space controller read through B
        tc_a, tc_b = true_controller(env_a), true_controller(env_b)
        err_a = np.linalg.norm(lib[0].K_ - tc_a.K) / np.linalg.norm(tc_a.K)
        err_b = np.linalg.norm(lib_b[0].K_ - tc_b.K) / np.linalg.norm(tc_b.K)
        assert err_b < 1.5 * err_a + 1e-9
        assert np.linalg.norm(lib[0].K_ - tc_b.K) / np.linalg.norm(tc_b.K) > 0.5
        carried = run_policy(env_b, lib_b.policy(env_b), [1000, 1001])
        plain = run_policy(env_b, lib.policy(env_b), [1000, 1001])
    finally:
        env_a.close()
        env_b.close()
    assert all(e.success for e in carried.episodes)
    assert not any(e.success for e in plain.episodes)


@pytest.mark.parametrize("n_demos", [4, 6])
def test_unsupervised_fit_on_few_guarded_moves_keeps_the_contact_steps(recorded, n_demos):
    # few demonstrations: the contact steps are the only ones exciting the force directions; they
    # used to be dropped as outliers (6 demos: 70 of 859 steps, rank 1, K err 48 %, 0/5 replays)
    from primordial import SkillExtractor
    from sfm_toolkit.skills import library_from_labels, load_demonstrations

    seqs = load_demonstrations("sfm/p-guarded/train-v0", data_path=recorded)[:n_demos]
    ext = SkillExtractor(lags=[4]).fit(seqs)
    sup = library_from_labels(seqs, [4])
    assert sup[0].name == "guarded_move" and sup.metadata["primitive_labels"] == ["guarded_move"]
    lib = ext.library_
    assert len(lib) == 1 and ext.diagnostics_["segmentation"]["outliers"] == 0
    assert lib[0].n_samples_ == sup[0].n_samples_ == sum(len(sq.actions) for sq in seqs)
    assert lib[0].rank_ == sup[0].rank_ == 6
    np.testing.assert_allclose(lib[0].K_, sup[0].K_, rtol=1e-9, atol=1e-12)
