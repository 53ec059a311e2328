"""The wandering differential-drive robot on a :class:`~sfm_envs.sim.Simulation`.

Frames and units
----------------
* **world**: z up, the floor is the plane z = 0; positions in m, angles in rad.
* **base frame** (``base_link``): on the wheel axis midway between the wheels, x forward, y left,
  z up (``WHEEL_RADIUS`` above the floor when standing). PyBullet's base frame coincides with it
  (the inertial origin is the link origin, see ``sfm_envs/assets/make_wander_robot_urdf.py``).
* **pose** ``(x, y, yaw)``: base-frame origin in the world (m) and its heading (rad, from world
  +x, counter-clockwise).

Sensors
-------
* **range ring** (:meth:`WanderRobot.ranges`): ``n_rays`` horizontal rays, ray ``k`` at bearing
  ``2 pi k / n_rays`` (rad, counter-clockwise from the front), ``RAY_HEIGHT`` (0.15 m) above the
  floor: on the top plate, just above the body (top at 0.124 m), like a ring of sonars or a
  lidar. Each starts on the sensor ring ``RAY_START`` m from the robot's centre (outside the
  body, radius ``BODY_RADIUS``) and ends ``max_range`` m further out. All rays are cast as
  **one** ``rayTestBatch`` per call. Hits on the robot itself are filtered out (read as no hit;
  none occur, as the rays start outside the body and above it). The reading is the hit
  fraction: distance from the sensor ring to the first obstacle divided by ``max_range``, 1.0
  when nothing is within range. Obstacles lower than ``RAY_HEIGHT`` are invisible to the ring
  (the arenas have none; the bumper would still feel them). Why above the body: a ray whose
  start lies inside the body's bounding box costs a GJK ray cast against the body's cylinder
  (2-2.5 us per ray, measured; PyBullet's ``collisionFilterMask`` is applied after it): 16 rays
  at mid-body height cost about 30 us more per step than the whole batch above the body.
* **wheel encoders** (:meth:`WanderRobot.read_encoders`): wheel angle quantised to
  ``ENCODER_TICKS`` ticks per revolution (the Kobuki's 2578.33), speed = tick difference over the
  control period (rad/s), as a robot computes it.
* **bumper** (:meth:`WanderRobot.bumped`): any contact of the body (``base_link``); the wheels
  and casters are separate links, so floor contacts do not count.

Actuation: each wheel is a PyBullet velocity motor with effort limit ``MOTOR_TORQUE`` (N·m), a
current-limited speed servo. Its force at the rim (``MOTOR_TORQUE / WHEEL_RADIUS``) is below the
wheel's traction, so a robot pushing a wall stalls its wheels instead of spinning them: the
encoders then read much less than the command, which is what the stall detector looks for.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet

from sfm_envs.assets import make_wander_robot_urdf as spec
from sfm_envs.sim import Simulation

__all__ = [
    "WanderRobot", "MAX_WHEEL_LINEAR_SPEED", "MAX_WHEEL_SPEED", "MOTOR_TORQUE", "RAY_HEIGHT",
    "RAY_START", "ENCODER_TICKS", "WHEEL_FRICTION",
]

MAX_WHEEL_LINEAR_SPEED = 0.5  # m/s at the wheel rim for action 1 (Kobuki's rating: 0.7 m/s)
MAX_WHEEL_SPEED = MAX_WHEEL_LINEAR_SPEED / spec.WHEEL_RADIUS  # rad/s
MOTOR_TORQUE = 0.2  # N m per wheel: 5.7 N at the rim, below the wheel's traction (normal force
# measured 10.6 N per wheel, friction 1.0); a full-speed reversal takes ~0.15 s
WHEEL_FRICTION = 1.0
BODY_FRICTION = 0.3
RAY_HEIGHT = 0.15  # m above the floor: above the body (top at 0.124 m), like a ring on a mast
# m from the robot's centre: 2 mm outside the body. The contact penetration stays below that
# (measured < 1 mm pushing a wall at full torque), so a pressed obstacle never covers the start
# of a ray (a ray starting inside a box does not report it).
RAY_START = spec.BODY_RADIUS + 0.002
ENCODER_TICKS = 2578.33  # ticks per wheel revolution (Kobuki)
_TICK = 2 * math.pi / ENCODER_TICKS


class WanderRobot:
    """The robot body, its wheel motors and sensors, loaded into ``sim``.

    Parameters
    ----------
    sim:
        The simulation to load into (its world may hold other bodies).
    n_rays:
        Number of range rays (>= 1).
    max_range:
        Ray length beyond the sensor ring, m (> 0).
    """

    LEFT, RIGHT = 0, 1

    def __init__(self, sim: Simulation, n_rays: int = 16, max_range: float = 2.0) -> None:
        if int(n_rays) < 1:
            raise ValueError(f"n_rays={n_rays!r} must be an integer >= 1.")
        if not (np.isfinite(max_range) and max_range > 0):
            raise ValueError(f"max_range={max_range!r} m must be positive and finite.")
        self.sim = sim
        self.n_rays = int(n_rays)
        self.max_range = float(max_range)
        c = sim._require()
        self.client = c
        # the client's functions, bound once (BulletClient builds a partial on every access)
        self._motors = c.setJointMotorControlArray
        self._joint_states = c.getJointStates
        self._base_pose = c.getBasePositionAndOrientation
        self._cast = c.rayTestBatch
        self._contacts = c.getContactPoints
        self._forces = [MOTOR_TORQUE, MOTOR_TORQUE]
        self.body = sim.load_urdf_text(
            spec.wander_robot_urdf(), basePosition=[0.0, 0.0, spec.WHEEL_RADIUS]
        )
        self.wheels = [self.LEFT, self.RIGHT]
        for j in self.wheels:
            c.changeDynamics(self.body, j, lateralFriction=WHEEL_FRICTION, rollingFriction=0.0,
                             spinningFriction=0.0)
        for j in (2, 3):  # casters
            c.changeDynamics(self.body, j, lateralFriction=0.0, rollingFriction=0.0,
                             spinningFriction=0.0)
        c.changeDynamics(self.body, -1, lateralFriction=BODY_FRICTION)
        self.command(np.zeros(2))
        c.changeDynamics(self.body, -1, activationState=pybullet.ACTIVATION_STATE_DISABLE_SLEEPING)
        z = RAY_HEIGHT - spec.WHEEL_RADIUS
        self.bearings = 2 * np.pi * np.arange(self.n_rays) / self.n_rays
        ring = np.c_[np.cos(self.bearings), np.sin(self.bearings), np.zeros(self.n_rays)]
        height = np.array([0.0, 0.0, z])
        #: ray start and end points (n_rays, 3) in the base frame, m
        self.ray_from_local = RAY_START * ring + height
        self.ray_to_local = (RAY_START + self.max_range) * ring + height
        self._ticks = [0.0, 0.0]
        self._last_command = np.zeros(2)
        self._pos = np.zeros(3)
        self._rot = np.eye(3)

    # -- actuation -------------------------------------------------------------------------
    def command(self, wheel_speeds: np.ndarray) -> None:
        """Set the wheel speed targets ``(left, right)``, rad/s (motor effort ``MOTOR_TORQUE``)."""
        left, right = float(wheel_speeds[0]), float(wheel_speeds[1])
        self._last_command = np.array([left, right])
        self._motors(self.body, self.wheels, pybullet.VELOCITY_CONTROL,
                     targetVelocities=[left, right], forces=self._forces)

    @property
    def last_command(self) -> np.ndarray:
        """The wheel speed targets ``(left, right)`` last sent to the motors, rad/s (a copy)."""
        return self._last_command.copy()

    # -- state -----------------------------------------------------------------------------
    def place(self, x: float, y: float, yaw: float) -> None:
        """Put the robot at rest at pose ``(x, y, yaw)`` (m, m, rad), wheels still."""
        c = self.client
        q = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
        c.resetBasePositionAndOrientation(self.body, [x, y, spec.WHEEL_RADIUS], q)
        c.resetBaseVelocity(self.body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        for j in self.wheels:
            c.resetJointState(self.body, j, 0.0, 0.0)
        self._ticks = [0.0, 0.0]
        self.command(np.zeros(2))
        self.read_pose()

    def read_pose(self) -> tuple[float, float, float]:
        """Read the base pose from the physics (once per step); returns ``(x, y, yaw)``.

        Also caches the base position and rotation used by :meth:`ranges` and :meth:`pose`.
        """
        pos, quat = self._base_pose(self.body)
        x, y, z, w = quat
        self._pos = np.array(pos)
        self._rot = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])
        return self.pose()

    def pose(self) -> tuple[float, float, float]:
        """``(x, y, yaw)`` (m, m, rad; world) as of the last :meth:`read_pose`."""
        rot = self._rot
        return float(self._pos[0]), float(self._pos[1]), math.atan2(rot[1, 0], rot[0, 0])

    def upright(self) -> float:
        """z component of the body's up axis (1 upright, < 0.5 tipped over), last read."""
        return float(self._rot[2, 2])

    def wheel_angles(self) -> np.ndarray:
        """Wheel angles ``(left, right)`` (rad), positive rolling forwards."""
        states = self._joint_states(self.body, self.wheels)
        return np.array([states[0][0], states[1][0]])

    def read_encoders(self, dt: float) -> tuple[float, float]:
        """Wheel speeds ``(left, right)`` rad/s from the encoder tick change since the last call.

        ``dt`` (s) is the time since that call (the control period).
        """
        states = self._joint_states(self.body, self.wheels)
        ticks = [math.floor(states[0][0] / _TICK), math.floor(states[1][0] / _TICK)]
        k = _TICK / dt
        speed = ((ticks[0] - self._ticks[0]) * k, (ticks[1] - self._ticks[1]) * k)
        self._ticks = ticks
        return speed

    def sync_encoders(self) -> None:
        """Make the next :meth:`read_encoders` measure from the current wheel angles."""
        self._ticks = [math.floor(a / _TICK) for a in self.wheel_angles()]

    def ranges(self) -> tuple[np.ndarray, list[int]]:
        """Normalised ranges ``(n_rays,)`` in [0, 1] and the id of the body each ray hit (-1).

        One ``rayTestBatch`` in world coordinates, from the pose of the last :meth:`read_pose`
        (the ring follows the body's full orientation). Passing the rays in the base frame
        (``parentObjectUniqueId``) gives the same result but was measured 30 us slower.
        """
        rot, pos = self._rot, self._pos
        start = (self.ray_from_local @ rot.T + pos).tolist()
        end = (self.ray_to_local @ rot.T + pos).tolist()
        hits = self._cast(start, end)
        me = self.body
        # self-hits are filtered (read as no hit); none occur, the ring is above the body
        ids = [h[0] if h[0] != me else -1 for h in hits]
        out = np.array([h[2] if i >= 0 else 1.0 for h, i in zip(hits, ids, strict=True)])
        return out, ids

    def bumped(self) -> bool:
        """Whether the body (not a wheel or caster) touches anything."""
        return len(self._contacts(bodyA=self.body, linkIndexA=-1)) > 0
