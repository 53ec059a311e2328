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

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from sfm_envs.envs.puma_wrist import FORCE_LIMIT, FORCE_TARGET
from sfm_envs.operators import ACCOMMODATE_KD, GUARDED_MOVE_KD, DampingOperator
from sfm_envs.robots.puma import TCP_OFFSET

__all__ = [
    "TrueController", "true_controller", "MatingOperator", "mating_device",
    "load_demonstrations", "estimate_delay", "library_from_labels", "extract", "recognize",
    "replay", "run_policy", "ExtractionResult", "RecognitionResult", "ReplaySummary",
    "EpisodeOutcome", "SkillsError", "TaredPolicy", "carry_to_sensor",
]

PRIMITIVE_LABELS = "primitive_labels"  # library metadata: the recorded label of each primitive


class SkillsError(ValueError):
    """Bad input to the skills pipeline (datasets, keys, library); the message says the fix."""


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


# -- running a policy in an environment ------------------------------------------------------
@dataclass(frozen=True)
class EpisodeOutcome:
    """One episode of a contact task: ``success`` (the env's ``is_success``: the target force
    held, and for accommodation the plate flat), the peak and final axial contact force (N),
    ``exceeded`` (the peak above ``FORCE_LIMIT``), the final tilt error (degrees; accommodate)."""

    seed: int
    success: bool
    steps: int
    peak_force: float
    final_force: float
    exceeded: bool
    final_tilt_deg: float | None


@dataclass
class ReplaySummary:
    """Outcomes of a policy over several random starts (seeds) of one environment."""

    env_id: str
    env_kwargs: dict[str, Any]
    policy: str
    episodes: list[EpisodeOutcome]

    @property
    def success_rate(self) -> float:
        return float(np.mean([e.success for e in self.episodes])) if self.episodes else 0.0

    @property
    def exceeded(self) -> int:
        return int(sum(e.exceeded for e in self.episodes))

    def describe(self) -> str:
        n = len(self.episodes)
        ok = sum(e.success for e in self.episodes)
        peak = max((e.peak_force for e in self.episodes), default=float("nan"))
        text = (f"{self.policy} on {self.env_id} {self.env_kwargs}: {ok}/{n} successful "
                f"({100 * self.success_rate:.0f} %), {self.exceeded} over the force limit "
                f"({FORCE_LIMIT:g} N), peak force {peak:.1f} N, median steps "
                f"{np.median([e.steps for e in self.episodes]):.0f}")
        tilts = [e.final_tilt_deg for e in self.episodes if e.final_tilt_deg is not None]
        if tilts:
            text += f", final tilt median {np.median(tilts):.2f} deg, max {max(tilts):.2f} deg"
        return text


def run_policy(
    env: gym.Env,
    policy: Any,
    seeds: Sequence[int],
    deterministic: bool = True,
    name: str | None = None,
    env_id: str = "",
    env_kwargs: dict[str, Any] | None = None,
    on_step: Any = None,
) -> ReplaySummary:
    """Run ``policy`` (SB3 ``predict(obs, state, episode_start, deterministic)``) for one
    episode per seed of a contact task (``env.reset(seed=seed)`` draws the gap, tilt and pose).

    ``episode_start=True`` is passed on each episode's first step, so operators, primitives'
    history buffers and gates reset; ``on_step(env)`` is called after every step (rendering).
    """
    out = []
    for seed in seeds:
        obs, info = env.reset(seed=int(seed))
        state, start, peak, steps = None, True, 0.0, 0
        while True:
            action, state = policy.predict(obs, state=state, episode_start=start,
                                           deterministic=deterministic)
            start = False
            obs, _, terminated, truncated, info = env.step(np.asarray(action).reshape(-1))
            steps += 1
            if on_step is not None:
                on_step(env)
            if "contact_force" not in info:
                raise ValueError("run_policy scores the contact tasks (info['contact_force']); "
                                 f"got an environment without it: {env}.")
            peak = max(peak, float(info["contact_force"]))
            if terminated or truncated:
                break
        tilt = info.get("tilt_error")
        out.append(EpisodeOutcome(
            seed=int(seed), success=bool(info.get("is_success", False)), steps=steps,
            peak_force=peak, final_force=float(info["contact_force"]),
            exceeded=peak > FORCE_LIMIT,
            final_tilt_deg=None if tilt is None else float(np.degrees(tilt))))
    return ReplaySummary(env_id, dict(env_kwargs or {}), name or type(policy).__name__, out)


