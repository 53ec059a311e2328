"""``sfm_envs/FingerPress-v0``: two fingertip F/T sensors pressing on each other (paper sec. 5).

Scene (:mod:`sfm_envs.robots.finger` for each finger's kinematics and frames)
    Finger **a** (home: dome centre at ``(-R_a, 0, 0.25)`` m, ``(0, 0, 0.25)`` in ujoint mode,
    pointing +x) and finger **b**
    (pointing -x), each with 3 prismatic joints (world x, y, z) and a 2-joint remote-centre wrist
    (yaw, pitch about axes through the dome centre), a fixed F/T joint and a hemispherical dome
    whose centre is the sensor origin. Finger a's carriages are held at home by stiff velocity
    motors; its wrist and finger b's wrist follow the commanded angles (velocity motors with a
    P law, 6 rad/s at most).

``coupling``
    ``"dome"`` (default): the domes touch; finger b at ``(R_a + R_b, 0, 0)`` m from a. Finger b
    is driven by a **hybrid force/position controller** at the physics rate (``TORQUE_CONTROL``,
    its velocity motors disabled first): along the press direction ``u`` (unit, world, from
    a's dome centre to b's) a force ``f`` toward a plus damping ``D_n`` (in free space b
    approaches at ``f / D_n``); across ``u`` a stiff PD (``K_t``, ``D_t``) keeps b's centre on the
    ray ``p_a + (R_a + R_b) u``, so the contact normal, and with no friction the contact force,
    lie along ``u``; gravity on its carriages is compensated. A negative ``f`` retracts b, held
    off by a spring beyond ``RETRACT_GAP``. Soft dome contact (``contact_stiffness`` 3e4 N/m;
    measured indentation 0.34 mm at 5 N, 2.0 mm at 30 N).
    ``"ujoint"``: the paper's experiment: the two sensor origins joined by a ball joint (a
    ``JOINT_POINT2POINT`` constraint at both dome centres, which coincide; dome-dome collision
    off), so each sensor's moment arm is constant (zero); ``f`` pushes (> 0) *and* pulls (< 0)
    along ``u``.

Friction (``friction`` kwarg, the pair's lateral friction coefficient; each dome gets
``sqrt(friction)`` as Bullet multiplies them)
    The contact force is still equal and opposite on the two domes (Newton's third law, and
    Bullet applies one impulse to both): **the magnitudes stay equal however large the friction**.
    What friction changes is the *direction*: a tangential component tilts the force off the
    line of centres, so it no longer passes through the dome centres and adds a moment
    ``R n x f_t`` about each sensor origin (R: dome radius). The force-only (rank-3) structure
    the calibration assumes then leaks into the torque gauges, and the readings differ from a
    pure force. It appears where the domes slide (the press direction or a wrist changing under
    load); in a static press the controller keeps the force along the normal and friction stays
    small. Separate from friction, each sensor also carries its own dome's weight
    (``dome_mass`` g, 0.049 N by default) and inertia, which differ between the sensors and
    break the equal-magnitude relation by up to ``2 m_d g`` (10 % at 0.5 N with the defaults).
    ``benchmarks/finger_press.py`` measures both against ``friction``. Measured with the default
    operator (which lifts off between presses): the torque about sensor a's origin over
    ``R |f|``, median/p95, is 0.008/0.027 at 0.5-5 N without friction (the dome weight's
    moment), 0.014/0.053 at friction 0.5 and 1.0 (0.004/0.008 at 15-30 N); ``| |f_a| - |f_b| |``
    median/p95 0.027/0.058 N at every friction, 1.1e-4/1.2e-3 N with the dome weights removed.
    An operator whose press direction trembles by 0.005 rad (0.1 mm at the 2 cm lever) loads
    static friction: the torque fraction at 0.5-5 N becomes 0.20/0.25 (friction 0.25),
    0.27/0.45 (0.5), 0.30/0.72 (1.0), 0.06/0.15 at 5-15 N, and the collaborative calibration's
    held-out RMSE of sensor a over 0.5-30 N grows from 0.060 N to 0.088, 0.102 and 0.113 N.
    In a static press each sensor reads PyBullet's reported contact force (normal plus friction)
    plus its dome's weight to ~1e-7 relative; while the domes slide (a wrist turning at 2 rad/s
    under 10 N) the reading differs from the reported contact force by up to 0.23 %.

Action (``Box(-1, 1, (7,), float32)``, clipped)
    ``[f, az, el, yaw_a, pitch_a, yaw_b, pitch_b]``: press force ``f * max_force`` N (> 0 push,
    < 0 pull or retract), press direction ``u = (cos el cos az, cos el sin az, sin el)`` with
    ``az, el`` scaled by ``direction_cone`` (rad), wrist angle targets scaled by ``wrist_range``
    (rad).

Observation (``Dict``, float32, clipped to finite bounds)
    ``gauges_a (p,)``, ``gauges_b (p,)``: raw counts of each sensor (``±adc_limit``);
    ``joint_pos (10,)``: finger a's then b's joints (m, m, m, rad, rad);
    ``joint_vel (10,)``: their rates (m/s, rad/s; ±5 and ±20).

``info``
    ``wrench_a``, ``wrench_b`` (6,): the true wrenches (N, N·m; dome on sensor, each in its own
    sensor frame, about its origin); ``rotation_a``, ``rotation_b`` (3, 3) world <- sensor and
    ``origin_a``, ``origin_b`` (3,) m: the sensor frames; ``contact_force`` (3,) N (world): the
    total force on dome a from dome b as PyBullet reports it (``getContactPoints``: normal force
    along the normal plus both lateral friction forces); ``contact_normal_force`` N and
    ``contact_friction_force`` (3,) N its parts; ``in_contact``; ``constraint_force`` (3,) N
    (ujoint: the ball joint's force from ``getConstraintState``); ``press_direction`` (3,) and
    ``force_command`` N; ``saturated``; ``time`` s. Ground truth on ``env.unwrapped``:
    ``sensor_a``, ``sensor_b`` (each a :class:`~sfm_envs.sensors.StrainGaugeSensor`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import pybullet
from gymnasium import spaces

from sfm_envs.robots.finger import (
    DOME_LINK,
    N_JOINTS,
    PRISMATIC,
    PRISMATIC_LIMIT,
    WRIST,
    WRIST_LIMIT,
    Finger,
)
from sfm_envs.sensors import StrainGaugeSensor
from sfm_envs.sim import Simulation

__all__ = ["FingerPressEnv", "COUPLINGS", "DEFAULT_SENSOR_KWARGS", "HEIGHT", "RETRACT_GAP"]

COUPLINGS = ("dome", "ujoint")
#: Fingertip sensors: 40 N / 2 N·m full scale, 2 counts noise, 0.5 % quadratic nonlinearity.
DEFAULT_SENSOR_KWARGS: dict[str, Any] = {"force_range": 40.0, "torque_range": 2.0,
                                         "noise_std": 2.0, "nonlinearity": 0.005}
HEIGHT = 0.25  # m, dome centres above the (visual) floor
RETRACT_GAP = 0.001  # m, finger b is held within this gap when retracting (dome coupling)
#: N/m, tangential stiffness of finger b's hybrid controller: above the negative stiffness
#: ``f / (R_a + R_b)`` (2e3 N/m at 40 N) of one dome pressed onto another, low enough that
#: static friction stores little tangential force (``K_t`` times the slip).
K_T = 5.0e3
D_T = 80.0  # N s/m, tangential damping
D_N = 100.0  # N s/m, damping along the press direction
K_GAP = 2.0e3  # N/m, the retract spring beyond RETRACT_GAP
HOLD_VELOCITY_GAIN = 50.0  # 1/s, finger a's carriages back to home
HOLD_FORCE = 500.0  # N, finger a's carriage motors
WRIST_GAIN = 40.0  # 1/s
WRIST_SPEED = 6.0  # rad/s
WRIST_TORQUE = 5.0  # N·m


class FingerPressEnv(gym.Env):
    """Two fingertip sensors pressing on each other (module docstring for spaces and physics).

    Parameters
    ----------
    coupling: ``"dome"`` (fingertips pressing) or ``"ujoint"`` (sensors joined by a ball joint).
    sensor_seeds: ``(a, b)`` seeds of the two hidden :class:`StrainGaugeSensor` s (fixed for the
        life of the environment, whatever the reset seed).
    friction: the pair's lateral friction coefficient (>= 0).
    dome_radius: m (both domes). dome_mass: kg (each).
    max_force: N, the force of a full action.
    direction_cone: rad, the largest press azimuth/elevation from the x axis.
    wrist_range: rad, the largest wrist angle target (<= the joint limit 1.2 rad).
    sensor_kwargs: ``StrainGaugeSensor`` settings for both sensors (default
        :data:`DEFAULT_SENSOR_KWARGS`; given keys replace the defaults).
    contact_stiffness, contact_damping: dome contact, N/m and N s/m.
    render_mode: ``None``, ``"human"`` or ``"rgb_array"``.
    control_dt, substeps: s per step (default 0.01, 100 Hz) and physics substeps (10: 1 kHz).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 100}

    def __init__(
        self,
        coupling: str = "dome",
        sensor_seeds: Sequence[int] = (1, 2),
        friction: float = 0.5,
        dome_radius: float = 0.01,
        dome_mass: float = 0.005,
        max_force: float = 40.0,
        direction_cone: float = np.deg2rad(40.0),
        wrist_range: float = np.deg2rad(40.0),
        sensor_kwargs: dict[str, Any] | None = None,
        contact_stiffness: float = 3.0e4,
        contact_damping: float = 100.0,
        render_mode: str | None = None,
        control_dt: float = 0.01,
        substeps: int = 10,
    ) -> None:
        super().__init__()
        if coupling not in COUPLINGS:
            raise ValueError(f"coupling={coupling!r} is not one of {COUPLINGS}.")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode={render_mode!r} is not one of "
                             f"{self.metadata['render_modes']} or None.")
        seeds = tuple(int(s) for s in sensor_seeds)
        if len(seeds) != 2:
            raise ValueError(f"sensor_seeds={sensor_seeds!r}: give two seeds (a, b).")
        if seeds[0] == seeds[1]:
            raise ValueError(f"sensor_seeds={seeds}: two sensors with one seed would be "
                             "identical; give different seeds.")
        if not (np.isfinite(friction) and friction >= 0):
            raise ValueError(f"friction={friction!r} must be >= 0 and finite.")
        for name, value in (("max_force", max_force), ("direction_cone", direction_cone),
                            ("wrist_range", wrist_range)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name}={value!r} must be positive and finite.")
        if wrist_range > WRIST_LIMIT or direction_cone > np.deg2rad(80.0):
            raise ValueError(f"wrist_range={wrist_range!r} rad must be <= {WRIST_LIMIT} and "
                             f"direction_cone={direction_cone!r} rad <= 80 degrees.")
        self.coupling = coupling
        self.render_mode = render_mode
        self.sensor_seeds = seeds
        self.friction = float(friction)
        self.max_force = float(max_force)
        self.direction_cone = float(direction_cone)
        self.wrist_range = float(wrist_range)
        kw = {**DEFAULT_SENSOR_KWARGS, **(sensor_kwargs or {})}
        self.sensor_a = StrainGaugeSensor(seed=seeds[0], **kw)
        self.sensor_b = StrainGaugeSensor(seed=seeds[1], **kw)
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / control_dt))}

        self.sim = Simulation(control_dt=control_dt, substeps=substeps,
                              gui=render_mode == "human")
        c = self.sim._require()
        r = float(dome_radius)
        self.dome_radius = r
        self.contact_distance = 2.0 * r if coupling == "dome" else 0.0
        home_a = np.array([-self.contact_distance / 2, 0.0, HEIGHT])
        home_b = np.array([self.contact_distance / 2, 0.0, HEIGHT])
        mu = float(np.sqrt(self.friction))
        fk = {"dome_radius": r, "dome_mass": dome_mass, "lateral_friction": mu,
              "contact_stiffness": contact_stiffness, "contact_damping": contact_damping}
        self.finger_a = Finger(self.sim, home_a, +1, rgba="0.8 0.6 0.5 1", **fk)
        self.finger_b = Finger(self.sim, home_b, -1, rgba="0.5 0.6 0.8 1", **fk)
        a, b = self.finger_a.body, self.finger_b.body
        for la in range(-1, DOME_LINK + 1):
            for lb in range(-1, DOME_LINK + 1):
                c.setCollisionFilterPair(a, b, la, lb, int(
                    coupling == "dome" and la == DOME_LINK and lb == DOME_LINK))
        self.constraint: int | None = None
        if coupling == "ujoint":
            self.constraint = int(c.createConstraint(
                a, DOME_LINK, b, DOME_LINK, pybullet.JOINT_POINT2POINT, [0.0, 0.0, 0.0],
                self.finger_a.com_frame_position([0.0, 0.0, 0.0]),
                self.finger_b.com_frame_position([0.0, 0.0, 0.0])))
            c.changeConstraint(self.constraint, maxForce=10.0 * self.max_force)
        floor_vis = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=[0.3, 0.3, 0.005],
                                        rgbaColor=[0.45, 0.42, 0.38, 1.0])
        c.createMultiBody(0.0, -1, floor_vis, basePosition=[0.0, 0.0, HEIGHT - 0.06])
        self._rest_b = np.array([0.002, 0.0, 0.0]) if coupling == "dome" else np.zeros(3)
        self.finger_a.reset_joints(np.zeros(N_JOINTS))
        self.finger_b.reset_joints(np.r_[self._rest_b, 0.0, 0.0])
        self._initial_state = self.sim.save_state()
        self._g_comp = self.sim.gravity * self.finger_b.z_load_mass

        p = self.sensor_a.n_gauges
        lo, hi = self.sensor_a.observation_bounds
        jl = np.array([PRISMATIC_LIMIT + 0.01] * 3 + [WRIST_LIMIT + 0.1] * 2)
        vl = np.array([5.0] * 3 + [20.0] * 2)
        self._pos_hi = np.tile(jl, 2).astype(np.float32)
        self._vel_hi = np.tile(vl, 2).astype(np.float32)
        self.observation_space = spaces.Dict({
            "gauges_a": spaces.Box(lo, hi, shape=(p,), dtype=np.float32),
            "gauges_b": spaces.Box(lo, hi, shape=(self.sensor_b.n_gauges,), dtype=np.float32),
            "joint_pos": spaces.Box(-self._pos_hi, self._pos_hi, dtype=np.float32),
            "joint_vel": spaces.Box(-self._vel_hi, self._vel_hi, dtype=np.float32),
        })
        self.action_space = spaces.Box(-1.0, 1.0, shape=(7,), dtype=np.float32)
        self._adc_limit = float(self.sensor_a.adc_limit)
        self._steps = 0
        self._reset_done = False
        self._command = np.zeros(7)
        self._info: dict[str, Any] = {}

    # -- Gymnasium API ---------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Restore the saved initial state (no URDF reloaded); small random wrist angles."""
        super().reset(seed=seed)
        self.sim.restore_state(self._initial_state)
        rng = self.np_random
        wrists = rng.uniform(-0.05, 0.05, size=4)
        self.finger_a.reset_joints(np.r_[0.0, 0.0, 0.0, wrists[:2]])
        self.finger_b.reset_joints(np.r_[self._rest_b, wrists[2:]])
        # finger b's carriages are force controlled: their velocity motors off
        self.finger_b.velocity_motors(PRISMATIC, [0.0] * 3, [0.0] * 3)
        self._command = np.r_[0.0, 0.0, 0.0, wrists / self.wrist_range]
        self._steps = 0
        self._reset_done = True
        self._advance(self._command)
        obs = self._observe()
        return obs, self._info

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Apply ``action`` for ``control_dt`` s. Reward 0 (a data-collection environment)."""
        if not self._reset_done:
            raise RuntimeError("call reset() before step().")
        if self.sim.client is None:
            raise RuntimeError("the environment is closed; create a new one.")
        a = np.array(action, dtype=np.float64).reshape(-1)
        if a.shape != (7,):
            raise ValueError(f"action has shape {np.shape(action)}; expected (7,) in [-1, 1]: "
                             "[force, azimuth, elevation, yaw_a, pitch_a, yaw_b, pitch_b].")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action {np.asarray(action).tolist()} contains NaN or inf; "
                             "actions must be finite numbers in [-1, 1].")
        np.clip(a, -1.0, 1.0, out=a)
        self._command = a
        self._advance(a)
        self._steps += 1
        return self._observe(), 0.0, False, False, self._info

    def render(self) -> np.ndarray | None:
        """``rgb_array``: a ``uint8 (240, 320, 3)`` image of the fingertips."""
        if self.render_mode == "rgb_array":
            return self.sim.render_rgb(target=(0.0, 0.0, HEIGHT), distance=0.22, yaw=30.0,
                                       pitch=-25.0)
        return None

    def close(self) -> None:
        """Disconnect the physics server; calling it again does nothing."""
        sim = getattr(self, "sim", None)
        if sim is not None:
            sim.close()

    # -- helpers ---------------------------------------------------------------------------
    def press_direction(self, action: np.ndarray | None = None) -> np.ndarray:
        """Unit press direction ``u (3,)`` (world) of ``action`` (default: the last command)."""
        a = self._command if action is None else np.asarray(action, dtype=float)
        az, el = a[1] * self.direction_cone, a[2] * self.direction_cone
        return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])

    def action_for(self, force: float, direction: Sequence[float],
                   wrists: Sequence[float] = (0.0, 0.0, 0.0, 0.0)) -> np.ndarray:
        """The action ``(7,)`` float32 for a press of ``force`` N along world ``direction``
        (normalised; must lie within the cone) with wrist angles ``(yaw_a, pitch_a, yaw_b,
        pitch_b)`` rad."""
        u = np.asarray(direction, dtype=float)
        u = u / np.linalg.norm(u)
        el = np.arcsin(np.clip(u[2], -1.0, 1.0))
        az = np.arctan2(u[1], u[0])
        a = np.r_[force / self.max_force, az / self.direction_cone, el / self.direction_cone,
                  np.asarray(wrists, dtype=float) / self.wrist_range]
        if np.any(np.abs(a) > 1.0 + 1e-9):
            raise ValueError(f"force {force} N, direction {u.tolist()} or wrists {wrists} lie "
                             "outside max_force / direction_cone / wrist_range.")
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    # -- internals -------------------------------------------------------------------------
    def _advance(self, a: np.ndarray) -> None:
        fa, fb = self.finger_a, self.finger_b
        u = self.press_direction(a)
        force = float(a[0]) * self.max_force
        targets = a[3:] * self.wrist_range
        qa, _, _ = fa.read()
        qb, _, _ = fb.read()
        wa = np.clip(WRIST_GAIN * (targets[:2] - qa[3:]), -WRIST_SPEED, WRIST_SPEED)
        wb = np.clip(WRIST_GAIN * (targets[2:] - qb[3:]), -WRIST_SPEED, WRIST_SPEED)
        hold = np.clip(-HOLD_VELOCITY_GAIN * qa[:3], -1.0, 1.0)
        fa.velocity_motors(list(PRISMATIC) + list(WRIST), np.r_[hold, wa],
                           [HOLD_FORCE] * 3 + [WRIST_TORQUE] * 2)
        fb.velocity_motors(WRIST, wb, [WRIST_TORQUE] * 2)
        proj = np.eye(3) - np.outer(u, u)
        step = self.sim.client.stepSimulation
        ujoint = self.coupling == "ujoint"
        for _ in range(self.sim.substeps):
            pa = fa.home + fa.prismatic_state()[0]
            xb, vb = fb.prismatic_state()
            pb = fb.home + xb
            rel = pb - pa
            target = pa + self.contact_distance * u
            f = -force * u - D_N * (vb @ u) * u + proj @ (K_T * (target - pb) - D_T * vb)
            if not ujoint:
                gap = rel @ u - self.contact_distance - RETRACT_GAP
                if gap > 0.0:
                    f -= K_GAP * gap * u
            f[2] += self._g_comp
            fb.joint_forces(PRISMATIC, f)
            step()

    def _observe(self) -> dict[str, np.ndarray]:
        fa, fb = self.finger_a, self.finger_b
        qa, qda, wa = fa.read()
        qb, qdb, wb = fb.read()
        za = self.sensor_a.measure(wa, rng=self.np_random)
        zb = self.sensor_b.measure(wb, rng=self.np_random)
        oa, _, ra = fa.sensor_pose()
        ob, _, rb = fb.sensor_pose()
        c = self.sim._require()
        normal = 0.0
        total = np.zeros(3)
        friction = np.zeros(3)
        if self.coupling == "dome":
            for cp in c.getContactPoints(fa.body, fb.body, DOME_LINK, DOME_LINK):
                # cp[7]: normal on B (from B to A); force on A = N n + friction terms
                n_force = cp[9] * np.asarray(cp[7])
                fr = cp[10] * np.asarray(cp[11]) + cp[12] * np.asarray(cp[13])
                normal += cp[9]
                total += n_force + fr
                friction += fr
        cforce = np.zeros(3)
        if self.constraint is not None:
            cforce = np.asarray(c.getConstraintState(self.constraint)[:3], dtype=float)
        sat = bool(max(np.abs(za).max(), np.abs(zb).max()) >= self._adc_limit)
        self._info = {
            "wrench_a": wa, "wrench_b": wb,
            "rotation_a": ra, "rotation_b": rb, "origin_a": oa, "origin_b": ob,
            "contact_force": total, "contact_normal_force": float(normal),
            "contact_friction_force": friction, "in_contact": bool(normal > 0.0),
            "constraint_force": cforce, "press_direction": self.press_direction(),
            "force_command": float(self._command[0] * self.max_force),
            "saturated": sat, "time": self._steps * self.sim.control_dt,
        }
        pos = np.clip(np.r_[qa, qb], -self._pos_hi, self._pos_hi).astype(np.float32)
        vel = np.clip(np.r_[qda, qdb], -self._vel_hi, self._vel_hi).astype(np.float32)
        lo, hi = -self._adc_limit, self._adc_limit
        return {"gauges_a": np.clip(za, lo, hi).astype(np.float32),
                "gauges_b": np.clip(zb, lo, hi).astype(np.float32),
                "joint_pos": pos, "joint_vel": vel}
