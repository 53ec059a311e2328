"""Run-time choice of the primitive from observations alone: a sticky-HMM forward filter.

Symbols: scaled features ``u_t = φ_t[J] / σ_φ[J] (d_g,)`` (``J``: the gate's own feature columns,
``ObservationGate.features``; default all ``d_f``, ``d_g = d_f``); per primitive ``k`` a Gaussian
``N(μ_k, Σ_k)`` fitted on the training steps labelled ``k`` (``Σ_k`` plus ``ε I`` in scaled
units, so quiet or constant channels stay well-posed); prior ``π_k`` = training frequencies;
transitions ``P(z_t = j | z_(t-1) = i) = ρ`` if ``i = j`` else ``(1 - ρ)/(K - 1)``, with the stay
probability ``ρ`` from the training switch rate. The forward filter
``α_t ∝ N(u_t; μ, Σ) ⊙ (Pᵀ α_(t-1))`` is causal: the choice at ``t`` uses ``φ_≤t`` only, the
actions never.

The gate also keeps the label process estimated from the training segmentations, for offline
recognition (:mod:`primordial.recognition`): transition probabilities
``A_ij = (N_ij + 1) / (Σ_j N_ij + K)`` (``N_ij`` the training steps ``z_(t-1) = i, z_t = j``
within sequences) and initial probabilities ``π⁰_k = (N⁰_k + 1) / (n_seq + K)`` (``N⁰_k`` the
sequences that start with ``k``): the posterior means under a uniform Dirichlet prior. A
demonstration that always runs ``guarded move -> accommodate`` gives a nearly left-to-right
``A`` and ``π⁰`` nearly certain of the first primitive.

Duration limits (optional: ``max_duration L``, ``min_duration l`` ``(K,)`` steps, 0 = none)
act on the choice, not on the filter (:meth:`ObservationGate.choose`, what the policy runs).
The choice is the most probable primitive, except that a primitive ``p`` that has run ``L_p``
steps is handed over to ``argmax_(j != p) A_pj P(z_t = j | φ_≤t)`` (the demonstrated
successor the features favour), and that the gate then does not return to ``p`` before the
successor has run its ``l``. ``ObservationGate.fit(duration_factor=f)`` sets ``L_k = ceil(f ·
longest training run of k)`` and ``l_k`` = the shortest training run of ``k`` that neither
starts nor ends a sequence; with ``duration_labels``, the shortest such run in those sequences
(a label with none there keeps its shortest over all). The extraction passes its fully labelled
sequences, the demonstrations, when some are only partly labelled (corrections, where only the
operator's steps count): a takeover's runs are the operator's reaction to the policy's trouble,
not the demonstrated timing, and a minimum over runs can only fall as they are added (on Wander
it fell to 1 step of cruise after two rounds). The demonstrator's timing then bounds what the
features cannot: a skill backing into a wall behind it (the bumper pressed, so its features
keep saying "back up"), or turning in place against one, goes on once it has done so longer
than the demonstrator ever did, instead of pushing for ever. The minimum only closes the way back: a
successor that meets a new contact may still hand over to the third primitive at once (a
minimum on every primitive kept a cruise running into a wall for its 12 s; measured on
Wander). The filtered posteriors (recognition, :meth:`filter`) are the chain's, limits or not.

Out of distribution (with limits; :meth:`ObservationGate.out_of_distribution`): where the
scaled features lie outside every primitive's Gaussian, the smallest Mahalanobis distance
``min_k (u - μ_k)ᵀ Σ_k⁻¹ (u - μ_k)`` above the ``χ²_(d_g)`` quantile ``OOD_QUANTILE``, the
posterior's ranking comes from the Gaussians' far tails, not from anything demonstrated. The
choice then trusts the demonstrated timing instead: at a limit ``p`` is handed over to
``argmax_(j != p) A_pj`` alone, and a successor handed over to keeps running while the features
stay out, at most ``L_p`` steps (as long as the primitive it came from may run). On Wander the
case is a skill that backed into a wall and turned with the bumper still pressed: the features
say "back up" and it backed and turned in a cycle; now cruise takes over and drives off the
wall. Unbounded, the hold kept a cruise pushing against a wall for its whole ``L`` (measured,
docs/wander_skill.md).

Ways of one label (optional: ``groups g (K,)``, the label of each primitive; from
``SkillExtractor(split_modes=)``, :mod:`primordial.modes`): primitives that are ways of one
label (a turn to the left and one to the right). Each way's Gaussian is that of its own steps
with the label's (all its ways' steps) as a prior worth ``r_0`` runs (:data:`WAY_PRIOR_RUNS`):
``μ_k = w μ̂_k + (1 - w) μ_g``, ``Σ_k = w Σ̂_k + (1 - w) Σ_g``, ``w = r_k / (r_k + r_0)``,
``r_k`` the training runs of way ``k`` (the steps of one run are one context, not independent
draws). A way shown in many runs keeps its own: on Wander a corrected turn came in two ways,
one taken mostly after backing off, one mostly pressed against a wall; one shared Gaussian
broad over both lost to cruise after every back-up, and the skill backed and cruised into one
wall for most of an episode. A way from a single run stays near the label's: fitted
apart, a way from one escape started without contact (its traces all 0) had a Gaussian so
narrow that it won wherever nothing touched. In the filter the label stays with ``ρ``, each
way only with itself, and is left for each other label with ``(1 - ρ)/(G - 1)`` spread over its
ways. The choice picks the label (its ways' probabilities summed), then the way: the one
running if it is a way of that label, else the predecessor's most frequent demonstrated
successor among them (``A``; at a start ``π⁰``), held for the label's whole run. The features
need not tell the ways apart (a side chosen when a turn starts is not in them), so it is the
choice state that holds the way. Duration limits and bans act on labels: a hand-over leaves
the label.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.special import logsumexp
from scipy.stats import chi2

from primordial.recognition import runs as label_runs

__all__ = ["ObservationGate", "label_process"]

#: Variance added to each scaled feature's covariance (scaled spread = 1).
GATE_RIDGE = 1e-3
#: ``χ²`` quantile beyond which the features are out of every primitive's distribution.
OOD_QUANTILE = 0.999
#: How many runs of a way its label's Gaussian counts for, as the prior of the way's own.
WAY_PRIOR_RUNS = 1.0


class ObservationGate:
    """Per-primitive Gaussians of the scaled features and a sticky HMM forward filter.

    Attributes: ``means (K, d_g)``, ``covs (K, d_g, d_g)`` (scaled units), ``log_prior (K,)``,
    ``stay`` (ρ), ``scale (d_g,)`` (the feature divisors ``σ_φ[J]``), ``features`` ``J (d_g,)``
    int or ``None`` (the columns of ``φ (d_f,)`` the gate reads; ``None``: all, ``d_g = d_f``,
    as in files without the field), ``transitions (K, K)``
    (``A``, rows sum to 1) and ``initial (K,)`` (``π⁰``) of the training label process; both
    default (older files) to the sticky chain ``ρ`` started from the prior; ``min_duration
    l (K,)``, ``max_duration L (K,)`` int steps (module docstring; 0 or ``None``: no limit).
    """

    def __init__(self, means: np.ndarray, covs: np.ndarray, log_prior: np.ndarray,
                 stay: float, scale: np.ndarray, transitions: np.ndarray | None = None,
                 initial: np.ndarray | None = None, features: Sequence[int] | None = None,
                 min_duration: Sequence[int] | None = None,
                 max_duration: Sequence[int] | None = None,
                 groups: Sequence[int] | None = None) -> None:
        self.means = np.asarray(means, dtype=np.float64)
        self.features = None if features is None else np.asarray(features, dtype=int).reshape(-1)
        if self.features is not None and (self.features.shape != (self.means.shape[1],)
                                          or np.any(self.features < 0)):
            raise ValueError(f"features {self.features.tolist()}: expected "
                             f"{self.means.shape[1]} non-negative column indices of φ, one per "
                             "gate mean; refit the gate (ObservationGate.fit).")
        self.covs = np.asarray(covs, dtype=np.float64)
        self.log_prior = np.asarray(log_prior, dtype=np.float64)
        self.stay = float(stay)
        self.scale = np.asarray(scale, dtype=np.float64)
        k = self.means.shape[0]
        self._chol = np.linalg.cholesky(self.covs)
        d = self.means.shape[1]
        self._lognorm = (-np.sum(np.log(np.diagonal(self._chol, axis1=1, axis2=2)), axis=1)
                         - 0.5 * d * np.log(2 * np.pi))
        self._ood_d2 = float(chi2.ppf(OOD_QUANTILE, d))  # the smallest d² that is "out"
        self.groups = _groups(groups, k)
        self._tied = bool(np.any(self.groups != np.arange(k)))
        self._logP = _sticky_chain(self.stay, self.groups)
        self.transitions = (np.exp(self._logP) if transitions is None
                            else np.asarray(transitions, dtype=np.float64))
        self.initial = (np.exp(self.log_prior) if initial is None
                        else np.asarray(initial, dtype=np.float64).reshape(-1))
        if self.transitions.shape != (k, k) or self.initial.shape != (k,):
            raise ValueError(f"transitions {self.transitions.shape} / initial "
                             f"{self.initial.shape}: expected ({k}, {k}) / ({k},).")
        self.min_duration = _steps(min_duration, k, "min_duration")
        self.max_duration = _steps(max_duration, k, "max_duration")
        if np.any((self.max_duration > 0) & (self.max_duration < self.min_duration)):
            raise ValueError(f"max_duration {self.max_duration.tolist()} below min_duration "
                             f"{self.min_duration.tolist()}; refit the gate.")
        if (np.any(self.transitions <= 0) or np.any(self.initial <= 0)
                or not np.allclose(self.transitions.sum(1), 1.0)
                or not np.isclose(self.initial.sum(), 1.0)):
            raise ValueError("transitions rows and initial must be positive probabilities "
                             "summing to 1; refit the gate (ObservationGate.fit).")
        # log A_pj off the diagonal, -inf on it: a hand-over at L_p must leave p however far
        # the features lie from every Gaussian (a floor such as log 1e-300 = -691 loses to a
        # log-posterior gap of thousands, and p was handed over to itself)
        same = self.groups[:, None] == self.groups[None, :]
        self._successor = (np.where(same, -np.inf, np.log(self.transitions))
                           if self.groups.max() > 0 else np.zeros((k, k)))
        # where a label's way is chosen on entry: log A from the previous primitive, log π⁰
        # at a start (row K)
        self._entry = np.log(np.vstack([self.transitions, self.initial]))

    @property
    def n_primitives(self) -> int:
        return self.means.shape[0]

    @classmethod
    def fit(cls, features: Sequence[np.ndarray], labels: Sequence[np.ndarray], n_primitives: int,
            scale: np.ndarray, columns: Sequence[int] | None = None,
            duration_factor: float | None = None,
            duration_labels: Sequence[np.ndarray] | None = None,
            groups: Sequence[int] | None = None) -> ObservationGate:
        """Fit on raw features ``[Φ_i (T_i, d_f)]`` with training labels ``[z_i (T_i,)]`` and
        divisors ``scale (d_f,)``; ``columns``: the feature columns ``J`` the gate reads
        (``None``: all); ``duration_factor`` ``f``: duration limits ``L_k = ceil(f · longest
        run of k)`` and ``l_k`` its shortest inner run (module docstring; ``None``: none),
        taken in ``duration_labels`` ``[z_j (T_j,)]`` where given (``None``: ``labels``);
        ``groups (K,)``: the label each primitive is a way of (module docstring; ``None``: each
        its own), whose Gaussian is its ways' prior."""
        cols = None if columns is None else np.asarray(columns, dtype=int).reshape(-1)
        scale = np.asarray(scale, dtype=np.float64)
        U = np.concatenate(features) / scale
        if cols is not None:
            d_f = U.shape[1]
            if cols.size == 0 or np.any(cols < 0) or np.any(cols >= d_f):
                raise ValueError(f"columns {cols.tolist()}: give at least one feature index in "
                                 f"0..{d_f - 1}.")
            U, scale = U[:, cols], scale[cols]
        z = np.concatenate(labels)
        d = U.shape[1]
        means = np.zeros((n_primitives, d))
        covs = np.zeros((n_primitives, d, d))
        counts = np.zeros(n_primitives)
        tied = _groups(groups, n_primitives)
        n_ways = np.bincount(tied)[tied]
        runs = np.bincount([k for zi in labels for _, _, k in label_runs(np.asarray(zi))],
                           minlength=n_primitives)  # the runs of each primitive
        for k in range(n_primitives):
            counts[k] = np.sum(z == k)
            means[k], covs[k] = _moments(U[np.isin(z, np.flatnonzero(tied == tied[k]))], U)
            if n_ways[k] > 1 and counts[k] > 0:
                # a way: its own steps' moments, the label's a prior worth WAY_PRIOR_RUNS runs
                mean, cov = _moments(U[z == k], U)
                w = runs[k] / (runs[k] + WAY_PRIOR_RUNS)
                means[k] = w * mean + (1.0 - w) * means[k]
                covs[k] = w * cov + (1.0 - w) * covs[k]
            covs[k] += GATE_RIDGE * np.eye(d)
        n_switch = sum(int(np.sum(zi[1:] != zi[:-1])) for zi in labels)
        stay = float(np.clip(1.0 - (n_switch + 1) / z.size, 0.5, 0.999))
        # a label's prior (counts + 1) / (N + G), shared by its ways in proportion (counts + 1)
        label_counts = np.bincount(tied, weights=counts)[tied]
        prior = ((label_counts + 1.0) / (counts.sum() + tied.max() + 1)
                 * (counts + 1.0) / (label_counts + n_ways))
        trans, init = label_process(labels, n_primitives)
        shortest = longest = None
        if duration_factor is not None:
            f = float(duration_factor)
            if not np.isfinite(f) or f < 1.0:
                raise ValueError(f"duration_factor={duration_factor!r}: a number >= 1 (times the "
                                 "longest demonstrated run), or None for no limit.")
            shortest, most = run_lengths(labels, n_primitives)
            if duration_labels is not None:
                own, _ = run_lengths(duration_labels, n_primitives)
                shortest = np.where(own > 0, own, shortest)
            longest = np.ceil(f * most).astype(int)
        return cls(means, covs, np.log(prior), stay, scale, trans, init, cols, shortest,
                   longest, tied)

    def log_likelihood(self, F: np.ndarray) -> np.ndarray:
        """``log N(u_t; μ_k, Σ_k)`` ``(T, K)`` for raw features ``F (T, d_f)``."""
        U = np.atleast_2d(F)
        if self.features is not None:
            U = U[:, self.features]
        U = U / self.scale
        out = np.empty((U.shape[0], self.n_primitives))
        for k in range(self.n_primitives):
            W = np.linalg.solve(self._chol[k], (U - self.means[k]).T)
            out[:, k] = self._lognorm[k] - 0.5 * (W * W).sum(0)
        return out

    def out_of_distribution(self, F: np.ndarray, log_likelihood: np.ndarray | None = None
                            ) -> np.ndarray:
        """``(T,)`` bool: the scaled features of ``F (T, d_f)`` lie outside every primitive's
        Gaussian (smallest Mahalanobis ``d²`` above the ``χ²_(d_g)`` quantile
        :data:`OOD_QUANTILE`; module docstring). ``log_likelihood``: :meth:`log_likelihood`
        of ``F`` when already computed."""
        ll = self.log_likelihood(F) if log_likelihood is None else log_likelihood
        return (2.0 * (self._lognorm[None, :] - ll)).min(axis=1) > self._ood_d2

    def initial_state(self) -> np.ndarray:
        """``log α_(-1) (K,)``: the prior, before any observation."""
        return self.log_prior.copy()

    def step(self, state: np.ndarray | None, F: np.ndarray,
             start: np.ndarray | None = None, log_likelihood: np.ndarray | None = None
             ) -> np.ndarray:
        """One filter step for a batch: the state after features ``F (B, d_f)`` from the one
        before (``None``: episode start, the prior; ``start (B,)`` bool: restart those rows).
        The state is ``log α (B, K)``; :meth:`posterior` reads it. ``log_likelihood``:
        :meth:`log_likelihood` of ``F`` when already computed."""
        ll = self.log_likelihood(F) if log_likelihood is None else log_likelihood
        if state is not None and start is not None and np.any(start):
            state = state.copy()
            state[np.asarray(start, dtype=bool)] = self.log_prior
        if state is None:
            pred = np.broadcast_to(self.log_prior, ll.shape)
        else:
            pred = logsumexp(state[:, :, None] + self._logP[None], axis=1)
        a = pred + ll
        return a - logsumexp(a, axis=1, keepdims=True)

    def posterior(self, state: np.ndarray) -> np.ndarray:
        """``P(z_t | φ_≤t) (B, K)`` of a :meth:`step` state."""
        return np.exp(state)

    def choose(self, log_post: np.ndarray, state: np.ndarray | None = None,
               outside: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The primitive to run ``z (B,)`` and the choice state ``(B, 3)`` int for the next
        step, from the filter's ``log P(z_t | φ_≤t) (B, K)`` (a :meth:`step` state) and the
        choice state of ``t - 1`` (``None``: an episode start; a row with ``z = -1``: that
        environment starts). A state row is ``(z, steps z has run, the primitive z was handed
        over from at a limit or -1)``. ``outside (B,)`` bool: the features are out of distribution
        (:meth:`out_of_distribution`; ``None``: in). Without duration limits: the most probable
        primitive (module docstring)."""
        prev = (np.full(log_post.shape[0], -1) if state is None
                else np.asarray(state)[:, 0].astype(int))
        z = self._pick(log_post, prev)
        fresh = np.stack([z, np.ones_like(z), np.full_like(z, -1)], axis=1)
        if state is None or not self.max_duration.any():
            return z, fresh
        p, c, banned = (np.asarray(state)[:, i] for i in range(3))
        going = p >= 0
        q = np.where(going, p, 0)
        over = going & (self.max_duration[q] > 0) & (c >= self.max_duration[q])
        # after a hand-over, not back to where it came from within the successor's shortest run
        ban = going & ~over & (banned >= 0) & (c < self.min_duration[q])
        if np.any(ban):
            lp = np.where(self.groups[None, :] == self.groups[banned[ban]][:, None], -np.inf,
                          log_post[ban])
            z[ban] = self._pick(lp, p[ban])
        outside = (np.zeros(z.shape, dtype=bool) if outside is None
                   else np.asarray(outside, dtype=bool))
        came = np.where(banned >= 0, banned, 0)
        hold = going & ~over & (banned >= 0) & outside & (c < self.max_duration[came])
        z[hold] = q[hold]
        if np.any(over):
            lp = np.where(outside[over, None], 0.0, log_post[over])
            z[over] = self._pick(self._successor[q[over]] + lp, p[over])
        same = going & ~over & (z == q)
        out = np.stack([z, np.where(same, c + 1, 1),
                        np.where(over, q, np.where(same, banned, -1))], axis=1)
        return z, out

    def _pick(self, X: np.ndarray, prev: np.ndarray) -> np.ndarray:
        """``(n,)`` the primitive of the most probable label under the scores ``X (n, K)``
        (log-probabilities, ``-inf``: excluded), and of its ways the running one ``prev (n,)``
        (``-1``: none) or else the most frequent successor of ``prev`` (module docstring)."""
        if not self._tied:
            return np.argmax(X, axis=1)
        k = self.n_primitives
        with np.errstate(divide="ignore"):
            label = np.stack([logsumexp(X[:, self.groups == g], axis=1)
                              for g in range(self.groups.max() + 1)], axis=1)
        ok = (self.groups[None, :] == np.argmax(label, axis=1)[:, None]) & (X > -np.inf)
        way = np.where(ok, self._entry[np.where(prev < 0, k, prev)], -np.inf)
        return np.argmax(np.where(ok & (np.arange(k)[None, :] == prev[:, None]), np.inf, way),
                         axis=1)

    def filter(self, F: np.ndarray) -> np.ndarray:
        """Filtered posteriors ``P(z_t | φ_≤t) (T, K)`` of one sequence ``F (T, d_f)``."""
        lik = self.log_likelihood(F)
        lik = np.exp(lik - lik.max(axis=1, keepdims=True))
        P = np.exp(self._logP)
        out = np.empty_like(lik)
        alpha = np.exp(self.log_prior)
        for t in range(lik.shape[0]):
            alpha = lik[t] * (alpha @ P if t else alpha)
            total = alpha.sum()
            alpha = alpha / total if total > 0 else np.exp(self.log_prior)
            out[t] = alpha
        return out

    def predict(self, F: np.ndarray) -> np.ndarray:
        """Most probable primitive ``(T,)`` at each step, causally (with ways: the most probable
        label and its way, held; no duration limits)."""
        post = self.filter(F)
        if not self._tied:
            return np.argmax(post, axis=1)
        z, prev = np.empty(post.shape[0], dtype=int), np.array([-1])
        with np.errstate(divide="ignore"):
            for t, row in enumerate(np.log(post)):
                z[t] = prev[0] = self._pick(row[None], prev)[0]
        return z

    def to_dict(self) -> dict[str, Any]:
        return {"means": self.means.tolist(), "covs": self.covs.tolist(),
                "log_prior": self.log_prior.tolist(), "stay": self.stay,
                "scale": self.scale.tolist(), "transitions": self.transitions.tolist(),
                "initial": self.initial.tolist(),
                "features": None if self.features is None else self.features.tolist(),
                "min_duration": self.min_duration.tolist() if self.min_duration.any() else None,
                "max_duration": self.max_duration.tolist() if self.max_duration.any() else None,
                "groups": self.groups.tolist() if self._tied else None}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ObservationGate:
        return cls(d["means"], d["covs"], d["log_prior"], d["stay"], d["scale"],
                   d.get("transitions"), d.get("initial"), d.get("features"),
                   d.get("min_duration"), d.get("max_duration"), d.get("groups"))


def _moments(Uk: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean ``(d,)`` and covariance ``(d, d)`` (divisor n) of the steps ``Uk (n, d)``; of all
    the steps ``U`` when there are none (a primitive without training steps)."""
    d = U.shape[1]
    if Uk.shape[0] == 0:
        return U.mean(0), np.cov(U.T).reshape(d, d)
    D = Uk - Uk.mean(0)
    return Uk.mean(0), D.T @ D / Uk.shape[0]


def _groups(v: Sequence[int] | None, k: int) -> np.ndarray:
    """``(k,)`` the label of each primitive, ``0..G-1`` each used (``None``: each its own)."""
    g = np.arange(k) if v is None else np.asarray(v)
    if g.shape != (k,) or not np.issubdtype(g.dtype, np.integer) or \
            not np.array_equal(np.unique(g), np.arange(g.max() + 1 if k else 0)):
        raise ValueError(f"groups {np.asarray(v).tolist()}: expected {k} ints numbering the "
                         "labels 0..G-1, each used (the label of each primitive).")
    return g.astype(int)


def _sticky_chain(stay: float, groups: np.ndarray) -> np.ndarray:
    """``log P (K, K)`` of the filter's chain: a primitive stays with ``ρ``; a label is left for
    each other one with ``(1 - ρ)/(G - 1)``, spread evenly over its ways; ways of one label
    never follow each other (each primitive its own label: the plain sticky chain)."""
    k, n_labels = groups.size, int(groups.max()) + 1 if groups.size else 0
    ways = np.bincount(groups, minlength=n_labels)
    if n_labels < 2:
        P = np.where(np.eye(k, dtype=bool), 1.0, 0.0)
    else:
        P = np.where(groups[:, None] == groups[None, :], 0.0,
                     (1.0 - stay) / (n_labels - 1) / ways[groups][None, :])
        np.fill_diagonal(P, stay)
    return np.log(np.maximum(P, 1e-300))


def _steps(v: Sequence[int] | None, k: int, name: str) -> np.ndarray:
    """``(k,)`` whole non-negative numbers of steps (``None``: zeros)."""
    a = np.zeros(k) if v is None else np.asarray(v, dtype=np.float64)
    if a.shape != (k,) or np.any(a < 0) or np.any(a != np.round(a)):
        raise ValueError(f"{name} {np.asarray(v).tolist()}: expected {k} non-negative whole "
                         "numbers of steps (0: no limit).")
    return a.astype(int)


def run_lengths(labels: Sequence[np.ndarray], n_primitives: int
                ) -> tuple[np.ndarray, np.ndarray]:
    """``(K,)`` the shortest run of each label that neither starts nor ends its sequence (a
    cut run says nothing of how short it can be) and ``(K,)`` the longest run, over the
    sequences ``[z_i (T_i,)]`` (0: none)."""
    k = int(n_primitives)
    short = np.full(k, np.iinfo(int).max)
    long_ = np.zeros(k, dtype=int)
    for z in labels:
        z = np.asarray(z, dtype=int)
        if z.size == 0:
            continue
        edges = np.flatnonzero(np.diff(z)) + 1
        starts, ends = np.r_[0, edges], np.r_[edges, z.size]
        for a, b in zip(starts, ends, strict=True):
            long_[z[a]] = max(long_[z[a]], int(b - a))
            if a > 0 and b < z.size:
                short[z[a]] = min(short[z[a]], int(b - a))
    return np.where(short == np.iinfo(int).max, 0, short), long_


def label_process(labels: Sequence[np.ndarray], n_primitives: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``A (K, K)``, ``π⁰ (K,)`` from training label sequences ``[z_i (T_i,)]`` (module
    docstring: transition and first-label counts plus one)."""
    k = int(n_primitives)
    N = np.ones((k, k))
    N0 = np.ones(k)
    for z in labels:
        z = np.asarray(z, dtype=int)
        if z.size == 0:
            continue
        if z.min() < 0 or z.max() >= k:
            raise ValueError(f"labels must be in 0..{k - 1}; got {z.min()}..{z.max()}.")
        N0[z[0]] += 1
        np.add.at(N, (z[:-1], z[1:]), 1)
    return N / N.sum(1, keepdims=True), N0 / N0.sum()