# -- recorded datasets -> primordial ---------------------------------------------------------
def load_demonstrations(
    dataset_ids: str | Sequence[str],
    obs_keys: Sequence[str] = ("gauges",),
    data_path: str | os.PathLike | None = None,
) -> list[Any]:
    """Every episode of the datasets as ``sfm_envs.recording.SkillSequence`` (``sensors (n, d)``
    from ``obs_keys``, ``actions (n, m)``, ``labels (n,)``), checked to share one layout."""
    from sfm_envs.recording import DatasetError, skill_sequences

    ids = [dataset_ids] if isinstance(dataset_ids, str) else list(dataset_ids)
    if not ids:
        raise SkillsError("no dataset ids given; pass at least one recorded dataset id.")
    if len(set(ids)) != len(ids):
        raise SkillsError(f"dataset ids {ids} repeat one; give each dataset once.")
    seqs: list[Any] = []
    for ds in ids:
        try:
            got = skill_sequences(ds, sensor_keys=list(obs_keys), data_path=data_path)
        except DatasetError as exc:
            raise SkillsError(f"{exc} Choose obs keys with --obs-keys (e.g. gauges).") from exc \
                if "observation key" in str(exc) else exc
        if seqs and (got[0].sensors.shape[1] != seqs[0].sensors.shape[1]
                     or got[0].actions.shape[1] != seqs[0].actions.shape[1]):
            raise SkillsError(
                f"{ds} has {got[0].sensors.shape[1]} observation / {got[0].actions.shape[1]} "
                f"action channels, {seqs[0].dataset_id} has {seqs[0].sensors.shape[1]} / "
                f"{seqs[0].actions.shape[1]}: extract each environment's datasets separately.")
        seqs.extend(got)
    return seqs


def _label_names(seqs: Sequence[Any]) -> list[str]:
    names: list[str] = []
    for sq in seqs:
        for v in sq.labels:
            if str(v) and str(v) not in names:
                names.append(str(v))
    return names


def _per_label_fit(seqs: Sequence[Any], lags: Sequence[int], names: Sequence[str]
                   ) -> tuple[list[Any], list[np.ndarray], np.ndarray, np.ndarray]:
    from primordial.data import delay_embed, robust_scale
    from primordial.primitive import fit_primitive

    S_all = np.concatenate([sq.sensors for sq in seqs])
    f_scale = np.tile(robust_scale(S_all)[0], len(lags))
    a_scale = robust_scale(np.concatenate([sq.actions for sq in seqs]))[0]
    F = [delay_embed(sq.sensors, lags) for sq in seqs]
    lab = np.concatenate([np.asarray(sq.labels, dtype=str) for sq in seqs])
    Fc, Ac = np.concatenate(F), np.concatenate([sq.actions for sq in seqs])
    layout = {"lags": tuple(lags), "obs_keys": seqs[0].sensor_keys,
              "obs_dims": tuple(s.stop - s.start for s in seqs[0].sensor_slices.values()),
              "d_s": seqs[0].sensors.shape[1]}
    return [fit_primitive(Fc[lab == n], Ac[lab == n], f_scale, a_scale, **layout)
            for n in names], F, f_scale, a_scale


def estimate_delay(seqs: Sequence[Any], max_delay: int = 8) -> tuple[int, dict[int, float]]:
    """The reaction delay ``d`` (steps) whose per-label primitives ``a_t = K s_(t-d) + b``,
    fitted on the even episodes, predict the odd episodes' actions best (RMS, action units).

    Returns ``(d, {delay: held-out RMS})``.
    """
    if len(seqs) < 2:
        raise SkillsError("estimating the delay needs at least 2 episodes (fit and check).")
    names = _label_names(seqs)
    fit_on, check_on = seqs[0::2], seqs[1::2]
    table = {}
    for d in range(int(max_delay) + 1):
        prims = _per_label_fit(fit_on, (d,), names)[0]
        err = []
        for sq in check_on:
            A_hat = np.zeros_like(sq.actions)
            lab = np.asarray(sq.labels, dtype=str)
            for n, p in zip(names, prims, strict=True):
                m = lab == n
                A_hat[m] = p.predict(sq.sensors)[0][m]
            err.append(((A_hat - sq.actions) ** 2).sum(axis=1))
        table[d] = float(np.sqrt(np.concatenate(err).mean()))
    return min(table, key=table.__getitem__), table


