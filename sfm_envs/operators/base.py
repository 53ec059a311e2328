"""The plumbing every scripted operator shares: SB3's ``predict``, reaction delay, wander, noise.

:class:`Operator` is the base class of the environments' operators (:mod:`.puma`, :mod:`.wander`,
:mod:`.finger`). It owns

* **SB3's interface**: ``predict(obs, state=None, episode_start=None, deterministic=True) ->
  (action, state)``; a batch of one (a one-environment ``VecEnv``) is accepted and answered
  with a batch of one, ``episode_start`` (truthy) resets the operator, ``state`` is passed
  through (the operator keeps its own), the action is clipped to [-1, 1] as float32;
* the **reaction delay**: the operator acts on the observation ``delay_steps`` steps old (a copy;
  for the first steps of an episode, the oldest one it has);
* the **wander**: an Ornstein-Uhlenbeck process ``u`` of shape ``ou_shape`` (``None``: a scalar),
  ``u_t = alpha u_(t-1) + sqrt(1 - alpha^2) sigma n_t`` with ``alpha = exp(-dt / tau)``, ``n_t``
  standard normal; a seeded property of the operator's "hand", present also with
  ``deterministic=True``; the subclass decides what it perturbs and when it steps it;
* **white noise** (:meth:`Operator._white`), which subclasses add when ``deterministic=False``;
* **seeding**: one generator ``np.random.default_rng(seed)`` for the wander, the noise and any
  draw of the subclass's plan; ``reseed_on_reset = True`` reseeds it at every reset (the same
  session again for the same seed), else it runs on across episodes;
* the episode counter ``steps`` and the operator's ``label`` (its task).

Subclasses implement :meth:`Operator._act` and extend :meth:`Operator.reset`.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["Operator", "unwrap_env"]


def unwrap_env(env: gym.Env, cls: type, env_id: str, who: str) -> Any:
    """``env.unwrapped`` if it is a ``cls``; else a ``ValueError`` naming ``env_id``."""
    base = env.unwrapped
    if not isinstance(base, cls):
        raise ValueError(f"{who} needs a {env_id} environment, got {base!r}.")
    return base


class Operator:
    """Base class of the scripted operators (module docstring).

    Parameters
    ----------
    dt:
        The environment's control period, s.
    seed:
        Seeds the operator's generator.
    delay_steps:
        Reaction delay in environment steps (>= 0).
    ou_shape:
        Shape of the wander ``u`` (``None``: a Python float).
    ou_std, ou_time:
        Standard deviation ``sigma`` and correlation time ``tau`` (s) of the wander.
    """

    label = "operator"
    #: the observation entry whose leading axis tells a batch
    batch_key = ""
    #: reseed the generator at every reset
    reseed_on_reset = False

    def __init__(
        self,
        dt: float,
        seed: int | None = 0,
        delay_steps: int = 0,
        ou_shape: tuple[int, ...] | None = None,
        ou_std: float = 0.0,
        ou_time: float = 1.0,
    ) -> None:
        if int(delay_steps) < 0:
            raise ValueError(f"delay_steps={delay_steps!r} must be >= 0.")
        self.dt = float(dt)
        self.seed = seed
        self.delay_steps = int(delay_steps)
        self._rng = np.random.default_rng(seed)
        self._buffer: deque[dict[str, np.ndarray]] = deque(maxlen=self.delay_steps + 1)
        self._ou_shape = ou_shape
        self._ou_std = float(ou_std)
        self.set_ou_alpha(float(np.exp(-self.dt / float(ou_time))))
        self._ou: Any = self._ou_zero()
        self.steps = 0

    # -- interface -------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the episode (call at every ``env.reset``; ``episode_start`` does it too)."""
        if self.reseed_on_reset:
            self._rng = np.random.default_rng(self.seed)
        self._buffer.clear()
        self._ou = self._ou_zero()
        self.steps = 0

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """The action for ``observation``: ``(action_dim,)`` float32 in [-1, 1], or
        ``(1, action_dim)`` for a batch of one. ``state`` is returned unchanged."""
        batched = np.ndim(observation[self.batch_key]) == 2
        if batched:
            n = np.shape(observation[self.batch_key])[0]
            if n != 1:
                raise ValueError(f"a scripted operator drives one environment; got a batch of "
                                 f"{n}.")
            observation = {k: np.asarray(v)[0] for k, v in observation.items()}
        if episode_start is not None and bool(np.any(episode_start)):
            self.reset()
        self._buffer.append({k: np.array(v, dtype=np.float64) for k, v in observation.items()})
        action = self._act(self._buffer[0], deterministic)
        self.steps += 1
        out = np.clip(action, -1.0, 1.0).astype(np.float32)
        return (out[None, :] if batched else out), state

    # -- for subclasses --------------------------------------------------------------------
    def _act(self, seen: dict[str, np.ndarray], deterministic: bool) -> np.ndarray:
        """The unclipped action for the (delayed) observation ``seen``."""
        raise NotImplementedError

    def set_ou_alpha(self, alpha: float) -> None:
        """Set the wander's ``alpha`` (per-step decay) directly."""
        self._alpha = alpha
        self._ou_gain = math.sqrt(1.0 - alpha**2) * self._ou_std

    def _ou_zero(self) -> Any:
        return 0.0 if self._ou_shape is None else np.zeros(self._ou_shape)

    def _ou_step(self) -> Any:
        """Advance the wander one step and return it (the generator's next normals)."""
        z = float(self._rng.standard_normal()) if self._ou_shape is None \
            else self._rng.standard_normal(self._ou_shape)
        self._ou = self._alpha * self._ou + self._ou_gain * z
        return self._ou

    def _white(self, size: int | None = None) -> Any:
        """White standard-normal noise from the operator's generator (``None``: a float)."""
        return float(self._rng.standard_normal()) if size is None \
            else self._rng.standard_normal(size)
