"""Unsupervised segmentation of switching demonstrations into linear primitives.

Work in scaled units: per step ``x̃_t = [φ_t / σ_φ; a_t / σ_a; 1] (p + 1,)`` with ``p = d_f + d_a``.
A model ``k`` is ``W̃_k = [-K_k, I, -b_k] (d_a, p + 1)`` (residual ``r_t = W̃_k x̃_t``) with the
residual covariance ``Σ_k``; its cost of a step is ``c_tk = r_tᵀ Σ_k⁻¹ r_t + log det Σ_k``
(``-2 log`` likelihood up to a constant). Every statistic a step contributes is in its Gram
``x̃ x̃ᵀ``, so windows and clusters are handled by sums of Grams.

1. **Local fits.** Non-overlapping windows of ``w`` steps; ridge least squares of ``a`` on
   ``[φ; 1]`` per window. The windows with below-median residual give the noise covariance
   ``Σ₀`` (most windows lie inside one primitive).
2. **Cross scores.** ``S_ij = tr(W̃_iᵀ Σ₀⁻¹ W̃_i G_j) / (w d_a)``: how well window ``i``'s model
   explains window ``j`` (about ``1 + (d_f + 1)/(w - d_f - 1)`` within one primitive, one matrix
   product for all pairs).
3. **Greedy cover.** The window whose model explains most unassigned windows seeds a cluster;
   the cluster is refitted by TLS on its pooled Gram and keeps the windows whose score under the
   refit is below the 99.9 % point of ``χ²(w d_a) / (w d_a)``; repeat until no seed explains
   two windows. Windows that straddle a switch stay unassigned.
4. **Penalised DP and refits.** Viterbi over steps with costs ``c_tk`` and a switch penalty
   ``λ`` (default ``log N``, the BIC price of one change point), refit, iterate until the labels
   stop changing; primitives left with fewer than ``n_min = max(10 (d_f + 1), w)`` steps are
   dropped; outlier steps (beyond the 1 - 1e-4 point of ``χ²(d_a)`` under their primitive fitted
   with them included) stay out of the refits.
5. **Model selection.** Merge two primitives when the merged TLS fit has the lower BIC
   (``Σ n_k log det Λ_k + (k P + n_switch) log N``,
   ``P = d_a (d_f + 1) + d_a (d_a + 1) / 2 + d_a²``), then back to 4.
   ``Λ_k = Γ₀ - Γ₁ Γ₀⁻¹ Γ₁ᵀ`` is the innovation covariance of primitive ``k``'s residuals
   under a VAR(1) (``Γ₀ = Σ_k``, ``Γ₁`` their lag-1 covariance within its runs): an operator's
   slowly wandering offset makes the residuals autocorrelated, and the i.i.d. likelihood
   (``Λ = Σ``) would count each step as independent evidence for splitting one controller by
   the level of its offset. The BIC of the greedy merge path down to one primitive is the
   reported evidence.
6. **Splits.** If at least ``n_min`` steps are outliers of every primitive (a primitive acting in
   runs shorter than a window never seeds step 3), a new primitive is seeded from them and kept
   when the BIC falls and no merge undoes it (at most ``MAX_SPLITS`` times).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.stats import chi2

from primordial.primitive import COV_FLOOR, tls_from_moments

__all__ = ["viterbi", "segment", "Model", "model_costs", "default_window"]

#: Ridge of the local window fits (scaled units, per step).
LOCAL_RIDGE = 1e-3
#: Tail probability of the pooled-cluster membership test.
MEMBER_ALPHA = 1e-3
#: Tail probability of ``χ²(d_a)`` beyond which a step is an outlier of its primitive.
OUTLIER_ALPHA = 1e-4
#: A primitive needs at least this many steps per parameter of each action's regression.
MIN_STEPS_PER_PARAMETER = 10
#: At most this many primitives seeded from unexplained steps after the greedy cover.
MAX_SPLITS = 3


def default_window(d_f: int) -> int:
    """Window length ``w = max(3 (d_f + 1), 20)``: twice as many residual dofs as parameters."""
    return max(3 * (d_f + 1), 20)


COV_RELATIVE_FLOOR = 1e-12


def _floored(cov: np.ndarray) -> np.ndarray:
    """``Σ (d_a, d_a)`` with its eigenvalues at least ``max(COV_FLOOR, 1e-12 λ_max)``.

    ``W G Wᵀ / n`` is PSD in exact arithmetic; with huge TLS gains (features of tiny spread, e.g.
    hinges rarely active) cancellation can leave it indefinite, or so ill-conditioned that
    whether its Cholesky factorisation succeeds depends on the BLAS kernel's rounding. Flooring
    the spectrum relative to the largest eigenvalue keeps every model a proper Gaussian with a
    condition number of at most 1e12, on every kernel (such a model costs so much that the DP
    never picks it, but it must stay defined). A covariance already above half the floor is
    returned unchanged.
    """
    sym = 0.5 * (cov + cov.T)
    w, V = np.linalg.eigh(sym)
    floor = max(COV_FLOOR, COV_RELATIVE_FLOOR * float(np.abs(w).max()))
    if w.min() >= 0.5 * floor:
        return cov
    return (V * np.maximum(w, floor)) @ V.T


class Model:
    """One linear model in scaled units: ``W̃ (d_a, p+1)``, ``Σ (d_a, d_a)``, step count ``n``."""

    def __init__(self, gram: np.ndarray, d_f: int, rank: int | None = None) -> None:
        p = gram.shape[0] - 1
        n = gram[p, p]
        mean = gram[:p, p] / n
        scatter = gram[:p, :p] - n * np.outer(mean, mean)
        tls = tls_from_moments(mean, 0.5 * (scatter + scatter.T), d_f, rank)
        d_a = p - d_f
        self.W = np.concatenate([-tls["K"], np.eye(d_a), -tls["b"][:, None]], axis=1)
        self.cov = _floored(self.W @ gram @ self.W.T / n + COV_FLOOR * np.eye(d_a))
        self.n = float(n)
        self.gram = gram
        self.rank = tls["rank"]
        self.chol = np.linalg.cholesky(self.cov)
        self.logdet = 2.0 * float(np.sum(np.log(np.diag(self.chol))))

    def quad(self) -> np.ndarray:
        """``W̃ᵀ Σ⁻¹ W̃ (p+1, p+1)``: ``tr(quad G)`` is the summed Mahalanobis of a Gram ``G``."""
        Li = np.linalg.solve(self.chol, self.W)
        return Li.T @ Li


def model_costs(Xt: np.ndarray, models: Sequence[Model]) -> np.ndarray:
    """``c (T, k)``: ``r_tᵀ Σ_k⁻¹ r_t + log det Σ_k`` for augmented steps ``Xt (T, p+1)``."""
    out = np.empty((Xt.shape[0], len(models)))
    for k, m in enumerate(models):
        R = Xt @ np.linalg.solve(m.chol, m.W).T
        out[:, k] = (R * R).sum(1) + m.logdet
    return out


def viterbi(costs: np.ndarray, penalty: float) -> np.ndarray:
    """Labels ``z (T,)`` minimising ``Σ_t c[t, z_t] + penalty · #{t: z_t ≠ z_(t-1)}``.

    With one switch price for every pair, each step needs only the best previous state: ``O(T k)``
    (plain Python floats, faster than numpy for the few states used here).
    """
    T, k = costs.shape
    if k == 1 or T == 0:
        return np.zeros(T, dtype=int)
    rows = costs.tolist()
    v = rows[0]
    ks = range(k)
    back: list[int] = [0] * T  # the best state at t-1 (where a switch into t comes from)
    sw_rows: list[list[bool] | None] = [None] * T
    for t in range(1, T):
        m = min(v)
        j = v.index(m)
        back[t] = j
        cap = m + penalty
        row = rows[t]
        flags = [v[i] > cap for i in ks]
        if any(flags):
            sw_rows[t] = flags
            v = [(cap if f else vi) + ci for vi, ci, f in zip(v, row, flags, strict=True)]
        else:
            v = [vi + ci for vi, ci in zip(v, row, strict=True)]
    z = np.empty(T, dtype=int)
    cur = v.index(min(v))
    for t in range(T - 1, 0, -1):
        z[t] = cur
        flags = sw_rows[t]
        if flags is not None and flags[cur]:
            cur = back[t]
    z[0] = cur
    return z


def _window_grams(Xts: Sequence[np.ndarray], w: int) -> tuple[np.ndarray, np.ndarray]:
    grams, index = [], []
    for i, Xt in enumerate(Xts):
        n_w = Xt.shape[0] // w
        if n_w == 0:
            continue
        blocks = Xt[: n_w * w].reshape(n_w, w, -1)
        grams.append(np.einsum("nwi,nwj->nij", blocks, blocks))
        index.extend((i, j * w, (j + 1) * w) for j in range(n_w))
    if not grams:
        return np.zeros((0, Xts[0].shape[1], Xts[0].shape[1])), np.zeros((0, 3), dtype=int)
    return np.concatenate(grams), np.asarray(index, dtype=int)


def _local_fits(G: np.ndarray, d_f: int) -> tuple[np.ndarray, np.ndarray]:
    """Ridge fits per window: ``W̃ (N, d_a, p+1)`` and residual scatters ``(N, d_a, d_a)``."""
    p = G.shape[1] - 1
    fi = np.r_[np.arange(d_f), p]
    ai = np.arange(d_f, p)
    Gff = G[:, fi][:, :, fi] + LOCAL_RIDGE * G[:, p, p][:, None, None] * np.eye(d_f + 1)
    beta = np.linalg.solve(Gff, G[:, fi][:, :, ai])  # (N, d_f+1, d_a)
    W = np.zeros((G.shape[0], p - d_f, p + 1))
    W[:, :, fi] = -np.transpose(beta, (0, 2, 1))
    W[:, :, ai] = np.eye(p - d_f)
    R = np.einsum("nai,nij,nbj->nab", W, G, W)
    return W, R


def segment(
    Xts: Sequence[np.ndarray],
    d_f: int,
    window: int,
    switch_penalty: float,
    max_iter: int = 20,
) -> tuple[list[np.ndarray], list[Model], list[np.ndarray], dict[str, Any]]:
    """Labels ``[(T_i,)]``, models, inlier masks ``[(T_i,)]`` and diagnostics of augmented
    scaled steps ``Xts = [(T_i, p+1)]``."""
    p = Xts[0].shape[1] - 1
    d_a = p - d_f
    w = window
    n_total = sum(X.shape[0] for X in Xts)
    n_min = max(MIN_STEPS_PER_PARAMETER * (d_f + 1), w)
    G, index = _window_grams(Xts, w)
    N = G.shape[0]
    diag: dict[str, Any] = {"window": w, "n_windows": N, "switch_penalty": switch_penalty,
                            "min_steps": n_min}
    labels = [np.full(X.shape[0], -1) for X in Xts]
    dof = w - d_f - 1
    if N >= 2 and dof > 0:
        W, R = _local_fits(G, d_f)
        tr = np.einsum("naa->n", R)
        quiet = tr <= np.median(tr)
        sigma0 = R[quiet].sum(0) / (dof * quiet.sum()) + COV_FLOOR * np.eye(d_a)
        L = np.linalg.cholesky(sigma0)
        Li = np.linalg.solve(L, W)  # (N, d_a, p+1)
        M = np.einsum("nai,naj->nij", Li, Li).reshape(N, -1)
        S = M @ G.reshape(N, -1).T / (w * d_a)
        tau_seed = 2.0 * (1.0 + (d_f + 1) / dof)
        tau_member = float(chi2.ppf(1 - MEMBER_ALPHA, w * d_a) / (w * d_a))
        diag.update(local_noise_cov=sigma0, tau_seed=tau_seed, tau_member=tau_member)
        min_windows = max(2, -(-n_min // w))
        clusters = _greedy_cover(S, G, d_f, w, d_a, tau_seed, tau_member, min_windows)
        diag["greedy_clusters"] = len(clusters)
        for c, members in enumerate(clusters):
            for i, a, b in index[members]:
                labels[i][a:b] = c
    else:
        diag["greedy_clusters"] = 0
    if all(np.all(z < 0) for z in labels):
        labels = [np.zeros(X.shape[0], dtype=int) for X in Xts]
    history = []
    merges = []
    while True:
        labels, models, n_iter, inliers = _dp_refit(Xts, labels, d_f, switch_penalty, n_min,
                                                    max_iter)
        history.append(n_iter)
        path = _merge_path(models, labels, d_f, d_a, n_total,
                           _lag_grams(Xts, _fitted(labels, inliers), len(models)))
        diag["bic_path"] = path
        if len(path) < 2 or path[1]["bic"] >= path[0]["bic"]:
            break
        i, j = path[1]["merged"]
        merges.append((i, j, path[0]["bic"] - path[1]["bic"]))
        for z in labels:
            z[z == j] = i
            z[z > j] -= 1
    splits = []
    for _ in range(MAX_SPLITS):
        trial = _split_outliers(Xts, labels, models, inliers, d_f, switch_penalty, n_min,
                                max_iter, n_total)
        if trial is None or trial[4][0]["bic"] >= path[0]["bic"] or (
                len(trial[4]) > 1 and trial[4][1]["bic"] < trial[4][0]["bic"]):
            break
        splits.append((int(sum(int((~ok).sum()) for ok in inliers)),
                       path[0]["bic"] - trial[4][0]["bic"]))
        labels, models, inliers, n_iter, path = trial
        history.append(n_iter)
        diag["bic_path"] = path
    diag.update(dp_iterations=history, merges=merges, splits=splits, n_primitives=len(models),
                outliers=int(sum(int((~ok).sum()) for ok in inliers)))
    return labels, models, inliers, diag


def _split_outliers(Xts, labels, models, inliers, d_f, penalty, n_min, max_iter, n_total):
    """Seed one more primitive from the steps no primitive explains (a primitive whose runs are
    shorter than a window never seeds the greedy cover); ``None`` when there are too few."""
    out = [~ok for ok in inliers]
    if sum(int(m.sum()) for m in out) < n_min:
        return None
    gram = sum(X[m].T @ X[m] for X, m in zip(Xts, out, strict=True))
    try:
        Model(gram, d_f)
    except np.linalg.LinAlgError:
        return None
    k = len(models)
    seeded = [np.where(m, k, z) for z, m in zip(labels, out, strict=True)]
    new_labels, new_models, n_iter, new_inliers = _dp_refit(Xts, seeded, d_f, penalty, n_min,
                                                            max_iter)
    if len(new_models) <= k:
        return None
    d_a = Xts[0].shape[1] - 1 - d_f
    path = _merge_path(new_models, new_labels, d_f, d_a, n_total,
                       _lag_grams(Xts, _fitted(new_labels, new_inliers), len(new_models)))
    return new_labels, new_models, new_inliers, n_iter, path


def _greedy_cover(S: np.ndarray, G: np.ndarray, d_f: int, w: int, d_a: int,
                  tau_seed: float, tau_member: float, min_windows: int) -> list[np.ndarray]:
    N = S.shape[0]
    free = np.ones(N, dtype=bool)
    tried = np.zeros(N, dtype=bool)
    clusters: list[np.ndarray] = []
    Gf = G.reshape(N, -1)
    while True:
        U = np.flatnonzero(free)
        seeds = U[~tried[U]]
        if seeds.size == 0 or U.size < 2:
            break
        explained = S[np.ix_(seeds, U)] < tau_seed
        counts = explained.sum(1)
        best = int(np.argmax(counts))
        if counts[best] < min_windows:
            break
        tried[seeds[best]] = True
        members = U[explained[best]]
        for _ in range(5):
            model = Model(G[members].sum(0), d_f)
            score = Gf[U] @ model.quad().reshape(-1) / (w * d_a)
            new = U[score < tau_member * (1.0 + (d_f + 1) / (w * members.size))]
            if np.array_equal(new, members) or new.size < min_windows:
                members = new
                break
            members = new
        if members.size < min_windows:
            continue
        clusters.append(members)
        free[members] = False
    return clusters


def _fit_models(Xts: Sequence[np.ndarray], labels: Sequence[np.ndarray], d_f: int,
                n_min: int) -> tuple[list[Model], np.ndarray]:
    k = max(int(z.max()) for z in labels) + 1
    p1 = Xts[0].shape[1]
    grams = np.zeros((k, p1, p1))
    for X, z in zip(Xts, labels, strict=True):
        for c in range(k):
            Xc = X[z == c]
            if Xc.shape[0]:
                grams[c] += Xc.T @ Xc
    keep = np.flatnonzero(grams[:, -1, -1] >= n_min)
    if keep.size == 0:
        keep = np.array([int(np.argmax(grams[:, -1, -1]))])
    return [Model(grams[c], d_f) for c in keep], keep


def _outliers_included(Xts, labels, d_f, n_min, cap):
    """Inlier masks ``[(T_i,)]``: a step is an outlier when its Mahalanobis exceeds ``cap`` under
    its primitive fitted on *all* the steps labelled with it, the step included.

    Judged by a fit that left them out, steps exciting feature directions the other steps do not
    (the contact steps of a guarded move: few, and the only ones where the force varies) are
    outliers of it however well one linear map explains them all, and stay out of every later
    refit: the trimmed fit never sees the directions they excite (its rank falls) and keeps
    flagging them. A glitch or a step at a switch is still an outlier of the fit including it.
    """
    models, keep = _fit_models(Xts, labels, d_f, n_min)
    slot = {int(c): j for j, c in enumerate(keep)}
    out = []
    for X, z in zip(Xts, labels, strict=True):
        ok = np.ones(z.size, dtype=bool)
        for c, j in slot.items():
            m = z == c
            if m.any():
                ok[m] = model_costs(X[m], [models[j]])[:, 0] - models[j].logdet <= cap
        out.append(ok)
    return out


def _dp_refit(Xts, labels, d_f, penalty, n_min, max_iter):
    """Viterbi and refits until the labels stop changing; steps whose Mahalanobis under their
    own model (fitted with them, :func:`_outliers_included`) exceeds the ``1 - OUTLIER_ALPHA``
    point of ``χ²(d_a)`` (a glitch, a step at a switch) are labelled but left out of the refit,
    since one such step can pull a TLS fit."""
    d_a = Xts[0].shape[1] - 1 - d_f
    cap = float(chi2.ppf(1 - OUTLIER_ALPHA, d_a))
    fit_labels = [z.copy() for z in labels]
    models: list[Model] = []
    inliers = [np.ones(X.shape[0], dtype=bool) for X in Xts]
    for it in range(1, max_iter + 1):
        models, _ = _fit_models(Xts, fit_labels, d_f, n_min)
        new = [viterbi(model_costs(X, models), penalty) for X in Xts]
        inliers = _outliers_included(Xts, new, d_f, n_min, cap)
        changed = any(not np.array_equal(a, b) for a, b in zip(new, labels, strict=True))
        labels = new
        fit_labels = [np.where(ok, z, -1) for z, ok in zip(labels, inliers, strict=True)]
        if not changed:
            models, _ = _fit_models(Xts, fit_labels, d_f, n_min)
            return labels, models, it, inliers
    return labels, models, max_iter, inliers


def _n_switches(labels: Sequence[np.ndarray], i: int | None = None, j: int | None = None) -> int:
    total = 0
    for z in labels:
        a, b = z[:-1], z[1:]
        sw = a != b
        if i is not None:
            sw &= ((a == i) & (b == j)) | ((a == j) & (b == i))
        total += int(sw.sum())
    return total


def _fitted(labels: Sequence[np.ndarray], inliers: Sequence[np.ndarray]) -> list[np.ndarray]:
    return [np.where(ok, z, -1) for z, ok in zip(labels, inliers, strict=True)]


def _lag_grams(Xts: Sequence[np.ndarray], labels: Sequence[np.ndarray], k: int) -> np.ndarray:
    """``C (k, k, p+1, p+1)``: ``C_ij = Σ x_t x_(t-1)ᵀ`` over consecutive steps labelled ``i``
    at ``t`` and ``j`` at ``t - 1`` (``-1``, an outlier, pairs with nothing)."""
    p1 = Xts[0].shape[1]
    C = np.zeros((k, k, p1, p1))
    for X, z in zip(Xts, labels, strict=True):
        zt, zp = z[1:], z[:-1]
        for i in range(k):
            for j in range(k):
                m = (zt == i) & (zp == j)
                if m.any():
                    C[i, j] += X[1:][m].T @ X[:-1][m]
    return C


def innovation_logdet(m: Model, lag_gram: np.ndarray) -> float:
    """``log det`` of the one-step prediction error of ``m``'s residuals under a VAR(1),
    ``Γ₀ - Γ₁ Γ₀⁻¹ Γ₁ᵀ`` (``Γ₀ = W̃ G W̃ᵀ / n``, ``Γ₁ = W̃ C W̃ᵀ / n_pairs``, ``C`` the lag
    Gram of the model's steps, ``n_pairs = C[-1, -1]`` as the last channel is 1).

    The ``-2 log`` likelihood per step of autocorrelated residuals: a residual that wanders
    slowly (an operator's drifting offset) is predicted from the previous one and adds little,
    while a second controller's residual ``(K_1 - K_2) φ_t`` keeps the innovations of ``φ``.
    White residuals give about ``log det Σ``.
    """
    n_pairs = lag_gram[-1, -1]
    if n_pairs < 2:
        return m.logdet
    g0 = m.cov
    g1 = m.W @ lag_gram @ m.W.T / n_pairs
    inn = g0 - g1 @ np.linalg.solve(g0, g1.T)
    inn = 0.5 * (inn + inn.T) + COV_FLOOR * np.eye(g0.shape[0])
    sign, logdet = np.linalg.slogdet(inn)
    return float(logdet) if sign > 0 else m.logdet


def _merge_path(models: list[Model], labels, d_f: int, d_a: int, n_total: int,
                lag_grams: np.ndarray | None = None) -> list[dict]:
    """BIC of the current models and of greedy pairwise merges down to one primitive.

    With ``lag_grams`` (:func:`_lag_grams` of the fitted steps) each model's fit term is
    ``n log det`` of its residuals' VAR(1) innovations (:func:`innovation_logdet`, ``d_a²`` more
    parameters per model): with autocorrelated residuals the i.i.d. likelihood counts every
    step as independent evidence and splits one controller by the slow wander of its offset.
    """
    logn = np.log(n_total)
    P = d_a * (d_f + 1) + d_a * (d_a + 1) / 2 + (0 if lag_grams is None else d_a * d_a)
    grams = [m.gram for m in models]
    groups = [[c] for c in range(len(models))]

    def fit_term(m: Model, members: list[int]) -> float:
        if lag_grams is None:
            return m.n * m.logdet
        C = lag_grams[np.ix_(members, members)].sum(axis=(0, 1))
        return m.n * innovation_logdet(m, C)

    fits = [fit_term(m, g) for m, g in zip(models, groups, strict=True)]
    sw = _n_switches(labels)
    path = [{"k": len(models), "bic": float(sum(fits) + (len(models) * P + sw) * logn),
             "merged": None}]
    lab = [z.copy() for z in labels]
    while len(grams) > 1:
        best = None
        for a in range(len(grams)):
            for b in range(a + 1, len(grams)):
                m = Model(grams[a] + grams[b], d_f)
                fm = fit_term(m, groups[a] + groups[b])
                delta = fm - fits[a] - fits[b]
                delta -= (P + _n_switches(lab, a, b)) * logn
                if best is None or delta < best[0]:
                    best = (delta, a, b, m, fm)
        delta, a, b, m, fm = best
        sw -= _n_switches(lab, a, b)
        for z in lab:
            z[z == b] = a
            z[z > b] -= 1
        grams[a], fits[a] = m.gram, fm
        groups[a] = groups[a] + groups[b]
        del grams[b], fits[b], groups[b]
        path.append({"k": len(grams), "bic": float(sum(fits) + (len(grams) * P + sw) * logn),
                     "merged": (a, b) if len(path) == 1 else None,
                     "groups": [list(g) for g in groups]})
    return path
