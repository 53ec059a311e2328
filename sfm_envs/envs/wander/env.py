"""``sfm_envs/Wander-v0``: a differential-drive robot wandering seeded arenas, with stalls and jams.

The robot (:mod:`sfm_envs.robots.wander_robot`) is a Kobuki-sized round base with a ring of range
sensors, wheel encoders and a bumper. Arenas (:mod:`sfm_envs.envs.wander.arena`) hold walls,
boxes, narrow corridors, corners, concave dead ends and light movable objects.

Action (``Box(-1, 1, (2,), float32)``, clipped)
    Left and right wheel speed targets as fractions of ``MAX_WHEEL_SPEED`` (14.3 rad/s, i.e.
    0.5 m/s at the rim). Positive is forward.

Observation (``Dict``, float32, every entry clipped to its finite bounds; copies)
    ``ranges (n_rays,)`` in [0, 1]: distance from the sensor ring to the first obstacle along each
    ray divided by ``max_range`` (1: nothing within range). Ray ``k`` looks at bearing
    ``2 pi k / n_rays`` rad counter-clockwise from the front (ray 0 straight ahead).
    ``wheel_speed (2,)`` in [-2, 2]: the encoder-measured wheel speeds ``(left, right)`` over the
    last step, as fractions of ``MAX_WHEEL_SPEED``.
    ``bump (1,)`` in {0, 1}: the bumper (the body touches something) after the step.
    ``stalled (1,)`` in {0, 1}: the stall detector, see below.

Stall detection (as a robot would do it, from commanded vs measured wheel speed)
    For the step just taken, with command ``u`` (2,) and encoder reading ``m`` (2,) (both rad/s),
    the wheels *lag* when the command is non-trivial, ``|u| >= stall_min_command * ||(1, 1)||``
    ``* MAX_WHEEL_SPEED``, and the measured motion along the command is less than
    ``stall_ratio`` (0.3) of it: ``m . u < stall_ratio |u|^2``. The robot is *stalled* once the
    wheels have lagged for ``stall_time`` s in a row (default 0.3 s; in free space the wheels
    lag for at most 3 steps, 0.15 s, when starting or reversing a turn at 0.8 of full speed,
    measured). No pose or contact information is used.

Reward (for reinforcement learning)
    ``+1`` per coverage cell entered for the first time in the episode, ``-1`` per collision (a
    rising edge of the bumper) and ``-1`` per second stalled (``-control_dt`` per stalled step).

Episode
    No natural end; ``terminated`` only if the robot tips over (never seen). Registered with
    ``max_episode_steps=6000`` (5 simulated minutes at the default 20 Hz).

``info``
    ``coverage`` (fraction of the arena's free cells visited), ``cells_visited``, ``collisions``
    (count), ``stalled_time`` (s), ``pose`` ``(x, y, yaw)`` (m, m, rad; world), ``bump`` and
    ``stalled`` (bool), ``time`` (s), ``arena_seed``.

Arenas and resets
    ``arena_seed=None`` (default): each reset draws an arena seed from ``self.np_random`` (so
    ``reset(seed=s)`` always gives the same arena and start pose); ``arena_seed=k``: always arena
    ``k`` and only the start pose is drawn. ``reset(options={"arena_seed": k})`` overrides both.
    Every reset rebuilds the physics world from empty (``Simulation.reset_world`` + URDF load,
    about 12 ms; the arena's geometry is generated once per arena seed), so an episode never
    depends on what the instance did before (Gymnasium's reset contract) and equals a fresh
    environment's bit for bit. Restoring a state saved after the build is not enough: PyBullet's
    ``restoreState`` restores poses and velocities but not the bodies' activation (the movable
    boxes fall asleep after 2 s at rest) nor their deactivation timers, and with ``arena_seed=4``
    ``reset(seed=7)`` then drove the teacher differently after two other episodes (ranges apart
    from step 64 on). Only the world built by the constructor (``arena_seed=k``) is used as is by
    the first reset, as nothing has run in it.

Rates: ``control_dt`` 0.05 s (20 Hz), ``substeps`` 5 (100 Hz physics), 10 solver iterations.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sfm_envs.envs.wander.arena import Arena, generate_arena
from sfm_envs.robots.wander_robot import MAX_WHEEL_SPEED, WanderRobot
from sfm_envs.sim import Simulation

__all__ = ["WanderEnv", "REWARD_NEW_CELL", "REWARD_COLLISION", "REWARD_STALL_PER_S"]

REWARD_NEW_CELL = 1.0
REWARD_COLLISION = -1.0
REWARD_STALL_PER_S = -1.0
SOLVER_ITERATIONS = 10


class WanderEnv(gym.Env):
    """The wandering robot (module docstring for spaces, reward and resets).

    Parameters
    ----------
    n_rays:
        Number of range rays (default 16).
    max_range:
        Ray length beyond the sensor ring, m (default 2.0).
    arena_seed:
        ``None`` (a new arena per reset, from ``np_random``) or a fixed arena seed.
    range_noise_std:
        Gaussian noise on the normalised ranges (default 0: exact), drawn from ``np_random``.
    stall_time, stall_ratio, stall_min_command:
        The stall detector (module docstring): s, fraction, fraction of full speed.
    cell:
        Coverage cell size, m (default 0.25).
    render_mode:
        ``None``, ``"human"`` (PyBullet GUI) or ``"rgb_array"`` (top view, TinyRenderer).
    control_dt, substeps:
        Seconds per step and physics substeps per step.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}
    task = "wander"

    def __init__(
        self,
        n_rays: int = 16,
        max_range: float = 2.0,
        arena_seed: int | None = None,
        range_noise_std: float = 0.0,
        stall_time: float = 0.3,
        stall_ratio: float = 0.3,
        stall_min_command: float = 0.1,
        cell: float = 0.25,
        render_mode: str | None = None,
        control_dt: float = 0.05,
        substeps: int = 5,
    ) -> None:
        super().__init__()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode={render_mode!r} is not one of {self.metadata['render_modes']} "
                "or None."
            )
        if isinstance(n_rays, bool) or int(n_rays) != n_rays or int(n_rays) < 1:
            raise ValueError(f"n_rays={n_rays!r} must be an integer >= 1 (default 16).")
        for name, value in (("max_range", max_range), ("stall_time", stall_time),
                            ("control_dt", control_dt)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name}={value!r} must be positive and finite.")
        if not (np.isfinite(range_noise_std) and range_noise_std >= 0):
            raise ValueError(f"range_noise_std={range_noise_std!r} must be >= 0 and finite.")
        if not (0 < stall_ratio < 1):
            raise ValueError(f"stall_ratio={stall_ratio!r} must be within (0, 1).")
        if not (0 < stall_min_command < 1):
            raise ValueError(f"stall_min_command={stall_min_command!r} must be within (0, 1).")
        if arena_seed is not None and (isinstance(arena_seed, bool)
                                       or int(arena_seed) != arena_seed):
            raise ValueError(f"arena_seed={arena_seed!r} must be an integer or None.")
        self.n_rays = int(n_rays)
        self.max_range = float(max_range)
        self.fixed_arena_seed = None if arena_seed is None else int(arena_seed)
        self.range_noise_std = float(range_noise_std)
        self.stall_ratio = float(stall_ratio)
        self.stall_steps = max(1, int(round(stall_time / control_dt)))
        self._min_cmd2 = (stall_min_command * MAX_WHEEL_SPEED) ** 2 * 2.0
        self.cell = float(cell)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / control_dt))}

        self.sim = Simulation(control_dt=control_dt, substeps=substeps,
                              gui=render_mode == "human")
        self.dt = self.sim.control_dt
        self.arena: Arena | None = None
        self.robot: WanderRobot | None = None
        self.wall_ids: list[int] = []
        self.movable_ids: list[int] = []
        self._pristine = False  # the world is as built, nothing has stepped or moved in it
        self._start_candidates = np.zeros((0, 2))

        self.observation_space = spaces.Dict({
            "ranges": spaces.Box(0.0, 1.0, shape=(self.n_rays,), dtype=np.float32),
            "wheel_speed": spaces.Box(-2.0, 2.0, shape=(2,), dtype=np.float32),
            "bump": spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32),
            "stalled": spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32),
        })
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._reset_done = False
        self._visited = np.zeros((1, 1), dtype=bool)
        self._init_counters()
        if self.fixed_arena_seed is not None:
            self._build(self.fixed_arena_seed)

    # -- Gymnasium API ---------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Rebuild the arena's world and place the robot at a random free start pose."""
        super().reset(seed=seed)
        if self.sim.client is None:
            raise RuntimeError("the environment is closed; create a new one.")
        rng = self.np_random
        if options is not None and options.get("arena_seed") is not None:
            arena_seed = options["arena_seed"]
            if isinstance(arena_seed, bool) or int(arena_seed) != arena_seed:
                raise ValueError(f"options['arena_seed']={arena_seed!r} must be an integer.")
            arena_seed = int(arena_seed)
        elif self.fixed_arena_seed is not None:
            arena_seed = self.fixed_arena_seed
        else:
            arena_seed = int(rng.integers(0, 2**31 - 1))
        if not (self._pristine and arena_seed == self.arena.seed):
            self._build(arena_seed)
        self._pristine = False
        robot = self.robot
        assert robot is not None and self.arena is not None
        x, y = self._start_candidates[int(rng.integers(len(self._start_candidates)))]
        yaw = float(rng.uniform(-math.pi, math.pi))
        robot.place(float(x), float(y), yaw)
        self._init_counters()
        self._visited = np.zeros_like(self.arena.free_cells)
        self._visit(float(x), float(y))
        robot.sync_encoders()
        robot.read_pose()
        self._reset_done = True
        self._wheel = (0.0, 0.0)
        self._bump = robot.bumped()
        return self._observe(), self._info()

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Drive the wheels at ``action`` for ``control_dt`` s. Returns the Gymnasium 5-tuple."""
        if self.sim.client is None:
            raise RuntimeError("the environment is closed; create a new one.")
        if not self._reset_done:
            raise RuntimeError("call reset() before step().")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,):
            if a.size == 2:
                a = a.reshape(2)
            else:
                raise ValueError(
                    f"action has shape {np.shape(action)}; expected (2,): left and right wheel "
                    "speeds in [-1, 1]."
                )
        left, right = float(a[0]), float(a[1])
        if not (math.isfinite(left) and math.isfinite(right)):
            raise ValueError(
                f"action {np.asarray(action).tolist()} contains NaN or inf; actions must be "
                "finite wheel speeds in [-1, 1] (check the policy's output)."
            )
        # clip to [-1, 1] and scale to rad/s (scalar code: np.clip costs ~10 us here)
        cl = min(max(left, -1.0), 1.0) * MAX_WHEEL_SPEED
        cr = min(max(right, -1.0), 1.0) * MAX_WHEEL_SPEED
        robot = self.robot
        robot.command((cl, cr))
        self.sim.step()
        self._steps += 1
        ml, mr = robot.read_encoders(self.dt)
        self._wheel = (ml, mr)
        # stall detector: the wheels lag the (non-trivial) command for stall_steps in a row
        c2 = cl * cl + cr * cr
        lagging = c2 >= self._min_cmd2 and ml * cl + mr * cr < self.stall_ratio * c2
        self._lag = self._lag + 1 if lagging else 0
        self._stalled = self._lag >= self.stall_steps
        bump = robot.bumped()
        reward = 0.0
        if bump and not self._bump:
            self._collisions += 1
            reward += REWARD_COLLISION
        self._bump = bump
        if self._stalled:
            self._stalled_time += self.dt
            reward += REWARD_STALL_PER_S * self.dt
        x, y, _ = robot.read_pose()
        reward += REWARD_NEW_CELL * self._visit(x, y)
        terminated = robot.upright() < 0.5
        return self._observe(), float(reward), bool(terminated), False, self._info()

    def render(self) -> np.ndarray | None:
        """``rgb_array``: a ``uint8 (240, 320, 3)`` top view of the arena; ``human``: the GUI."""
        if self.render_mode != "rgb_array":
            return None
        if self.arena is None:
            raise RuntimeError("call reset() before render().")
        a = self.arena
        return self.sim.render_rgb(target=(0.0, 0.0, 0.0), distance=1.05 * max(a.width, a.depth),
                                   yaw=0.0, pitch=-89.9, fov=60.0)

    def close(self) -> None:
        """Disconnect the physics server; calling it again does nothing."""
        sim = getattr(self, "sim", None)
        if sim is not None:
            sim.close()

    # -- ground truth ----------------------------------------------------------------------
    @property
    def pose(self) -> tuple[float, float, float]:
        """The robot's ``(x, y, yaw)`` (m, m, rad; world)."""
        if self.robot is None:
            raise RuntimeError("call reset() first.")
        return self.robot.pose()

    @property
    def coverage(self) -> float:
        """Fraction of the arena's free cells visited this episode."""
        if self.arena is None:
            return 0.0
        return self._n_visited / max(1, self.arena.n_free_cells)

    # -- internals -------------------------------------------------------------------------
    def _build(self, arena_seed: int) -> None:
        """Build arena ``arena_seed`` in an emptied world (the same world as a fresh env's)."""
        sim = self.sim
        sim.reset_world()
        c = sim._require()
        # fewer iterations than the F/T-sensor default and pyramid (not cone) friction: the
        # robot needs no precise contact forces, and this halves the physics time per step
        c.setPhysicsEngineParameter(numSolverIterations=SOLVER_ITERATIONS, enableConeFriction=0)
        arena = self.arena
        if arena is None or arena.seed != arena_seed:
            arena = generate_arena(arena_seed, cell=self.cell)
        self.wall_ids, self.movable_ids = arena.build(sim)
        self.robot = WanderRobot(sim, n_rays=self.n_rays, max_range=self.max_range)
        cand = arena.start_candidates()
        if len(cand) == 0:  # pragma: no cover - the generator leaves open blocks
            raise RuntimeError(f"arena seed {arena_seed} has no start position.")
        self.robot.place(float(cand[0, 0]), float(cand[0, 1]), 0.0)
        for _ in range(2):  # let the movables settle on the floor
            sim.step()
        self._start_candidates = cand
        self.arena = arena
        self._pristine = True

    def _init_counters(self) -> None:
        self._steps = 0
        self._lag = 0
        self._stalled = False
        self._stalled_time = 0.0
        self._collisions = 0
        self._n_visited = 0
        self._bump = False
        self._wheel = (0.0, 0.0)

    def _visit(self, x: float, y: float) -> int:
        """Mark the coverage cell under ``(x, y)``; 1 if it is free and new, else 0."""
        arena = self.arena
        iy, ix = arena.cell_of(x, y)
        if arena.free_cells[iy, ix] and not self._visited[iy, ix]:
            self._visited[iy, ix] = True
            self._n_visited += 1
            return 1
        return 0

    def _observe(self) -> dict[str, np.ndarray]:
        ranges, _ = self.robot.ranges()
        if self.range_noise_std > 0:
            ranges = ranges + self.range_noise_std * self.np_random.standard_normal(self.n_rays)
            np.clip(ranges, 0.0, 1.0, out=ranges)
        k = 1.0 / MAX_WHEEL_SPEED
        wheel = [min(max(w * k, -2.0), 2.0) for w in self._wheel]
        return {
            "ranges": ranges.astype(np.float32),
            "wheel_speed": np.array(wheel, dtype=np.float32),
            "bump": np.array([1.0 if self._bump else 0.0], dtype=np.float32),
            "stalled": np.array([1.0 if self._stalled else 0.0], dtype=np.float32),
        }

    def _info(self) -> dict[str, Any]:
        return {
            "coverage": self.coverage,
            "cells_visited": self._n_visited,
            "collisions": self._collisions,
            "stalled_time": self._stalled_time,
            "pose": np.array(self.robot.pose()),
            "bump": bool(self._bump),
            "stalled": bool(self._stalled),
            "time": self._steps * self.dt,
            "arena_seed": self.arena.seed,
        }
