"""The wrist calibration protocol on the simulated PUMA (``sfm_envs/PumaWrist-v0``): the trials
a session records and the reference loads the robot's kinematics give them.

Trials (Minari datasets, scripted operators):

* a **wave** of the proof mass through all orientations (``CalibrateOperator``) at each of
  several moment arms: readings ``Z (n, p)``;
* **static holds** at given joint configurations, each ``move + settle + measure`` seconds of
  :class:`TimeModel`, averaged over the ``measure`` seconds: readings ``Z (k, p)`` and encoder
  readings ``q (k, 6)``. Three holds per arm (:func:`known_load_poses`) orient and scale shape
  from motion; a spread of holds (:func:`pose_grid`) is what least squares calibrates from.

References (what a user knows without the sensor): the static force ``F = m g_s(q) (k, 3)`` of
the tool side (adapter plate and proof mass, :func:`tool_side`) in the sensor frame, from the
encoder readings through the standard-DH kinematics (:func:`gravity_in_sensor`), with the
errors of :class:`ReferenceErrors`; the wrench ``[F; r x F] (k, 6)`` at the moment arm ``r``
(:func:`wrenches`); and a wave's load magnitude relative to the static weight from the recorded
tool poses (:func:`inertial_magnitudes`). The true wrench ``W`` is recorded for evaluation only.
"""

from __future__ import annotations

import inspect
import io
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from calibration.trials import load_centre_of_mass

__all__ = ["G", "DT", "MOMENT_ARMS", "ReferenceErrors", "TimeModel", "wave_default",
           "sensor_rotation", "gravity_in_sensor", "tool_side", "pose_grid", "known_load_poses",
           "Holds", "Wave", "Trials", "Session", "reference_forces", "wrenches",
           "inertial_magnitudes"]

G = 9.81  # m/s²
DT = 0.02  # s, the environment's control period
ENV_ID = "sfm_envs/PumaWrist-v0"
#: the proof mass's moment arms (m, sensor frame) of the three shape-from-motion waves
MOMENT_ARMS: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, 0.10), (0.07, 0.0, 0.10),
                                                       (0.0, 0.07, 0.10))

Arm = tuple[float, float, float]


@dataclass(frozen=True)
class ReferenceErrors:
    """Errors of every reference load computed from the robot's kinematics (both methods).

    ``joint_offset_deg``: each joint's zero offset, drawn once per session (a calibrated PUMA is
    good to about 0.1°); ``joint_noise_deg``: reading noise per pose; ``mass_error``: one
    weighing error of the proof mass (+0.5 %), shared by both methods since both weigh it.
    """

    joint_offset_deg: float = 0.1
    joint_noise_deg: float = 0.02
    mass_error: float = 0.005

    def joint_offsets(self, rng: np.random.Generator) -> np.ndarray:
        """The session's joint zero offsets ``(6,)`` rad."""
        return np.radians(self.joint_offset_deg) * rng.standard_normal(6)


@dataclass(frozen=True)
class TimeModel:
    """Seconds of operator time (the robot works alone once the mass is mounted)."""

    mount: float = 60.0  # (re)mount the proof mass at a new moment arm, both methods
    move: float = 2.0  # robot moves to a static pose
    settle: float = 1.0  # vibrations die out
    measure: float = 1.0  # averaged samples of a static hold

    @property
    def per_pose(self) -> float:
        return self.move + self.settle + self.measure


def wave_default(name: str) -> float:
    """A default of the scripted calibrate operator's wave (``sweep_time`` s, ``spin_speed``
    rad/s)."""
    from sfm_envs.operators import CalibrateOperator

    return float(inspect.signature(CalibrateOperator).parameters[name].default)


# ------------------------------------------------------------------------------------------
# kinematics the operator's software would use (independent of the simulator)
# ------------------------------------------------------------------------------------------
def sensor_rotation(q: np.ndarray) -> np.ndarray:
    """``R (3, 3)``: sensor frame (axes of DH frame {6}) in the base frame, standard DH."""
    from sfm_envs.assets import make_puma_urdf as spec

    R = np.eye(3)
    for qi, alpha in zip(q, spec.DH_ALPHA, strict=True):
        ct, st, ca, sa = np.cos(qi), np.sin(qi), np.cos(alpha), np.sin(alpha)
        R = R @ np.array([[ct, -st * ca, st * sa], [st, ct * ca, -ct * sa], [0.0, sa, ca]])
    return R


def gravity_in_sensor(q: np.ndarray) -> np.ndarray:
    """Gravity ``g_s (3,)`` m/s² in the sensor frame at joint angles ``q (6,)`` rad."""
    return sensor_rotation(q).T @ np.array([0.0, 0.0, -G])


def tool_side(mass: float, arm: Arm) -> tuple[float, np.ndarray]:
    """Mass (kg) and centre of mass (3,) m of everything beyond the sensor: the adapter plate and
    the proof mass, from their known masses and positions (what a user computes for the moment
    arm; ``sfm-calibrate`` computes it the same way)."""
    from sfm_envs.assets.make_puma_urdf import ADAPTER_COM, ADAPTER_MASS

    return load_centre_of_mass(mass, np.asarray(arm, dtype=float), ADAPTER_MASS,
                               np.asarray(ADAPTER_COM, dtype=float))


