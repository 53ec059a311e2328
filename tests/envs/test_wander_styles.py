"""Operator styles of the Wander teacher (issue 18, item 2): seeded, within their documented
ranges, off by default (the recording is bit-identical), they change the behaviour, and
``sfm-record --operator-style`` keeps the style in the dataset. Real PyBullet (DIRECT), small
sizes."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import sfm_envs  # noqa: F401
from sfm_envs.operators import WanderStyle, WanderTeacher, make_operator
from sfm_envs.operators.wander import STYLE_RANGES, TURN_PREFERENCES

ENV_ID = "sfm_envs/Wander-v0"


def drive(steps: int, seed: int, **kwargs) -> tuple[np.ndarray, np.ndarray, WanderTeacher]:
    """Actions and forward wheel speeds of the teacher, stochastic, in arena ``seed``."""
    env = gym.make(ENV_ID, max_episode_steps=steps)  # the arena of the reset seed
    try:
        op = make_operator(env, "wander", seed=seed, **kwargs)
        obs, _ = env.reset(seed=seed)
        acts, speed = [], []
        for _ in range(steps):
            a, _ = op.predict(obs, deterministic=False)
            obs, *_ = env.step(a)
            acts.append(a)
            speed.append(float(np.mean(obs["wheel_speed"])))
        return np.array(acts), np.array(speed), op
    finally:
        env.close()


def test_draw_is_seeded_and_within_the_documented_ranges():
    styles = [WanderStyle.draw(s) for s in range(40)]
    assert WanderStyle.draw(7) == WanderStyle.draw(7)
    assert len({dataclasses.astuple(s) for s in styles}) == 40
    r = STYLE_RANGES
    for s in styles:
        for key in ("cruise", "back_speed", "slow_distance", "delay_steps", "jam_time"):
            lo, hi = r[key]
            assert lo - 1e-3 <= getattr(s, key) <= hi + 1e-3, (key, s)
        assert r["back_time_low"][0] - 0.01 <= s.back_time[0] <= r["back_time_low"][1] + 0.01
        width = s.back_time[1] - s.back_time[0]
        assert r["back_time_width"][0] - 0.02 <= width <= r["back_time_width"][1] + 0.02
        assert r["turn_angle_low"][0] - 0.1 <= s.turn_angle[0] <= r["turn_angle_low"][1] + 0.1
        width = s.turn_angle[1] - s.turn_angle[0]
        assert r["turn_angle_width"][0] - 0.2 <= width <= r["turn_angle_width"][1] + 0.2
        assert s.turn_preference in TURN_PREFERENCES
        assert isinstance(s.delay_steps, int)
    assert {s.turn_preference for s in styles} == set(TURN_PREFERENCES)
    # round trip through the JSON-ready dict, and the other forms the teacher accepts
    s = styles[3]
    assert WanderStyle.coerce(s.as_dict()) == s
    assert WanderStyle.coerce(3) == s
    with pytest.raises(ValueError, match="unknown field"):
        WanderStyle.coerce({"speed": 1})
    with pytest.raises(ValueError, match="turn_preference"):
        WanderStyle(turn_preference="up")


def test_default_style_is_todays_teacher_bit_for_bit():
    plain, _, op = drive(300, 4)
    assert op.style is None
    same, _, _ = drive(300, 4, style=WanderStyle())  # today's values as a style
    np.testing.assert_array_equal(plain, same)
    other, _, _ = drive(300, 4, style=WanderStyle.draw(0))
    assert not np.array_equal(plain, other)


def test_style_sets_the_teacher_and_changes_its_behaviour():
    slow = WanderStyle(cruise=0.4, delay_steps=2, turn_preference="left", jam_time=2.5)
    fast = dataclasses.replace(slow, cruise=0.8)
    _, v_slow, op = drive(400, 2, style=slow)
    assert (op.cruise, op.delay_steps, op.turn_preference) == (0.4, 2, "left")
    assert op.jam_steps == 50
    _, v_fast, _ = drive(400, 2, style=fast)
    assert v_slow.mean() < 0.75 * v_fast.mean()


def test_sfm_record_keeps_the_style(tmp_path):
    from sfm_envs.recording.cli import operator_style, record_main
    from sfm_envs.recording.loaders import skill_sequences

    ds = "sfm/wander-test/styled-v0"
    args = ["sfm_envs/Wander-v0", "--task", "wander", "--device", "scripted", "--stochastic",
            "--seed", "9", "--episodes", "1", "--max-episode-steps", "60", "--dataset-id", ds,
            "--data-path", str(tmp_path), "--no-progress", "--operator-style", "5"]
    assert record_main(args) == 0
    import json

    meta = json.loads((tmp_path / ds / "data" / "metadata.json").read_text())
    assert operator_style(meta["description"]) == WanderStyle.draw(5).as_dict()
    # the recorded actions are the styled teacher's
    acts, _, _ = drive(60, 9, style=5)
    rec = skill_sequences(ds, ("ranges",), data_path=str(tmp_path))[0].actions
    np.testing.assert_allclose(rec, acts, rtol=0, atol=1e-6)
