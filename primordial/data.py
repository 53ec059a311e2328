"""Demonstrations -> feature matrices: dict flattening, channel scaling, delay embedding.

Symbols: a demonstration ``i`` has ``T_i`` steps of observations ``S_i (T_i, d_s)`` and actions
``A_i (T_i, d_a)``. With delays ``lags = (l_1, ..., l_L)`` the features are
``φ_t = [s_(t-l_1); ...; s_(t-l_L)]`` ``(d_f = L d_s,)``: one block of ``d_s`` columns per delay, in
the order of ``lags``. Before a sequence has enough history the missing past is filled with its
first observation ``s_0`` (the robot was at rest before the recording began); this is the same rule
the policy's history buffer applies after a reset.

Dict observations (Gymnasium ``Dict`` spaces) are flattened key by key in the order of
``obs_keys`` (default: all keys, sorted), each value reshaped to ``(T, -1)``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from primordial.exceptions import PrimordialError

__all__ = [
    "as_demonstrations",
    "observation_dims",
    "flatten_observations",
    "normalize_lags",
    "delay_embed",
    "robust_scale",
]

#: A channel whose robust spread is below this fraction of its typical magnitude is constant.
CONSTANT_RTOL = 1e-9


def normalize_lags(lags: int | Sequence[int]) -> tuple[int, ...]:
    """``lags=k`` (int) -> delays ``(0, 1, ..., k)``; a list is taken as the delays themselves."""
    if isinstance(lags, (int, np.integer)):
        if lags < 0:
            raise PrimordialError(f"lags={lags}: use a non-negative int (0 = no delays).")
        return tuple(range(int(lags) + 1))
    out = tuple(int(v) for v in lags)
    if not out or any(v < 0 for v in out) or len(set(out)) != len(out):
        raise PrimordialError(
            f"lags={list(lags)}: give distinct non-negative delays, e.g. [0, 1, 2] for s_t, "
            "s_(t-1), s_(t-2)."
        )
    return out


def delay_embed(S: np.ndarray, lags: Sequence[int]) -> np.ndarray:
    """``Φ (T, L d_s)``: ``φ_t = [s_(t-l) for l in lags]``, the past before ``t = 0`` = ``s_0``."""
    T = S.shape[0]
    idx = np.arange(T)
    return np.concatenate([S[np.maximum(idx - lag, 0)] for lag in lags], axis=1)


def flatten_observations(
    obs: Any, obs_keys: Sequence[str] | None, obs_dims: Sequence[int] | None, name: str = "obs"
) -> np.ndarray:
    """``(T, d_s)`` float64 from a dict of ``(T, ...)`` arrays (by ``obs_keys``) or an array.

    Raises a :class:`PrimordialError` naming the missing key or the wrong size.
    """
    if isinstance(obs, Mapping):
        if obs_keys is None:
            raise PrimordialError(
                f"{name} is a dict (keys {sorted(obs)}) but this model was fitted on flat array "
                "observations: pass the same flat array, not a dict."
            )
        missing = [k for k in obs_keys if k not in obs]
        if missing:
            raise PrimordialError(
                f"{name} has no key(s) {missing} (it has {sorted(obs)}); the model needs "
                f"{list(obs_keys)}."
            )
        cols = []
        for j, key in enumerate(obs_keys):
            v = np.asarray(obs[key], dtype=np.float64)
            v = v.reshape(-1, 1) if v.ndim <= 1 else v.reshape(v.shape[0], -1)
            if obs_dims is not None and v.shape[1] != obs_dims[j]:
                raise PrimordialError(
                    f"{name}[{key!r}] has {v.shape[1]} values per step; the model was fitted "
                    f"with {obs_dims[j]}."
                )
            cols.append(v)
        lengths = {c.shape[0] for c in cols}
        if len(lengths) != 1:
            raise PrimordialError(
                f"{name}: keys {list(obs_keys)} have different lengths "
                f"{[c.shape[0] for c in cols]}."
            )
        out = np.concatenate(cols, axis=1)
    else:
        try:
            out = np.asarray(obs, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise PrimordialError(f"{name} must be a numeric array or a dict of arrays.") from exc
        if out.ndim == 1:
            out = out[None, :]
        if out.ndim != 2:
            raise PrimordialError(f"{name} has shape {out.shape}; expected (T, d_s).")
        if obs_keys is not None and obs_dims is not None and out.shape[1] != sum(obs_dims):
            raise PrimordialError(
                f"{name} has {out.shape[1]} columns; the model expects {sum(obs_dims)} "
                f"(keys {list(obs_keys)} flattened in that order)."
            )
    return out


def _episode_parts(ep: Any, obs_keys: Sequence[str] | None) -> tuple[Any, np.ndarray]:
    """Observations (dict or array) and actions of a recorded episode (duck-typed)."""
    actions = np.asarray(ep.actions, dtype=np.float64)
    sensors = getattr(ep, "sensors", None)
    if sensors is not None:
        slices = getattr(ep, "sensor_slices", None)
        if slices:  # a SkillSequence: flattened in the recording's key order; rebuild per key
            sensors = np.asarray(sensors, dtype=np.float64)
            return {k: sensors[:, s] for k, s in slices.items()}, actions
        return sensors, actions
    obs = getattr(ep, "observations", None)
    if obs is None:
        raise PrimordialError(
            f"episode object {type(ep).__name__} has neither .sensors nor .observations."
        )
    n = len(actions)
    # Minari episodes hold T+1 observations: the one each action was chosen from are the first T.
    if isinstance(obs, Mapping):
        return {k: np.asarray(v)[:n] for k, v in obs.items()}, actions
    return np.asarray(obs)[:n], actions


def _check_matrix(name: str, X: np.ndarray, i: int) -> None:
    if X.ndim != 2 or X.shape[0] == 0:
        raise PrimordialError(f"{name}[{i}] has shape {X.shape}; expected a non-empty (T_i, d).")
    if not np.all(np.isfinite(X)):
        rows = np.unique(np.nonzero(~np.isfinite(X))[0])
        raise PrimordialError(
            f"{name}[{i}] contains NaN/inf (first rows {rows[:5].tolist()}); drop or repair "
            "those steps before fitting."
        )


def observation_dims(observations: Any, actions: Any = None) -> dict[str, int] | None:
    """``{key: values per step}`` of the first demonstration's dict observations (the keys one
    may name, e.g. for traces), or ``None`` for arrays or input :func:`as_demonstrations`
    refuses."""
    if actions is None:
        eps = list(observations) if isinstance(observations, (list, tuple)) else [observations]
        if not eps or not hasattr(eps[0], "actions"):
            return None
        first, _ = _episode_parts(eps[0], None)
    elif isinstance(observations, (np.ndarray, Mapping)):
        first = observations
    else:
        seqs = list(observations)
        first = seqs[0] if seqs else None
    if not isinstance(first, Mapping):
        return None
    return {str(k): int(np.prod(np.asarray(v).shape[1:], dtype=int)) for k, v in first.items()}


def as_demonstrations(
    observations: Any, actions: Any = None, obs_keys: Sequence[str] | None = None
) -> tuple[list[np.ndarray], list[np.ndarray], tuple[str, ...] | None, tuple[int, ...] | None]:
    """Validate demonstrations: ``([S_i (T_i, d_s)], [A_i (T_i, d_a)], obs_keys, obs_dims)``.

    ``observations`` is a list of arrays, a list of dicts of arrays, a single array / dict (one
    sequence), or a list of recorded episodes (objects with ``.actions`` and ``.sensors`` or
    ``.observations``; then ``actions`` is ``None``).
    """
    if actions is None:
        eps = list(observations) if isinstance(observations, (list, tuple)) else [observations]
        if not eps:
            raise PrimordialError("no demonstrations given.")
        if not hasattr(eps[0], "actions"):
            raise PrimordialError(
                "actions is missing: pass fit(observations, actions) or recorded episodes with "
                ".actions and .sensors/.observations."
            )
        pairs = [_episode_parts(ep, obs_keys) for ep in eps]
        obs_list, act_list = [p[0] for p in pairs], [p[1] for p in pairs]
    else:
        single = isinstance(observations, (np.ndarray, Mapping))
        obs_list = [observations] if single else list(observations)
        act_list = [actions] if single or isinstance(actions, np.ndarray) and (
            np.ndim(actions) == 2 and len(obs_list) == 1) else list(actions)
    if len(obs_list) != len(act_list):
        raise PrimordialError(
            f"{len(obs_list)} observation sequences but {len(act_list)} action sequences."
        )
    if not obs_list:
        raise PrimordialError("no demonstrations given.")
    dicts = [isinstance(o, Mapping) for o in obs_list]
    if any(dicts) and not all(dicts):
        raise PrimordialError("mix of dict and array observations; use one kind throughout.")
    keys: tuple[str, ...] | None = None
    dims: tuple[int, ...] | None = None
    if all(dicts):
        keys = tuple(sorted(obs_list[0])) if obs_keys is None else tuple(obs_keys)
        first = obs_list[0]
        missing = [k for k in keys if k not in first]
        if missing:
            raise PrimordialError(
                f"obs_keys {missing} are not in the observations (keys {sorted(first)})."
            )
        dims = tuple(int(np.prod(np.asarray(first[k]).shape[1:], dtype=int)) for k in keys)
    elif obs_keys is not None:
        raise PrimordialError("obs_keys given but the observations are arrays, not dicts.")
    S_list, A_list = [], []
    for i, (o, a) in enumerate(zip(obs_list, act_list, strict=True)):
        S = flatten_observations(o, keys, dims, name=f"observations[{i}]")
        A = np.asarray(a, dtype=np.float64)
        if A.ndim == 1:
            A = A[:, None]
        _check_matrix("observations", S, i)
        _check_matrix("actions", A, i)
        if S.shape[0] != A.shape[0]:
            raise PrimordialError(
                f"sequence {i}: {S.shape[0]} observations but {A.shape[0]} actions; each step "
                "needs the observation its action was chosen from."
            )
        if S_list and (S.shape[1] != S_list[0].shape[1] or A.shape[1] != A_list[0].shape[1]):
            raise PrimordialError(
                f"sequence {i} has {S.shape[1]} observation / {A.shape[1]} action channels; "
                f"sequence 0 has {S_list[0].shape[1]} / {A_list[0].shape[1]}."
            )
        S_list.append(S)
        A_list.append(A)
    return S_list, A_list, keys, dims


def robust_scale(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel spread ``σ_j (d,)`` and a constant-channel mask ``(d,)`` of ``X (n, d)``.

    ``σ_j = 1.4826 MAD_j`` (the standard deviation for Gaussian data, robust to outliers and to
    the heavy tails of a channel that is quiet most of the time); the standard deviation ``s_j``
    when the MAD is not resolved: below ``ε₃₂ max_t |X_tj - med_j|`` (``ε₃₂`` the float32
    resolution observations are recorded at). That covers quantised channels (MAD zero) and
    channels that sit at one value more than half the time but only up to a decayed tail, such as
    an exponential trace of a rare event, whose MAD is that tail (1e-130 measured): dividing by it
    would set the rest of the channel at 1e130 and the gate's covariances overflow. ``1`` for a
    constant channel, so dividing by it is harmless (its centred values are zero). Positively
    homogeneous: ``X_j -> c X_j`` gives ``c σ_j``.
    """
    med = np.median(X, axis=0)
    dev = np.abs(X - med)
    mad = 1.4826 * np.median(dev, axis=0)
    std = X.std(axis=0)
    resolved = mad > np.finfo(np.float32).eps * dev.max(axis=0, initial=0.0)
    scale = np.where(resolved, mad, std)
    constant = scale <= CONSTANT_RTOL * np.maximum(np.abs(med), np.finfo(float).tiny)
    constant |= scale == 0
    return np.where(constant, 1.0, scale), constant
