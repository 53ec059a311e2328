"""The PUMA 560 with a wrist force/torque sensor, on a :class:`~sfm_envs.sim.Simulation`.

Frames (see ``sfm_envs/assets/make_puma_urdf.py``):

* **world / base**: the robot's DH frame {0}, z up, on the mounting surface at the origin.
* **sensor frame**: the child frame of the fixed joint ``ft_sensor``, with the axes of DH frame
  {6}, at ``SENSOR_OFFSET`` (0.056 m) along z6 from the wrist centre; +z points out of the flange
  towards the tool.
* **TCP** (tool centre point): the centre of the end plate's face, ``TCP_OFFSET`` (0, 0, 0.08) m
  in the sensor frame; the tool frame has the sensor frame's axes.

Wrench convention (:meth:`Puma560.read`): ``[fx, fy, fz, tx, ty, tz]`` (N, N·m) is the wrench the
**tool side exerts on the sensor**, expressed in the sensor frame, torque about the sensor-frame
origin. A static proof mass ``m`` at ``r`` (sensor frame) reads ``f = m g_s`` and ``t = r x m g_s``
with ``g_s`` gravity (m/s^2) in the sensor frame; a contact force ``F`` on the tool at ``p`` adds
``F`` and ``p x F``. PyBullet reports the fixed joint's reaction in the joint frame
(``JOINT_FEEDBACK_IN_JOINT_FRAME``), which is the child's *inertial* (principal-axis) frame
orientation at the joint origin, with the opposite sign; :meth:`read` rotates it into the sensor
frame and flips the sign. (Bullet diagonalises a link's inertia, so with an off-axis proof mass
that frame is *not* the URDF link frame; ignoring this rotated the reading by up to ~60 degrees.)

Set-up and the fixed-base contact pitfall (PyBullet 3.2.7)
    A fixed-base multibody resolves contact forces only along directions its joints can move:
    a link fixed straight to a fixed base overlaps a static box yet gets no contact force (a
    test reproduces this). Here the tool sits behind six revolute joints with velocity motors
    (``VELOCITY_CONTROL`` up to the effort limits), and contacts with static (mass 0) bodies are
    resolved and read at every pose tested, including the stretched-arm singularity; the tests
    in ``tests/envs/test_wrist_sensor.py`` guard this. A floating base pinned by a fixed
    constraint was tried too: it cost about 2-3x the physics time, drifted (~1e-5 m), broke
    ``calculateInverseDynamics`` and let the arm slip away in the singular wall contact, so the
    base is fixed.

Solver settings (see :class:`~sfm_envs.sim.Simulation`): Bullet's default early exit of the
constraint solver left the velocity motors creeping at ~6e-4 rad/s and the correction impulses
showed in the reaction (0.5 % of the payload weight at 1 kHz); with a 1e-9 residual the static
reading matches ``m g`` and ``r x m g`` to ~1e-5 relative.

Sensor range: the wrench is unbounded in the simulation (an impact at full speed reads hundreds
of N); the gauges saturate at the ADC limit instead (:class:`~sfm_envs.sensors.StrainGaugeSensor`,
±32767 counts; about ±100 N / ±10 N·m full scale for a typical gauge).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pybullet
from scipy.linalg.lapack import dposv

from sfm_envs.assets import make_puma_urdf as spec
from sfm_envs.sim import Simulation

__all__ = ["Puma560", "TCP_OFFSET", "quat_to_matrix"]

TCP_OFFSET = np.array([0.0, 0.0, spec.PLATE_CENTER[2] + spec.PLATE_SIZE[2] / 2])


def quat_to_matrix(q: Sequence[float]) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit quaternion ``(x, y, z, w)``."""
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