def pose_grid(n: int) -> list[np.ndarray]:
    """``n`` joint configurations ``q (6,)`` whose gravity directions in the sensor frame spread
    over the sphere (a spiral in wrist tilt ``q5`` and spin ``q6``)."""
    from sfm_envs.envs.puma_wrist import HOME_Q

    out = []
    for k in range(n):
        t = (k + 0.5) / n
        q = HOME_Q.copy()
        q[4] = np.arcsin(2 * t - 1)  # the tool axis from pointing down to up, area-uniform
        q[5] = np.pi * ((k * 0.618034) % 1.0) * 2 - np.pi  # golden-angle spin
        out.append(q)
    return out


def known_load_poses() -> list[np.ndarray]:
    """The three static holds ``q (6,)`` of shape from motion: tool down; horizontal; horizontal
    spun a quarter turn (gravity along three orthogonal sensor axes)."""
    from sfm_envs.envs.puma_wrist import HOME_Q

    down, side, quarter = HOME_Q.copy(), HOME_Q.copy(), HOME_Q.copy()
    side[4] = 0.0
    quarter[4], quarter[5] = 0.0, np.pi / 2
    return [down, side, quarter]


# ------------------------------------------------------------------------------------------
# references
# ------------------------------------------------------------------------------------------
def reference_forces(q: np.ndarray, mass: float, offsets: np.ndarray, errors: ReferenceErrors,
                     rng: np.random.Generator) -> np.ndarray:
    """Believed static forces ``F (k, 3)`` N in the sensor frame from encoder readings
    ``q (k, 6)``, the session's joint offsets ``(6,)`` rad and reading noise, and the nominal
    (mis-weighed) mass."""
    noise = np.radians(errors.joint_noise_deg) * rng.standard_normal(q.shape)
    m_believed = mass * (1.0 + errors.mass_error)
    return np.array([m_believed * gravity_in_sensor(qi + offsets + ni)
                     for qi, ni in zip(q, noise, strict=True)])


def wrenches(F: np.ndarray, arm: np.ndarray) -> np.ndarray:
    """``[f; r x f] (k, 6)`` for forces ``F (k, 3)`` at the moment arm ``r (3,)``."""
    return np.c_[F, np.cross(arm, F)]


def inertial_magnitudes(tool_pose: np.ndarray, com: np.ndarray, dt: float = DT) -> np.ndarray:
    """``‖g - a_i‖ / g (n,)``: the load magnitude relative to the static weight, from the recorded
    tool poses (TCP position and quaternion, ``(n, 7)``): the acceleration of the tool side's
    centre of mass (``com (3,)``, sensor frame) by a Savitzky-Golay second derivative (9 samples,
    cubic), which averages the within-step jerks of the velocity controller that 50 Hz poses do
    not resolve (a plain central difference doubles the error)."""
    from scipy.signal import savgol_filter

    from sfm_envs.robots.puma import TCP_OFFSET, quat_to_matrix

    p = np.array([pose[:3] + quat_to_matrix(pose[3:]) @ (com - TCP_OFFSET) for pose in tool_pose])
    a = savgol_filter(p, 9, 3, deriv=2, delta=dt, axis=0, mode="interp")
    return np.linalg.norm(np.array([0.0, 0.0, -G]) - a, axis=1) / G


# ------------------------------------------------------------------------------------------
# recording
# ------------------------------------------------------------------------------------------
@dataclass
class Holds:
    """Static holds: averaged readings ``Z (k, p)``, encoder readings ``q (k, 6)``, true wrench
    ``W (k, 6)`` (for evaluation only)."""

    Z: np.ndarray
    q: np.ndarray
    W: np.ndarray


@dataclass
class Wave:
    """A waving trial: readings ``Z (n, p)``, true wrench ``W (n, 6)``, tool poses ``(n, 7)``."""

    Z: np.ndarray
    W: np.ndarray
    tool_pose: np.ndarray
    seconds: float