def library_from_labels(seqs: Sequence[Any], lags: Sequence[int] = (0,)) -> Any:
    """A ``PrimitiveLibrary`` with one TLS primitive per recorded label (first-seen order),
    its novelty thresholds and observation gate: supervised extraction from labelled episodes.
    The label of each primitive is in ``metadata["primitive_labels"]``."""
    from primordial import ObservationGate, PrimitiveLibrary
    from primordial.recognition import novelty_thresholds
    from primordial.segmentation import default_window

    names = _label_names(seqs)
    if not names:
        raise SkillsError("the episodes carry no labels; use the unsupervised extractor.")
    prims, F, f_scale, a_scale = _per_label_fit(seqs, tuple(lags), names)
    idx = {n: k for k, n in enumerate(names)}
    z = [np.array([idx.get(str(v), 0) for v in sq.labels]) for sq in seqs]
    d_a = seqs[0].actions.shape[1]
    own = [np.take_along_axis(np.stack([p.mahalanobis(f, sq.actions) / d_a for p in prims], 1),
                              zi[:, None], 1)[:, 0] for f, sq, zi in zip(F, seqs, z, strict=True)]
    window = default_window(F[0].shape[1])
    n_total = sum(len(sq.actions) for sq in seqs)
    return PrimitiveLibrary(
        prims, obs_keys=prims[0].obs_keys, obs_dims=prims[0].obs_dims, lags=tuple(lags),
        feature_scale=f_scale, action_scale=a_scale,
        thresholds=novelty_thresholds(own, z, len(prims), window), window=window,
        switch_penalty=float(np.log(n_total)),
        gate_model=ObservationGate.fit(F, z, len(prims), f_scale) if len(prims) > 1 else None,
        metadata={PRIMITIVE_LABELS: names, "n_steps": n_total, "n_sequences": len(seqs)})


def _majority_labels(pred: Sequence[np.ndarray], seqs: Sequence[Any], k: int) -> list[str]:
    """The recorded label most of each primitive's steps carry (``""`` if none)."""
    z = np.concatenate(pred)
    lab = np.concatenate([np.asarray(sq.labels, dtype=str) for sq in seqs])
    out = []
    for c in range(k):
        vals, counts = np.unique(lab[z == c], return_counts=True)
        out.append(str(vals[np.argmax(counts)]) if len(vals) else "")
    return out


@dataclass
class ExtractionResult:
    """What :func:`extract` returns: the ``library`` (labels of its primitives in
    ``library.metadata["primitive_labels"]``), the fitted ``extractor`` (``None`` with
    ``use_labels``), the ``delay`` used and the held-out RMS per delay tried."""

    library: Any
    extractor: Any
    sequences: list[Any]
    delay: int
    delay_table: dict[int, float]
    use_labels: bool

    def summary(self) -> str:
        lib = self.library
        names = lib.metadata.get(PRIMITIVE_LABELS) or [""] * len(lib)
        n = sum(len(sq.actions) for sq in self.sequences)
        lines = [f"{len(self.sequences)} episodes, {n} steps "
                 f"({', '.join(sorted({sq.dataset_id for sq in self.sequences}))}); "
                 f"observations {list(lib.obs_keys or [])} (d_s={lib.d_s}), d_a={lib.d_a}",
                 f"reaction delay: {self.delay} steps"
                 + (" (held-out action RMS per delay: "
                    + ", ".join(f"{d}: {v:.4f}" for d, v in self.delay_table.items()) + ")"
                    if self.delay_table else " (given)"),
                 f"{len(lib)} primitive(s) "
                 + ("(one per recorded label)" if self.use_labels else "(unsupervised)") + ":"]
        for k, p in enumerate(lib):
            lines.append(f"  [{k}] {names[k] or '?':<14} rank {p.rank_} (excited sensor "
                         f"directions), {p.n_samples_} steps, gap {p.gap_:.1f}, residual rms "
                         f"{float(np.sqrt(np.mean(p.residual_rms_ ** 2))):.4f}")
        return "\n".join(lines)


