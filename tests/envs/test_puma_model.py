"""The PUMA 560 model: URDF against an independent DH / Newton-Euler implementation in numpy."""

from __future__ import annotations

import numpy as np
import pybullet
import pytest
from pybullet_utils.bullet_client import BulletClient

from sfm_envs.assets import make_puma_urdf as spec
from sfm_envs.robots.puma import TCP_OFFSET, Puma560, quat_to_matrix
from sfm_envs.sim import Simulation

# The published table (Corke & Armstrong-Helouvry 1994, as in the Robotics Toolbox), typed in
# again here so that the URDF generator is checked against the source, not against itself.
A = [0.0, 0.4318, 0.0203, 0.0, 0.0, 0.0]
D = [0.672, 0.0, 0.15005, 0.4318, 0.0, 0.0]
ALPHA = [np.pi / 2, 0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, 0.0]
MASS = [0.0, 17.4, 4.8, 0.82, 0.34, 0.09]
COM = [[0, 0, 0], [-0.3638, 0.006, 0.2275], [-0.0203, -0.0141, 0.070], [0, 0.019, 0],
       [0, 0, 0], [0, 0, 0.032]]
QLIM_DEG = [(-160, 160), (-45, 225), (-225, 45), (-110, 170), (-100, 100), (-266, 266)]
SENSOR_OFFSET = 0.056
G = 9.81


def dh(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                     [0, sa, ca, d], [0, 0, 0, 1.0]])


def dh_frames(q: np.ndarray) -> list[np.ndarray]:
    """T_{0,i} for i = 0..6 (standard DH)."""
    out = [np.eye(4)]
    for i in range(6):
        out.append(out[-1] @ dh(q[i], D[i], A[i], ALPHA[i]))
    return out


def rz(theta: float) -> np.ndarray:
    t = np.eye(4)
    t[:2, :2] = [[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]]
    return t


def random_q(rng: np.random.Generator) -> np.ndarray:
    lo = np.deg2rad([lo for lo, _ in QLIM_DEG])
    hi = np.deg2rad([hi for _, hi in QLIM_DEG])
    return rng.uniform(lo, hi)


def rne(q, qd, qdd, masses, coms, inertias, gravity=G):
    """Recursive Newton-Euler (standard DH, link quantities in frame i), joint torques (6,)."""
    z = np.array([0.0, 0.0, 1.0])
    rots, ps = [], []
    for i in range(6):
        t = dh(q[i], D[i], A[i], ALPHA[i])
        rots.append(t[:3, :3])  # R_{i-1,i}
        ps.append(np.array([A[i], D[i] * np.sin(ALPHA[i]), D[i] * np.cos(ALPHA[i])]))
    w = np.zeros(3)
    wd = np.zeros(3)
    vd = np.array([0.0, 0.0, gravity])  # base acceleration = -gravity
    ws, wds, vds, vcs = [], [], [], []
    for i in range(6):
        r = rots[i].T
        w_prev = w
        w = r @ (w_prev + z * qd[i])
        wd = r @ (wd + z * qdd[i] + np.cross(w_prev, z * qd[i]))
        vd = np.cross(wd, ps[i]) + np.cross(w, np.cross(w, ps[i])) + r @ vd
        vc = np.cross(wd, coms[i]) + np.cross(w, np.cross(w, coms[i])) + vd
        ws.append(w), wds.append(wd), vds.append(vd), vcs.append(vc)
    f = np.zeros(3)
    n = np.zeros(3)
    tau = np.zeros(6)
    for i in reversed(range(6)):
        fi = masses[i] * vcs[i]
        ni = inertias[i] @ wds[i] + np.cross(ws[i], inertias[i] @ ws[i])
        if i < 5:
            r_next = rots[i + 1]
            f_next, n_next = r_next @ f, r_next @ n
        else:
            f_next, n_next = np.zeros(3), np.zeros(3)
        n = n_next + np.cross(ps[i] + coms[i], fi) + ni + np.cross(ps[i], f_next)
        f = f_next + fi
        tau[i] = n @ (rots[i].T @ z)
    return tau


@pytest.fixture(scope="module")
def puma():
    sim = Simulation(control_dt=0.01, substeps=1)
    robot = Puma560(sim, payload_mass=0.7, payload_offset=(0.03, -0.02, 0.09))
    yield sim, robot
    sim.close()


def test_generated_urdf_matches_the_committed_asset():
    assert spec.DEFAULT_PATH.read_text() == spec.puma_urdf()


