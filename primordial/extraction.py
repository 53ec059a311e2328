"""``SkillExtractor``: sensorimotor primitives from unlabelled, switching demonstrations.

Pipeline (symbols as in :mod:`primordial.data` and :mod:`primordial.segmentation`):

1. Validate and flatten the demonstrations ``[S_i (T_i, d_s)]``, ``[A_i (T_i, d_a)]``; scale each
   channel by its robust spread ``σ`` (:func:`primordial.data.robust_scale`; constant channels get
   ``σ = 1`` and are reported); delay-embed ``φ_t = [s_(t-l)]``. With ``hinges``/``traces`` a
   :class:`primordial.features.FeatureMap` gives ``φ_t = [x_(t-l); y_t]`` instead (hinge-expanded
   step features ``x``, delayed, then traces ``y``), each step-feature and trace column scaled by
   its own ``σ``; gate-only traces (of keys outside ``obs_keys``) are left out of steps 2-3.
2. Segment the scaled ``[φ, a, 1]`` steps without labels (:func:`primordial.segmentation.segment`):
   local window fits, greedy cover by cross-window scores, Viterbi with a switch penalty and TLS
   refits until the labels stop changing, BIC merges. The number of primitives and each one's rank
   come from the data; the evidence is in ``diagnostics_``.
3. Refit each primitive on its steps by TLS through :func:`calibration.factorization.factorize`
   (:func:`primordial.primitive.fit_primitive`), in input units; or, with ``fit="ls"``, by ridge
   least squares (:mod:`primordial.least_squares`). The segmentation's local fits stay TLS.
4. Novelty thresholds ``τ_k`` from the window-averaged training scores, the novelty penalty
   calibrated on them, and the observation-only gate (:class:`primordial.gate.ObservationGate`)
   on the training labels.

Supervised: ``fit(observations, actions, labels)`` with the operator's label of every step
(``[z_i (T_i,)]``, int or str; ``-1`` / ``""`` = unlabelled, left out) replaces step 2 by the
labels: one primitive per label value, fitted on every step carrying it (no outlier trimming),
named after it (``Primitive.name``); steps 3-4 are the same.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.stats import chi2

from primordial.data import (
    as_demonstrations,
    delay_embed,
    normalize_lags,
    observation_dims,
    robust_scale,
)
from primordial.envelope import ActionEnvelope, check_quantile
from primordial.exceptions import NotFittedError, PrimordialError
from primordial.features import TRACE_PREFIX, FeatureMap
from primordial.gate import ObservationGate
from primordial.least_squares import RIDGE, ridge_units
from primordial.library import PrimitiveLibrary
from primordial.modes import split_modes
from primordial.primitive import check_fit, fit_primitive, resolve_rank
from primordial.reaction import MIN_STEPS as REACTION_MIN_STEPS
from primordial.reaction import check_reaction_delay, estimate_reaction_delay, shift_pairs
from primordial.recognition import (
    NOVELTY_QUANTILE,
    calibrate_novelty_penalty,
    novelty_thresholds,
)
from primordial.segmentation import OUTLIER_ALPHA, default_window, segment

__all__ = ["SkillExtractor", "NOVELTY_FOLDS"]

#: Episode folds for the novelty thresholds of a supervised fit (``SkillExtractor.novelty_folds``).
NOVELTY_FOLDS = 4


class SkillExtractor:
    """Extract a :class:`PrimitiveLibrary` from demonstrations (scikit-learn style).

    Parameters
    ----------
    obs_keys: keys of dict observations to use, in this order (default: all, sorted).
    lags: ``int k`` -> delays ``0..k``; or the list of delays (default 0: ``φ_t = s_t``).
    window: local-fit window ``w`` in steps (default ``max(3 (d_f + 1), 20)``).
    switch_penalty: ``λ`` of the DP, in ``-2 log`` likelihood units, or ``"bic"`` (``log N``).
    novelty_quantile: quantile of window-averaged training scores that sets ``τ_k``.
    max_iter: DP/refit iterations per number of primitives.
    novelty_folds: supervised fits only: the novelty thresholds come from each sequence's scores
        under primitives fitted without its fold (sequence ``i`` in fold ``i mod n``; in-sample
        residuals understate a new demonstration's where the fit extrapolates, e.g. a guarded
        move's few contact steps, and held-out contact was flagged novel). ``None``:
        ``NOVELTY_FOLDS`` (4); ``0``: in-sample scores. In-sample also with fewer sequences than
        folds or when a fold's complement lacks a label. Unsupervised fits score in-sample.
    rank: TLS rank of each primitive's final fit (:func:`primordial.primitive.fit_primitive`):
        ``None`` (default: the singular-value gap), an int or ``"full"`` (every feature
        direction). The segmentation's local fits still choose their own ranks.
    gate_keys: observation keys (a subset of ``obs_keys``) whose features, at every delay, the
        observation gate reads (``ObservationGate.features``, saved in the library file), and
        ``"trace:KEY"`` entries for all of ``KEY``'s traces, ``"min:KEY"`` for ``KEY``'s group
        minima (``minima``) at every delay; ``None`` (default): all features
        (gate-only traces included). E.g. the bump and stall flags only, so which primitive
        acts follows the contact history and not the ranges.
    hinges: ``{key: knots}`` (knots ascending, ``> 0``, in the key's units; keys of
        ``obs_keys``): the key's ``d`` values are replaced by ``len(knots) d`` hinge features
        ``max(0, k_j - v) / k_j`` (:mod:`primordial.features`). ``None``: raw values.
    traces: ``{key: taus}`` (time constants in steps, ``> 0``): exponential traces of the key's
        raw values appended to ``φ`` (not delayed). A key outside ``obs_keys`` (e.g.
        ``wheel_speed``) gives gate-only traces: zero gain in every ``K``.
    minima: ``{key: [[i, ...], ...]}`` (groups of component indices of a key of ``obs_keys``):
        each group's minimum joins the key's values before they are hinged (or kept raw), e.g.
        the nearest range over a ring's front rays, which a demonstrator slows down for and a
        linear map of the single rays cannot form. ``None``: none.
    fit: ``"tls"`` (default) or ``"ls"``: the final fit of each primitive
        (:func:`primordial.primitive.fit_primitive`); ``"ls"`` is ridge least squares, errors in
        the actions only, for exact features (simulated range sensors); ``rank`` does not apply.
        Kept as ``fit_method`` (``fit`` is the method).
    ridge: ``λ`` of ``fit="ls"``: penalty ``λ n ‖B‖²`` on the gains ``B`` of the features
        divided by their ranges over the demonstrations (:mod:`primordial.least_squares`: why
        the range and not the robust spread), intercept not penalised; ``0``: plain least
        squares. The novelty thresholds, recognition and the gate use the robust spread as
        with TLS.
    action_envelope: ``None`` (default) or a quantile ``q`` in ``[0, 0.5)``: each primitive acts
        within the ``q .. 1 - q`` quantiles of its demonstrated actions along their principal
        axes (:class:`primordial.envelope.ActionEnvelope`), so where its linear map
        extrapolates it does not command what the operator never did (a range-driven cruise
        that would stop dead in a corner keeps the operator's slowest creep).
    gate_durations: ``None`` (default) or a factor ``f >= 1``: the gate hands a primitive over
        to its demonstrated successor once it has run ``f`` times its longest demonstrated run,
        and does not return to it before the successor's shortest run
        (:mod:`primordial.gate`: duration limits), e.g. a skill backing into a wall behind it
        with the bumper still pressed turns, as its demonstrator did, instead of pushing on.
        With labels, the shortest runs are taken in the fully labelled sequences when others
        are only partly labelled (corrections: a takeover's runs do not lower them).
    split_modes: ``None`` (default) or a separation ``s > 0``: with labels, a label whose runs
        act in ways more than ``s`` within-run standard deviations apart becomes one primitive
        per way, named ``NAME/1``, ``NAME/2``, ... (:mod:`primordial.modes`), e.g. the turns of
        an escape to the left and to the right, a choice made at the turn's start that no
        memoryless map holds but the gate's state does. ``labels_`` then numbers the ways.
    reaction_delay: ``None`` (default), a delay ``d >= 0`` in steps or ``"auto"``: with labels,
        each ``φ_t`` is paired with the action ``a_(t+d)`` and label ``z_(t+d)`` the
        demonstrator took in response to it (:mod:`primordial.reaction`), so the skill acts on
        what it sees without its demonstrator's reaction time; ``"auto"`` estimates ``d`` per
        group of sequences (``fit(delay_groups=)``: one operator each, e.g. a dataset) by
        held-out least squares. ``reaction_delays_`` gives the delay of each sequence.

    Fitted attributes
    -----------------
    library_: :class:`PrimitiveLibrary`.
    labels_: list of ``(T_i,)`` int arrays, the primitive of each training step (with a
        reaction delay ``d_i``, of the action paired with step ``t``; ``-1`` on the last ``d_i``).
    reaction_delays_: ``(n_sequences,)`` int, each sequence's reaction delay (zeros without).
    diagnostics_: dict: ``channel_scale``, ``constant_channels``, ``segmentation`` (window,
        greedy clusters, DP iterations, merges, ``bic_path`` = BIC per number of primitives along
        the greedy merge path: the evidence for ``n_primitives``), ``primitives`` (per primitive:
        rank, singular values, gap, residual rms, n_samples), ``fit_seconds``.
    """

    def __init__(
        self,
        *,
        obs_keys: Sequence[str] | None = None,
        lags: int | Sequence[int] = 0,
        window: int | None = None,
        switch_penalty: float | str = "bic",
        novelty_quantile: float = NOVELTY_QUANTILE,
        max_iter: int = 20,
        novelty_folds: int | None = None,
        rank: int | str | None = None,
        gate_keys: Sequence[str] | None = None,
        hinges: Mapping[str, Sequence[float]] | None = None,
        traces: Mapping[str, Sequence[float]] | None = None,
        minima: Mapping[str, Sequence[Sequence[int]]] | None = None,
        fit: str = "tls",
        ridge: float = RIDGE,
        action_envelope: float | None = None,
        gate_durations: float | None = None,
        split_modes: float | None = None,
        reaction_delay: int | str | None = None,
    ) -> None:
        self.obs_keys = obs_keys
        self.lags = lags
        self.window = window
        self.switch_penalty = switch_penalty
        self.novelty_quantile = novelty_quantile
        self.max_iter = max_iter
        self.novelty_folds = novelty_folds
        self.rank = rank
        self.gate_keys = gate_keys
        self.hinges = hinges
        self.traces = traces
        self.minima = minima
        self.fit_method = fit
        self.ridge = ridge
        self.action_envelope = action_envelope
        self.gate_durations = gate_durations
        self.split_modes = split_modes
        self.reaction_delay = reaction_delay

    def fit(self, observations: Any, actions: Any = None,
            labels: Sequence[Any] | None = None,
            delay_groups: Sequence[Any] | None = None) -> SkillExtractor:
        """Fit on lists of ``(T_i, d_s)`` / ``(T_i, d_a)`` arrays (or dicts of arrays), or on
        recorded episodes (objects with ``.actions`` and ``.sensors``/``.observations``).

        ``labels``: ``None`` (unsupervised: the primitives and their switches from the data), or
        one ``(T_i,)`` array per sequence, ints or strings (e.g. the recorded
        ``infos["label"]``): one primitive per label value, ints in ascending order, strings in
        first-seen order, ``p.name`` = ``str(value)``; steps labelled ``-1`` or ``""`` are left
        out of the fits, thresholds and gate (``labels_`` is ``-1`` there).

        ``delay_groups``: one hashable per sequence; ``reaction_delay="auto"`` estimates one
        delay per group (default: one for all sequences).
        """
        t0 = time.perf_counter()
        lags = normalize_lags(self.lags)
        fit_kind, ridge = check_fit(self.fit_method, self.ridge)
        envelope_q = check_quantile(self.action_envelope)
        if fit_kind == "ls" and self.rank is not None:
            raise PrimordialError(f"rank={self.rank!r} is the TLS rank; it does not apply to "
                                  "fit='ls': leave rank=None.")
        spec = FeatureMap(self.hinges, self.traces, self.minima)
        S_list, A_list, keys, dims, fmap = _demonstrations(observations, actions, self.obs_keys,
                                                           spec)
        d_s = S_list[0].shape[1] if fmap is None else sum(dims)
        d_a = A_list[0].shape[1]
        n_total = sum(S.shape[0] for S in S_list)
        given = None if labels is None else _check_labels(labels, S_list)
        ways = None  # the label each primitive is a way of (split_modes)
        if given is None and self.split_modes is not None:
            raise PrimordialError("split_modes splits labels: give labels, or split_modes=None.")
        delay_react = check_reaction_delay(self.reaction_delay)
        if given is None and delay_react is not None:
            raise PrimordialError("reaction_delay pairs observations with later labelled "
                                  "actions: give labels, or reaction_delay=None.")
        s_scale, s_const = robust_scale(np.concatenate(S_list)[:, :d_s])
        a_scale, a_const = robust_scale(np.concatenate(A_list))
        if fmap is None:
            f_scale = np.tile(s_scale, len(lags))
            F_list = [delay_embed(S, lags) for S in S_list]
            cols = None
        else:  # S_list holds every key the map reads (d_in columns)
            F_list, f_scale, cols = _mapped_features(fmap, S_list, lags)
        # d_f: columns of φ; d_p: those the primitives (and the segmentation) use
        d_f = F_list[0].shape[1]
        d_p = d_f if cols is None else len(cols)
        if given is None and n_total < 3 * (d_p + d_a):
            raise PrimordialError(
                f"{n_total} steps are too few for {d_p} features and {d_a} actions; record at "
                f"least {3 * (d_p + d_a)} (better: tens of steps per parameter)."
            )
        if np.all(a_const):
            raise PrimordialError("every action channel is constant: nothing to learn.")
        window = default_window(d_p) if self.window is None else int(self.window)
        if window <= d_p + 1:
            raise PrimordialError(f"window={window} must exceed d_f + 1 = {d_p + 1}.")
        if self.switch_penalty == "bic":
            penalty = float(np.log(n_total))
        else:
            penalty = float(self.switch_penalty)
            if not np.isfinite(penalty) or penalty < 0:
                raise PrimordialError(f"switch_penalty={self.switch_penalty!r}: use >= 0 or 'bic'.")
        if given is None:
            scale = np.concatenate([f_scale if cols is None else f_scale[cols], a_scale])
            Xts = [np.concatenate([np.concatenate([F if cols is None else F[:, cols], A], 1)
                                   / scale, np.ones((F.shape[0], 1))], 1)
                   for F, A in zip(F_list, A_list, strict=True)]
            z_list, _, inliers, seg_diag = segment(Xts, d_p, window, penalty, self.max_iter)
            names: list[str | None] = [None] * (max(int(z.max()) for z in z_list) + 1)
        else:
            z_list, names = given
            seg_diag = {"supervised": True, "labels": names,
                        "unlabelled_steps": int(sum(int((z < 0).sum()) for z in z_list))}
            if self.split_modes is not None:
                z_list, names, parents = split_modes(z_list, A_list, names, self.split_modes)
                seg_diag["ways"] = {"names": names, "of_label": parents}
                ways = parents
            inliers = [z >= 0 for z in z_list]
        shifts, delay_diag = np.zeros(len(F_list), dtype=int), None
        if delay_react is not None:
            shifts, delay_diag = _reaction_shifts(
                delay_react, delay_groups, F_list, A_list, z_list, cols,
                ridge_units(np.concatenate(F_list)), ridge)
            shifted = [shift_pairs(F, A, z, int(d)) for F, A, z, d in
                       zip(F_list, A_list, z_list, shifts, strict=True)]
            F_list, A_list, z_list = (list(x) for x in zip(*shifted, strict=True))
            inliers = [z >= 0 for z in z_list]
        k = len(names)
        Fc, Ac = np.concatenate(F_list), np.concatenate(A_list)
        zc = np.where(np.concatenate(inliers), np.concatenate(z_list), -1)
        layout = {"lags": lags, "obs_keys": keys, "obs_dims": dims, "d_s": d_s,
                  "feature_map": fmap}
        rank = resolve_rank(self.rank, d_p)
        fit_kw = {"rank": rank, "fit": fit_kind, "ridge": ridge, "columns": cols}
        # the ridge's units: each feature's range (module docstring of primordial.least_squares)
        fit_scale = f_scale if fit_kind == "tls" else ridge_units(Fc)
        gate_cols = _gate_columns(self.gate_keys, keys, dims, d_s, len(lags), fmap)
        prims = [fit_primitive(Fc[zc == c], Ac[zc == c], fit_scale, a_scale, **fit_kw, **layout)
                 for c in range(k)]
        for c, (p, name) in enumerate(zip(prims, names, strict=True)):
            p.name = name
            if envelope_q is not None:
                p.envelope = ActionEnvelope.fit(Ac[zc == c], envelope_q)
        # Outlier steps (kept out of the fits) are clipped so a switch step does not set τ.
        cap = float(chi2.ppf(1 - OUTLIER_ALPHA, d_a)) / d_a
        folds = (NOVELTY_FOLDS if self.novelty_folds is None else int(self.novelty_folds)) \
            if given is not None else 0
        held = (_held_out_scores(F_list, A_list, z_list, k, folds, fit_scale, a_scale,
                                 dict(layout, **fit_kw))
                if folds >= 2 and len(S_list) >= folds else None)
        seq_own = held if held is not None else [
            _own_scores(prims, F, A, z) for F, A, z in zip(F_list, A_list, z_list, strict=True)]
        pieces = [(F[a:b], np.minimum(cap, o[a:b]), z[a:b])
                  for F, o, z in zip(F_list, seq_own, z_list, strict=True)
                  for a, b in _labelled_runs(z)]
        own = [o for _, o, _ in pieces]
        zp = [z for _, _, z in pieces]
        tau = novelty_thresholds(own, zp, k, window, self.novelty_quantile, d_a)
        nov_pen, nov_evidence = calibrate_novelty_penalty(
            [o / tau[z] for o, z in zip(own, zp, strict=True)], penalty / d_a)
        full = [z for z in z_list if np.all(z >= 0)]  # the demonstrations (gate: why)
        gate = (ObservationGate.fit([F for F, _, _ in pieces], zp, k, f_scale, gate_cols,
                                    duration_factor=self.gate_durations,
                                    duration_labels=full if 0 < len(full) < len(z_list)
                                    else None, groups=ways)
                if k > 1 else None)
        self.library_ = PrimitiveLibrary(
            prims, obs_keys=None if keys is None else list(keys), obs_dims=dims, lags=lags,
            feature_scale=f_scale, action_scale=a_scale, thresholds=tau, switch_penalty=penalty,
            window=window, novelty_penalty=nov_pen, gate_model=gate, feature_map=fmap,
            metadata={"n_steps": n_total, "n_sequences": len(S_list),
                      "supervised": given is not None, "rank": self.rank,
                      "gate_keys": None if self.gate_keys is None else list(self.gate_keys),
                      "fit": fit_kind, "ridge": ridge, "action_envelope": envelope_q,
                      "gate_durations": self.gate_durations,
                      "split_modes": self.split_modes,
                      **({} if delay_diag is None else
                         {"reaction_delay": self.reaction_delay,
                          "reaction_delays": delay_diag["delays"],
                          "reaction_delay_unresolved": delay_diag["too_few_steps"]})},
        )
        self.labels_ = [np.r_[z, np.full(int(d), -1)] for z, d in
                        zip(z_list, shifts, strict=True)]
        self.reaction_delays_ = shifts
        self.diagnostics_ = {
            "n_primitives": k,
            "channel_scale": {"observations": s_scale, "actions": a_scale,
                              "features": f_scale},
            "feature_map": None if fmap is None else fmap.describe(lags),
            "fit": fit_kind,
            "constant_channels": {"observations": np.flatnonzero(s_const).tolist(),
                                  "actions": np.flatnonzero(a_const).tolist()},
            "segmentation": seg_diag,
            "reaction_delay": delay_diag,
            "novelty_penalty": {"value": nov_pen, "evidence": nov_evidence},
            "novelty_scores": "held-out folds" if held is not None else "in-sample",
            "primitives": [{"rank": p.rank_, "singular_values": p.singular_values_,
                            "gap": p.gap_, "residual_rms": p.residual_rms_,
                            "n_samples": p.n_samples_, "noise_std": p.noise_std_,
                            "novelty_threshold": float(t), "name": p.name}
                           for p, t in zip(prims, tau, strict=True)],
            "fit_seconds": time.perf_counter() - t0,
        }
        return self

    def _check(self) -> None:
        if not hasattr(self, "library_"):
            raise NotFittedError("This SkillExtractor is not fitted yet; call fit(...) first.")

    def predict(self, observations: Any, actions: Any) -> Any:
        """Labels of new demonstrations (``library_.recognize(...).labels``)."""
        self._check()
        seg = self.library_.recognize(observations, actions)
        return [s.labels for s in seg] if isinstance(seg, list) else seg.labels


def _reaction_shifts(delay: int | str, groups: Sequence[Any] | None,
                     F_list: Sequence[np.ndarray], A_list: Sequence[np.ndarray],
                     z_list: Sequence[np.ndarray], cols: list[int] | None,
                     ridge_scale: np.ndarray, ridge: float
                     ) -> tuple[np.ndarray, dict[str, Any]]:
    """Each sequence's reaction delay ``(n,)`` (``delay``, or estimated per group; a group
    with fewer than ``REACTION_MIN_STEPS`` labelled steps takes the estimate over every
    sequence; with fewer than that in all, 0) and the evidence ``{"delays": {group: d},
    "held_out_rms": {group or "all": {d: rms}}, "pooled": [groups given the estimate over every
    sequence], "too_few_steps": [groups left at 0]}``."""
    n = len(F_list)
    g = [0] * n if groups is None else list(groups)
    if len(g) != n:
        raise PrimordialError(f"delay_groups has {len(g)} entries for {n} sequences: give one "
                              "per sequence (e.g. its dataset id).")
    order = list(dict.fromkeys(g))
    labelled = [int(np.sum(z >= 0)) for z in z_list]
    delays: dict[str, int] = {}
    tables: dict[str, dict[int, float]] = {}
    pooled: list[str] = []
    unresolved: list[str] = []
    for grp in order:
        idx = [i for i in range(n) if g[i] == grp]
        if delay != "auto":
            d = int(delay)
        elif sum(labelled[i] for i in idx) >= REACTION_MIN_STEPS:
            d, tables[str(grp)] = estimate_reaction_delay(
                [F_list[i] for i in idx], [A_list[i] for i in idx], [z_list[i] for i in idx],
                ridge_scale, ridge, cols)
        elif sum(labelled) >= REACTION_MIN_STEPS:
            # a short session (a few takeovers): the delay of all the sequences together
            if "all" not in tables:
                _, tables["all"] = estimate_reaction_delay(F_list, A_list, z_list,
                                                           ridge_scale, ridge, cols)
            d = min(tables["all"], key=tables["all"].__getitem__)
            pooled.append(str(grp))
        else:  # too short a demonstration to tell: the pairs as recorded
            d = 0
            unresolved.append(str(grp))
        short = [i for i in idx if len(z_list[i]) <= d]
        if short:
            raise PrimordialError(f"sequence(s) {short} have {len(z_list[short[0]])} steps, not "
                                  f"more than the reaction delay {d}: drop them or lower it.")
        delays[str(grp)] = d
    shifts = np.array([delays[str(grp)] for grp in g], dtype=int)
    return shifts, {"delays": delays, "held_out_rms": tables, "pooled": pooled,
                    "too_few_steps": unresolved}


def _own_scores(prims: Sequence[Any], F: np.ndarray, A: np.ndarray, z: np.ndarray
                ) -> np.ndarray:
    """``s_(t, z_t) (T,)``: each step's normalised score under its own primitive (``z < 0``:
    under primitive 0, never used)."""
    S = np.stack([p.mahalanobis(F, A) / A.shape[1] for p in prims], 1)
    return S[np.arange(len(z)), np.maximum(z, 0)]


def _held_out_scores(F_list: Sequence[np.ndarray], A_list: Sequence[np.ndarray],
                     z_list: Sequence[np.ndarray], k: int, folds: int, f_scale: np.ndarray,
                     a_scale: np.ndarray, layout: dict[str, Any]) -> list[np.ndarray] | None:
    """Own scores ``[(T_i,)]`` of each sequence under primitives fitted on the other folds
    (same channel scales); ``None`` when a fold's complement has fewer than 3 steps of a label."""
    out: list[np.ndarray] = [np.empty(0)] * len(F_list)
    for f in range(folds):
        rest = [i for i in range(len(F_list)) if i % folds != f]
        Fr = np.concatenate([F_list[i] for i in rest])
        Ar = np.concatenate([A_list[i] for i in rest])
        zr = np.concatenate([z_list[i] for i in rest])
        if np.any(np.bincount(zr[zr >= 0], minlength=k) < 3):
            return None
        try:
            prims = [fit_primitive(Fr[zr == c], Ar[zr == c], f_scale, a_scale, **layout)
                     for c in range(k)]
        except (PrimordialError, np.linalg.LinAlgError):
            return None
        for i in range(f, len(F_list), folds):
            out[i] = _own_scores(prims, F_list[i], A_list[i], z_list[i])
    return out


def _demonstrations(observations: Any, actions: Any, obs_keys: Sequence[str] | None,
                    spec: FeatureMap) -> tuple[list[np.ndarray], list[np.ndarray],
                                               tuple[str, ...] | None, tuple[int, ...] | None,
                                               FeatureMap | None]:
    """``([S_i (T_i, d_s)], [A_i], obs_keys, obs_dims, map)``; with hinges/traces each ``S_i``
    holds every key the bound map reads (``(T_i, d_in)``, obs keys first) and ``d_s``
    columns are ``S_i[:, :d_s]``; ``map`` is ``None`` without hinges and traces."""
    if spec.is_identity:
        return (*as_demonstrations(observations, actions, obs_keys), None)
    avail = observation_dims(observations, actions)
    if avail is None:
        as_demonstrations(observations, actions, obs_keys)  # malformed input: its own error
        raise PrimordialError("hinges and traces name observation keys: they need dict "
                              "observations (a Gymnasium Dict space, recorded episodes), not "
                              "flat arrays.")
    keys = tuple(sorted(avail)) if obs_keys is None else tuple(obs_keys)
    fmap = spec.bind(keys, avail)
    S_in, A_list, _, in_dims = as_demonstrations(observations, actions, fmap.input_keys)
    if in_dims != fmap.input_dims:
        fmap = spec.bind(keys, dict(zip(fmap.input_keys, in_dims, strict=True)))
    return S_in, A_list, fmap.obs_keys, fmap.input_dims[:len(keys)], fmap


def _mapped_features(fmap: FeatureMap, S_in: Sequence[np.ndarray], lags: Sequence[int]
                     ) -> tuple[list[np.ndarray], np.ndarray, list[int] | None]:
    """``([Φ_i (T_i, d_f)], σ_φ (d_f,), primitive columns or None = all)``: step features ``X``
    scaled per column (the same ``σ`` at every delay), each trace by its input's ``σ``.

    A trace has unit DC gain, so it is in its input's units and takes its input's spread: its
    own robust spread would be that of its decayed tail when the input is a rare event (a trace
    of a bump 700 steps ago at τ = 40 is 2e-8; measured: MAD 1e-130 on a 5-min Wander
    demonstration), which makes the gate's scaled features 1e130."""
    X = [fmap.step_features(S) for S in S_in]
    Y = [fmap.trace_features(S) for S in S_in]
    x_scale = robust_scale(np.concatenate(X))[0]
    y_scale = (robust_scale(np.concatenate([fmap.trace_inputs(S) for S in S_in]))[0]
               if fmap.d_y else np.zeros(0))
    f_scale = np.concatenate([np.tile(x_scale, len(lags)), y_scale])
    F = [np.concatenate([delay_embed(x, lags), y], axis=1) for x, y in zip(X, Y, strict=True)]
    cols = fmap.primitive_columns(lags)
    return F, f_scale, None if len(cols) == f_scale.size else cols


def _gate_columns(gate_keys: Sequence[str] | None, keys: Sequence[str] | None,
                  dims: Sequence[int] | None, d_s: int, n_lags: int,
                  fmap: FeatureMap | None = None) -> list[int] | None:
    """Columns ``J`` of ``φ`` holding ``gate_keys``: without a feature map ``n_lags`` blocks of
    ``d_s``; with one, :meth:`primordial.features.FeatureMap.gate_columns`."""
    if gate_keys is None:
        return None
    if isinstance(gate_keys, str) or not gate_keys:
        raise PrimordialError(f"gate_keys={gate_keys!r}: give a non-empty list of observation "
                              "keys, or None for all features.")
    if keys is None:
        raise PrimordialError("gate_keys needs dict observations (keys to choose from); the "
                              "demonstrations are flat arrays.")
    if fmap is not None:
        return fmap.gate_columns(gate_keys, range(n_lags))
    traced = [g for g in gate_keys if isinstance(g, str) and g.startswith(TRACE_PREFIX)]
    if traced:
        raise PrimordialError(f"gate_keys {traced}: the extractor has no traces; add "
                              "traces={KEY: [taus]} (e.g. traces={'bump': [10, 40]}) or gate on "
                              "the keys themselves.")
    offsets = dict(zip(keys, np.cumsum([0, *dims[:-1]]).tolist(), strict=True))
    unknown = [g for g in gate_keys if g not in offsets]
    if unknown:
        raise PrimordialError(f"gate_keys {unknown} are not among the observation keys "
                              f"{list(keys)}; choose from those (obs_keys=...).")
    size = dict(zip(keys, dims, strict=True))
    return [lag * d_s + offsets[g] + j for lag in range(n_lags) for g in gate_keys
            for j in range(size[g])]


def _labelled_runs(z: np.ndarray) -> list[tuple[int, int]]:
    """``[(start, stop)]`` of the maximal stretches of labelled (``>= 0``) steps of ``z (T,)``."""
    ok = np.r_[False, z >= 0, False]
    edges = np.flatnonzero(ok[1:] != ok[:-1])
    return [(int(a), int(b)) for a, b in zip(edges[0::2], edges[1::2], strict=True)]


def _check_labels(labels: Sequence[Any], S_list: Sequence[np.ndarray]
                  ) -> tuple[list[np.ndarray], list[str | None]]:
    """``([z_i (T_i,)] ints, -1 = unlabelled; names)`` from the given per-step labels."""
    if isinstance(labels, np.ndarray) and labels.ndim == 1 and len(S_list) == 1:
        labels = [labels]
    if isinstance(labels, (str, bytes)) or len(labels) != len(S_list):
        raise PrimordialError(
            f"labels: give one (T_i,) label array per sequence ({len(S_list)} sequences), "
            "or labels=None for the unsupervised fit."
        )
    arrays = []
    for i, (lab, S) in enumerate(zip(labels, S_list, strict=True)):
        a = np.asarray(lab)
        if a.shape != (S.shape[0],):
            raise PrimordialError(
                f"labels[{i}] has shape {a.shape}; sequence {i} has {S.shape[0]} steps: give "
                "one label per step."
            )
        if a.dtype.kind == "O" and all(isinstance(v, str) for v in a):
            a = a.astype(str)
        if a.dtype.kind not in "iuU":
            raise PrimordialError(
                f"labels[{i}] has dtype {a.dtype}; labels are ints (-1 = unlabelled) or strings "
                "('' = unlabelled)."
            )
        arrays.append(a)
    kinds = {"U" if a.dtype.kind == "U" else "i" for a in arrays if a.size}
    if len(kinds) > 1:
        raise PrimordialError("labels mix ints and strings; use one kind for every sequence.")
    if kinds == {"U"}:
        flat = [str(v) for a in arrays for v in a.tolist() if str(v) != ""]
        values: list[Any] = list(dict.fromkeys(flat))
        missing: Any = ""
    else:
        flat_i = np.concatenate([a.astype(np.int64) for a in arrays])
        if np.any(flat_i < -1):
            raise PrimordialError("int labels are >= 0, or -1 for an unlabelled step.")
        values = sorted(set(flat_i[flat_i >= 0].tolist()))
        missing = -1
    if not values:
        raise PrimordialError("every step is unlabelled; give labels or use labels=None.")
    index = {v: c for c, v in enumerate(values)}
    z_list = [np.array([index.get(v, -1) if v != missing else -1 for v in
                        (a.tolist() if kinds == {"U"} else a.astype(np.int64).tolist())],
                       dtype=int) for a in arrays]
    counts = np.bincount(np.concatenate(z_list)[np.concatenate(z_list) >= 0],
                         minlength=len(values))
    few = [str(v) for v, n in zip(values, counts, strict=True) if n < 3]
    if few:
        raise PrimordialError(
            f"labels {few} mark fewer than 3 steps; a primitive needs at least 3 (better: tens "
            "per parameter): relabel those steps or mark them unlabelled."
        )
    return z_list, [str(v) for v in values]
