"""Skills from recorded datasets: ``sfm_envs`` recordings meet ``primordial`` (PUMA primitives).

``primordial`` is pure numpy and never reads datasets or environments; this module joins them:

* :func:`load_demonstrations` reads recorded episodes (``sfm_envs.recording.skill_sequences``)
  with their operator labels; :func:`extract` fits a ``SkillExtractor`` on them;
  :func:`recognize` segments a recorded dataset with a library and scores it against the
  recorded labels; :func:`replay` runs a library's gate policy (``PrimitiveLibrary.policy``) in
  an environment and counts successes.
* :func:`true_controller` derives the raw-count controller a PUMA damping operator really runs,
  from the environment's ground truth (the check of an extracted ``K_``).
* :class:`MatingOperator`: flat-plate mating by a person, a guarded move that switches to
  rotational accommodation once contact is felt; its label (``guarded_move`` then
  ``accommodate``) is what recognition must recover.

The true controller (``sfm_envs/PumaWrist-v0``, ``control="twist"``)
-------------------------------------------------------------------
The damping operator (``sfm_envs.operators.DampingOperator``) commands the TCP twist
``u = K_d (w - w_ref)`` from its own wrench estimate ``w = T C (z_seen - z_tare)``, where

* ``C (6, p)`` is the sensor's *true* calibration (``sensor.true_calibration_matrix``, counts ->
  N, N·m at the sensor origin), ``z_tare (p,)`` the first reading of the episode (the reset
  observation), ``z_seen`` the reading ``d = delay_steps`` steps old (``z_(t-d)``, and ``z_0``
  while fewer than ``d`` steps have passed);
* ``T = [[I, 0], [-[r_tcp]x, I]] (6, 6)`` moves the wrench from the sensor origin to the TCP
  (``r_tcp = TCP_OFFSET``, 8 cm along the tool axis: ``tau_tcp = tau - r_tcp x f``);
* ``w_ref = (0, 0, -f_ref, 0, 0, 0)``.

The action is the twist over the full-scale speeds, ``a = D^-1 u`` with ``D = diag(v_max (x3),
omega_max (x3))``, plus the operator's wander (and white noise when recorded stochastically),
clipped to [-1, 1]. Hence, in raw counts,

    a_t = K z_(t-d) + b,   K = D^-1 K_d T C  (6, p),   b = -K z_tare - D^-1 K_d w_ref  (6,).

``K`` has rank 3 for a guarded move (``K_d`` acts on forces only) and 6 for accommodation. The
tare puts the episode's gravity load (the tool's weight in the sensor frame) into ``b``. The
reaction delay is accounted for by pairing each action with the observation ``d`` steps
earlier: a single delay ``lags=[d]`` in the extractor (:func:`estimate_delay` picks ``d`` as the
delay whose fitted primitive predicts held-out actions best).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from sfm_envs.envs.puma_wrist import FORCE_TARGET
from sfm_envs.operators import ACCOMMODATE_KD, GUARDED_MOVE_KD, DampingOperator
from sfm_envs.robots.puma import TCP_OFFSET

__all__ = [
    "TrueController", "true_controller", "MatingOperator", "mating_device",
]


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


@dataclass(frozen=True)
class TrueController:
    """``a_t = clip(K z_(t-d) + offset - K z_tare)``: a damping operator in raw counts.

    ``K (6, p)`` action per count, ``offset (6,)`` the action at zero wrench error
    (``-D^-1 K_d w_ref``), ``delay_steps`` the reaction delay ``d`` (module docstring).
    """

    K: np.ndarray
    offset: np.ndarray
    delay_steps: int

    def bias(self, z_tare: np.ndarray) -> np.ndarray:
        """``b (6,) = offset - K z_tare`` for an episode whose first reading is ``z_tare (p,)``."""
        return self.offset - self.K @ np.asarray(z_tare, dtype=float)

    def actions(self, Z: np.ndarray, clip: bool = True) -> np.ndarray:
        """The operator's actions ``(T, 6)`` (without wander and noise) for one episode's
        readings ``Z (T, p)``, each chosen from the reading ``d`` steps earlier (``Z[0]`` tares)."""
        Z = np.asarray(Z, dtype=float)
        seen = Z[np.maximum(np.arange(len(Z)) - self.delay_steps, 0)]
        A = seen @ self.K.T + self.bias(Z[0])
        return np.clip(A, -1.0, 1.0) if clip else A


def true_controller(
    env: gym.Env,
    task: str | None = None,
    K_d: np.ndarray | None = None,  # noqa: N803 - the paper's symbol
    f_ref: float = FORCE_TARGET,
    delay_steps: int = 4,
    operator: DampingOperator | None = None,
) -> TrueController:
    """The raw-count controller ``(K, b)`` of a PUMA damping operator (module docstring).

    ``env``: a ``PumaWrist-v0`` (wrapped or not) in twist control; its ``unwrapped.sensor`` gives
    the true calibration. ``task`` (``"guarded_move"`` or ``"accommodate"``, default the env's)
    picks the default gains ``K_d``; an ``operator`` given instead supplies ``K_d``, ``f_ref``
    and ``delay_steps``.
    """
    base = env.unwrapped
    if getattr(base, "control", None) != "twist":
        raise ValueError(
            f"true_controller needs PumaWrist-v0 with control='twist' (got "
            f"{getattr(base, 'control', None)!r}): in joint-velocity control the operator's "
            "action goes through the arm's Jacobian and is not linear in the counts."
        )
    if operator is not None:
        K_d, f_ref, delay_steps = operator.K_d, operator.f_ref, operator.delay_steps
    elif K_d is None:
        task = base.task if task is None else task
        if task not in ("guarded_move", "accommodate"):
            raise ValueError(f"task={task!r}: the damping operators are 'guarded_move' and "
                             "'accommodate'.")
        K_d = GUARDED_MOVE_KD if task == "guarded_move" else ACCOMMODATE_KD
    K_d = np.asarray(K_d, dtype=float)
    T = np.eye(6)
    T[3:, :3] = -_skew(TCP_OFFSET)
    C = base.sensor.true_calibration_matrix
    D_inv = 1.0 / np.array([base.max_linear_speed] * 3 + [base.max_angular_speed] * 3)
    K = D_inv[:, None] * (K_d @ T @ C)
    w_ref = np.array([0.0, 0.0, -float(f_ref), 0.0, 0.0, 0.0])
    return TrueController(K=K, offset=-D_inv * (K_d @ w_ref), delay_steps=int(delay_steps))


class MatingOperator(DampingOperator):
    """Flat-plate mating: a guarded move, then rotational accommodation once contact is felt.

    The operator approaches with :data:`GUARDED_MOVE_KD` (label ``"guarded_move"``) and switches
    for good to :data:`ACCOMMODATE_KD` (label ``"accommodate"``) when its own (delayed) estimate
    of the axial force first reaches ``switch_fraction * f_ref``. Other settings as
    ``DampingOperator`` (delay, wander, noise).
    """

    def __init__(self, env: gym.Env, seed: int | None = 0, switch_fraction: float = 0.5,
                 **kwargs: Any) -> None:
        super().__init__(env, "accommodate", seed=seed, **kwargs)
        if not 0.0 < switch_fraction <= 1.5:
            raise ValueError(f"switch_fraction={switch_fraction!r} must be in (0, 1.5].")
        self.switch_fraction = float(switch_fraction)
        self._switched = False
        self.label = "guarded_move"

    def reset(self) -> None:
        """Forget the episode: back to the guarded move."""
        super().reset()
        self._switched = False
        self.label = "guarded_move"

    def _command(self, obs: dict[str, np.ndarray]) -> tuple[np.ndarray, str]:
        w = self.wrench_estimate(obs["gauges"])
        if not self._switched and -w[2] >= self.switch_fraction * self.f_ref:
            self._switched = True
            self.label = "accommodate"
        K_d = ACCOMMODATE_KD if self._switched else GUARDED_MOVE_KD
        return K_d @ (w - self.w_ref), "twist"


def mating_device(seed: int = 0, stochastic: bool = True, **kwargs: Any) -> Any:
    """A recording device (``sfm_envs.recording.record(device=...)``) of :class:`MatingOperator`
    (``stochastic``: with the operator's white command noise)."""
    from sfm_envs.teleop.base import ScriptedDevice

    return lambda env: ScriptedDevice(env, operator=MatingOperator(env, seed=seed, **kwargs),
                                      deterministic=not stochastic)
