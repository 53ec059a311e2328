"""Skills from recorded datasets: ``sfm_envs`` recordings meet ``primordial``, for any environment.

``primordial`` is pure numpy and never reads datasets or environments; this module joins them and
knows no environment:

* :func:`load_demonstrations` reads recorded episodes (``sfm_envs.recording.skill_sequences``)
  with their operator labels; :func:`extract` fits a ``SkillExtractor`` on them with the
  defaults of the environment the datasets were recorded in (:func:`skill_defaults`), each
  option given overriding its default; :func:`recognize` segments a recorded dataset with a
  library and scores it against the recorded labels; :func:`replay` / :func:`replay_report` run
  a library's gate policy (``PrimitiveLibrary.policy``) and score it the environment's way.
* Transformations: :func:`carry_to_sensor` (another sensor, through two calibrations).

**Per-environment skills modules.** What is particular to one environment (the extraction
defaults, the ground truth, the scoring of replayed episodes) lives in one module per
environment, ``sfm_toolkit/<name>_skills.py``, found by that naming convention and its
``ENV_ID`` when a dataset's recorded environment id (Minari's ``env_spec``) asks for it, never
at import time. Such a module defines

* ``ENV_ID: str`` (e.g. ``"sfm_envs/Wander-v0"``);
* ``skill_defaults(env_kwargs: dict) -> SkillDefaults | None``: the defaults for a dataset
  recorded with these environment settings (e.g. the PUMA's ``task``), ``None`` when it has
  none (then :func:`extract` needs the options);
* ``replay_report(library, episodes, seed, env_kwargs, render_mode, video) -> str``: the
  library replayed and scored (``sfm-skills replay``);
* optionally ``run_policy(env, policy, seeds, ...)`` (contact tasks) for :func:`replay`.

Adding an environment's skills is one new ``*_skills.py`` file. The PUMA's ground truth and
operators (``true_controller``, ``MatingOperator``, ``run_policy``, ``TaredPolicy``, ...) are in
:mod:`sfm_toolkit.puma_skills`; the names are still importable from here (loaded on first use).
"""

from __future__ import annotations

import importlib
import os
import pkgutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import ModuleType
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

if TYPE_CHECKING:  # at run time these load on first use (__getattr__)
    from sfm_toolkit.puma_skills import (
        EpisodeOutcome,
        MatingOperator,
        ReplaySummary,
        TaredPolicy,
        TrueController,
        mating_device,
        run_policy,
        true_controller,
    )

__all__ = [
    "TrueController", "true_controller", "MatingOperator", "mating_device",
    "load_demonstrations", "estimate_delay", "library_from_labels", "extract", "recognize",
    "replay", "replay_report", "run_policy", "ExtractionResult", "RecognitionResult",
    "ReplaySummary", "EpisodeOutcome", "SkillsError", "TaredPolicy", "carry_to_sensor",
    "SkillDefaults", "skill_defaults", "skills_module", "skills_modules",
]

#: Names defined in :mod:`sfm_toolkit.puma_skills`, importable from here as before (PEP 562).
_PUMA_NAMES = ("TrueController", "true_controller", "MatingOperator", "mating_device",
               "EpisodeOutcome", "ReplaySummary", "run_policy", "TaredPolicy")
#: Per-environment skills modules: ``sfm_toolkit/<name>_skills.py``.
MODULE_SUFFIX = "_skills"