def extract(
    dataset_ids: str | Sequence[str],
    obs_keys: Sequence[str] = ("gauges",),
    lags: int | Sequence[int] | str = "auto",
    use_labels: bool = False,
    data_path: str | os.PathLike | None = None,
    **extractor_kwargs: Any,
) -> ExtractionResult:
    """Primitives from recorded datasets. ``lags="auto"``: a single delay from
    :func:`estimate_delay`; an int ``d`` means the single delay ``d`` (``[d]``); a list is
    passed as is. ``use_labels``: one primitive per recorded label
    (:func:`library_from_labels`); otherwise ``primordial.SkillExtractor`` segments without
    labels (``extractor_kwargs`` go to it) and each primitive is named after the recorded label
    most of its steps carry."""
    from primordial import SkillExtractor

    seqs = load_demonstrations(dataset_ids, obs_keys, data_path)
    table: dict[int, float] = {}
    if isinstance(lags, str):
        if lags != "auto":
            raise SkillsError(f"lags={lags!r}: use 'auto', a delay in steps, or a list.")
        delay, table = estimate_delay(seqs)
        lag_list: list[int] = [delay]
    elif isinstance(lags, int | np.integer):
        if lags < 0:
            raise SkillsError(f"lags={lags}: a delay is >= 0 steps.")
        lag_list = [int(lags)]
    else:
        lag_list = [int(v) for v in lags]
    if use_labels:
        lib, ext = library_from_labels(seqs, lag_list), None
    else:
        ext = SkillExtractor(lags=lag_list, **extractor_kwargs).fit(seqs)
        lib = ext.library_
        lib.metadata[PRIMITIVE_LABELS] = _majority_labels(ext.labels_, seqs, len(lib))
    lib.metadata.update(_provenance(seqs, data_path))
    return ExtractionResult(lib, ext, seqs, max(lag_list), table, use_labels)


def _provenance(seqs: Sequence[Any], data_path: str | os.PathLike | None) -> dict[str, Any]:
    """Datasets and the environment they were recorded in (for replay's defaults)."""
    from sfm_envs.recording import load_dataset

    ids = list(dict.fromkeys(sq.dataset_id for sq in seqs))
    ds = load_dataset(ids[0], data_path=data_path)
    spec = ds.env_spec
    kwargs = {k: v for k, v in (dict(spec.kwargs) if spec is not None else {}).items()
              if k != "render_mode"}
    first = np.mean([sq.sensors[0] for sq in seqs], axis=0)
    return {"datasets": ids, "env_id": None if spec is None else spec.id, "env_kwargs": kwargs,
            "first_observation": first.tolist()}


@dataclass
class RecognitionResult:
    """Per episode of a dataset: the ``segmentations`` (``primordial.Segmentation``), the
    recorded ``truth`` labels and the ``predicted`` names (``"novel"`` where no primitive
    explains the step); ``agreement`` is the fraction of steps whose name matches the truth."""

    dataset_id: str
    names: list[str]
    segmentations: list[Any]
    truth: list[np.ndarray]
    predicted: list[np.ndarray]

    @property
    def agreement(self) -> float:
        t, p = np.concatenate(self.truth), np.concatenate(self.predicted)
        return float(np.mean(t == p)) if t.size else float("nan")

    def summary(self) -> str:
        t, p = np.concatenate(self.truth), np.concatenate(self.predicted)
        lines = [f"{self.dataset_id}: {len(self.truth)} episodes, {t.size} steps; "
                 f"primitives {self.names}",
                 f"steps explained by no primitive (novel): {100 * np.mean(p == 'novel'):.1f} %"]
        if np.any(t != ""):
            lines.append(f"agreement with the recorded labels: {100 * self.agreement:.1f} %")
            for lab in dict.fromkeys(t.tolist()):
                m = t == lab
                vals, counts = np.unique(p[m], return_counts=True)
                share = ", ".join(f"{v} {100 * c / m.sum():.0f} %" for v, c in
                                  sorted(zip(vals, counts, strict=True), key=lambda x: -x[1]))
                lines.append(f"  recorded {lab or '(none)'!r} ({m.sum()} steps): {share}")
        for k, seg in enumerate(self.segmentations[:3]):
            runs = ", ".join(f"{a}-{b} {self.names[c] if c >= 0 else 'novel'}"
                             for a, b, c in seg.segments[:8])
            lines.append(f"  episode {k}: {runs}{' ...' if len(seg.segments) > 8 else ''}")
        return "\n".join(lines)