def test_forward_kinematics_matches_numpy_dh(puma):
    sim, robot = puma
    c = sim.client
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(25):
        q = random_q(rng)
        robot.reset_joints(q)
        frames = dh_frames(q)
        for i in range(6):
            # URDF link{i+1} is DH frame {i} rotated by Rz(q_{i+1})
            expected = frames[i] @ rz(q[i])
            ls = c.getLinkState(robot.body, i, computeForwardKinematics=1)
            pos, rot = np.array(ls[4]), quat_to_matrix(ls[5])
            worst = max(worst, np.abs(pos - expected[:3, 3]).max())
            np.testing.assert_allclose(pos, expected[:3, 3], atol=1e-6)
            np.testing.assert_allclose(rot, expected[:3, :3], atol=1e-6)
        sensor = frames[6] @ np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, SENSOR_OFFSET],
                                       [0, 0, 0, 1.0]])
        pos, quat = robot.sensor_pose()
        np.testing.assert_allclose(pos, sensor[:3, 3], atol=1e-6)
        np.testing.assert_allclose(quat_to_matrix(quat), sensor[:3, :3], atol=1e-6)
        tcp, _, _ = robot.tcp_pose()
        np.testing.assert_allclose(tcp, sensor[:3, :3] @ TCP_OFFSET + sensor[:3, 3], atol=1e-6)
    assert worst < 1e-6


def test_zero_configuration_is_the_published_L_pose(puma):
    frames = dh_frames(np.zeros(6))
    # wrist centre: x = a2 + a3... (a2 = 0.4318, a3 = 0.0203), y = -d3, z = d1 + d4
    np.testing.assert_allclose(frames[6][:3, 3], [0.4521, -0.15005, 0.672 + 0.4318], atol=1e-9)


def _tool_mass_com(payload_mass, payload_offset):
    """Tool side, computed here from the documented parts: adapter 0.1 kg at z = 0.03."""
    m_a, c_a = 0.1, np.array([0.0, 0.0, 0.03])
    m = m_a + payload_mass
    return m, (m_a * c_a + payload_mass * np.asarray(payload_offset)) / m


def test_link_masses_and_joint_limits_are_the_published_ones(puma):
    sim, robot = puma
    c = sim.client
    for i in range(6):
        info = c.getJointInfo(robot.body, i)
        np.testing.assert_allclose([info[8], info[9]], np.deg2rad(QLIM_DEG[i]), atol=1e-9)
        mass = c.getDynamicsInfo(robot.body, i)[0]
        assert mass == pytest.approx(max(MASS[i], spec.MIN_MASS), rel=1e-9)
        # Bullet zeroes non-physical inertia tensors; none of ours may be zeroed.
        assert min(c.getDynamicsInfo(robot.body, i)[2]) > 0
    m, _ = _tool_mass_com(0.7, (0.03, -0.02, 0.09))
    assert c.getDynamicsInfo(robot.body, 6)[0] == pytest.approx(m, rel=1e-9)


def test_gravity_torques_match_numpy_newton_euler(puma):
    sim, robot = puma
    c = sim.client
    m_tool, c_tool = _tool_mass_com(0.7, (0.03, -0.02, 0.09))
    masses = [max(m, spec.MIN_MASS) for m in MASS]
    coms = [np.array(v, dtype=float) for v in COM]
    # the tool is rigid with link 6: the sensor frame is frame {6} shifted along z6
    m6 = masses[5] + m_tool
    c6 = (masses[5] * coms[5] + m_tool * (c_tool + [0, 0, SENSOR_OFFSET])) / m6
    masses[5], coms[5] = m6, c6
    zeros3 = [np.zeros((3, 3))] * 6
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = random_q(rng)
        tau_bullet = np.array(c.calculateInverseDynamics(robot.body, q.tolist(), [0.0] * 6,
                                                         [0.0] * 6))
        tau_rne = rne(q, np.zeros(6), np.zeros(6), masses, coms, zeros3)
        np.testing.assert_allclose(tau_bullet, tau_rne, rtol=1e-6, atol=1e-6)
        # non-trivial: the shoulder carries tens of N m at a generic pose
    assert np.abs(rne(np.array([0, 0, -np.pi / 2, 0, 0, 0]), np.zeros(6), np.zeros(6),
                      masses, coms, zeros3))[1] > 10


