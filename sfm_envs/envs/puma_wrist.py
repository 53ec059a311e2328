"""``sfm_envs/PumaWrist-v0``: the PUMA 560 with a wrist force/torque sensor that emits raw counts.

Tasks (``task`` kwarg)
----------------------
``"calibrate"``
    Free space, a proof mass on the tool (default 1 kg at 0.1 m along the tool axis); the
    operator (:mod:`sfm_envs.operators`) waves it through all orientations. Reward 0.
``"guarded_move"``
    A static table below the tool, its top 1-3 cm below the plate (drawn at reset). Move down
    until the axial contact force reaches ``FORCE_TARGET`` (10 N) without exceeding
    ``FORCE_LIMIT`` (30 N). Success: within ``FORCE_TOLERANCE`` for ``HOLD_STEPS`` steps
    (terminates); exceeding the limit terminates as a failure.
``"accommodate"``
    The table top is tilted by 3-8 degrees about a random horizontal axis (drawn at reset). Keep
    the target force while rotating the plate about the contact until it is mated flat: success
    when the plate normal is within 1 degree of the table normal and the force within tolerance
    for ``HOLD_STEPS`` steps (terminates). Exceeding the limit terminates as a failure.

Surface (``surface`` kwarg, contact tasks)
    ``"table"`` (default): the horizontal table above, the tool pointing straight down from
    ``HOME_Q``. ``"wall"``: the same plate (50 x 50 x 4 cm) stood up as a vertical wall in front
    of the tool, its face normal along world -x, and the arm at ``HOME_Q_WALL`` (the same
    forearm azimuth, the tool pointing horizontally along world +x; smallest singular value of
    the TCP Jacobian 0.25). The gap (1-3 cm) is drawn as for the table and the accommodate tilt
    (3-8 degrees) is about a random axis in the wall's plane. In the tool frame the task is the
    same (push along the tool's +z); what changes is gravity, which acts along the tool's +x
    instead of its +z. ``contact_force``, ``tilt_error`` and ``table_normal`` refer to the
    surface in use. ``"wall"`` with ``task="calibrate"`` is refused (there is no surface).

Action (``Box(-1, 1, (6,), float32)``, clipped)
    ``control="twist"`` (default): the TCP twist ``[v; omega]`` in the tool frame (axes of the
    sensor frame), scaled by ``max_linear_speed`` (m/s) and ``max_angular_speed`` (rad/s), turned
    into joint velocities by damped least squares on PyBullet's ``calculateJacobian``.
    ``control="joint_velocity"``: joint velocities scaled by ``max_joint_speed`` (rad/s).

Observation (``Dict``, float32, every entry clipped to its finite bounds)
    ``gauges (p,)``: raw strain-gauge counts, within the ADC range ``±adc_limit`` (32767 counts by
    default; an impact saturates the ADC instead of producing an unbounded reading). Measured:
    driving the plate into the table at full speed reaches about 245 N axial (the motors' effort
    limits), 2.5 times the sensor's 100 N full scale; the default sensor (``sensor_seed=0``) then
    reads up to ~29 000 counts on one gauge, close to the ADC limit; harder loads saturate
    (``info["saturated"]``).
    ``joint_pos (6,)`` rad (joint limits ± 0.1), ``joint_vel (6,)`` rad/s (± twice the speed
    limits), ``tool_pose (7,)``: TCP position (m, world, within ±2.5) and the tool-frame
    quaternion ``(x, y, z, w)``.

``info``: ``wrench`` (6,) the true wrench the tool exerts on the sensor (N, N·m, sensor frame,
about its origin; unbounded on impacts), ``saturated`` (any gauge at the ADC limit), ``time`` (s),
and for the contact tasks ``contact_force`` (N, axial, tool weight removed) and ``is_success``.
Ground truth for evaluation lives on ``env.unwrapped``: ``sensor`` (true calibration), ``robot``.

Sensor drift (``sensor_drift`` kwarg, default off): ``True`` or a dict of
:class:`sfm_envs.sensors.SensorDrift` settings (e.g. ``{"bias_rate": 0.05}``: 5 % of full scale
per hour). The sensor's clock advances ``control_dt`` per step and is not reset with the
episode (a mounted sensor keeps drifting); ``info`` then also holds the truth of the drifted
sensor at that step, ``sensor_bias (p,)`` counts, ``sensor_gain (p,)`` and ``sensor_time`` (s),
never the observation.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sfm_envs.robots.puma import Puma560, quat_to_matrix
from sfm_envs.sensors import StrainGaugeSensor
from sfm_envs.sim import Simulation

__all__ = [
    "PumaWristEnv", "TASKS", "CONTROLS", "HOME_Q", "FORCE_TARGET", "FORCE_LIMIT",
    "FORCE_TOLERANCE", "HOLD_STEPS", "TABLE_STIFFNESS", "TABLE_DAMPING", "SURFACES",
    "HOME_Q_WALL",
]

TASKS = ("calibrate", "guarded_move", "accommodate")
CONTROLS = ("twist", "joint_velocity")
# Forearm horizontal along +x, wrist bent so the tool points straight down (rad). The upper arm
# is raised 1 rad so that the elbow is 1 rad from its stretched-arm singularity: the smallest
# singular value of the TCP Jacobian is 0.17 here (0.09 with the upper arm at 0.5 rad).
HOME_Q = np.array([0.0, 1.0, -np.pi / 2 - 1.0, 0.0, -np.pi / 2, 0.0])
SURFACES = ("table", "wall")
# surface="wall": upper arm 0.4 rad lower, elbow 0.8 rad more bent, wrist bent the other way so
# the tool points along world +x (its z axis within 1e-7 of +x, solved numerically); the wrist is
# 1.2 rad from its singularity and the Jacobian's smallest singular value is 0.25 (best of a grid).
HOME_Q_WALL = np.array([0.0, 0.6, -np.pi / 2 - 1.8, 0.0, 1.2, 0.0])
# the wall's base orientation: the box's local z (its top face normal) along world -x
_WALL_QUAT = np.array([0.0, -np.sqrt(0.5), 0.0, np.sqrt(0.5)])
FORCE_TARGET = 10.0  # N
FORCE_LIMIT = 30.0  # N
FORCE_TOLERANCE = 1.5  # N
TILT_TOLERANCE = np.deg2rad(1.0)  # rad
HOLD_STEPS = 25
CONTACT_HORIZON = 750  # steps before a contact-task episode is truncated (15 s at 50 Hz)
TABLE_STIFFNESS = 2.0e3  # N/m per contact point
TABLE_DAMPING = 50.0  # N s/m per contact point
TABLE_HALF = (0.25, 0.25, 0.02)  # m
DEFAULT_PAYLOAD = {"calibrate": (1.0, (0.0, 0.0, 0.1)),
                   "guarded_move": (0.0, (0.0, 0.0, 0.1)),
                   "accommodate": (0.0, (0.0, 0.0, 0.1))}


class PumaWristEnv(gym.Env):
    """PUMA 560 with a raw-count wrist F/T sensor (module docstring for spaces and tasks).

    Parameters
    ----------
    task:
        ``"calibrate"``, ``"guarded_move"`` or ``"accommodate"``.
    sensor_seed:
        Seeds the sensor's hidden shape and bias; fixed for the life of the environment.
    payload_mass, payload_offset:
        Proof mass (kg) and its position in the sensor frame (m). ``None`` picks the task default
        (1 kg at (0, 0, 0.1) for calibrate, none for the contact tasks).
    control:
        ``"twist"`` or ``"joint_velocity"``.
    surface:
        ``"table"`` (default) or ``"wall"`` for the contact tasks (module docstring).
    render_mode:
        ``None``, ``"human"`` (PyBullet GUI) or ``"rgb_array"`` (TinyRenderer, headless).
    sensor_kwargs:
        Extra ``StrainGaugeSensor`` settings, e.g. ``{"noise_std": 0, "quantize": False}``.
    sensor_drift:
        ``None`` (default: no drift), ``True`` or a dict of ``SensorDrift`` settings.
    max_linear_speed, max_angular_speed, max_joint_speed:
        Full-scale action: TCP speed (m/s), TCP angular speed (rad/s), joint speed (rad/s).
    dls_damping:
        Damping of the resolved-rate damped least squares (mixed units, m and rad); 0.02 loses
        1.4 % of the commanded speed along the weakest direction at the home pose.
    control_dt, substeps:
        Seconds per step (default 0.02 s, 50 Hz) and physics substeps per step (default 10,
        i.e. a 500 Hz physics rate).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 50}

    def __init__(
        self,
        task: str = "calibrate",
        sensor_seed: int = 0,
        payload_mass: float | None = None,
        payload_offset: Sequence[float] | None = None,
        control: str = "twist",
        render_mode: str | None = None,
        sensor_kwargs: dict[str, Any] | None = None,
        control_dt: float = 0.02,
        substeps: int = 10,
        max_linear_speed: float = 0.25,
        max_angular_speed: float = 1.5,
        max_joint_speed: float = 1.5,
        dls_damping: float = 0.02,
        surface: str = "table",
        sensor_drift: dict[str, float] | bool | None = None,
    ) -> None:
        super().__init__()
        if task not in TASKS:
            raise ValueError(f"task={task!r} is not one of {TASKS}.")
        if surface not in SURFACES:
            raise ValueError(f"surface={surface!r} is not one of {SURFACES}.")
        if surface != "table" and task == "calibrate":
            raise ValueError(f"surface={surface!r} applies to the contact tasks "
                             "('guarded_move', 'accommodate'); task='calibrate' has no surface.")
        if control not in CONTROLS:
            raise ValueError(f"control={control!r} is not one of {CONTROLS}.")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode={render_mode!r} is not one of {self.metadata['render_modes']} "
                "or None."
            )
        for name, value in (("max_linear_speed", max_linear_speed),
                            ("max_angular_speed", max_angular_speed),
                            ("max_joint_speed", max_joint_speed)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name}={value!r} must be positive and finite.")
        self.task = task
        self.control = control
        self.surface = surface
        self.home_q = (HOME_Q_WALL if surface == "wall" else HOME_Q).copy()
        self.render_mode = render_mode
        self.sensor_seed = int(sensor_seed)
        default_mass, default_offset = DEFAULT_PAYLOAD[task]
        self.payload_mass = float(default_mass if payload_mass is None else payload_mass)
        self.payload_offset = np.asarray(
            default_offset if payload_offset is None else payload_offset, dtype=float
        )
        sensor_kwargs = dict(sensor_kwargs or {})
        if sensor_drift is not None:
            if "drift" in sensor_kwargs:
                raise ValueError("give the drift either as sensor_drift= or in sensor_kwargs, "
                                 "not both.")
            sensor_kwargs["drift"] = sensor_drift
        self.sensor = StrainGaugeSensor(seed=self.sensor_seed, **sensor_kwargs)
        self._drifting = self.sensor.drifting
        self.max_linear_speed = float(max_linear_speed)
        self.max_angular_speed = float(max_angular_speed)
        self.max_joint_speed = float(max_joint_speed)
        self.dls_damping = float(dls_damping)
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / control_dt))}

        self.sim = Simulation(control_dt=control_dt, substeps=substeps,
                              gui=render_mode == "human")
        self.robot = Puma560(self.sim, self.payload_mass, self.payload_offset)
        self.table: int | None = None
        if task != "calibrate":
            self.table = self.sim.add_box(
                TABLE_HALF, (0.8, -0.15, 0.3), contact_stiffness=TABLE_STIFFNESS,
                contact_damping=TABLE_DAMPING,
            )
        self.robot.reset_joints(self.home_q)
        self._initial_state = self.sim.save_state()
        self._scale = np.array([self.max_linear_speed] * 3 + [self.max_angular_speed] * 3)
        self._twist_control = control == "twist"
        self.gravity_world = np.array([0.0, 0.0, -self.sim.gravity])

        p = self.sensor.n_gauges
        lo, hi = self.sensor.observation_bounds
        self._pos_lo = (self.robot.lower - 0.1).astype(np.float32)
        self._pos_hi = (self.robot.upper + 0.1).astype(np.float32)
        self._vel_hi = (2.0 * self.robot.velocity_limits).astype(np.float32)
        self._pose_lo = np.array([-2.5] * 3 + [-1.0] * 4, dtype=np.float32)
        self._pose_hi = np.array([2.5] * 3 + [1.0] * 4, dtype=np.float32)
        self.observation_space = spaces.Dict({
            "gauges": spaces.Box(lo, hi, shape=(p,), dtype=np.float32),
            "joint_pos": spaces.Box(self._pos_lo, self._pos_hi, dtype=np.float32),
            "joint_vel": spaces.Box(-self._vel_hi, self._vel_hi, dtype=np.float32),
            "tool_pose": spaces.Box(self._pose_lo, self._pose_hi, dtype=np.float32),
        })
        self.action_space = spaces.Box(-1.0, 1.0, shape=(6,), dtype=np.float32)
        self._adc_limit = float(self.sensor.adc_limit)
        self._flat_lo = np.concatenate(([lo] * p, self._pos_lo, -self._vel_hi, self._pose_lo))
        self._flat_hi = np.concatenate(([hi] * p, self._pos_hi, self._vel_hi, self._pose_hi))
        self._splits = (p, p + 6, p + 12)
        self._contact = 0.0
        self._tilt = 0.0
        self._steps = 0
        self._hold = 0
        self._wrench = np.zeros(6)
        self._table_normal = np.array([0.0, 0.0, 1.0])
        self._reset_done = False

    # -- Gymnasium API ---------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Restore the saved initial state and draw the task's initial conditions."""
        super().reset(seed=seed)
        self.sim.restore_state(self._initial_state)
        rng = self.np_random
        q0 = self.home_q + rng.uniform(-0.02, 0.02, size=6)
        self.robot.reset_joints(q0)
        if self.table is not None:
            self._place_table(rng)
        # one control period at rest so that the joint reaction (the sensor) is populated
        self.sim.step()
        self._steps = 0
        self._hold = 0
        self._reset_done = True
        obs = self._observe()
        return obs, self._info(success=False)

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Apply ``action`` for ``control_dt`` seconds. Returns the Gymnasium 5-tuple."""
        if not self._reset_done:
            raise RuntimeError("call reset() before step().")
        if self.sim.client is None:
            raise RuntimeError("the environment is closed; create a new one.")
        a = np.array(action, dtype=np.float64)  # a copy: clipped in place below
        if a.shape != (6,):
            a = a.reshape(-1) if a.size == 6 else a
            if a.shape != (6,):
                raise ValueError(
                    f"action has shape {np.shape(action)}; expected (6,) in [-1, 1] "
                    f"({'TCP twist [v; omega]' if self.control == 'twist' else 'joint speeds'})."
                )
        total = float(a.sum())
        if total != total or abs(total) == np.inf:  # NaN or inf somewhere (cheap test)
            raise ValueError(
                f"action {np.asarray(action).tolist()} contains NaN or inf; actions must be "
                "finite numbers in [-1, 1] (check the policy's output)."
            )
        np.minimum(np.maximum(a, -1.0, out=a), 1.0, out=a)
        robot = self.robot
        if self._twist_control:
            # [v; omega] in the tool frame -> world: rotate both halves in one product
            twist_world = (self._rot @ (a * self._scale).reshape(2, 3).T).T.ravel()
            qd = robot.twist_to_joint_velocities(twist_world, self.dls_damping)
            robot.command_joint_velocities(qd, clip=False)  # already within the limits
        else:
            robot.command_joint_velocities(a * self.max_joint_speed)
        self.sim.step()
        self._steps += 1
        if self._drifting:
            self.sensor.advance(self.sim.control_dt)
        obs = self._observe()
        reward, terminated, success = self._evaluate()
        truncated = self.task != "calibrate" and self._steps >= CONTACT_HORIZON and not terminated
        return obs, reward, terminated, truncated, self._info(success)

    def render(self) -> np.ndarray | None:
        """``rgb_array``: a ``uint8 (240, 320, 3)`` image; ``human``: the GUI shows the scene."""
        if self.render_mode == "rgb_array":
            return self.sim.render_rgb()
        return None

    def close(self) -> None:
        """Disconnect the physics server; calling it again does nothing."""
        sim = getattr(self, "sim", None)
        if sim is not None:
            sim.close()

    # -- ground truth helpers --------------------------------------------------------------
    def gravity_in_sensor(self) -> np.ndarray:
        """Gravity (3,) m/s^2 in the current sensor frame."""
        return self._rot.T @ self.gravity_world

    def static_wrench(self) -> np.ndarray:
        """The wrench (6,) a static tool side would apply now: ``[m g_s; c x m g_s]``."""
        f = self.robot.distal_mass * self.gravity_in_sensor()
        return np.concatenate((f, np.cross(self.robot.distal_com, f)))

    @property
    def wrench(self) -> np.ndarray:
        """The true sensor wrench (6,) after the last step (N, N·m; a copy)."""
        return self._wrench.copy()

    @property
    def table_normal(self) -> np.ndarray:
        """Unit normal (3,) of the table top (the wall's face) in the world (contact tasks)."""
        return self._table_normal.copy()

    # -- internals -------------------------------------------------------------------------
    def _place_table(self, rng: np.random.Generator) -> None:
        c = self.sim._require()
        tcp, _, rot = self.robot.tcp_pose()
        wall = self.surface == "wall"
        if self.task == "accommodate":
            tilt = rng.uniform(np.deg2rad(3.0), np.deg2rad(8.0))
            heading = rng.uniform(0.0, 2 * np.pi)
            # an axis in the surface's plane (the wall's plane is world y-z)
            axis = (np.array([0.0, np.cos(heading), np.sin(heading)]) if wall
                    else np.array([np.cos(heading), np.sin(heading), 0.0]))
        else:
            tilt, axis = 0.0, np.array([0.0, 1.0, 0.0] if wall else [1.0, 0.0, 0.0])
        quat = np.concatenate((axis * np.sin(tilt / 2), [np.cos(tilt / 2)]))
        if wall:  # tilt applied in the world after standing the plate up
            quat = _quat_multiply(quat, _WALL_QUAT)
        normal = quat_to_matrix(quat)[:, 2]
        # lowest plate corner (world) relative to the TCP, measured along the surface normal
        hx, hy = 0.04, 0.04
        corners = [rot @ np.array([sx * hx, sy * hy, 0.0]) for sx in (-1, 1) for sy in (-1, 1)]
        lowest = min(float(normal @ v) for v in corners)
        gap = rng.uniform(0.01, 0.03)
        top_point = tcp + normal * (lowest - gap)
        centre = top_point - normal * TABLE_HALF[2]
        c.resetBasePositionAndOrientation(self.table, centre.tolist(), quat.tolist())
        self._table_normal = normal

    def _observe(self, fresh: bool = True) -> dict[str, np.ndarray]:
        q, qd, wrench = self.robot.read()
        tcp, quat, rot = self.robot.tcp_pose(fresh)
        self._rot = rot
        self._wrench = wrench
        gauges = self.sensor.measure(wrench, rng=self.np_random)
        self._gauges = gauges
        # one fresh float32 buffer per step, clipped once; the entries are views of it
        flat = np.concatenate((gauges, q, qd, tcp, quat))
        np.minimum(np.maximum(flat, self._flat_lo, out=flat), self._flat_hi, out=flat)
        flat = flat.astype(np.float32)
        s = self._splits
        self._update_task_state()
        return {"gauges": flat[:s[0]], "joint_pos": flat[s[0]:s[1]],
                "joint_vel": flat[s[1]:s[2]], "tool_pose": flat[s[2]:]}

    def _update_task_state(self) -> None:
        if self.task == "calibrate":
            return
        rot = self._rot
        g_s = rot.T @ self.gravity_world
        # axial contact force: the tool's weight removed, pushing along the tool's +z
        self._contact = -(self._wrench[2] - self.robot.distal_mass * g_s[2])
        if self.task == "accommodate":
            cosang = -(rot[0, 2] * self._table_normal[0] + rot[1, 2] * self._table_normal[1]
                       + rot[2, 2] * self._table_normal[2])
            self._tilt = float(np.arccos(min(1.0, max(-1.0, cosang))))

    def contact_force(self) -> float:
        """Axial contact force (N, >= 0 when pushing) after the last step: the tool's weight
        removed, the component pushing along the tool's +z (contact tasks)."""
        return float(self._contact)

    def tilt_error(self) -> float:
        """Angle (rad) between the tool's z axis and the table's inward normal (accommodate)."""
        return float(self._tilt)

    def _evaluate(self) -> tuple[float, bool, bool]:
        if self.task == "calibrate":
            return 0.0, False, False
        f = self.contact_force()
        force_err = abs(f - FORCE_TARGET) / FORCE_TARGET
        if f > FORCE_LIMIT:
            self._hold = 0
            return float(-force_err - 10.0), True, False
        ok = abs(f - FORCE_TARGET) <= FORCE_TOLERANCE
        reward = -force_err
        if self.task == "accommodate":
            tilt = self.tilt_error()
            ok = ok and tilt <= TILT_TOLERANCE
            reward -= tilt / np.deg2rad(5.0)
        self._hold = self._hold + 1 if ok else 0
        success = self._hold >= HOLD_STEPS
        return float(reward), bool(success), bool(success)

    def _info(self, success: bool) -> dict[str, Any]:
        g = self._gauges
        info: dict[str, Any] = {
            "wrench": self._wrench,  # a fresh array every step
            "saturated": bool(max(g.max(), -g.min()) >= self._adc_limit),
            "time": self._steps * self.sim.control_dt,
        }
        if self.task != "calibrate":
            info["contact_force"] = float(self._contact)
            info["is_success"] = bool(success)
        if self.task == "accommodate":
            info["tilt_error"] = float(self._tilt)
        if self._drifting:  # the drifted truth, for evaluation (never in the observation)
            info["sensor_bias"] = self.sensor.true_bias
            info["sensor_gain"] = self.sensor.true_gain
            info["sensor_time"] = float(self.sensor.time)
        return info


def _quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a b`` of quaternions ``(x, y, z, w)`` (rotate by ``b``, then ``a``)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz])