def _library(library: Any) -> Any:
    from primordial import PrimitiveLibrary

    if isinstance(library, str | os.PathLike):
        return PrimitiveLibrary.load(library)
    return library


def recognize(dataset_id: str, library: Any, data_path: str | os.PathLike | None = None
              ) -> RecognitionResult:
    """Segment every episode of a recorded dataset with a library (or its JSON path) and
    compare with the recorded operator labels."""
    lib = _library(library)
    names = list(lib.metadata.get(PRIMITIVE_LABELS) or [f"primitive {k}" for k in
                                                        range(len(lib))])
    if lib.obs_keys is None:
        raise SkillsError("this library was fitted on flat arrays, not on dict observations; "
                          "recognising a dataset needs a library extracted from datasets.")
    seqs = load_demonstrations(dataset_id, lib.obs_keys, data_path)
    if seqs[0].sensors.shape[1] != lib.d_s or seqs[0].actions.shape[1] != lib.d_a:
        raise SkillsError(
            f"{dataset_id} has {seqs[0].sensors.shape[1]} observation values "
            f"({list(lib.obs_keys)}) and {seqs[0].actions.shape[1]} actions per step; the "
            f"library needs {lib.d_s} and {lib.d_a}: use a library extracted from this sensor "
            "and environment.")
    segs = [lib.recognize({k: sq.sensors[:, sq.sensor_slices[k]] for k in lib.obs_keys},
                          sq.actions) for sq in seqs]
    lookup = np.array(names + ["novel"], dtype=object)
    return RecognitionResult(dataset_id, names, segs,
                             [np.asarray(sq.labels, dtype=str) for sq in seqs],
                             [lookup[np.where(s.labels < 0, len(names), s.labels)].astype(str)
                              for s in segs])


def replay(
    env_id: str,
    library: Any,
    episodes: int = 10,
    seed: int = 1000,
    env_kwargs: dict[str, Any] | None = None,
    render_mode: str | None = None,
) -> tuple[ReplaySummary, dict[str, float]]:
    """Run a library's gate policy (``PrimitiveLibrary.policy``) on ``episodes`` random starts
    (seeds ``seed, seed + 1, ...``) of ``env_id``. Environment settings default to those the
    library's datasets were recorded with (``metadata["env_kwargs"]``, e.g. the task), updated
    by ``env_kwargs``. Returns the summary and the share of steps each primitive acted."""
    from primordial import ObservationSpaceError

    if int(episodes) < 1:
        raise SkillsError(f"episodes={episodes}: replay at least 1 episode.")
    lib = _library(library)
    names = list(lib.metadata.get(PRIMITIVE_LABELS) or [f"primitive {k}" for k in
                                                        range(len(lib))])
    kwargs = dict(lib.metadata.get("env_kwargs") or {}) \
        if lib.metadata.get("env_id") == env_id else {}
    kwargs.update(env_kwargs or {})
    try:
        env = gym.make(env_id, render_mode=render_mode, **kwargs)
    except gym.error.Error as exc:
        raise SkillsError(f"cannot make {env_id!r}: {exc} (ids: import sfm_envs; "
                          "sfm_envs.ENV_IDS).") from exc
    try:
        try:
            policy = lib.policy(env)
        except ObservationSpaceError as exc:
            raise SkillsError(f"{exc} (environment {env_id} {kwargs})") from exc
        used = np.zeros(len(lib))

        def on_step(e: gym.Env) -> None:
            used[policy.last_primitive] += 1
            if render_mode == "rgb_array":
                e.render()

        out = run_policy(env, policy, range(int(seed), int(seed) + int(episodes)),
                         name="primitives", env_id=env_id, env_kwargs=kwargs, on_step=on_step)
    finally:
        env.close()
    return out, {n: float(u / max(used.sum(), 1)) for n, u in zip(names, used, strict=True)}