@dataclass
class Trials:
    """The shape-from-motion trials, one per moment arm ``k``: the wave, its three holds and the
    tool side's mass ``m_k`` (kg) and centre of mass ``c_k (3,)`` m (:func:`tool_side`)."""

    waves: list[Wave]
    holds: list[Holds]
    masses: list[float]
    coms: list[np.ndarray]

    def known_loads(self, offsets: np.ndarray, errors: ReferenceErrors,
                    rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per arm, the holds' readings ``Z (3, p)`` and their reference forces ``F (3, 3)``
        (:func:`reference_forces`, drawn arm after arm)."""
        return [(h.Z, reference_forces(h.q, m, offsets, errors, rng))
                for h, m in zip(self.holds, self.masses, strict=True)]


def _hold_device_factory(targets: list[np.ndarray], gain: float = 3.0) -> Callable[[Any], Any]:
    """A device that drives the arm to ``targets[k]`` in episode ``k`` and holds it there."""
    from sfm_envs.operators import ScriptedOperator
    from sfm_envs.teleop.base import ScriptedDevice

    class HoldPose(ScriptedOperator):
        label = "hold"

        def __init__(self, env: Any) -> None:
            super().__init__(env, seed=0, delay_steps=0, wander_std=0.0, noise_std=0.0)
            self.episode = -1

        def reset(self) -> None:
            super().reset()
            self.episode += 1

        def _command(self, obs: dict[str, np.ndarray]) -> tuple[np.ndarray, str]:
            target = targets[self.episode]
            return np.clip(gain * (target - obs["joint_pos"]), -1.0, 1.0), "joint"

    return lambda env: ScriptedDevice(env, operator=HoldPose(env))


def _wave_device_factory(sweep_time: float, spin_speed: float,
                         seed: int) -> Callable[[Any], Any]:
    from sfm_envs.operators import CalibrateOperator
    from sfm_envs.teleop.base import ScriptedDevice

    return lambda env: ScriptedDevice(
        env, operator=CalibrateOperator(env, seed=seed, sweep_time=sweep_time,
                                        spin_speed=spin_speed))


@dataclass(frozen=True)
class Session:
    """Where and how trials are recorded: the datasets root ``data_path``, the simulated sensor
    (``sensor_seed``), the operators' and episodes' ``seed`` and the holds' :class:`TimeModel`.
    Every recording replaces a dataset of the same id."""

    data_path: str | os.PathLike
    sensor_seed: int = 0
    seed: int = 0
    times: TimeModel = field(default_factory=TimeModel)

    def record_holds(self, dataset_id: str, arm: Arm, poses: Sequence[np.ndarray],
                     mass: float) -> Holds:
        """One static hold per joint configuration of ``poses`` with a proof mass of ``mass`` kg
        at ``arm`` (m, sensor frame)."""
        from sfm_envs.recording import load_dataset, record

        tm = self.times
        steps = int(round((tm.move + tm.settle + tm.measure) / DT))
        n_measure = int(round(tm.measure / DT))
        record(ENV_ID, dataset_id, task="calibrate", device=_hold_device_factory(list(poses)),
               episodes=len(poses), seed=self.seed, data_path=self.data_path, overwrite=True,
               max_episode_steps=steps, progress=False,
               env_kwargs={"sensor_seed": self.sensor_seed, "payload_mass": mass,
                           "payload_offset": list(arm), "control": "joint_velocity"},
               stream=io.StringIO())
        ds = load_dataset(dataset_id, data_path=self.data_path)
        Z, q, W = [], [], []
        for ep in ds.iterate_episodes():
            Z.append(np.asarray(ep.observations["gauges"][-n_measure:], float).mean(axis=0))
            q.append(np.asarray(ep.observations["joint_pos"][-n_measure:], float).mean(axis=0))
            W.append(np.asarray(ep.infos["wrench"][-n_measure:], float).mean(axis=0))
        return Holds(np.array(Z), np.array(q), np.array(W))

    def record_wave(self, dataset_id: str, arm: Arm, mass: float, sweep_time: float,
                    spin_speed: float, progress: bool = True) -> Wave:
        """One wave of ``sweep_time`` s at ``spin_speed`` rad/s with a proof mass of ``mass`` kg
        at ``arm`` (m, sensor frame); ``progress`` on stderr."""
        from sfm_envs.recording import load_dataset, record

        steps = int(round(sweep_time / DT))
        record(ENV_ID, dataset_id, task="calibrate",
               device=_wave_device_factory(sweep_time, spin_speed, self.seed), episodes=1,
               seed=self.seed, data_path=self.data_path, overwrite=True,
               max_episode_steps=steps, progress=progress,
               env_kwargs={"sensor_seed": self.sensor_seed, "payload_mass": mass,
                           "payload_offset": list(arm)},
               stream=io.StringIO())
        ep = next(load_dataset(dataset_id, data_path=self.data_path).iterate_episodes())
        return Wave(Z=np.asarray(ep.observations["gauges"], float),
                    W=np.asarray(ep.infos["wrench"], float),
                    tool_pose=np.asarray(ep.observations["tool_pose"], float),
                    seconds=steps * DT)

    def record_trials(self, namespace: str, arms: Sequence[Arm], proof_mass: float,
                      sweep_time: float, spin_speed: float, progress: bool = True) -> Trials:
        """Per moment arm ``k`` of ``arms``, a wave (dataset ``{namespace}/wave-arm{k}-v0``) and
        the three holds of :func:`known_load_poses` (``{namespace}/holds-arm{k}-v0``)."""
        trials = Trials([], [], [], [])
        for k, arm in enumerate(arms):
            m_tool, com = tool_side(proof_mass, arm)
            trials.waves.append(self.record_wave(f"{namespace}/wave-arm{k}-v0", arm, proof_mass,
                                                 sweep_time, spin_speed, progress=progress))
            trials.holds.append(self.record_holds(f"{namespace}/holds-arm{k}-v0", arm,
                                                  known_load_poses(), proof_mass))
            trials.masses.append(m_tool)
            trials.coms.append(com)
        return trials
