"""``FeatureMap``: hinge expansions and exponential traces of dict observations.

Symbols (per step ``t`` of one episode; :mod:`primordial.data` for the rest):

* input ``s_t (d_in,)``: the observation flattened key by key in ``input_keys`` order, the
  primitives' ``obs_keys`` first, then the keys that are only traced (gate-only);
* step features ``x_t (d_x,)``: per key of ``obs_keys``, in that order, either its ``d`` raw
  values or, for a key with ``hinges = {key: (k_1, ..., k_m)}`` (knots ascending, ``> 0``, in the
  key's own units), its ``m d`` hinge values knot by knot,
  ``h_j(v) = max(0, k_j - v) / k_j`` (0 at and above the knot, 1 at ``v = 0``: for a range
  sensor a proximity that grows as the range shrinks); a key with ``minima = {key: (G_1, ...,
  G_r)}`` (groups of its component indices) first gains the ``r`` values ``min_(i in G_g) v_i``
  after its own ``d`` (raw or hinged like them: ``(d + r) m`` values). A linear map of the
  components cannot form a minimum, and a demonstrator who slows down for the nearest obstacle
  ahead acts on one (the nearest range over the front rays);
* traces ``y_t (d_y,)``: per key of ``traces = {key: (τ_1, ..., τ_q)}`` (time constants in steps,
  ``> 0``), in that order, per ``τ`` in order, the leaky integral of the key's raw values
  ``v_t (d,)``: ``y_t = α y_(t-1) + (1 - α) v_t``, ``α = exp(-1/τ)``, ``y_(-1) = 0`` at every
  episode start. Any observation key may be traced, also one that is not in ``obs_keys`` (then
  its traces are *gate-only*: the primitives give them zero gain);
* features ``φ_t = [x_(t-l_1); ...; x_(t-l_L); y_t] (d_f = L d_x + d_y,)``: the delay embedding of
  the step features (the past before ``t = 0`` is ``x_0``) followed by the traces, not delayed.

Offline (:meth:`FeatureMap.transform`, one sequence, ``scipy.signal.lfilter``) and online
(:class:`OnlineFeatures`, a batch of ``B`` environments, each reset at its ``episode_start``) give
the same ``φ`` to round-off. Pure numpy/scipy.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.signal import lfilter

from primordial.data import delay_embed, flatten_observations
from primordial.exceptions import PrimordialError

__all__ = ["FeatureMap", "OnlineFeatures", "TRACE_PREFIX"]

#: ``gate_keys`` entry ``"trace:KEY"``: every trace column of ``KEY``.
TRACE_PREFIX = "trace:"
MIN_PREFIX = "min:"


def _check_spec(spec: Any, name: str) -> dict[str, tuple[float, ...]]:
    """``{key: values}`` validated: string keys, non-empty lists of finite values ``> 0``
    (hinge knots strictly ascending, trace time constants distinct)."""
    if spec is None:
        return {}
    if not isinstance(spec, Mapping):
        raise PrimordialError(f"{name}={spec!r}: give a dict {{key: [values]}}, e.g. "
                              + ("{'ranges': [0.15, 0.3, 0.6]}." if name == "hinges"
                                 else "{'bump': [10, 40]}."))
    out: dict[str, tuple[float, ...]] = {}
    what = "knots" if name == "hinges" else "time constants (steps)"
    for key, values in spec.items():
        if not isinstance(key, str) or not key:
            raise PrimordialError(f"{name} key {key!r}: use observation key names (strings).")
        try:
            v = tuple(float(x) for x in ([values] if np.isscalar(values) else values))
        except (TypeError, ValueError):
            raise PrimordialError(f"{name}[{key!r}]={values!r}: give a list of numbers "
                                  f"({what}).") from None
        if not v:
            raise PrimordialError(f"{name}[{key!r}] is empty: give at least one of its {what}, "
                                  f"or leave {key!r} out.")
        if not all(np.isfinite(x) and x > 0 for x in v):
            raise PrimordialError(f"{name}[{key!r}]={list(v)}: {what} must be finite and > 0"
                                  + (" (in the key's own units)." if name == "hinges" else "."))
        if name == "hinges" and any(b <= a for a, b in zip(v, v[1:], strict=False)):
            raise PrimordialError(f"hinges[{key!r}]={list(v)}: knots must be strictly "
                                  f"ascending, e.g. {sorted(set(v))}.")
        if name == "traces" and len(set(v)) != len(v):
            raise PrimordialError(f"traces[{key!r}]={list(v)}: time constants repeat; give "
                                  "each once.")
        out[key] = v
    return out


def _check_minima(spec: Any) -> dict[str, tuple[tuple[int, ...], ...]]:
    """``{key: groups}`` validated: string keys, each a non-empty list of non-empty lists of
    distinct component indices ``>= 0`` (checked against the key's size in ``bind``)."""
    if spec is None:
        return {}
    example = "{'ranges': [[14, 15, 0, 1, 2]]}"
    if not isinstance(spec, Mapping):
        raise PrimordialError(f"minima={spec!r}: give a dict {{key: [[indices], ...]}}, e.g. "
                              f"{example}.")
    out: dict[str, tuple[tuple[int, ...], ...]] = {}
    for key, groups in spec.items():
        if not isinstance(key, str) or not key:
            raise PrimordialError(f"minima key {key!r}: use observation key names (strings).")
        try:
            gs = tuple(tuple(int(i) for i in g) for g in groups)
            exact = all(float(i) == int(i) for g in groups for i in g)
        except (TypeError, ValueError):
            raise PrimordialError(f"minima[{key!r}]={groups!r}: give a list of groups of "
                                  f"component indices, e.g. {example}.") from None
        if not gs or not all(gs) or not exact or min(min(g) for g in gs) < 0:
            raise PrimordialError(f"minima[{key!r}]={groups!r}: each group is a non-empty list "
                                  f"of whole component indices >= 0, e.g. {example}.")
        if any(len(set(g)) != len(g) for g in gs):
            raise PrimordialError(f"minima[{key!r}]={groups!r}: an index repeats within a "
                                  "group; give each component once.")
        out[key] = gs
    return out


class FeatureMap:
    """Hinge expansions and traces of dict observations (module docstring: the maths).

    ``FeatureMap(hinges, traces, minima)`` is the recipe; :meth:`bind` fixes the layout (which
    keys the primitives use and every key's size) and returns the map that transforms
    observations.

    Attributes: ``hinges`` ``{key: knots}``, ``traces`` ``{key: taus}``, ``minima`` ``{key:
    groups of component indices}``; once bound:
    ``obs_keys`` (the primitives' keys), ``input_keys``/``input_dims`` (every key read, obs keys
    first, then gate-only trace keys), ``d_in``, ``d_x`` (step features), ``d_y`` (traces).
    """

    def __init__(self, hinges: Mapping[str, Sequence[float]] | None = None,
                 traces: Mapping[str, Sequence[float]] | None = None,
                 minima: Mapping[str, Sequence[Sequence[int]]] | None = None) -> None:
        self.hinges = _check_spec(hinges, "hinges")
        self.traces = _check_spec(traces, "traces")
        self.minima = _check_minima(minima)
        self.obs_keys: tuple[str, ...] | None = None
        self.input_keys: tuple[str, ...] | None = None
        self.input_dims: tuple[int, ...] | None = None

    # -- layout ----------------------------------------------------------------------------
    @property
    def is_identity(self) -> bool:
        """No hinges, traces or minima: ``φ`` is the plain delay embedding of the
        observations."""
        return not self.hinges and not self.traces and not self.minima

    @property
    def bound(self) -> bool:
        return self.input_keys is not None

    def bind(self, obs_keys: Sequence[str] | None, dims: Mapping[str, int] | None
             ) -> FeatureMap:
        """The map for observations with keys ``dims = {key: d}`` of which the primitives use
        ``obs_keys``; checks every hinge key is an obs key and every trace key is observed."""
        if not self.is_identity and (obs_keys is None or dims is None):
            raise PrimordialError("hinges, traces and minima need dict observations (they "
                                  "name observation keys); the demonstrations are flat arrays.")
        out = FeatureMap(self.hinges, self.traces, self.minima)
        if obs_keys is None or dims is None:
            return out
        keys = tuple(obs_keys)
        available = sorted(dims)
        for key in keys:
            if key not in dims:
                raise PrimordialError(f"obs key {key!r} is not in the observations (keys "
                                      f"{available}).")
        bad = [k for k in self.hinges if k not in keys]
        if bad:
            raise PrimordialError(
                f"hinges on {bad}: not among the primitives' observation keys {list(keys)}; "
                "hinge a key the primitives use (or add it to obs_keys)."
            )
        bad = [k for k in self.minima if k not in keys]
        if bad:
            raise PrimordialError(f"minima of {bad}: not among the primitives' observation keys "
                                  f"{list(keys)}; take minima of a key the primitives use.")
        for k, groups in self.minima.items():
            top = max(max(g) for g in groups)
            if top >= int(dims[k]):
                raise PrimordialError(f"minima[{k!r}] names component {top}, but {k!r} has "
                                      f"{int(dims[k])} (indices 0..{int(dims[k]) - 1}).")
        missing = [k for k in self.traces if k not in dims]
        if missing:
            raise PrimordialError(
                f"traces of {missing}: no such observation key (the observations have "
                f"{available}); trace an observed key, or record it."
            )
        out.obs_keys = keys
        out.input_keys = keys + tuple(k for k in self.traces if k not in keys)
        out.input_dims = tuple(int(dims[k]) for k in out.input_keys)
        return out

    def _need_bound(self) -> None:
        if not self.bound:
            raise PrimordialError("this FeatureMap has no layout yet; bind(obs_keys, dims) it "
                                  "(SkillExtractor does) before transforming observations.")

    def _offsets(self) -> dict[str, slice]:
        self._need_bound()
        ends = np.cumsum([0, *self.input_dims]).tolist()
        return {k: slice(a, b) for k, a, b in
                zip(self.input_keys, ends[:-1], ends[1:], strict=True)}

    def _dim(self, key: str) -> int:
        return self.input_dims[self.input_keys.index(key)]

    def _n_step(self, key: str) -> int:
        """Step features of obs key ``key``: ``(d + r) · (number of knots, or 1)``."""
        return (self._dim(key) + len(self.minima.get(key, ()))) * len(
            self.hinges.get(key, (None,)))

    @property
    def d_in(self) -> int:
        self._need_bound()
        return int(sum(self.input_dims))

    @property
    def d_x(self) -> int:
        """Step features per step: ``Σ_k (d_k + r_k) · (number of knots of k, or 1)`` over obs
        keys (``r_k`` its minima)."""
        self._need_bound()
        return int(sum(self._n_step(k) for k in self.obs_keys))

    @property
    def d_y(self) -> int:
        """Trace values per step: ``Σ_k d_k · (number of τ of k)``."""
        self._need_bound()
        return int(sum(self._dim(k) * len(t) for k, t in self.traces.items()))

    def n_features(self, lags: Sequence[int]) -> int:
        """``d_f = L d_x + d_y``."""
        return len(lags) * self.d_x + self.d_y

    def step_columns(self, key: str) -> list[int]:
        """Columns of ``key``'s step features within ``x (d_x,)``."""
        self._need_bound()
        start = 0
        for k in self.obs_keys:
            n = self._n_step(k)
            if k == key:
                return list(range(start, start + n))
            start += n
        raise PrimordialError(f"{key!r} is not among the primitives' observation keys "
                              f"{list(self.obs_keys)}.")

    def trace_columns(self, key: str) -> list[int]:
        """Columns of ``key``'s traces within ``y (d_y,)``."""
        self._need_bound()
        start = 0
        for k, taus in self.traces.items():
            n = self._dim(k) * len(taus)
            if k == key:
                return list(range(start, start + n))
            start += n
        raise PrimordialError(f"{key!r} has no traces (traced keys: {list(self.traces)}); add "
                              f"traces={{{key!r}: [...]}} or gate on {key!r} itself.")

    def primitive_columns(self, lags: Sequence[int]) -> list[int]:
        """Columns of ``φ (d_f,)`` the primitives use: every step feature at every delay and the
        traces of obs keys (the traces of other keys are gate-only)."""
        cols = list(range(len(lags) * self.d_x))
        for k in self.traces:
            if k in self.obs_keys:
                cols += [len(lags) * self.d_x + j for j in self.trace_columns(k)]
        return cols

    def minimum_columns(self, key: str) -> list[int]:
        """Columns of ``key``'s group minima (each hinged, if ``key`` is) within ``x (d_x,)``."""
        groups = len(self.minima.get(key, ()))
        if not groups:
            raise PrimordialError(f"{key!r} has no minima (keys with minima: "
                                  f"{list(self.minima)}); add minima={{{key!r}: [[rays]]}}.")
        step, d = self.step_columns(key), self._dim(key)
        return [c for b in range(0, len(step), d + groups) for c in step[b + d:b + d + groups]]

    def gate_columns(self, gate_keys: Sequence[str], lags: Sequence[int]) -> list[int]:
        """Columns of ``φ`` for ``gate_keys``: a plain key = its step features at every delay,
        ``"trace:KEY"`` = every trace of ``KEY``, ``"min:KEY"`` = ``KEY``'s group minima at every
        delay."""
        self._need_bound()
        cols: list[int] = []
        for g in gate_keys:
            if not isinstance(g, str):
                raise PrimordialError(f"gate key {g!r}: give observation key names, "
                                      f"'{TRACE_PREFIX}KEY' for a key's traces or "
                                      f"'{MIN_PREFIX}KEY' for its minima.")
            if g.startswith(TRACE_PREFIX):
                key = g[len(TRACE_PREFIX):]
                cols += [len(lags) * self.d_x + j for j in self.trace_columns(key)]
            elif g.startswith(MIN_PREFIX):
                step = self.minimum_columns(g[len(MIN_PREFIX):])
                cols += [i * self.d_x + j for i in range(len(lags)) for j in step]
            elif g in self.obs_keys:
                step = self.step_columns(g)
                cols += [i * self.d_x + j for i in range(len(lags)) for j in step]
            else:
                hint = (f" (it is traced: use '{TRACE_PREFIX}{g}')" if g in self.traces else "")
                raise PrimordialError(
                    f"gate key {g!r} is not among the observation keys {list(self.obs_keys)}"
                    f"{hint}; choose from those or from "
                    f"{[TRACE_PREFIX + k for k in self.traces]}."
                )
        return cols

    # -- transforms ------------------------------------------------------------------------
    def flatten(self, observations: Any, name: str = "observations") -> np.ndarray:
        """``S (T, d_in)`` from a dict of ``(T, ...)`` arrays (or an already flat array)."""
        self._need_bound()
        return flatten_observations(observations, self.input_keys, self.input_dims, name)

    def step_features(self, S: np.ndarray) -> np.ndarray:
        """``X (T, d_x)`` from flat inputs ``S (T, d_in)``."""
        off = self._offsets()
        cols = []
        for k in self.obs_keys:
            v = S[:, off[k]]
            groups = self.minima.get(k)
            if groups:
                v = np.concatenate([v, np.stack([v[:, list(g)].min(axis=1) for g in groups],
                                                axis=1)], axis=1)
            knots = self.hinges.get(k)
            if knots is None:
                cols.append(v)
            else:
                cols += [np.maximum(0.0, c - v) / c for c in knots]
        return np.concatenate(cols, axis=1)

    def trace_inputs(self, S: np.ndarray) -> np.ndarray:
        """``V (T, d_y)``: each trace's raw input column (a key's values once per ``τ``)."""
        off = self._offsets()
        cols = [S[:, off[k]] for k, taus in self.traces.items() for _ in taus]
        return np.concatenate(cols, axis=1) if cols else np.zeros((S.shape[0], 0))

    def alphas(self) -> np.ndarray:
        """``α (d_y,)`` of each trace column, ``exp(-1/τ)``."""
        self._need_bound()
        a = [np.full(self._dim(k), np.exp(-1.0 / t)) for k, taus in self.traces.items()
             for t in taus]
        return np.concatenate(a) if a else np.zeros(0)

    def trace_features(self, S: np.ndarray) -> np.ndarray:
        """``Y (T, d_y)`` of one episode ``S (T, d_in)`` (``y_(-1) = 0``), offline."""
        V = self.trace_inputs(S)
        out = np.empty_like(V)
        for j, a in enumerate(self.alphas()):
            out[:, j] = lfilter([1.0 - a], [1.0, -a], V[:, j])
        return out

    def transform(self, observations: Any, lags: Sequence[int]) -> np.ndarray:
        """``Φ (T, d_f)`` of one episode (dict of ``(T, ...)`` arrays or ``S (T, d_in)``)."""
        S = self.flatten(observations)
        return np.concatenate([delay_embed(self.step_features(S), lags),
                               self.trace_features(S)], axis=1)

    def online(self, lags: Sequence[int]) -> OnlineFeatures:
        """A stateful builder of ``φ_t`` for a batch of environments."""
        return OnlineFeatures(self, lags, self.d_in)

    # -- description and serialisation -----------------------------------------------------
    def describe(self, lags: Sequence[int] | None = None) -> str:
        """One line: what each key becomes (and ``d_f`` with ``lags``)."""
        if not self.bound:
            return f"hinges {self.hinges}, traces {self.traces}, minima {self.minima} (not bound)"
        parts = []
        for k in self.obs_keys:
            knots = self.hinges.get(k)
            groups = self.minima.get(k, ())
            mins = "".join(f" + min of {list(g)}" for g in groups)
            parts.append(f"{k}{mins} raw" if knots is None else
                         f"{k}{mins} hinges at {', '.join(f'{c:g}' for c in knots)}")
        for k, taus in self.traces.items():
            parts.append(f"trace:{k} tau {', '.join(f'{t:g}' for t in taus)} steps"
                         + ("" if k in self.obs_keys else " (gate only)"))
        size = f"d_x={self.d_x}, d_y={self.d_y}"
        if lags is not None:
            size += f", d_f={self.n_features(lags)}"
        return "; ".join(parts) + f" ({size})"

    def to_dict(self) -> dict[str, Any]:
        return {"hinges": {k: list(v) for k, v in self.hinges.items()},
                "traces": {k: list(v) for k, v in self.traces.items()},
                **({"minima": {k: [list(g) for g in v] for k, v in self.minima.items()}}
                   if self.minima else {}),
                "obs_keys": None if self.obs_keys is None else list(self.obs_keys),
                "input_keys": None if self.input_keys is None else list(self.input_keys),
                "input_dims": None if self.input_dims is None else list(self.input_dims)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> FeatureMap:
        fm = cls(d.get("hinges"), d.get("traces"), d.get("minima"))
        if d.get("input_keys") is None:
            return fm
        keys, dims = list(d["input_keys"]), list(d["input_dims"])
        if len(keys) != len(dims):
            raise PrimordialError(f"feature map input_keys {keys} and input_dims {dims} differ "
                                  "in length; re-save the library.")
        bound = fm.bind(d["obs_keys"], dict(zip(keys, dims, strict=True)))
        if bound.input_keys != tuple(keys):
            raise PrimordialError(f"feature map input_keys {keys} do not follow from obs_keys "
                                  f"{d['obs_keys']} and the traces; re-save the library.")
        return bound

    def __eq__(self, other: object) -> bool:
        return isinstance(other, FeatureMap) and self.to_dict() == other.to_dict()

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"FeatureMap(hinges={self.hinges}, traces={self.traces}, minima={self.minima})"


class OnlineFeatures:
    """``φ_t (B, d_f)`` step by step for a batch of ``B`` environments (``map=None``: the plain
    delay embedding of ``s``, ``d_x = d_in``, no traces).

    State per environment: the last ``max(lags) + 1`` step features (after a reset all equal to
    the first, as :func:`primordial.data.delay_embed` fills the past) and the traces ``y``
    (zero before a reset's first step). A change of ``B`` resets every environment.
    """

    def __init__(self, feature_map: FeatureMap | None, lags: Sequence[int], d_in: int) -> None:
        self.map = feature_map
        self.lags = tuple(int(v) for v in lags)
        self.d_in = int(d_in)
        self._alpha = np.zeros(0) if feature_map is None else feature_map.alphas()
        self._hist: np.ndarray | None = None
        self._y: np.ndarray | None = None

    def reset(self) -> None:
        self._hist = None
        self._y = None

    def step(self, S: np.ndarray, episode_start: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """``(Φ (B, d_f), starts (B,) bool)`` from the inputs ``S (B, d_in)``; ``starts`` marks
        the environments reset at this step (``episode_start``, or all on a new batch size)."""
        B = S.shape[0]
        start = np.zeros(B, dtype=bool) if episode_start is None else np.broadcast_to(
            np.asarray(episode_start, dtype=bool).reshape(-1), (B,)).copy()
        x = S if self.map is None else self.map.step_features(S)
        depth = max(self.lags) + 1
        if self._hist is None or self._hist.shape[0] != B:
            self._hist = np.repeat(x[:, None, :], depth, axis=1)
            self._y = np.zeros((B, self._alpha.size))
            start[:] = True
        else:
            self._hist[:, 1:] = self._hist[:, :-1].copy()
            self._hist[:, 0] = x
            self._hist[start] = x[start][:, None, :]
        parts = [self._hist[:, lag] for lag in self.lags]
        if self._alpha.size:
            self._y[start] = 0.0
            self._y = self._alpha * self._y + (1.0 - self._alpha) * self.map.trace_inputs(S)
            parts.append(self._y)
        return np.concatenate(parts, axis=1), start