def __getattr__(name: str) -> Any:
    """The PUMA names of earlier versions (``from sfm_toolkit.skills import true_controller``),
    loaded from :mod:`sfm_toolkit.puma_skills` on first use (thin aliases)."""
    if name in _PUMA_NAMES:
        return getattr(importlib.import_module("sfm_toolkit.puma_skills"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

PRIMITIVE_LABELS = "primitive_labels"  # library metadata: the recorded label of each primitive


class SkillsError(ValueError):
    """Bad input to the skills pipeline (datasets, keys, library); the message says the fix."""


# -- per-environment defaults ----------------------------------------------------------------
@dataclass(frozen=True)
class SkillDefaults:
    """What :func:`extract` uses for an environment's datasets when an option is not given.

    ``obs_keys`` the primitives' observation keys, ``lags`` ``"auto"``, a delay or a list,
    ``use_labels`` one primitive per recorded label, ``extractor`` ``SkillExtractor`` keyword
    arguments (``fit``, ``hinges``, ``traces``, ``gate_keys``, ``action_envelope``, ...);
    ``env_id``, ``task`` and ``source`` (the module that declares them) say where they came
    from, ``why`` in one line; ``labels``: the recorded labels a complete demonstration holds
    (with ``use_labels``, one primitive each; :meth:`ExtractionResult.warnings` names the ones a
    demonstration lacks).
    """

    env_id: str
    source: str
    obs_keys: tuple[str, ...]
    lags: int | tuple[int, ...] | str = "auto"
    use_labels: bool = False
    extractor: Mapping[str, Any] = field(default_factory=dict)
    task: str | None = None
    why: str = ""
    labels: tuple[str, ...] = ()

    def cli_args(self) -> tuple[str, ...]:
        """The same settings as ``sfm-skills extract`` options."""
        lags = self.lags if isinstance(self.lags, str | int) else ",".join(map(str, self.lags))
        out = ["--obs-keys", ",".join(self.obs_keys), "--lags", str(lags)]
        out += ["--use-labels"] if self.use_labels else []
        for k, v in self.extractor.items():
            flag = "--" + k.replace("_", "-")
            if k == "minima":  # {key: groups}: one KEY:I1,I2 per group
                v = ";".join(f"{key}:{','.join(map(str, g))}" for key, gs in v.items()
                             for g in gs)
            elif isinstance(v, Mapping):
                v = ";".join(f"{key}:{','.join(f'{x:g}' for x in xs)}" for key, xs in v.items())
            elif isinstance(v, list | tuple):
                v = ",".join(map(str, v))
            out += [flag, f"{v:g}" if isinstance(v, float) else str(v)]
        return tuple(out)

    def describe(self) -> str:
        """``defaults for ENV (task T, from MODULE): --obs-keys ...``."""
        task = f"task {self.task}, " if self.task else ""
        return (f"defaults for {self.env_id} ({task}from {self.source}): "
                + " ".join(self.cli_args()) + (f" ({self.why})" if self.why else ""))


def skills_modules() -> dict[str, str]:
    """``{env id: module name}`` of the per-environment skills modules
    (``sfm_toolkit/*_skills.py`` with an ``ENV_ID``); imports them, so call it when needed."""
    import sfm_toolkit

    out = {}
    for info in pkgutil.iter_modules(sfm_toolkit.__path__):
        if info.name.endswith(MODULE_SUFFIX) and info.name != "skills":
            mod = importlib.import_module(f"sfm_toolkit.{info.name}")
            if isinstance(getattr(mod, "ENV_ID", None), str):
                out[mod.ENV_ID] = mod.__name__
    return out


def skills_module(env_id: str | None) -> ModuleType | None:
    """The skills module of ``env_id`` (``None`` if no module declares it)."""
    name = skills_modules().get(env_id) if env_id else None
    return None if name is None else importlib.import_module(name)


def _recorded_env(dataset_id: str, data_path: str | os.PathLike | None
                  ) -> tuple[str | None, dict[str, Any]]:
    from sfm_envs.recording import load_dataset

    spec = load_dataset(dataset_id, data_path=data_path).env_spec
    if spec is None:
        return None, {}
    return spec.id, {k: v for k, v in dict(spec.kwargs).items() if k != "render_mode"}


def skill_defaults(dataset_ids: str | Sequence[str],
                   data_path: str | os.PathLike | None = None) -> SkillDefaults | None:
    """The defaults of the environment the datasets were recorded in (each dataset's
    ``env_spec``: id and settings, e.g. the task), from its skills module; ``None`` when no
    module has defaults for it. Datasets whose defaults differ are refused."""
    ids = [dataset_ids] if isinstance(dataset_ids, str) else list(dataset_ids)
    found: dict[str, SkillDefaults | None] = {}
    for ds in ids:
        env_id, kwargs = _recorded_env(ds, data_path)
        mod = skills_module(env_id)
        found[ds] = None if mod is None else mod.skill_defaults(kwargs)
    if len({repr(v) for v in found.values()}) > 1:
        raise SkillsError("the datasets have different defaults ("
                          + "; ".join(f"{ds}: {'none' if d is None else d.describe()}"
                                      for ds, d in found.items())
                          + "): extract each environment or task separately, or give the "
                            "options.")
    return next(iter(found.values()), None)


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


def library_from_labels(seqs: Sequence[Any], lags: Sequence[int] = (0,),
                        obs_keys: Sequence[str] | None = None, **extractor_kwargs: Any) -> Any:
    """A ``PrimitiveLibrary`` with one primitive per recorded label (first-seen order), its
    novelty thresholds and penalty and observation gate: supervised extraction from labelled
    episodes (``SkillExtractor.fit(seqs, labels=...)``; steps without a label are left out).
    The label of each primitive is its ``name`` and in ``metadata["primitive_labels"]``.
    ``obs_keys``: the primitives' keys (default: every key the episodes were loaded with, in
    their order); ``extractor_kwargs`` (``fit``, ``ridge``, ``hinges``, ``traces``, ``rank``,
    ``gate_keys``, ...) go to ``SkillExtractor`` (default: TLS on the raw observations)."""
    from primordial import SkillExtractor

    if not _label_names(seqs):
        raise SkillsError("the episodes carry no labels; use the unsupervised extractor.")
    keys = list(seqs[0].sensor_keys) if obs_keys is None else list(obs_keys)
    ext = SkillExtractor(obs_keys=keys, lags=list(lags), **extractor_kwargs).fit(
        seqs, labels=[np.asarray(sq.labels, dtype=str) for sq in seqs],
        delay_groups=[sq.dataset_id for sq in seqs])  # one operator per dataset
    lib = ext.library_
    seg = ext.diagnostics_["segmentation"]
    ways = seg.get("ways")  # split_modes: each way's primitive carries its label's steps
    lib.metadata[PRIMITIVE_LABELS] = ([p.name for p in lib] if ways is None else
                                      [seg["labels"][c] for c in ways["of_label"]])
    return lib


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
    ``use_labels``), the ``delay`` used and the held-out RMS per delay tried, the environment
    ``defaults`` it started from (``None``: none) and the settings given over them
    (``overridden``)."""

    library: Any
    extractor: Any
    sequences: list[Any]
    delay: int
    delay_table: dict[int, float]
    use_labels: bool
    defaults: SkillDefaults | None = None
    overridden: tuple[str, ...] = ()

    def summary(self) -> str:
        lib = self.library
        names = lib.metadata.get(PRIMITIVE_LABELS) or [""] * len(lib)
        n = sum(len(sq.actions) for sq in self.sequences)
        fit = lib.metadata.get("fit", "tls")
        # with the pairing shift (reaction_delays, below) the lag is not the reaction delay
        lag = ("observation lag" if lib.metadata.get("reaction_delays") is not None
               else "reaction delay")
        delays = (f"{lag}: {self.delay} steps" if len(lib.lags) == 1
                  else f"delays {list(lib.lags)} steps")
        lines = [] if self.defaults is None else [
            self.defaults.describe() + (f"; overridden: {', '.join(self.overridden)}"
                                        if self.overridden else "")]
        lines += [f"{len(self.sequences)} episodes, {n} steps "
                 f"({', '.join(sorted({sq.dataset_id for sq in self.sequences}))}); "
                 f"observations {list(lib.obs_keys or [])} (d_s={lib.d_s}), d_a={lib.d_a}",
                 delays
                 + (" (held-out action RMS per delay: "
                    + ", ".join(f"{d}: {v:.4f}" for d, v in self.delay_table.items()) + ")"
                    if self.delay_table else " (given)"),
                 "features: " + (f"the observations at each delay (d_f={lib.d_f})"
                                 if lib.feature_map is None
                                 else lib.feature_map.describe(lib.lags)),
                 "fit: " + ("TLS (total least squares)" if fit == "tls" else
                            f"ridge least squares, ridge {lib.metadata.get('ridge'):g}")
                 + ("" if lib.gate_model is None or lib.gate_model.features is None else
                    f"; gate on {lib.metadata.get('gate_keys')}")
                 + ("" if lib.metadata.get("action_envelope") is None else
                    f"; actions within the {lib.metadata['action_envelope']:g} quantile "
                    "envelope of each primitive's demonstration")
                 + ("" if lib.metadata.get("gate_durations") is None
                    or lib.gate_model is None else
                    f"; no primitive runs longer than {lib.metadata['gate_durations']:g} x its "
                    "longest demonstrated run ("
                    + ", ".join(map(str, lib.gate_model.max_duration.tolist())) + " steps)")
                 + ("" if lib.metadata.get("reaction_delays") is None else
                    "; each observation paired with the action taken "
                    + ", ".join(f"{d} steps later ({ds})"
                                for ds, d in lib.metadata["reaction_delays"].items())),
                 f"{len(lib)} primitive(s) "
                 + (("(one per recorded label" + (
                     "" if lib.metadata.get("split_modes") is None else
                     f"; a label's runs more than {lib.metadata['split_modes']:g} within-run "
                     "sigmas apart in action: one per way") + ")")
                    if self.use_labels else "(unsupervised)") + ":"]
        for k, p in enumerate(lib):
            shape = (f"rank {p.rank_} (excited sensor directions), {p.n_samples_} steps, gap "
                     f"{p.gap_:.1f}" if fit == "tls" else
                     f"{p.rank_} excited feature directions, {p.n_samples_} steps")
            lines.append(f"  [{k}] {p.name or names[k] or '?':<14} {shape}, residual rms "
                         f"{float(np.sqrt(np.mean(p.residual_rms_ ** 2))):.4f}")
        return "\n".join(lines + [f"warning: {w}" for w in self.warnings()])

    def warnings(self) -> list[str]:
        """What the demonstrations cannot teach: the environment's expected labels
        (``SkillDefaults.labels``) with no step, gate keys whose observation never changes
        (the gate cannot learn what to do when it does), and datasets too short for their
        operator's reaction delay to be estimated."""
        from primordial.features import TRACE_PREFIX

        lib, out = self.library, []
        expected = self.defaults.labels if self.defaults is not None and self.use_labels else ()
        have = set(lib.metadata.get(PRIMITIVE_LABELS) or [])
        missing = [lab for lab in expected if lab not in have]
        if missing:
            out.append(f"no {', '.join(map(repr, missing))} step in the demonstration(s): the "
                       "library has no such primitive, so the skill never does it. Record "
                       "longer (or where it happens), or let the skill drive and take over when "
                       "it should (sfm-record ENV --policy skills.json --device keyboard|gamepad"
                       "|scripted) and extract from both.")
        for key in lib.metadata.get("gate_keys") or []:
            obs_key = key.removeprefix(TRACE_PREFIX)
            if not all(obs_key in sq.sensor_slices for sq in self.sequences):
                continue
            v = np.concatenate([sq.sensors[:, sq.sensor_slices[obs_key]]
                                for sq in self.sequences])
            if v.size and np.all(v == v.flat[0]):
                out.append(f"the gate reads {key!r}, but {obs_key!r} is {v.flat[0]:g} on every "
                           "demonstrated step: the gate cannot learn what to do when it "
                           "changes.")
        short = lib.metadata.get("reaction_delay_unresolved") or []
        if short:
            out.append(f"{', '.join(short)}: too few labelled steps to estimate the operator's "
                       "reaction delay, so observations and actions are paired as recorded; "
                       "record longer or give --reaction-delay D.")
        return out


def _resolve(dataset_ids: str | Sequence[str], data_path: str | os.PathLike | None,
             defaults: bool | SkillDefaults | None, given: dict[str, Any],
             extractor_kwargs: dict[str, Any]) -> tuple[SkillDefaults | None, dict[str, Any],
                                                         dict[str, Any], list[str]]:
    """``(defaults, settings, extractor options, overridden names)``: each given option (not
    ``None``; extractor keyword arguments whenever passed) over the environment's default."""
    d = (skill_defaults(dataset_ids, data_path) if defaults is True
         else defaults if isinstance(defaults, SkillDefaults) else None)
    if d is None and given["obs_keys"] is None:
        where = ", ".join(sorted(skills_modules())) if defaults is True else ""
        raise SkillsError(
            "no skill defaults for these datasets' environment (defaults exist for "
            f"{where or 'none here: defaults=False'}); give the observation keys (--obs-keys, "
            "obs_keys=...) and the other options.")
    base = {"obs_keys": (), "lags": "auto", "use_labels": False} if d is None else \
        {"obs_keys": d.obs_keys, "lags": d.lags, "use_labels": d.use_labels}
    settings = {k: base[k] if v is None else v for k, v in given.items()}
    options = {**(dict(d.extractor) if d is not None else {}), **extractor_kwargs}
    for labelled in ("split_modes", "reaction_delay"):  # defaults of the labelled fit only
        if not settings["use_labels"] and labelled not in extractor_kwargs:
            options.pop(labelled, None)
    overridden = [] if d is None else (
        [k for k, v in given.items() if v is not None and _norm(v) != _norm(base[k])]
        + [k for k, v in extractor_kwargs.items() if _norm(d.extractor.get(k)) != _norm(v)])
    return d, settings, options, overridden


def _norm(v: Any) -> Any:
    """A comparable form of an option value (tuples as lists, numbers as floats)."""
    if isinstance(v, Mapping):
        return {k: _norm(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_norm(x) for x in v]
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else v


def extract(
    dataset_ids: str | Sequence[str],
    obs_keys: Sequence[str] | None = None,
    lags: int | Sequence[int] | str | None = None,
    use_labels: bool | None = None,
    data_path: str | os.PathLike | None = None,
    defaults: bool | SkillDefaults = True,
    correction_steps: str = "operator",
    **extractor_kwargs: Any,
) -> ExtractionResult:
    """Primitives from recorded datasets, in one call.

    Every setting left ``None`` (and every ``SkillExtractor`` option not passed) takes the
    default of the environment the datasets were recorded in (:func:`skill_defaults`, declared
    by its ``*_skills`` module; ``result.defaults``, printed by ``summary()``); what is given
    overrides it. ``defaults=False``: no environment defaults (TLS on ``obs_keys``, which must
    then be given, ``lags="auto"``, unsupervised); a :class:`SkillDefaults` instead uses those.

    ``lags="auto"``: a single delay from :func:`estimate_delay` (on the raw ``obs_keys``); an
    int ``d`` means the single delay ``d`` (``[d]``); a list is passed as is. ``use_labels``:
    one primitive per recorded label (:func:`library_from_labels`); otherwise
    ``primordial.SkillExtractor`` segments without labels and each primitive is named after the
    recorded label most of its steps carry. ``extractor_kwargs`` go to ``SkillExtractor`` either
    way: ``fit="tls"|"ls"``, ``ridge``, ``hinges={key: knots}``, ``traces={key: taus}`` (a key
    outside ``obs_keys`` is loaded too, for gate-only traces), ``rank``, ``gate_keys``
    (``"trace:KEY"`` for a key's traces), ``minima={key: [[i, ...], ...]}`` (a group's minimum
    joins the key's values), ``action_envelope``, ``gate_durations``, ``split_modes`` (a
    label's ways: one primitive each, ``metadata["primitive_labels"]`` still the label).

    A dataset recorded with a policy that an operator took over (``sfm-record --policy``: actor
    flags) counts only with the steps ``correction_steps`` keeps (:mod:`sfm_toolkit.corrections`:
    ``"operator"``, ``"approved"`` or ``"all"``).
    """
    from primordial import FeatureMap, SkillExtractor
    from sfm_toolkit.corrections import apply_corrections

    d, settings, extractor_kwargs, overridden = _resolve(
        dataset_ids, data_path, defaults,
        {"obs_keys": obs_keys, "lags": lags, "use_labels": use_labels}, extractor_kwargs)
    obs_keys, lags, use_labels = settings["obs_keys"], settings["lags"], settings["use_labels"]
    spec = FeatureMap(extractor_kwargs.get("hinges"), extractor_kwargs.get("traces"),
                      extractor_kwargs.get("minima"))
    keys = list(obs_keys)
    extra = [k for k in spec.traces if k not in keys]  # traced for the gate only
    try:
        seqs = load_demonstrations(dataset_ids, keys + extra, data_path)
    except SkillsError:
        _check_traced(dataset_ids, extra, data_path)
        raise
    seqs, corrected = apply_corrections(seqs, data_path, correction_steps,
                                        use_labels=bool(use_labels))
    table: dict[int, float] = {}
    if isinstance(lags, str):
        if lags != "auto":
            raise SkillsError(f"lags={lags!r}: use 'auto', a delay in steps, or a list.")
        delay, table = estimate_delay(_restrict(seqs, keys) if extra else seqs)
        lag_list: list[int] = [delay]
    elif isinstance(lags, int | np.integer):
        if lags < 0:
            raise SkillsError(f"lags={lags}: a delay is >= 0 steps.")
        lag_list = [int(lags)]
    else:
        lag_list = [int(v) for v in lags]
    if use_labels:
        lib, ext = library_from_labels(seqs, lag_list, obs_keys=keys, **extractor_kwargs), None
    else:
        if extra:  # the unsupervised default is every loaded key, sorted
            extractor_kwargs = {"obs_keys": sorted(keys), **extractor_kwargs}
        ext = SkillExtractor(lags=lag_list, **extractor_kwargs).fit(seqs)
        lib = ext.library_
        lib.metadata[PRIMITIVE_LABELS] = _majority_labels(ext.labels_, seqs, len(lib))
    lib.metadata.update(_provenance(seqs, data_path, keys))
    lib.metadata["extraction"] = {
        "obs_keys": keys, "lags": lags if isinstance(lags, str) else lag_list,
        "use_labels": bool(use_labels), "extractor": extractor_kwargs,
        "defaults": None if d is None else {"env_id": d.env_id, "task": d.task,
                                            "source": d.source, "options": list(d.cli_args())},
        "overridden": overridden}
    if corrected:
        lib.metadata["extraction"]["corrections"] = {"datasets": corrected,
                                                     "steps": correction_steps}
    return ExtractionResult(lib, ext, seqs, max(lag_list), table, bool(use_labels), d,
                            tuple(overridden))


def _check_traced(dataset_ids: str | Sequence[str], traced: Sequence[str],
                  data_path: str | os.PathLike | None) -> None:
    """Name a traced key that is not in a dataset (its loader's error speaks of obs keys)."""
    from sfm_envs.recording import load_dataset

    for ds in [dataset_ids] if isinstance(dataset_ids, str) else list(dataset_ids):
        spaces = getattr(load_dataset(ds, data_path=data_path).observation_space, "spaces", {})
        missing = [k for k in traced if k not in spaces]
        if missing:
            raise SkillsError(f"traces of {missing}: no such observation key in {ds} (it has "
                              f"{list(spaces)}); trace an observed key (--traces KEY:T1,T2).")


def _restrict(seqs: Sequence[Any], keys: Sequence[str]) -> list[Any]:
    """The episodes with only the observation ``keys`` (``SkillSequence`` copies)."""
    from dataclasses import replace

    out = []
    for sq in seqs:
        cols = [sq.sensor_slices[k] for k in keys]
        sizes = np.cumsum([0] + [c.stop - c.start for c in cols])
        out.append(replace(sq, sensors=np.concatenate([sq.sensors[:, c] for c in cols], axis=1),
                           sensor_keys=tuple(keys),
                           sensor_slices={k: slice(int(a), int(b)) for k, a, b in
                                          zip(keys, sizes[:-1], sizes[1:], strict=True)}))
    return out


def _provenance(seqs: Sequence[Any], data_path: str | os.PathLike | None,
                keys: Sequence[str]) -> dict[str, Any]:
    """Datasets and the environment they were recorded in (for replay's defaults), and the mean
    first observation of ``keys`` (``TaredPolicy``'s reference; gate-only keys left out)."""
    from sfm_envs.recording import load_dataset

    ids = list(dict.fromkeys(sq.dataset_id for sq in seqs))
    ds = load_dataset(ids[0], data_path=data_path)
    spec = ds.env_spec
    kwargs = {k: v for k, v in (dict(spec.kwargs) if spec is not None else {}).items()
              if k != "render_mode"}
    first = np.mean([np.concatenate([sq.sensors[0, sq.sensor_slices[k]] for k in keys])
                     for sq in seqs], axis=0)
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
    keys = list(lib.input_keys)  # obs_keys and any key traced for the gate
    seqs = load_demonstrations(dataset_id, keys, data_path)
    if seqs[0].sensors.shape[1] != sum(lib.input_dims) or seqs[0].actions.shape[1] != lib.d_a:
        raise SkillsError(
            f"{dataset_id} has {seqs[0].sensors.shape[1]} observation values "
            f"({keys}) and {seqs[0].actions.shape[1]} actions per step; the "
            f"library needs {sum(lib.input_dims)} and {lib.d_a}: use a library extracted from "
            "this sensor and environment.")
    segs = [lib.recognize({k: sq.sensors[:, sq.sensor_slices[k]] for k in keys},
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
    video: str | os.PathLike | None = None,
    workers: int = 1,
    ray: str | None = None,
) -> tuple[Any, dict[str, float]]:
    """Run a library's gate policy (``PrimitiveLibrary.policy``) on ``episodes`` random starts
    (seeds ``seed, seed + 1, ...``) of ``env_id``. Environment settings default to those the
    library's datasets were recorded with (``metadata["env_kwargs"]``, e.g. the task), updated
    by ``env_kwargs``. ``video`` (``.gif``, ``.mp4`` or a directory of PNGs) records the
    episodes' frames (``render_mode="rgb_array"``, every second step). The episodes are scored
    by the environment's skills module (its ``run_policy``: for the PUMA's contact tasks a
    ``puma_skills.ReplaySummary``). Returns the summary and the share of steps each primitive
    acted. ``workers`` > 1 (local processes) or ``ray`` (an address, or ``"local"``) replays the
    episodes in parallel (:func:`_replay_parallel`), with the same figures."""
    from primordial import ObservationSpaceError

    mod = skills_module(env_id)
    if mod is None or not hasattr(mod, "run_policy"):
        raise SkillsError(f"{env_id}: no episode scoring for replay here ("
                          + ("no skills module declares it" if mod is None else
                             f"{mod.__name__} has no run_policy; use replay_report") + ").")
    if int(episodes) < 1:
        raise SkillsError(f"episodes={episodes}: replay at least 1 episode.")
    lib = _library(library)
    names = list(lib.metadata.get(PRIMITIVE_LABELS) or [f"primitive {k}" for k in
                                                        range(len(lib))])
    kwargs = dict(lib.metadata.get("env_kwargs") or {}) \
        if lib.metadata.get("env_id") == env_id else {}
    kwargs.update(env_kwargs or {})
    if int(workers) > 1 or ray is not None:
        if video is not None or render_mode is not None:
            raise SkillsError("a video or a rendered replay runs on one worker: drop "
                              "--workers/--ray, or the --video/--render.")
        return _replay_parallel(env_id, lib, int(episodes), int(seed), kwargs, workers, ray)
    writer = None
    if video is not None:
        if render_mode == "human":
            raise SkillsError("a video needs render_mode='rgb_array' (--render rgb_array), not "
                              "'human'.")
        from sfm_envs.recording.video import VideoWriter

        render_mode = "rgb_array"
        writer = VideoWriter(video, fps=25.0, stride=2)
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
            if writer is not None:
                if writer.wants():
                    writer.add(e.render())
                else:
                    writer.add(None)
            elif render_mode == "rgb_array":
                e.render()

        out = mod.run_policy(env, policy, range(int(seed), int(seed) + int(episodes)),
                             name="primitives", env_id=env_id, env_kwargs=kwargs, on_step=on_step)
    finally:
        env.close()
        if writer is not None:
            writer.close()
    return out, {n: float(u / max(used.sum(), 1)) for n, u in zip(names, used, strict=True)}


def _replay_seed(env_id: str, library: Any, env_kwargs: dict[str, Any], seed: int
                 ) -> tuple[Any, dict[str, float]]:
    """One episode of :func:`replay` (a worker's task)."""
    import sfm_envs  # noqa: F401 - registers the environments in a fresh worker

    return replay(env_id, library, episodes=1, seed=seed, env_kwargs=env_kwargs)


def _replay_parallel(env_id: str, lib: Any, episodes: int, seed: int, kwargs: dict[str, Any],
                     workers: int, ray: str | None) -> tuple[Any, dict[str, float]]:
    """:func:`replay`'s episodes as tasks of :func:`sfm_envs.parallel.run_tasks`, one per seed;
    the summaries joined in seed order (their ``episodes``), the primitives' shares pooled over
    the steps (each episode's share times its steps, then over all steps)."""
    from dataclasses import replace
    from functools import partial

    from sfm_envs.parallel import run_tasks

    parts = run_tasks(partial(_replay_seed, env_id, lib, kwargs),
                      list(range(seed, seed + episodes)), workers=workers, ray=ray)
    steps = [sum(e.steps for e in summary.episodes) for summary, _ in parts]
    names = list(parts[0][1])
    counts = {n: sum(round(used[n] * k) for (_, used), k in zip(parts, steps, strict=True))
              for n in names}
    total = max(sum(counts.values()), 1)
    summary = replace(parts[0][0], episodes=[e for p, _ in parts for e in p.episodes])
    return summary, {n: float(counts[n] / total) for n in names}


def replay_report(
    env_id: str,
    library: Any,
    episodes: int = 10,
    seed: int = 1000,
    env_kwargs: dict[str, Any] | None = None,
    render_mode: str | None = None,
    video: str | os.PathLike | None = None,
    workers: int = 1,
    ray: str | None = None,
) -> str:
    """``sfm-skills replay``: the library replayed on ``env_id`` and scored by the environment's
    skills module (``replay_report`` of ``sfm_toolkit/<name>_skills.py``), as text; ``workers``
    or ``ray`` for the modules whose ``replay_report`` takes them (the PUMA's)."""
    import sfm_envs  # noqa: F401 - registers the environments

    mod = skills_module(env_id)
    if mod is None:
        try:
            gym.spec(env_id)
        except gym.error.Error as exc:
            raise SkillsError(f"cannot make {env_id!r}: {exc} (ids: import sfm_envs; "
                              "sfm_envs.ENV_IDS).") from exc
        raise SkillsError(f"{env_id}: no skills module scores it (modules for "
                          f"{sorted(skills_modules())}); replay with run_policy(env, policy, "
                          "seeds) of your own scoring.")
    engine: dict[str, Any] = {}
    if int(workers) > 1 or ray is not None:
        import inspect

        if "workers" not in inspect.signature(mod.replay_report).parameters:
            raise SkillsError(f"{env_id}: {mod.__name__}.replay_report replays on one worker "
                              "only; drop --workers/--ray.")
        engine = {"workers": workers, "ray": ray}
    return mod.replay_report(library, episodes=episodes, seed=seed, env_kwargs=env_kwargs,
                             render_mode=render_mode, video=video, **engine)


# -- transformations -------------------------------------------------------------------------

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