class Puma560:
    """The arm, its wrist sensor and tool, loaded into ``sim``.

    Parameters
    ----------
    sim:
        The simulation to load into.
    payload_mass:
        Proof mass on the tool, kg (>= 0). The tool adapter itself weighs ``ADAPTER_MASS``.
    payload_offset:
        Proof-mass position in the sensor frame, m (3,).
    """

    n_joints = 6
    sensor_joint = 6
    tool_link = 6

    def __init__(
        self,
        sim: Simulation,
        payload_mass: float = 0.0,
        payload_offset: Sequence[float] = (0.0, 0.0, 0.1),
    ) -> None:
        self.sim = sim
        c = sim._require()
        self.payload_mass = float(payload_mass)
        self.payload_offset = np.asarray(payload_offset, dtype=float).copy()
        text = spec.puma_urdf(self.payload_mass, self.payload_offset)
        self.body = sim.load_urdf_text(
            text, basePosition=(0.0, 0.0, 0.0), useFixedBase=True,
            flags=pybullet.URDF_USE_INERTIA_FROM_FILE,
        )
        self.distal_mass, self.distal_com, self.distal_inertia = spec.tool_inertial(
            self.payload_mass, self.payload_offset
        )
        c.enableJointForceTorqueSensor(self.body, self.sensor_joint, True)
        self.joint_ids = list(range(self.n_joints))
        self._read_ids = list(range(self.n_joints + 1))
        self.lower = np.array([lo for lo, _ in spec.JOINT_LIMITS])
        self.upper = np.array([hi for _, hi in spec.JOINT_LIMITS])
        self.velocity_limits = np.array(spec.VELOCITY_LIMITS, dtype=float)
        self._inv_velocity_limits = 1.0 / self.velocity_limits
        self.effort_limits = list(spec.EFFORT_LIMITS)
        # the joint frame of the sensor reaction: the child's inertial frame orientation
        info = c.getDynamicsInfo(self.body, self.tool_link)
        self._inertial_pos = np.asarray(info[3], dtype=float)
        r_i = quat_to_matrix(info[4])
        self._reaction_to_sensor = -np.block([[r_i, np.zeros((3, 3))], [np.zeros((3, 3)), r_i]])
        # calculateJacobian's localPosition (PyBullet 3.2.7, measured): relative to the URDF link
        # origin but along the link's inertial (principal) axes, like the joint frame above
        self._tcp_local = tuple(float(v) for v in r_i.T @ TCP_OFFSET)
        for j in self.joint_ids:
            c.changeDynamics(self.body, j, linearDamping=0.0, angularDamping=0.0,
                             jointDamping=0.0)
        c.changeDynamics(self.body, -1, linearDamping=0.0, angularDamping=0.0)
        c.changeDynamics(self.body, self.tool_link, lateralFriction=0.6)
        # hot-path calls, bound once
        self._get_joint_states = c.getJointStates
        self._get_link_state = c.getLinkState
        self._jacobian = c.calculateJacobian
        self._matrix_from_quaternion = c.getMatrixFromQuaternion
        self._motor = c.setJointMotorControlArray
        self._zeros6 = [0.0] * 6
        self._q = np.zeros(6)
        self._qd = np.zeros(6)
        self.last_command = np.zeros(6)

    # -- state -----------------------------------------------------------------------------
    def reset_joints(self, q: Sequence[float]) -> None:
        """Teleport to joint angles ``q`` (6,) rad at rest, and command zero velocity."""
        c = self.sim._require()
        q = np.asarray(q, dtype=float)
        for j in self.joint_ids:
            c.resetJointState(self.body, j, float(q[j]), 0.0)
        self.command_joint_velocities(np.zeros(6))

    def read(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint angles (6,) rad, velocities (6,) rad/s and the sensor wrench (6,) N, N·m.

        The wrench is the one the tool side exerts on the sensor, in the sensor frame (module
        docstring). All three are fresh arrays.
        """
        states = self._get_joint_states(self.body, self._read_ids)
        pos, vel, reaction, _ = zip(*states, strict=True)
        q = np.array(pos[:6])
        qd = np.array(vel[:6])
        wrench = self._reaction_to_sensor @ np.array(reaction[6])
        self._q, self._qd = q, qd
        return q, qd, wrench

    def sensor_pose(self, fresh: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Sensor-frame origin (3,) m and orientation quaternion (x, y, z, w) in the world.

        ``fresh=False`` skips PyBullet's forward-kinematics pass and returns the link pose as
        of the last ``stepSimulation`` (exact right after a step, stale after a joint reset).
        """
        ls = self._get_link_state(self.body, self.tool_link, computeForwardKinematics=fresh)
        return np.array(ls[4]), np.array(ls[5])

    def tcp_pose(self, fresh: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """TCP position (3,) m, tool quaternion (x, y, z, w) and rotation (3, 3), world frame.

        ``fresh`` as in :meth:`sensor_pose`.
        """
        ls = self._get_link_state(self.body, self.tool_link, computeForwardKinematics=fresh)
        rot = np.array(self._matrix_from_quaternion(ls[5])).reshape(3, 3)
        # TCP_OFFSET lies on the tool's z axis
        return rot[:, 2] * TCP_OFFSET[2] + ls[4], np.array(ls[5]), rot

    def jacobian(self, q: np.ndarray | None = None) -> np.ndarray:
        """Geometric Jacobian (6, 6) of the TCP, world frame: rows ``[v; omega]`` per ``qdot``.

        ``q`` defaults to the angles of the last :meth:`read`.
        """
        q = self._q if q is None else np.asarray(q, dtype=float)
        lin, ang = self._jacobian(self.body, self.tool_link, self._tcp_local, q.tolist(),
                                  self._zeros6, self._zeros6)
        return np.array(lin + ang)

    # -- actuation -------------------------------------------------------------------------
    def command_joint_velocities(self, qd: np.ndarray, clip: bool = True) -> None:
        """Velocity motors (rad/s), clipped to the joint speed limits, torques to the limits.

        ``clip=False`` trusts the caller (e.g. :meth:`twist_to_joint_velocities` output).
        """
        if clip:
            qd = np.minimum(np.maximum(qd, -self.velocity_limits), self.velocity_limits)
        self.last_command = qd
        self._motor(self.body, self.joint_ids, pybullet.VELOCITY_CONTROL,
                    targetVelocities=qd.tolist(), forces=self.effort_limits)

    def twist_to_joint_velocities(
        self, twist_world: np.ndarray, damping: float = 0.02, q: np.ndarray | None = None
    ) -> np.ndarray:
        """Damped least squares: ``qd = J^T (J J^T + damping^2 I)^-1 twist`` (rad/s).

        ``twist_world`` (6,) = TCP ``[v (m/s); omega (rad/s)]`` in the world frame. The result is
        scaled down uniformly (direction kept) if any joint would exceed its speed limit.
        """
        jac = self.jacobian(q)
        jjt = jac @ jac.T
        jjt.flat[::7] += damping * damping
        _, x, info = dposv(jjt, twist_world)  # Cholesky solve: J J^T + d^2 I is SPD
        if info != 0:  # pragma: no cover - only if damping == 0 at a singularity
            x = np.linalg.lstsq(jjt, twist_world, rcond=None)[0]
        qd = jac.T @ x
        ratio = float(np.abs(qd * self._inv_velocity_limits).max())
        if ratio > 1.0:
            qd = qd / ratio
        return qd
