"""FingerPress-v0's first skill: a pressing primitive extracted with no options from recorded
``press`` demonstrations (real PyBullet DIRECT, a real Minari dataset), replayed."""

from __future__ import annotations

import io

import gymnasium as gym
import numpy as np
import pytest

import sfm_envs  # noqa: F401 - registers the environments
from primordial import PrimitiveLibrary
from sfm_cli.skills import main
from sfm_envs.operators import make_operator
from sfm_envs.recording import record
from sfm_toolkit.finger_skills import ENV_ID, FINGER_DEFAULTS, PRESS_STEPS, run_policy


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("finger_data")
    record(ENV_ID, "test/finger-press-v0", task="press", episodes=2, seed=0, data_path=root,
           max_episode_steps=8 * PRESS_STEPS, stochastic=True, progress=False,
           stream=io.StringIO())
    return root


def test_no_option_press_reaches_contact_within_the_operators_forces(dataset, tmp_path,
                                                                      capsys):
    path = tmp_path / "press.json"
    assert main(["extract", "test/finger-press-v0", "-o", str(path), "--data-path",
                 str(dataset)]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].startswith(
        "defaults for sfm_envs/FingerPress-v0 (from sfm_toolkit.finger_skills): "
        + " ".join(FINGER_DEFAULTS.cli_args()))
    lib = PrimitiveLibrary.load(path)
    assert lib.metadata["primitive_labels"] == ["press"] and lib.obs_keys == ("gauges_a",)
    env = gym.make(ENV_ID)
    try:
        skill = run_policy(env, lib.policy(env), [1000, 1001], steps=2 * PRESS_STEPS)
        op = run_policy(env, make_operator(env, "press", seed=1000), [1000],
                        deterministic=False, steps=8 * PRESS_STEPS)
    finally:
        env.close()
    # it approaches and touches within 0.5 s, then stays pressed
    assert all(c is not None and c < 50 for c in skill.first_contact), skill.first_contact
    assert np.all(skill.per_seed("contact") > 0.8)
    # its force lies within the operator's presses: above the smallest peak, below the mean peak
    op_peaks = np.array([w.peak for w in op.windows[0]])
    force = skill.per_seed("mean")
    assert np.all(force > op_peaks.min()) and np.all(force < op_peaks.mean()), (force, op_peaks)
    # a steady press, not a chatter: within 10 % over each second window
    assert all(w.peak < 1.1 * w.mean for ws in skill.windows for w in ws[1:])


def test_replay_cli_scores_presses(dataset, tmp_path, capsys):
    path = tmp_path / "p.json"
    assert main(["extract", "test/finger-press-v0", "-o", str(path), "--data-path",
                 str(dataset)]) == 0
    capsys.readouterr()
    assert main(["replay", ENV_ID, str(path), "--episodes", "1"]) == 0
    out = capsys.readouterr().out
    assert "1/1 seeds reached contact" in out and "press 100 %" in out
