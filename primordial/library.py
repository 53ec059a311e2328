"""``PrimitiveLibrary``: the extracted primitives, recognition, the gate, and the JSON file.

File format (JSON, UTF-8)::

    {
      "format": "sfm-toolkit/primitives", "version": 3,
      "obs_keys": ["gauges", ...] | null,  "obs_dims": [6, ...] | null,   # dict flattening
      "d_s": 8, "d_a": 6, "lags": [0],                                    # φ = [s_(t-l)]
      "feature_scale": [...], "action_scale": [...],                      # σ_φ (d_f,), σ_a (d_a,)
      "thresholds": [...], "switch_penalty": 8.7, "window": 27,           # recognition
      "novelty_penalty": 1.45,                                            # λ_n
      "primitives": [{"K": ..., "b": ..., "residual_cov": ..., "name": "press" | null, ...}],
      "gate": {"means": ..., "covs": ..., "log_prior": ..., "stay": ..., "scale": ...,
               "features": [...] | null} | null,                        # J: the gate's columns
      "feature_map": {"hinges": {...}, "traces": {...}, "minima": {...} (if any),
                      "obs_keys": [...], "input_keys": [...], "input_dims": [...]} | null,
      "metadata": {...}
    }

Versions: 3 added ``feature_map`` (required; ``null``: ``φ`` is the delay embedding of the
observations, as in every older file; otherwise :class:`primordial.features.FeatureMap`, and
``d_f = L d_x + d_y``). 2 added ``novelty_penalty`` (required) and each primitive's ``name``.
Version 1 files load with ``novelty_penalty`` (if absent) defaulting to ``switch_penalty / d_a``
(the novelty DP's penalty before it was calibrated) and unnamed primitives; other versions are
refused. The
gate's optional ``features`` (the columns of ``φ`` it reads, ``SkillExtractor(gate_keys=...)``)
defaults to all columns, so version-2 files without it read as before.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from primordial.data import delay_embed, flatten_observations
from primordial.exceptions import PrimitiveFileError, PrimordialError
from primordial.features import FeatureMap
from primordial.gate import ObservationGate
from primordial.primitive import Primitive
from primordial.recognition import Segmentation, recognize_features

__all__ = ["PrimitiveLibrary", "FORMAT", "VERSION"]

FORMAT = "sfm-toolkit/primitives"
VERSION = 3
#: Versions :meth:`PrimitiveLibrary.from_dict` reads (older ones with their documented defaults).
READABLE_VERSIONS = (1, 2, 3)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if np.isfinite(v) else None
    return obj


class PrimitiveLibrary:
    """An ordered set of primitives sharing one observation layout.

    Attributes: ``primitives`` (list of :class:`Primitive`), ``obs_keys``/``obs_dims`` (dict
    flattening, ``None`` for flat arrays), ``d_s``, ``d_a``, ``lags``, ``feature_scale (d_f,)``,
    ``action_scale (d_a,)``, ``thresholds (K,)`` (novelty ``τ_k``), ``switch_penalty`` (``λ``),
    ``window`` (``w``), ``novelty_penalty`` (``λ_n``), ``gate_model`` (:class:`ObservationGate`
    or ``None``), ``feature_map`` (:class:`primordial.features.FeatureMap` or ``None``: the
    delay embedding of the observations), ``metadata``. ``d_f``: features per step;
    ``input_keys``/``input_dims``: every observation key read (``obs_keys``, then keys only
    traced for the gate).
    """

    def __init__(
        self,
        primitives: Sequence[Primitive],
        *,
        obs_keys: Sequence[str] | None,
        obs_dims: Sequence[int] | None,
        lags: Sequence[int],
        feature_scale: np.ndarray,
        action_scale: np.ndarray,
        thresholds: np.ndarray,
        switch_penalty: float,
        window: int,
        novelty_penalty: float | None = None,
        gate_model: ObservationGate | None = None,
        metadata: Mapping[str, Any] | None = None,
        feature_map: FeatureMap | None = None,
    ) -> None:
        self.primitives = list(primitives)
        if not self.primitives:
            raise PrimordialError("a PrimitiveLibrary needs at least one primitive.")
        self.obs_keys = None if obs_keys is None else tuple(obs_keys)
        self.obs_dims = None if obs_dims is None else tuple(int(v) for v in obs_dims)
        self.lags = tuple(int(v) for v in lags)
        self.d_s = self.primitives[0].d_s
        self.d_a = self.primitives[0].d_a
        self.feature_scale = np.asarray(feature_scale, dtype=np.float64)
        self.action_scale = np.asarray(action_scale, dtype=np.float64)
        self.thresholds = np.asarray(thresholds, dtype=np.float64).reshape(-1)
        self.switch_penalty = float(switch_penalty)
        self.window = int(window)
        self.novelty_penalty = (self.switch_penalty / self.d_a if novelty_penalty is None
                                else float(novelty_penalty))
        self.gate_model = gate_model
        self.metadata = dict(metadata or {})
        self.feature_map = feature_map
        self._validate()

    @property
    def d_f(self) -> int:
        """Features per step: ``L d_s``, or ``L d_x + d_y`` with a feature map."""
        fm = self.feature_map
        return self.d_s * len(self.lags) if fm is None else fm.n_features(self.lags)

    @property
    def input_keys(self) -> tuple[str, ...] | None:
        """Every observation key the library reads (``obs_keys`` then gate-only trace keys)."""
        return self.obs_keys if self.feature_map is None else self.feature_map.input_keys

    @property
    def input_dims(self) -> tuple[int, ...] | None:
        return self.obs_dims if self.feature_map is None else self.feature_map.input_dims

    def _validate(self) -> None:
        d_f = self.d_f
        fm = self.feature_map
        if fm is not None and (not fm.bound or fm.obs_keys != self.obs_keys
                               or fm.input_dims[:len(fm.obs_keys)] != self.obs_dims):
            raise PrimordialError(
                f"the feature map ({fm.describe()}) does not describe the library's obs_keys "
                f"{self.obs_keys} / obs_dims {self.obs_dims}; bind it to them."
            )
        for k, p in enumerate(self.primitives):
            if p.K_.shape != (self.d_a, d_f) or p.lags != self.lags:
                raise PrimordialError(
                    f"primitive {k} has K {p.K_.shape} and lags {p.lags}; the library has "
                    f"d_a={self.d_a}, d_f={d_f} (d_s={self.d_s} x {len(self.lags)} lags"
                    + ("" if fm is None else f", {fm.describe(self.lags)}") + ")."
                )
            if p.feature_map != fm:
                raise PrimordialError(
                    f"primitive {k} has feature map {p.feature_map!r}; the library's is "
                    f"{fm!r}: every primitive must read the library's features."
                )
        if self.obs_dims is not None and (self.obs_keys is None or len(self.obs_keys) != len(
                self.obs_dims) or sum(self.obs_dims) != self.d_s):
            raise PrimordialError(
                f"obs_keys {self.obs_keys} / obs_dims {self.obs_dims} do not describe d_s="
                f"{self.d_s} observation channels."
            )
        shapes = {"feature_scale": (self.feature_scale.shape, (d_f,)),
                  "action_scale": (self.action_scale.shape, (self.d_a,)),
                  "thresholds": (self.thresholds.shape, (len(self.primitives),))}
        for name, (got, want) in shapes.items():
            if got != want:
                raise PrimordialError(f"{name} has shape {got}; expected {want}.")
        g = self.gate_model
        d_g = d_f if g is None or g.features is None else len(g.features)
        if g is not None and (g.means.shape != (len(self), d_g)):
            raise PrimordialError(
                f"gate means have shape {g.means.shape}; expected ({len(self)}, {d_g})."
            )
        if g is not None and g.features is not None and np.any(g.features >= d_f):
            raise PrimordialError(f"gate features {g.features.tolist()} index beyond the "
                                  f"library's d_f={d_f} features.")

    # -- container -------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.primitives)

    def __getitem__(self, k: int) -> Primitive:
        return self.primitives[k]

    def __iter__(self) -> Iterator[Primitive]:
        return iter(self.primitives)

    def __repr__(self) -> str:
        return (f"PrimitiveLibrary({len(self)} primitives, d_s={self.d_s}, d_a={self.d_a}, "
                f"lags={self.lags}, obs_keys={self.obs_keys})")

    # -- features and scores ---------------------------------------------------------------
    def features(self, observations: Any) -> np.ndarray:
        """``Φ (T, d_f)`` of one observation sequence (dict of ``(T, ...)`` or ``(T, d_s)``;
        with a feature map the dict holds every key of ``input_keys``, and ``Φ`` is its
        transform, traces started at the sequence's first step)."""
        if self.feature_map is not None:
            S = self.feature_map.flatten(observations)
            if not np.all(np.isfinite(S)):
                raise PrimordialError("observations contain NaN/inf; repair or drop those steps.")
            return self.feature_map.transform(S, self.lags)
        S = flatten_observations(observations, self.obs_keys, self.obs_dims, "observations")
        if S.shape[1] != self.d_s:
            raise PrimordialError(
                f"observations have {S.shape[1]} channels; the library needs d_s={self.d_s}."
            )
        if not np.all(np.isfinite(S)):
            raise PrimordialError("observations contain NaN/inf; repair or drop those steps.")
        return delay_embed(S, self.lags)

    def _actions(self, actions: Any, T: int) -> np.ndarray:
        A = np.asarray(actions, dtype=np.float64)
        A = A[:, None] if A.ndim == 1 and self.d_a == 1 else A
        if A.ndim != 2 or A.shape != (T, self.d_a):
            raise PrimordialError(
                f"actions have shape {A.shape}; expected ({T}, {self.d_a}) to match the "
                "observations."
            )
        if not np.all(np.isfinite(A)):
            raise PrimordialError("actions contain NaN/inf; repair or drop those steps.")
        return A

    @property
    def reaction_delay(self) -> int:
        """``d``: the reaction delay of the library's first dataset (``SkillExtractor
        (reaction_delay=)``: its primitives map ``φ_t`` to ``a_(t+d)``), 0 without one."""
        delays = self.metadata.get("reaction_delays") or {}
        return int(next(iter(delays.values()))) if delays else 0

    def scores(self, observations: Any, actions: Any, reaction_delay: int | None = None
               ) -> np.ndarray:
        """``s (T, K)``: per-step normalised Mahalanobis score of each action ``a_t`` under
        each primitive, given the features ``φ_(t-d)`` it responds to (``d``: ``reaction_delay``,
        default :attr:`reaction_delay`; before ``t = d``, ``φ_0``, as a delay embedding pads)."""
        F = self.features(observations)
        A = self._actions(actions, F.shape[0])
        d = self.reaction_delay if reaction_delay is None else int(reaction_delay)
        if d < 0:
            raise PrimordialError(f"reaction_delay={d}: a delay in steps is >= 0.")
        F = F[np.maximum(np.arange(F.shape[0]) - d, 0)]
        return np.stack([p.mahalanobis(F, A) / self.d_a for p in self.primitives], axis=1)

    def recognize(self, observations: Any, actions: Any, novelty: bool = True,
                  temporal: bool = True, reaction_delay: int | None = None
                  ) -> Segmentation | list[Segmentation]:
        """Which primitive explains each step (``-1``: none of them); see
        :mod:`primordial.recognition`. ``temporal``: use the training label process kept in the
        gate (``False``: the switch penalty alone). ``reaction_delay``: the operator's delay
        ``d`` in the recording (default: the library's, :attr:`reaction_delay`): each action is
        scored against the features ``d`` steps before. A list of sequences gives a list of
        results."""
        if isinstance(observations, (list, tuple)):
            if not isinstance(actions, (list, tuple)) or len(actions) != len(observations):
                raise PrimordialError("give one action sequence per observation sequence.")
            return [self.recognize(o, a, novelty, temporal, reaction_delay) for o, a in
                    zip(observations, actions, strict=True)]
        s = self.scores(observations, actions, reaction_delay)
        logdets = np.array([np.linalg.slogdet(p.residual_cov_)[1] for p in self.primitives])
        g = self.gate_model if temporal else None
        return recognize_features(s, logdets, self.thresholds, self.switch_penalty, self.d_a,
                                  novelty=novelty, novelty_penalty=self.novelty_penalty,
                                  transitions=None if g is None else g.transitions,
                                  initial=None if g is None else g.initial)

    # -- gate and policy -------------------------------------------------------------------
    def gate_proba(self, observations: Any) -> np.ndarray:
        """``P(z_t | s_≤t) (T, K)`` from the observations alone (causal forward filter)."""
        F = self.features(observations)
        if self.gate_model is None:
            return np.ones((F.shape[0], 1))
        return self.gate_model.filter(F)

    def gate(self, observations: Any) -> np.ndarray:
        """Primitive chosen at each step from observations alone ``(T,)`` (what the policy
        acts with, without the gate's duration limits: ``ObservationGate.predict``)."""
        if self.gate_model is None:
            return np.zeros(self.features(observations).shape[0], dtype=int)
        return self.gate_model.predict(self.features(observations))

    def act(self, observations: Any) -> np.ndarray:
        """Actions ``(T, d_a)`` the gated library takes along an observation sequence."""
        F = self.features(observations)
        z = self.gate(observations)
        A = np.empty((F.shape[0], self.d_a))
        for k, p in enumerate(self.primitives):
            m = z == k
            A[m] = p.act_features(F[m])
        return A

    def policy(self, env: Any = None, *, observation_space: Any = None,
               action_space: Any = None) -> Any:
        """An SB3-style policy acting on ``env``'s own observations (``predict(obs, state,
        episode_start, deterministic) -> (action, None)``); checks the spaces first."""
        from primordial.policy import LibraryPolicy

        obs_space = observation_space if observation_space is not None else getattr(
            env, "observation_space", None)
        act_space = action_space if action_space is not None else getattr(
            env, "action_space", None)
        return LibraryPolicy(self, obs_space, act_space)

    # -- serialisation ---------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT, "version": VERSION,
            "obs_keys": None if self.obs_keys is None else list(self.obs_keys),
            "obs_dims": None if self.obs_dims is None else list(self.obs_dims),
            "d_s": self.d_s, "d_a": self.d_a, "lags": list(self.lags),
            "feature_scale": self.feature_scale.tolist(),
            "action_scale": self.action_scale.tolist(),
            "thresholds": self.thresholds.tolist(),
            "switch_penalty": self.switch_penalty, "window": self.window,
            "novelty_penalty": self.novelty_penalty,
            "primitives": [p.to_dict() for p in self.primitives],
            "gate": None if self.gate_model is None else self.gate_model.to_dict(),
            "feature_map": None if self.feature_map is None else self.feature_map.to_dict(),
            "metadata": _jsonable(self.metadata),
        }

    def save(self, path: str | Path) -> Path:
        """Write the library as JSON (floats round-trip exactly)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=1), encoding="utf-8")
        tmp.replace(path)
        return path

    @classmethod
    def from_dict(cls, data: Any, source: str = "<dict>") -> PrimitiveLibrary:
        if not isinstance(data, Mapping):
            raise PrimitiveFileError(f"{source} does not hold a JSON object.")
        if data.get("format") != FORMAT:
            raise PrimitiveFileError(
                f"{source} has format {data.get('format')!r}, not {FORMAT!r}: it is not a "
                "primitives file (a calibration file is loaded with calibration.Calibration.load)."
            )
        version = data.get("version")
        if isinstance(version, bool) or version not in READABLE_VERSIONS:
            newer = isinstance(version, int) and not isinstance(version, bool) and \
                version > VERSION
            raise PrimitiveFileError(
                f"{source} is version {version!r}; this toolkit reads versions "
                f"{', '.join(map(str, READABLE_VERSIONS))}. "
                + ("It was written by a newer sfm-toolkit: update this one, or "
                   if newer else "")
                + "re-extract the primitives with this version (SkillExtractor().fit) and save."
            )
        need = ["obs_keys", "obs_dims", "d_s", "d_a", "lags", "feature_scale", "action_scale",
                "thresholds", "switch_penalty", "window", "primitives", "gate"]
        if version >= 2:
            need.append("novelty_penalty")
        if version >= 3:
            need.append("feature_map")
        missing = [k for k in need if k not in data]
        if missing:
            raise PrimitiveFileError(f"{source} lacks {missing}: the file is incomplete; "
                                     "re-save it with PrimitiveLibrary.save.")
        keys = data["obs_keys"]
        if keys is not None and (not isinstance(keys, list) or
                                 not all(isinstance(k, str) for k in keys)):
            raise PrimitiveFileError(f"{source}: obs_keys must be a list of strings, got {keys!r}.")
        try:
            fm_data = data.get("feature_map")
            fm = None if fm_data is None else FeatureMap.from_dict(fm_data)
            prims = [Primitive.from_dict(p, feature_map=fm) for p in data["primitives"]]
            gate = None if data["gate"] is None else ObservationGate.from_dict(data["gate"])
            lib = cls(prims, obs_keys=keys, obs_dims=data["obs_dims"], lags=data["lags"],
                      feature_scale=data["feature_scale"], action_scale=data["action_scale"],
                      thresholds=data["thresholds"], switch_penalty=data["switch_penalty"],
                      window=data["window"], novelty_penalty=data.get("novelty_penalty"),
                      gate_model=gate, metadata=data.get("metadata"), feature_map=fm)
        except (KeyError, TypeError, ValueError, np.linalg.LinAlgError) as exc:
            raise PrimitiveFileError(
                f"{source} is inconsistent ({type(exc).__name__}: {exc}); re-extract or re-save "
                "the library."
            ) from exc
        if lib.d_s != data["d_s"] or lib.d_a != data["d_a"]:
            raise PrimitiveFileError(
                f"{source} declares d_s={data['d_s']}, d_a={data['d_a']} but its primitives have "
                f"d_s={lib.d_s}, d_a={lib.d_a}; the file is inconsistent: re-save it."
            )
        return lib

    @classmethod
    def load(cls, path: str | Path) -> PrimitiveLibrary:
        """Read a file written by :meth:`save`; clear errors for missing, corrupt, other-format,
        other-version or inconsistent files."""
        path = Path(path)
        if not path.is_file():
            raise PrimitiveFileError(
                f"no primitives file at {path}: write one with "
                "SkillExtractor().fit(...).library_.save(path)."
            )
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise PrimitiveFileError(
                f"{path} is not valid JSON ({exc}); the file is damaged or truncated: re-save it "
                "from the extractor."
            ) from exc
        return cls.from_dict(data, source=str(path))
