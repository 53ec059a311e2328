"""Scripted, human-like operators for ``sfm_envs/PumaWrist-v0`` (``make_operator(env, task)``).

Human-like imperfection (the plumbing of :class:`sfm_envs.operators.base.Operator`)
    * **reaction delay**: the operator acts on the observation ``delay_steps`` steps old
      (default 4 steps = 80 ms at 50 Hz);
    * **smooth random motion**: an Ornstein-Uhlenbeck wander added to its command (a seeded
      property of the operator's "hand", present also with ``deterministic=True``);
    * **noise**: white noise on every command when ``deterministic=False``.

Operators
    :class:`CalibrateOperator` sweeps the proof mass through the whole sphere of orientations
    (joint-space plan, see its docstring). :class:`DampingOperator` is the damping controller of
    the contact tasks, ``v = K_d (w - w_ref)``: the TCP twist ``v = [v; omega]`` (m/s, rad/s, tool
    frame) from the wrench error at the TCP (N, N·m, tool frame). The wrench is the operator's own
    estimate from the raw gauges with the sensor's *true* calibration, tared on the first reading
    of the episode (a human feels the true force): ``w = C (z - z_tare)`` moved to the TCP. So the
    operator is linear in the raw counts, which primitive extraction can check.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from sfm_envs.envs.puma_wrist import FORCE_TARGET, HOME_Q, PumaWristEnv
from sfm_envs.operators.base import Operator, unwrap_env
from sfm_envs.robots.puma import TCP_OFFSET, quat_to_matrix

__all__ = ["CalibrateOperator", "DampingOperator", "ScriptedOperator", "GUARDED_MOVE_KD",
           "ACCOMMODATE_KD"]

# Damping gains, twist per wrench error (tool frame, at the TCP): m/(N s) and rad/(N m s).
GUARDED_MOVE_KD = np.diag([1e-3, 1e-3, 1e-3, 0.0, 0.0, 0.0])
ACCOMMODATE_KD = np.diag([1e-3, 1e-3, 1e-3, 0.5, 0.5, 0.5])


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


class ScriptedOperator(Operator):
    """Base class of the PumaWrist operators: imperfection in the command space, action scaling.

    Parameters
    ----------
    env:
        A ``PumaWrist-v0`` environment (wrapped or not); its ``unwrapped`` gives the robot model
        (for the Jacobian) and the control mode.
    seed:
        Seeds the operator's wander and noise.
    delay_steps:
        Reaction delay in environment steps (>= 0).
    wander_std, noise_std:
        Standard deviations of the OU wander and the white noise, as fractions of the
        environment's full-scale command in the operator's own command space (the TCP twist
        scales ``max_linear_speed``/``max_angular_speed`` for the contact operators, the joint
        speed ``max_joint_speed`` for the calibrate operator), so they do not depend on the
        control mode.
    wander_time:
        Correlation time of the wander, s.

    Subclasses implement ``_command(obs) -> (command, kind)``.
    """

    label = "operator"
    batch_key = "gauges"

    def __init__(
        self,
        env: gym.Env,
        seed: int | None = 0,
        delay_steps: int = 4,
        wander_std: float = 0.002,
        noise_std: float = 0.003,
        wander_time: float = 1.0,
    ) -> None:
        base = unwrap_env(env, PumaWristEnv, "PumaWrist-v0", "make_operator")
        super().__init__(base.sim.control_dt, seed=seed, delay_steps=delay_steps,
                         ou_shape=(6,), ou_std=wander_std, ou_time=wander_time)
        self.env = base
        self.wander_std = float(wander_std)
        self.noise_std = float(noise_std)

    def _act(self, seen: dict[str, np.ndarray], deterministic: bool) -> np.ndarray:
        command, kind = self._command(seen)
        # imperfection in the operator's own command space, so it is the same in both controls
        scale = self.env._scale if kind == "twist" else self.env.max_joint_speed
        command = command + self._ou_step() * scale
        if not deterministic:
            command = command + self.noise_std * scale * self._white(6)
        if kind == "twist":
            return self._from_tool_twist(command, seen)
        return self._from_joint_velocity(command, seen)

    # -- helpers for subclasses ------------------------------------------------------------
    def _command(self, obs: dict[str, np.ndarray]) -> tuple[np.ndarray, str]:
        """``(command, kind)``: a tool twist (m/s, rad/s; ``"twist"``) or joint velocities
        (rad/s; ``"joint"``)."""
        raise NotImplementedError

    def _from_tool_twist(self, twist_tool: np.ndarray, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Action units for a TCP twist (m/s, rad/s) in the tool frame."""
        env = self.env
        if env.control == "twist":
            return twist_tool / env._scale
        rot = quat_to_matrix(obs["tool_pose"][3:])
        twist_world = np.concatenate((rot @ twist_tool[:3], rot @ twist_tool[3:]))
        qd = env.robot.twist_to_joint_velocities(twist_world, env.dls_damping,
                                                 q=obs["joint_pos"])
        return qd / env.max_joint_speed

    def _from_joint_velocity(self, qd: np.ndarray, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Action units for joint velocities (rad/s)."""
        env = self.env
        if env.control == "joint_velocity":
            return qd / env.max_joint_speed
        twist_world = env.robot.jacobian(obs["joint_pos"]) @ qd
        rot = quat_to_matrix(obs["tool_pose"][3:])
        twist_tool = np.concatenate((rot.T @ twist_world[:3], rot.T @ twist_world[3:]))
        return twist_tool / env._scale


class CalibrateOperator(ScriptedOperator):
    """Waves the proof mass through the whole sphere of orientations, slowly.

    Plan (joint space, rad): joints 1-4 hold ``HOME_Q`` (forearm horizontal, joint 4 at 0);
    joint 5 tilts the tool axis from straight down (``-pi/2``) through horizontal to straight up
    (``+pi/2``) and back, a triangle wave of half-period ``sweep_time`` (tilt rate
    ``pi / sweep_time``); joint 6 spins the tool about its axis, ``spin_amplitude * sin(2 pi t /
    spin_period)`` with peak speed ``spin_speed``. Each spin half-period covers more than 360
    degrees of azimuth while the tilt advances ``pi * spin_period / (2 sweep_time)`` (about 20
    degrees with the defaults), so gravity in the sensor frame traces a dense spiral over the
    whole sphere. The command is ``qd = qd_plan + gain (q_plan - q_seen)``, mapped to a twist
    through the Jacobian when the environment is in twist control.

    Default speed: picked from the accuracy-against-speed curve of ``demos/calibrate_wrist.py``
    (7 cm side arm, 1 kg): the frame-free error of shape from motion is 0.0055 N at a peak spin
    of 0.5 rad/s, 0.023 N at 1 rad/s and 0.063 N at 2 rad/s, because the constant-magnitude
    assumption meets the wave's centripetal ``omega^2 r``; 0.5 rad/s with a 180 s sweep keeps
    the spiral as dense as before. (With the inertial force compensated from the robot's motion,
    ``ShapeFromMotionCalibrator.fit(..., magnitudes=...)``, 2 rad/s reaches 0.004 N.)

    Measured with the defaults (one 180 s sweep, 1 kg proof mass, seed 0, noise on): every
    direction of the sphere lies within 16.3 degrees of a visited gravity direction (mean 5.5);
    the inertial force, ``|f_true - m g_s|``, is at most 0.021 N (0.19 % of the 10.8 N weight,
    rms 0.007 N) with the mass on the tool axis at 0.1 m, 0.033 N (0.31 %, rms 0.012 N) at a
    6 cm side arm and 0.034 N (0.32 %, rms 0.013 N) at a 7 cm side arm; inertial torque at most
    0.002-0.003 N·m. (At the earlier 1 rad/s, 90 s: 0.39 %, 0.83 % and 0.99 %.)
    ``tests/envs/test_operators.py`` checks coverage < 20 degrees and force < 1 %.
    """

    label = "calibrate"

    def __init__(
        self,
        env: gym.Env,
        seed: int | None = 0,
        sweep_time: float = 180.0,
        spin_speed: float = 0.5,
        spin_amplitude: float = 3.3,
        gain: float = 2.0,
        **kwargs: Any,
    ) -> None:
        super().__init__(env, seed=seed, **kwargs)
        if not (sweep_time > 0 and spin_speed > 0 and 0 < spin_amplitude < 4.6):
            raise ValueError("sweep_time and spin_speed must be > 0 and spin_amplitude in "
                             f"(0, 4.6) rad; got {sweep_time}, {spin_speed}, {spin_amplitude}.")
        self.sweep_time = float(sweep_time)
        self.spin_speed = float(spin_speed)
        self.spin_amplitude = float(spin_amplitude)
        self.spin_period = 2 * np.pi * self.spin_amplitude / self.spin_speed
        self.gain = float(gain)

    def plan(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Planned joint angles (6,) rad and velocities (6,) rad/s at time ``t`` s."""
        q = HOME_Q.copy()
        qd = np.zeros(6)
        period = 2 * self.sweep_time
        u = (t % period) / self.sweep_time
        rate = np.pi / self.sweep_time
        if u < 1.0:
            q[4] = -np.pi / 2 + np.pi * u
            qd[4] = rate
        else:
            q[4] = np.pi / 2 - np.pi * (u - 1.0)
            qd[4] = -rate
        w = 2 * np.pi / self.spin_period
        q[5] = self.spin_amplitude * np.sin(w * t)
        qd[5] = self.spin_amplitude * w * np.cos(w * t)
        return q, qd

    def _command(self, obs: dict[str, np.ndarray]) -> tuple[np.ndarray, str]:
        t = self.steps * self.dt
        q_plan, qd_plan = self.plan(t)
        return qd_plan + self.gain * (q_plan - obs["joint_pos"]), "joint"


class DampingOperator(ScriptedOperator):
    """The damping controller ``v = K_d (w - w_ref)`` of the contact tasks.

    ``K_d (6, 6)``: twist (m/s, rad/s) per wrench error (N, N·m), both in the tool frame at the
    TCP; ``w_ref = (0, 0, -f_ref, 0, 0, 0)``: the tool pushes along its +z axis with ``f_ref`` N
    (the table pushes back along -z). ``guarded_move`` uses :data:`GUARDED_MOVE_KD` (force only:
    approach at ``k_f f_ref`` = 1 cm/s in free space, stop where the force reaches ``f_ref``);
    ``accommodate`` uses :data:`ACCOMMODATE_KD` (also ``omega = k_t tau``: rotate with the
    contact torque about the TCP until the plate lies flat).
    """

    def __init__(
        self,
        env: gym.Env,
        task: str,
        seed: int | None = 0,
        f_ref: float = FORCE_TARGET,
        K_d: np.ndarray | None = None,  # noqa: N803 - the paper's symbol
        **kwargs: Any,
    ) -> None:
        super().__init__(env, seed=seed, **kwargs)
        self.label = task
        default = GUARDED_MOVE_KD if task == "guarded_move" else ACCOMMODATE_KD
        self.K_d = np.array(default if K_d is None else K_d, dtype=float)
        if self.K_d.shape != (6, 6):
            raise ValueError(f"K_d has shape {self.K_d.shape}; expected (6, 6).")
        self.f_ref = float(f_ref)
        self.w_ref = np.array([0.0, 0.0, -self.f_ref, 0.0, 0.0, 0.0])
        sensor = self.env.sensor
        self._calibration = sensor.true_calibration_matrix
        # sensor-origin wrench -> TCP wrench: tau_tcp = tau - r_tcp x f
        self._to_tcp = np.eye(6)
        self._to_tcp[3:, :3] = -_skew(TCP_OFFSET)
        self._tare: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the episode, including the tare reading."""
        super().reset()
        self._tare = None

    def wrench_estimate(self, gauges: np.ndarray) -> np.ndarray:
        """The operator's TCP wrench (6,) from raw counts: ``T C (z - z_tare)``."""
        if self._tare is None:
            self._tare = np.array(gauges, dtype=float)
        return self._to_tcp @ (self._calibration @ (gauges - self._tare))

    def _command(self, obs: dict[str, np.ndarray]) -> tuple[np.ndarray, str]:
        w = self.wrench_estimate(obs["gauges"])
        return self.K_d @ (w - self.w_ref), "twist"
