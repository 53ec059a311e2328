"""PumaWrist-v0's ``surface`` option: the wall, and the table left exactly as it was."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import sfm_envs  # noqa: F401 - registers the environments
from sfm_envs.envs.puma_wrist import FORCE_LIMIT, FORCE_TARGET, HOME_Q, HOME_Q_WALL
from sfm_envs.operators import make_operator

PUMA = "sfm_envs/PumaWrist-v0"


def run_operator(env, seed):
    op = make_operator(env, seed=seed)
    obs, info = env.reset(seed=seed)
    peak = 0.0
    while True:
        action, _ = op.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        peak = max(peak, info["contact_force"])
        if terminated or truncated:
            return info, peak


def test_default_surface_is_the_table_and_unchanged():
    default = gym.make(PUMA, task="accommodate")
    table = gym.make(PUMA, task="accommodate", surface="table")
    try:
        assert default.unwrapped.surface == "table"
        np.testing.assert_array_equal(default.unwrapped.home_q, HOME_Q)
        for seed in (0, 5):
            a, _ = default.reset(seed=seed)
            b, _ = table.reset(seed=seed)
            for key in a:
                np.testing.assert_array_equal(a[key], b[key])
            np.testing.assert_array_equal(default.unwrapped.table_normal,
                                          table.unwrapped.table_normal)
            # the table is below a tool that points straight down
            rot = default.unwrapped.robot.tcp_pose()[2]
            assert rot[2, 2] < -0.999
            assert default.unwrapped.table_normal[2] > 0.99
    finally:
        default.close()
        table.close()


def test_wall_stands_in_front_of_a_horizontal_tool():
    env = gym.make(PUMA, task="guarded_move", surface="wall")
    try:
        base = env.unwrapped
        np.testing.assert_array_equal(base.home_q, HOME_Q_WALL)
        env.reset(seed=1)
        tcp, _, rot = base.robot.tcp_pose()
        assert rot[0, 2] > 0.999  # the tool's z axis along world +x
        np.testing.assert_allclose(base.table_normal, [-1.0, 0.0, 0.0], atol=1e-12)
        # gravity now acts along the tool's x axis, not its z axis
        g_s = base.gravity_in_sensor()
        assert g_s[0] > 9.7 and abs(g_s[2]) < 0.5
        # the wall's face is 1-3 cm beyond the plate along +x
        c = base.sim._require()
        lo, hi = c.getAABB(base.table)
        assert 0.01 - 1e-3 <= lo[0] - tcp[0] <= 0.03 + 1e-3
        assert hi[2] - lo[2] > 0.4  # a vertical plate, not a table
    finally:
        env.close()


def test_pushing_into_the_wall_reads_on_the_gauges():
    env = gym.make(PUMA, task="guarded_move", surface="wall",
                   sensor_kwargs={"noise_std": 0.0, "quantize": False})
    try:
        base = env.unwrapped
        obs, info = env.reset(seed=2)
        z0 = obs["gauges"].astype(float)
        assert info["contact_force"] == pytest.approx(0.0, abs=0.05)
        push = np.array([0.0, 0.0, 0.1, 0.0, 0.0, 0.0], dtype=np.float32)  # 2.5 cm/s along +z
        for _ in range(200):
            obs, _, terminated, _, info = env.step(push)
            if info["contact_force"] > 5.0 or terminated:
                break
        f = info["contact_force"]
        assert 5.0 < f < FORCE_LIMIT
        # the gauges change by the contact wrench (the true wrench less the tool's weight),
        # through the true calibration; mostly axial (friction adds a little sideways)
        C = base.sensor.true_calibration_matrix
        w_est = C @ (obs["gauges"].astype(float) - z0)
        contact = info["wrench"] - base.static_wrench()
        np.testing.assert_allclose(w_est, contact, atol=1e-3)
        assert w_est[2] == pytest.approx(-f, rel=1e-3)
        assert np.linalg.norm(w_est[:2]) < 0.3 * f
    finally:
        env.close()


@pytest.mark.parametrize("task", ["guarded_move", "accommodate"])
def test_damping_operator_succeeds_against_the_wall(task):
    env = gym.make(PUMA, task=task, surface="wall")
    try:
        info, peak = run_operator(env, seed=3)
        assert info["is_success"]
        assert peak < FORCE_LIMIT
        assert info["contact_force"] == pytest.approx(FORCE_TARGET, abs=1.5)
        if task == "accommodate":
            assert info["tilt_error"] < np.deg2rad(1.0)
    finally:
        env.close()


def test_bad_surface_is_refused():
    with pytest.raises(ValueError, match="surface='floor' is not one of"):
        gym.make(PUMA, task="guarded_move", surface="floor")
    with pytest.raises(ValueError, match="task='calibrate' has no surface"):
        gym.make(PUMA, task="calibrate", surface="wall")
