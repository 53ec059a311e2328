"""Regression tests of the wrist F/T sensor: static payloads, contact with static bodies, counts."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import sfm_envs  # noqa: F401  (registers the environments)
from sfm_envs.envs.puma_wrist import HOME_Q
from sfm_envs.robots.puma import Puma560, quat_to_matrix
from sfm_envs.sim import Simulation

ENV_ID = "sfm_envs/PumaWrist-v0"
NOISE_FREE = {"noise_std": 0.0, "quantize": False}
# Poses (rad) that turn the tool in very different directions relative to gravity.
POSES = [
    HOME_Q,
    np.array([0.3, 0.4, -2.0, 0.5, 0.9, -1.0]),
    np.array([-0.5, 1.2, -1.4, -0.8, -0.4, 2.0]),
    np.array([0.0, 0.5, -2.07, 0.0, 1.5, 0.7]),  # tool up
    np.array([1.0, 0.2, -2.5, 1.3, 0.2, -2.5]),
]
# The three moment-arm trials of the paper as (payload_mass, payload_offset) settings.
TRIALS = [(1.0, (0.0, 0.0, 0.1)), (1.0, (0.06, 0.0, 0.08)), (0.5, (0.0, -0.07, 0.05))]


def static_reading(mass, offset, q, settle_steps=20):
    """Noise-free sensor wrench and its prediction ``[m g_s; c x m g_s]`` at rest at ``q``."""
    sim = Simulation(control_dt=0.02, substeps=10)
    try:
        robot = Puma560(sim, mass, offset)
        robot.reset_joints(q)
        for _ in range(settle_steps):
            sim.step()
        _, _, wrench = robot.read()
        _, quat = robot.sensor_pose()
        g_s = quat_to_matrix(quat).T @ np.array([0.0, 0.0, -9.81])
        # tool side from its documented parts: adapter 0.1 kg at z = 0.03 m, plus the payload
        m = 0.1 + mass
        com = (0.1 * np.array([0.0, 0.0, 0.03]) + mass * np.asarray(offset)) / m
        f = m * g_s
        expected = np.concatenate((f, np.cross(com, f)))
        return wrench, expected
    finally:
        sim.close()


@pytest.mark.parametrize("trial", range(len(TRIALS)))
def test_static_payload_reads_m_g_and_r_cross_m_g(trial):
    mass, offset = TRIALS[trial]
    for q in POSES:
        wrench, expected = static_reading(mass, offset, q)
        mg = np.linalg.norm(expected[:3])
        f_err = np.linalg.norm(wrench[:3] - expected[:3]) / mg
        # relative to |r x m g|; where the moment vanishes (payload plumb below the sensor)
        # relative to a tenth of |r| m g instead, since 0/0 carries no information
        t_scale = max(np.linalg.norm(expected[3:]), 0.1 * np.linalg.norm(offset) * mg)
        t_err = np.linalg.norm(wrench[3:] - expected[3:]) / t_scale
        assert f_err < 1e-3, (q, wrench, expected)
        assert t_err < 1e-3, (q, wrench, expected)


def test_static_reading_points_with_gravity():
    """Sign convention: the tool pulls the sensor along gravity (tool down: +z_sensor)."""
    wrench, _ = static_reading(1.0, (0.0, 0.0, 0.1), HOME_Q)
    assert wrench[2] > 0.99 * 1.1 * 9.81  # tool side 1.1 kg pulls along +z (pointing down)
    up = np.array([0.0, 0.5, -2.07, 0.0, 1.5, 0.7])
    wrench, _ = static_reading(1.0, (0.0, 0.0, 0.1), up)
    assert wrench[2] < -0.99 * 1.1 * 9.81 * np.cos(0.08)


def _press(env, speed=0.04, target=15.0, hold_steps=40):
    """Drive the TCP along the tool axis at ``speed`` (action units) until the axial contact
    force exceeds ``target`` N, then hold still for ``hold_steps`` steps."""
    a = np.zeros(6, dtype=np.float32)
    a[2] = speed  # tool +z points into the table
    for _ in range(500):
        _, _, _, _, info = env.step(a)
        if info["contact_force"] > target:
            break
    else:
        raise AssertionError("no contact force after 500 steps: the tool passed the table?")
    for _ in range(hold_steps):
        obs, _, _, _, info = env.step(np.zeros(6, dtype=np.float32))
    return env.unwrapped, obs, info


def _contact_wrench(u):
    """Sum of contact forces on the tool and their moment about the sensor origin (world)."""
    c = u.sim.client
    origin, _ = u.robot.sensor_pose()
    force, torque, normal_sum = np.zeros(3), np.zeros(3), 0.0
    points = c.getContactPoints(bodyA=u.robot.body, bodyB=u.table)
    for cp in points:
        n_on_b = np.array(cp[7])  # contact normal on B (table), pointing towards A (tool)
        f = cp[9] * n_on_b + cp[10] * np.array(cp[11]) + cp[12] * np.array(cp[13])
        force += f
        torque += np.cross(np.array(cp[5]) - origin, f)
        normal_sum += cp[9]
    return force, torque, normal_sum, len(points)


@pytest.mark.parametrize("task", ["guarded_move", "accommodate"])
def test_contact_with_static_table_reads_the_contact_forces(task):
    env = gym.make(ENV_ID, task=task, sensor_kwargs=NOISE_FREE)
    try:
        env.reset(seed=1)
        u, _, info = _press(env)
        force, torque, normal_sum, n_points = _contact_wrench(u)
        assert n_points >= 1 and normal_sum > 10.0  # the tool did not pass through the table
        rot = u._rot
        sensor_f_world = rot @ (info["wrench"][:3] - u.static_wrench()[:3])
        sensor_t_world = rot @ (info["wrench"][3:] - u.static_wrench()[3:])
        assert np.linalg.norm(sensor_f_world - force) < 1e-3 * normal_sum
        assert np.linalg.norm(sensor_t_world - torque) < 1e-3 * normal_sum * 0.08
        # the normal forces alone explain the axial reading
        assert -info["wrench"][2] + u.static_wrench()[2] == pytest.approx(
            float(-(rot.T @ force)[2]), rel=1e-3)
    finally:
        env.close()


def test_tool_never_passes_through_the_table_at_full_speed():
    env = gym.make(ENV_ID, task="guarded_move", sensor_kwargs=NOISE_FREE)
    try:
        env.reset(seed=2)
        u = env.unwrapped
        normal = u.table_normal
        c = u.sim.client
        pos, quat = c.getBasePositionAndOrientation(u.table)
        top = np.array(pos) + normal * 0.02
        a = np.zeros(6, dtype=np.float32)
        a[2] = 1.0  # full speed into the table
        peak = 0.0
        for _ in range(100):
            obs, _, terminated, _, info = env.step(a)
            depth = float(normal @ (top - obs["tool_pose"][:3]))
            assert depth < 0.03, "the plate went through the static table"
            peak = max(peak, info["contact_force"])
            assert env.observation_space.contains(obs)
            assert np.all(np.isfinite(info["wrench"]))
            if terminated:
                break
        assert peak > 30.0  # the impact was registered
        assert terminated and not info["is_success"]  # exceeding the limit fails the task
    finally:
        env.close()


def test_observation_holds_counts_of_the_true_wrench_not_the_wrench():
    env = gym.make(ENV_ID, task="calibrate", sensor_kwargs=NOISE_FREE)
    try:
        obs, info = env.reset(seed=0)
        sensor = env.unwrapped.sensor
        for _ in range(5):
            obs, _, _, _, info = env.step(env.action_space.sample())
            np.testing.assert_allclose(obs["gauges"], sensor.noise_free(info["wrench"]),
                                       rtol=1e-6, atol=1e-2)
            # counts are thousands; the wrench is tens of N: the observation is not the wrench
            assert np.abs(obs["gauges"]).max() > 100 * np.abs(info["wrench"]).max()
    finally:
        env.close()


def test_noisy_counts_use_the_env_rng_and_sensor_is_fixed_across_resets():
    env = gym.make(ENV_ID, task="calibrate", sensor_seed=5)
    try:
        sensor = env.unwrapped.sensor
        shape, bias = sensor.true_shape, sensor.true_bias
        o1, _ = env.reset(seed=10)
        o2, _ = env.reset(seed=10)
        o3, _ = env.reset(seed=11)
        np.testing.assert_array_equal(o1["gauges"], o2["gauges"])
        assert not np.array_equal(o1["gauges"], o3["gauges"])
        np.testing.assert_array_equal(sensor.true_shape, shape)
        np.testing.assert_array_equal(sensor.true_bias, bias)
        np.testing.assert_array_equal(o1["gauges"], np.rint(o1["gauges"]))  # whole counts
    finally:
        env.close()
    other = gym.make(ENV_ID, task="calibrate", sensor_seed=6)
    try:
        assert not np.allclose(other.unwrapped.sensor.true_shape, shape)
    finally:
        other.close()


def test_contact_along_a_singular_direction_is_still_read():
    """Arm stretched (elbow singularity): the joints cannot move the tool radially, yet the
    contact with a static wall is resolved and read (the known pitfall: a link whose joints
    cannot move along the contact normal got no contact force under a fixed base)."""
    sim = Simulation(control_dt=0.02, substeps=10)
    try:
        robot = Puma560(sim, 0.0)
        robot.reset_joints([0.0, 0.0, -np.pi / 2, 0.0, 0.0, 0.0])  # tool along world +x
        tcp, _, rot = robot.tcp_pose()
        np.testing.assert_allclose(rot[:, 2], [1, 0, 0], atol=1e-6)
        wall = sim.add_box((0.02, 0.3, 0.3), (tcp[0] - 0.002 + 0.02, tcp[1], tcp[2]),
                           contact_stiffness=2e3, contact_damping=50.0)
        for _ in range(50):
            sim.step()
        _, _, wrench = robot.read()
        points = sim.client.getContactPoints(bodyA=robot.body, bodyB=wall)
        force = np.zeros(3)
        for cp in points:
            force += cp[9] * np.array(cp[7]) + cp[10] * np.array(cp[11]) + cp[12] * np.array(
                cp[13])
        assert len(points) >= 1 and np.linalg.norm(force) > 1.0
        _, _, rot = robot.tcp_pose()
        g_s = rot.T @ np.array([0.0, 0.0, -9.81])
        contact_s = wrench[:3] - robot.distal_mass * g_s
        np.testing.assert_allclose(contact_s, rot.T @ force, atol=1e-3 * np.linalg.norm(force))
        tcp_after, _, _ = robot.tcp_pose()
        assert tcp_after[0] < tcp[0] + 0.01  # not pushed through the wall
    finally:
        sim.close()


NAIVE_URDF = """<?xml version="1.0"?><robot name="naive">
<link name="base"><inertial><mass value="1"/>
<inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
<link name="tip"><inertial><mass value="0.2"/>
<inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>
<collision><origin xyz="0 0 -0.5"/><geometry><box size="0.05 0.05 0.05"/></geometry></collision>
</link>
<joint name="ft" type="fixed"><parent link="base"/><child link="tip"/></joint></robot>"""


def test_the_pitfall_exists_for_a_link_fixed_to_a_fixed_base():
    """Why the set-up matters (PyBullet 3.2.7): a sensor link whose joints cannot move along
    the contact normal (here: fixed straight to a fixed base) overlaps a static box, yet gets
    no contact force and its F/T joint reads only its weight. If this starts failing, PyBullet
    changed and the notes in ``sfm_envs/robots/puma.py`` should be revisited."""
    sim = Simulation(control_dt=0.01, substeps=1)
    try:
        c = sim.client
        body = sim.load_urdf_text(NAIVE_URDF, basePosition=(0, 0, 1), useFixedBase=True)
        c.enableJointForceTorqueSensor(body, 0, True)
        table = sim.add_box((0.2, 0.2, 0.05), (0.0, 0.0, 0.5 - 0.025 - 0.05 + 0.002))
        for _ in range(50):
            sim.step()
        points = c.getContactPoints(bodyA=body, bodyB=table)
        assert len(points) > 0  # the shapes overlap ...
        assert sum(cp[9] for cp in points) == 0.0  # ... but no force is applied
        assert c.getJointState(body, 0)[2][2] == pytest.approx(0.2 * 9.81, rel=1e-6)
    finally:
        sim.close()
