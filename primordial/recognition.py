"""Which primitive explains each step of a new demonstration; novelty ("none of them").

Symbols: primitives ``k = 1..K`` with residual covariances ``Σ_k``; per step the normalised score
``s_tk = r_tkᵀ Σ_k⁻¹ r_tk / d_a`` (``r_tk = a_t - K_k φ_t - b_k``; about 1, a ``χ²(d_a)/d_a``
variable, where primitive ``k`` acts) is ``Segmentation.scores (T, K)``.

Two penalised dynamic programmes:

1. **Which primitive.** With the training label process (transitions ``A (K, K)``, initial
   ``π⁰ (K,)``, :func:`primordial.gate.label_process`, kept in the library's gate): the most
   probable path of the HMM ``z_t ~ A[z_(t-1)]``, ``a_t | φ_t, z_t ~ N(K_k φ_t + b_k, Σ_k)``,
   i.e. Viterbi (:func:`viterbi_hmm`) over ``log p_tk = -(d_a s_tk + log det Σ_k) / 2`` with
   ``log A`` and ``log π⁰`` -> ``z_t``. The temporal model is what tells two labels apart where
   their controllers act alike (a free-space approach is the same controller under "guarded
   move" and "accommodate"; the demonstrations always start with the first). Without a label
   process (a one-primitive library, or ``temporal=False``): Viterbi over
   ``c_tk = d_a s_tk + log det Σ_k`` (``-2 log`` likelihood) with the training's switch penalty
   ``λ``.
2. **Explained or novel.** Viterbi over two states with costs ``s_(t,z_t) / τ_(z_t)`` (explained)
   and ``1`` (novel), penalty ``λ_n``: a run of ``L`` steps is novel when its mean ratio exceeds
   ``1 + 2 λ_n / L``. ``λ_n`` is the smallest of ``(λ / d_a) × (1, 1.5, 2, 3, 4, 6)`` that flags
   at most 0.2 % of the training steps (:func:`calibrate_novelty_penalty`). ``τ_k`` is the
   ``quantile`` (default 99 %) of the training scores of primitive ``k`` averaged over windows
   of ``w`` steps within its runs (:func:`novelty_thresholds`), stored in the library file.
   Novel steps get label ``-1``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from primordial.segmentation import viterbi

__all__ = ["Segmentation", "runs", "novelty_thresholds", "recognize_features", "novel_steps",
           "calibrate_novelty_penalty", "viterbi_hmm"]

#: Default quantile of the window-averaged training scores that sets the novelty threshold.
NOVELTY_QUANTILE = 0.99
#: Largest fraction of training steps the novelty DP may flag when its penalty is calibrated.
NOVELTY_FALSE_ALARM = 0.002


@dataclass
class Segmentation:
    """Result of :meth:`PrimitiveLibrary.recognize`.

    labels: ``(T,)`` int, the primitive of each step, ``-1`` where none explains it.
    segments: ``[(start, stop, label)]``, maximal runs of one label (``stop`` exclusive).
    scores: ``s (T, K)``, per-step normalised Mahalanobis score under each primitive.
    best: ``(T,)`` int, the best primitive of each step before the novelty test.
    novelty: ``(T,)``, ``s_(t, best) / τ_best``: above 1 = less well explained than the training.
    """

    labels: np.ndarray
    segments: list[tuple[int, int, int]]
    scores: np.ndarray
    best: np.ndarray
    novelty: np.ndarray

    @property
    def novel_fraction(self) -> float:
        return float(np.mean(self.labels < 0)) if self.labels.size else 0.0


def runs(labels: np.ndarray) -> list[tuple[int, int, int]]:
    """Maximal runs ``[(start, stop, label)]`` of a label sequence ``(T,)``."""
    z = np.asarray(labels)
    if z.size == 0:
        return []
    cut = np.flatnonzero(z[1:] != z[:-1]) + 1
    starts = np.r_[0, cut]
    stops = np.r_[cut, z.size]
    return [(int(a), int(b), int(z[a])) for a, b in zip(starts, stops, strict=True)]


def _run_window_means(x: np.ndarray, labels: np.ndarray, w: int) -> list[tuple[int, np.ndarray]]:
    out = []
    for a, b, k in runs(labels):
        seg = x[a:b]
        if b - a <= w:
            out.append((k, np.array([seg.mean()])))
        else:
            c = np.cumsum(np.r_[0.0, seg])
            out.append((k, (c[w:] - c[:-w]) / w))
    return out


def novelty_thresholds(
    own_scores: Sequence[np.ndarray],
    labels: Sequence[np.ndarray],
    n_primitives: int,
    window: int,
    quantile: float = NOVELTY_QUANTILE,
    d_a: int = 1,
) -> np.ndarray:
    """``τ (K,)``: per primitive, the ``quantile`` of its window-averaged own training scores.

    ``own_scores[i] (T_i,)`` is ``s_(t, z_t)`` on training sequence ``i`` with labels ``z``.
    Where it has no steps, or that quantile is below ``1e-6`` of the model's own (a primitive
    fitted exactly, e.g. from fewer steps than features: its residuals vanish and ``Σ_k`` is
    only its floor, so the scores are 0 or round-off), ``τ_k`` is the model's quantile, that
    of a mean of ``w`` scores ``χ²(d_a)/d_a``: ``χ²_q(w d_a) / (w d_a)`` (``d_a``: action
    channels). A vanishing threshold would call every step not fitted exactly novel, and
    divide by zero in the novelty ratios.
    """
    pooled: list[list[np.ndarray]] = [[] for _ in range(n_primitives)]
    for x, z in zip(own_scores, labels, strict=True):
        for k, vals in _run_window_means(np.asarray(x, float), np.asarray(z), window):
            pooled[k].append(vals)
    dof = max(1, int(window)) * max(1, int(d_a))
    model = float(chi2.ppf(quantile, dof)) / dof
    tau = np.full(n_primitives, model)
    for k in range(n_primitives):
        if pooled[k]:
            q = float(np.quantile(np.concatenate(pooled[k]), quantile))
            tau[k] = q if q > 1e-6 * model else model
    return tau


def novel_steps(ratio: np.ndarray, penalty: float) -> np.ndarray:
    """``(T,)`` bool: the two-state DP over ``[ratio_t, 1]`` with switch price ``penalty``."""
    return viterbi(np.stack([ratio, np.ones_like(ratio)], axis=1), penalty) == 1


def calibrate_novelty_penalty(
    ratios: Sequence[np.ndarray], base: float, target: float = NOVELTY_FALSE_ALARM
) -> tuple[float, list[tuple[float, float]]]:
    """Smallest penalty ``base × f`` (``f`` in 1, 1.5, 2, 3, 4, 6) whose false-alarm fraction on
    the training ratios ``s_(t,z_t)/τ_(z_t)`` is at most ``target``; with the evidence
    ``[(penalty, fraction)]``. The largest candidate when none meets the target."""
    total = sum(r.size for r in ratios)
    evidence = []
    for f in (1.0, 1.5, 2.0, 3.0, 4.0, 6.0):
        pen = base * f
        fa = sum(int(novel_steps(r, pen).sum()) for r in ratios) / max(total, 1)
        evidence.append((pen, fa))
        if fa <= target:
            return pen, evidence
    return evidence[-1][0], evidence


def viterbi_hmm(log_lik: np.ndarray, log_trans: np.ndarray, log_init: np.ndarray) -> np.ndarray:
    """Most probable state path ``z (T,)`` of an HMM: ``argmax log π⁰_(z_0) + Σ_t log p_(t z_t)
    + Σ_(t>0) log A_(z_(t-1) z_t)`` for ``log p (T, K)``, ``log A (K, K)``, ``log π⁰ (K,)``."""
    T, k = log_lik.shape
    if T == 0:
        return np.zeros(0, dtype=int)
    back = np.empty((T, k), dtype=np.intp)
    v = log_init + log_lik[0]
    for t in range(1, T):
        cand = v[:, None] + log_trans  # (from, to)
        back[t] = np.argmax(cand, axis=0)
        v = cand[back[t], np.arange(k)] + log_lik[t]
    z = np.empty(T, dtype=int)
    z[-1] = int(np.argmax(v))
    for t in range(T - 1, 0, -1):
        z[t - 1] = back[t, z[t]]
    return z


def recognize_features(
    scores: np.ndarray,
    logdets: np.ndarray,
    thresholds: np.ndarray,
    switch_penalty: float,
    d_a: int,
    novelty: bool = True,
    novelty_penalty: float | None = None,
    transitions: np.ndarray | None = None,
    initial: np.ndarray | None = None,
) -> Segmentation:
    """Segment one sequence from its scores ``s (T, K)`` (see the module docstring);
    ``transitions (K, K)`` and ``initial (K,)``: the label process (probabilities), else the
    switch penalty alone."""
    if transitions is not None and initial is not None and scores.shape[1] > 1:
        log_lik = -0.5 * (d_a * scores + logdets[None, :])
        best = viterbi_hmm(log_lik, np.log(transitions), np.log(initial))
    else:
        best = viterbi(d_a * scores + logdets[None, :], switch_penalty)
    ratio = scores[np.arange(scores.shape[0]), best] / thresholds[best]
    labels = best.copy()
    if novelty:
        pen = switch_penalty / d_a if novelty_penalty is None else novelty_penalty
        labels[novel_steps(ratio, pen)] = -1
    return Segmentation(labels=labels, segments=runs(labels), scores=scores, best=best,
                        novelty=ratio)