def test_full_inverse_dynamics_matches_numpy_newton_euler(puma):
    """Velocities and accelerations too, with the inertias as loaded (tool inertia included)."""
    sim, robot = puma
    c = sim.client
    m_tool, c_tool, i_tool = spec.tool_inertial(0.7, (0.03, -0.02, 0.09))
    c_tool = c_tool + [0, 0, SENSOR_OFFSET]
    masses, coms, inertias = [], [], []
    for i in range(6):
        ixx, iyy, izz, ixy, iyz, ixz = spec.physical_inertia(spec.LINK_INERTIA[i])
        masses.append(max(MASS[i], spec.MIN_MASS))
        coms.append(np.array(COM[i], dtype=float))
        inertias.append(np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]))
    # lump the tool into link 6 (parallel-axis theorem)
    m6 = masses[5] + m_tool
    c6 = (masses[5] * coms[5] + m_tool * c_tool) / m6

    def shift(inertia, m, r):
        d = r - c6
        return inertia + m * (d @ d * np.eye(3) - np.outer(d, d))

    inertias[5] = shift(inertias[5], masses[5], coms[5]) + shift(i_tool, m_tool, c_tool)
    masses[5], coms[5] = m6, c6
    rng = np.random.default_rng(11)
    for _ in range(10):
        q, qd, qdd = random_q(rng), rng.normal(size=6), rng.normal(size=6)
        tau_bullet = np.array(c.calculateInverseDynamics(robot.body, q.tolist(), qd.tolist(),
                                                         qdd.tolist()))
        tau_rne = rne(q, qd, qdd, masses, coms, inertias)
        np.testing.assert_allclose(tau_bullet, tau_rne, rtol=1e-5, atol=1e-5)


def test_urdf_loads_without_bullet_inertia_warnings(capfd):
    c = BulletClient(pybullet.DIRECT)
    try:
        sim = Simulation.__new__(Simulation)
        sim.client = c
        sim.load_urdf_text(spec.puma_urdf(1.0, (0.05, 0.0, 0.1)), useFixedBase=True,
                           flags=pybullet.URDF_USE_INERTIA_FROM_FILE)
    finally:
        c.disconnect()
    out = capfd.readouterr()
    assert "Bad inertia" not in out.out + out.err


def _tcp(robot, q):
    robot.reset_joints(q)
    pos, _, rot = robot.tcp_pose()
    return pos, rot


def test_tcp_jacobian_matches_finite_differences(puma):
    """The TCP Jacobian: PyBullet's ``localPosition`` convention (link origin, inertial axes) is
    easy to get wrong, and an off-axis payload rotates those axes (the fixture has one).

    Central differences with a 1e-3 rad step (PyBullet's link poses carry float32-level noise,
    so a tiny step would measure round-off)."""
    _, robot = puma
    rng = np.random.default_rng(5)
    eps = 1e-3
    for _ in range(5):
        q = random_q(rng) * 0.8
        robot.reset_joints(q)
        jac = robot.jacobian(q)
        _, r0 = _tcp(robot, q)
        for j in range(6):
            dq = np.zeros(6)
            dq[j] = eps
            p_plus, r_plus = _tcp(robot, q + dq)
            p_minus, r_minus = _tcp(robot, q - dq)
            np.testing.assert_allclose(jac[:3, j], (p_plus - p_minus) / (2 * eps), atol=2e-4)
            skew = (r_plus - r_minus) @ r0.T / (2 * eps)  # dR R^T = [omega]x
            omega = np.array([skew[2, 1], skew[0, 2], skew[1, 0]])
            np.testing.assert_allclose(jac[3:, j], omega, atol=2e-4)


def test_twist_control_moves_the_tcp_as_commanded():
    import gymnasium as gym

    import sfm_envs  # noqa: F401

    env = gym.make("sfm_envs/PumaWrist-v0", task="calibrate")
    try:
        obs, _ = env.reset(seed=0)
        u = env.unwrapped
        for axis in range(6):
            obs, _ = env.reset(seed=0)
            p0, r0 = obs["tool_pose"][:3].astype(float), quat_to_matrix(obs["tool_pose"][3:])
            a = np.zeros(6, dtype=np.float32)
            a[axis] = 0.2
            n = 25
            for _ in range(n):
                obs, *_ = env.step(a)
            p1, r1 = obs["tool_pose"][:3].astype(float), quat_to_matrix(obs["tool_pose"][3:])
            t = n * u.sim.control_dt
            if axis < 3:  # tool-frame linear velocity, fixed orientation
                expected = r0[:, axis] * 0.2 * u.max_linear_speed * t
                np.testing.assert_allclose(p1 - p0, expected, atol=0.03 * np.abs(expected).max())
                assert np.degrees(np.arccos((np.trace(r0.T @ r1) - 1) / 2)) < 0.5
            else:  # rotation about the TCP, which stays put
                angle = np.arccos(np.clip((np.trace(r0.T @ r1) - 1) / 2, -1, 1))
                assert angle == pytest.approx(0.2 * u.max_angular_speed * t, rel=0.03)
                assert np.linalg.norm(p1 - p0) < 1e-3
    finally:
        env.close()
