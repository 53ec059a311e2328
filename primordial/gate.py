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
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.special import logsumexp

__all__ = ["ObservationGate", "label_process"]

#: Variance added to each scaled feature's covariance (scaled spread = 1).
GATE_RIDGE = 1e-3


class ObservationGate:
    """Per-primitive Gaussians of the scaled features and a sticky HMM forward filter.

    Attributes: ``means (K, d_g)``, ``covs (K, d_g, d_g)`` (scaled units), ``log_prior (K,)``,
    ``stay`` (ρ), ``scale (d_g,)`` (the feature divisors ``σ_φ[J]``), ``features`` ``J (d_g,)``
    int or ``None`` (the columns of ``φ (d_f,)`` the gate reads; ``None``: all, ``d_g = d_f``,
    as in files without the field), ``transitions (K, K)``
    (``A``, rows sum to 1) and ``initial (K,)`` (``π⁰``) of the training label process; both
    default (older files) to the sticky chain ``ρ`` started from the prior.
    """

    def __init__(self, means: np.ndarray, covs: np.ndarray, log_prior: np.ndarray,
                 stay: float, scale: np.ndarray, transitions: np.ndarray | None = None,
                 initial: np.ndarray | None = None, features: Sequence[int] | None = None
                 ) -> None:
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
        off = (1.0 - self.stay) / (k - 1) if k > 1 else 0.0
        self._logP = np.log(np.where(np.eye(k, dtype=bool), self.stay if k > 1 else 1.0,
                                     max(off, 1e-300)))
        self.transitions = (np.exp(self._logP) if transitions is None
                            else np.asarray(transitions, dtype=np.float64))
        self.initial = (np.exp(self.log_prior) if initial is None
                        else np.asarray(initial, dtype=np.float64).reshape(-1))
        if self.transitions.shape != (k, k) or self.initial.shape != (k,):
            raise ValueError(f"transitions {self.transitions.shape} / initial "
                             f"{self.initial.shape}: expected ({k}, {k}) / ({k},).")
        if (np.any(self.transitions <= 0) or np.any(self.initial <= 0)
                or not np.allclose(self.transitions.sum(1), 1.0)
                or not np.isclose(self.initial.sum(), 1.0)):
            raise ValueError("transitions rows and initial must be positive probabilities "
                             "summing to 1; refit the gate (ObservationGate.fit).")

    @property
    def n_primitives(self) -> int:
        return self.means.shape[0]

    @classmethod
    def fit(cls, features: Sequence[np.ndarray], labels: Sequence[np.ndarray], n_primitives: int,
            scale: np.ndarray, columns: Sequence[int] | None = None) -> ObservationGate:
        """Fit on raw features ``[Φ_i (T_i, d_f)]`` with training labels ``[z_i (T_i,)]`` and
        divisors ``scale (d_f,)``; ``columns``: the feature columns ``J`` the gate reads
        (``None``: all)."""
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
        for k in range(n_primitives):
            Uk = U[z == k]
            counts[k] = Uk.shape[0]
            if Uk.shape[0] == 0:
                means[k], covs[k] = U.mean(0), np.cov(U.T).reshape(d, d)
            else:
                means[k] = Uk.mean(0)
                D = Uk - means[k]
                covs[k] = D.T @ D / max(Uk.shape[0], 1)
            covs[k] += GATE_RIDGE * np.eye(d)
        n_switch = sum(int(np.sum(zi[1:] != zi[:-1])) for zi in labels)
        stay = float(np.clip(1.0 - (n_switch + 1) / z.size, 0.5, 0.999))
        prior = (counts + 1.0) / (counts.sum() + n_primitives)
        trans, init = label_process(labels, n_primitives)
        return cls(means, covs, np.log(prior), stay, scale, trans, init, cols)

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

    def initial_state(self) -> np.ndarray:
        """``log α_(-1) (K,)``: the prior, before any observation."""
        return self.log_prior.copy()

    def step(self, log_alpha: np.ndarray | None, F: np.ndarray) -> np.ndarray:
        """One filter step for a batch: ``log α (B, K)`` from the previous ``(B, K)`` (``None``
        = episode start: the prior) and features ``F (B, d_f)``."""
        ll = self.log_likelihood(F)
        if log_alpha is None:
            pred = np.broadcast_to(self.log_prior, ll.shape)
        else:
            pred = logsumexp(log_alpha[:, :, None] + self._logP[None], axis=1)
        a = pred + ll
        return a - logsumexp(a, axis=1, keepdims=True)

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
        """Most probable primitive ``(T,)`` at each step, causally."""
        return np.argmax(self.filter(F), axis=1)

    def to_dict(self) -> dict[str, Any]:
        return {"means": self.means.tolist(), "covs": self.covs.tolist(),
                "log_prior": self.log_prior.tolist(), "stay": self.stay,
                "scale": self.scale.tolist(), "transitions": self.transitions.tolist(),
                "initial": self.initial.tolist(),
                "features": None if self.features is None else self.features.tolist()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ObservationGate:
        return cls(d["means"], d["covs"], d["log_prior"], d["stay"], d["scale"],
                   d.get("transitions"), d.get("initial"), d.get("features"))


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
