"""``LibraryPolicy``: a primitive library acting on an environment's own observations.

At each step, per environment of a (possibly vectorised) batch: flatten the dict observation by
the library's ``input_keys`` (its ``obs_keys``, then keys traced for the gate only), push its step
features into a history buffer of ``max(lags) + 1`` (filled with the first after a reset, as in
training) and update the traces (zero before a reset's first step; both by
:class:`primordial.features.OnlineFeatures`), build ``φ``, update the gate's forward filter, and
act with the most probable primitive: ``a = K_k φ + b_k`` (within the primitive's action
envelope, if it has one), clipped to a finite ``Box`` action
space. A change of the batch size resets every environment. Spaces are duck-typed (``.spaces``
for Dict, ``.shape``/``.low``/``.high`` for Box): :mod:`primordial` does not import Gymnasium.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from primordial.exceptions import ObservationSpaceError
from primordial.features import OnlineFeatures

__all__ = ["LibraryPolicy"]


def _shape_size(space: Any) -> tuple[tuple[int, ...], int]:
    shape = tuple(getattr(space, "shape", None) or ())
    return shape, int(np.prod(shape, dtype=int)) if shape else 1


class LibraryPolicy:
    """SB3-style policy over a :class:`PrimitiveLibrary`.

    ``last_primitive`` ``(B,)`` holds the primitive each environment acted with at the last call.
    """

    def __init__(self, library: Any, observation_space: Any = None,
                 action_space: Any = None) -> None:
        self.library = library
        self.observation_space = observation_space
        self.action_space = action_space
        self._shapes: dict[str, tuple[int, ...]] | None = None
        if observation_space is not None:
            self._check_observation_space(observation_space)
        self._low = self._high = None
        if action_space is not None:
            shape, size = _shape_size(action_space)
            if size != library.d_a:
                raise ObservationSpaceError(
                    f"the env's action space {action_space} has {size} values; the library "
                    f"acts with d_a={library.d_a}. Use the environment the library was "
                    "extracted from."
                )
            low = np.asarray(getattr(action_space, "low", -np.inf), float).reshape(-1)
            high = np.asarray(getattr(action_space, "high", np.inf), float).reshape(-1)
            self._low, self._high = low, high
        d_in = library.d_s if library.input_dims is None else sum(library.input_dims)
        self._features = OnlineFeatures(library.feature_map, library.lags, d_in)
        self._alpha: np.ndarray | None = None
        self._choice: np.ndarray | None = None  # (B, 3) ObservationGate.choose's state
        self.last_primitive = np.zeros(0, dtype=int)

    def _check_observation_space(self, space: Any) -> None:
        lib = self.library
        spaces = getattr(space, "spaces", None)
        if lib.obs_keys is None:
            if isinstance(spaces, Mapping):
                raise ObservationSpaceError(
                    f"the env has a Dict observation space (keys {sorted(spaces)}) but the "
                    "library was fitted on flat observations; refit with dict observations."
                )
            _, size = _shape_size(space)
            if size != lib.d_s:
                raise ObservationSpaceError(
                    f"the env's observations have {size} values; the library needs {lib.d_s}."
                )
            return
        if not isinstance(spaces, Mapping):
            raise ObservationSpaceError(
                f"the library needs a Dict observation space with keys {list(lib.obs_keys)}; "
                f"the env has {space}."
            )
        missing = [k for k in lib.input_keys if k not in spaces]
        if missing:
            traced = [k for k in missing if k not in lib.obs_keys]
            raise ObservationSpaceError(
                f"the env's observation space lacks key(s) {missing} (it has {sorted(spaces)}); "
                f"the library was extracted with obs_keys={list(lib.obs_keys)}"
                + (f" and traces {traced} for its gate" if traced else "") + "."
            )
        self._shapes = {}
        for key, dim in zip(lib.input_keys, lib.input_dims, strict=True):
            shape, size = _shape_size(spaces[key])
            if size != dim:
                raise ObservationSpaceError(
                    f"observation {key!r} has {size} values in the env ({shape}) but {dim} in "
                    "the library: the sensor or its configuration differs."
                )
            self._shapes[key] = shape

    def _flatten(self, obs: Any) -> np.ndarray:
        lib = self.library
        if lib.obs_keys is None:
            x = np.asarray(obs, dtype=np.float64)
            return x.reshape(1, -1) if x.size == lib.d_s and x.ndim <= 1 else x.reshape(
                x.shape[0], -1)
        if not isinstance(obs, Mapping):
            raise ObservationSpaceError(
                f"expected a dict observation with keys {list(lib.obs_keys)}, got "
                f"{type(obs).__name__}."
            )
        cols = []
        for key, dim in zip(lib.input_keys, lib.input_dims, strict=True):
            if key not in obs:
                raise ObservationSpaceError(f"observation has no key {key!r} (has {sorted(obs)}).")
            v = np.asarray(obs[key], dtype=np.float64)
            shape = self._shapes.get(key) if self._shapes else None
            single = (v.shape == shape) if shape is not None else (v.ndim <= 1 and v.size == dim)
            cols.append(v.reshape(1, dim) if single else v.reshape(v.shape[0], -1))
        if len({c.shape[0] for c in cols}) != 1:
            raise ObservationSpaceError("observation keys have different batch sizes.")
        x = np.concatenate(cols, axis=1)
        d_in = sum(lib.input_dims)
        if x.shape[1] != d_in:
            raise ObservationSpaceError(
                f"observation flattens to {x.shape[1]} values per env; expected {d_in}."
            )
        return x

    def reset(self) -> None:
        """Forget the history, the traces and the gate state of every environment."""
        self._features.reset()
        self._alpha = None
        self._choice = None

    def features(self, obs: Any, episode_start: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """One step of the library's features: ``(Φ (B, d_f), starts (B,) bool)`` for a
        (batch of) observation(s), advancing the history and traces (what :meth:`predict` acts
        on; a baseline can learn on exactly these)."""
        return self._features.step(self._flatten(obs), episode_start)

    def predict(self, obs: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        """``(action, None)``: ``(d_a,)`` for one observation, ``(B, d_a)`` for a batch."""
        lib = self.library
        single = not isinstance(obs, Mapping) and np.ndim(obs) <= 1 if lib.obs_keys is None \
            else all(np.asarray(obs[k]).shape == (self._shapes or {}).get(k, (-1,))
                     or (self._shapes is None and np.ndim(obs[k]) <= 1)
                     for k in lib.input_keys if isinstance(obs, Mapping) and k in obs)
        F, start = self.features(obs, episode_start)
        B = F.shape[0]
        gate = lib.gate_model
        if gate is None:
            z = np.zeros(B, dtype=int)
        else:
            prev = self._alpha
            if prev is not None and prev.shape[0] != B:
                prev = None
            # the likelihood once per step: the filter and the out-of-distribution test share it
            ll = gate.log_likelihood(F)
            self._alpha = gate.step(prev, F, start, log_likelihood=ll)
            chosen = None if prev is None else self._choice
            if chosen is not None and np.any(start):
                chosen = chosen.copy()
                chosen[start, 0] = -1
            outside = (gate.out_of_distribution(F, log_likelihood=ll)
                       if gate.max_duration.any() else None)
            z, self._choice = gate.choose(self._alpha, chosen, outside)
        A = np.empty((B, lib.d_a))
        for k in np.unique(z):
            m = z == k
            A[m] = lib.primitives[k].act_features(F[m])
        if self._low is not None:
            A = np.clip(A, self._low, self._high)
        self.last_primitive = z
        return (A[0] if single else A), None