# -- transformations -------------------------------------------------------------------------
class TaredPolicy:
    """Re-tares a library policy on every episode's first observation (a frame change).

    A primitive in raw counts carries the gravity load of its training set-up in its offset
    ``b = b_0 - K z_tare``. In another set-up (a wall instead of a table: the tool horizontal, so
    gravity acts along another sensor axis) the first reading differs; this wrapper feeds the
    policy ``s_t + (s_ref - s_0)`` with ``s_ref (d_s,)`` the training set-up's mean first reading
    (``library.metadata["first_observation"]``), i.e. ``b' = b + K (s_ref - s_0)``, so the
    contact load is measured from the new rest load as the operator's own tare does. The surface
    relative to the tool is the same (the tool is oriented toward it), so ``K`` itself is
    unchanged: in the tool frame the frame change ``K' = R K R^T`` has ``R = I``.
    """

    def __init__(self, library: Any, env: gym.Env | None = None) -> None:
        ref = library.metadata.get("first_observation")
        if ref is None or np.shape(ref) != (library.d_s,):
            raise SkillsError("the library has no metadata['first_observation'] (d_s,) to tare "
                              "against; extract it with sfm_toolkit.skills.extract.")
        self.library = library
        self.reference = np.asarray(ref, dtype=float)
        self.policy = library.policy(env)
        self._offset: np.ndarray | None = None
        dims = library.obs_dims or (library.d_s,)
        self._slices = dict(zip(library.obs_keys or (), np.split(np.arange(library.d_s),
                                                                 np.cumsum(dims)[:-1]),
                                strict=False))

    @property
    def last_primitive(self) -> np.ndarray:
        return self.policy.last_primitive

    def predict(self, obs: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """SB3 signature; ``episode_start`` (or the first call) takes the new tare."""
        s = np.concatenate([np.asarray(obs[k], dtype=float).reshape(-1) for k in self._slices])
        if self._offset is None or (episode_start is not None and bool(np.any(episode_start))):
            self._offset = self.reference - s
        shifted = dict(obs)
        for k, idx in self._slices.items():
            shifted[k] = (s[idx] + self._offset[idx]).reshape(np.shape(obs[k]))
        return self.policy.predict(shifted, state, episode_start, deterministic)



def carry_to_sensor(library: Any, cal_a: Any, cal_b: Any, key: str = "gauges") -> Any:
    """A one-primitive library learned on sensor A's raw counts, for sensor B: its primitive
    through ``primordial.transform.change_sensor`` (``K_B = K_A C_A^+ C_B``, the bias moved
    through both calibrations, ``calibration.Calibration`` objects), as a library again so that
    ``.policy(env)`` acts on B's environment."""
    from primordial import PrimitiveLibrary
    from primordial.transform import change_sensor

    if len(library) != 1:
        raise SkillsError(f"carry_to_sensor takes a one-primitive library (got {len(library)}); "
                          "carry each primitive with primordial.transform.change_sensor.")
    prim = change_sensor(library[0], cal_a, cal_b, obs=key)
    return PrimitiveLibrary(
        [prim], obs_keys=prim.obs_keys, obs_dims=prim.obs_dims, lags=prim.lags,
        feature_scale=np.ones(prim.d_f), action_scale=library.action_scale,
        thresholds=library.thresholds, switch_penalty=library.switch_penalty,
        window=library.window, metadata={**library.metadata, "sensor_change": {
            "from": getattr(cal_a, "metadata", {}).get("sensor"),
            "to": getattr(cal_b, "metadata", {}).get("sensor")}})
