"""``Primitive``: a linear sensorimotor map ``a = K φ + b`` fitted by total least squares.

Symbols: features ``φ (d_f,)`` (the observation ``s (d_s,)`` and its delayed copies, see
:mod:`primordial.data`; with a :class:`primordial.features.FeatureMap`, hinge expansions of
``s`` and its delayed copies followed by traces), action ``a (d_a,)``, controller
``K (d_a, d_f)``, offset ``b (d_a,)``, residual covariance ``Σ (d_a, d_a)``. All in the units of
the inputs.

The fit (:func:`fit_primitive`) stacks channel-scaled ``x = [φ / σ_φ; a / σ_a] (p = d_f + d_a,)``,
centres it and takes the top-``r`` right singular vectors ``V_r = [V_φ; V_a] (p, r)`` from
:func:`calibration.factorization.factorize`: the data lie near the affine subspace
``x̄ + span V_r``, a graph over the ``r`` excited feature directions, so ``K̃ = V_a V_φ⁺`` and
``b̃ = ā − K̃ φ̄`` (scaled), then ``K = D_a K̃ D_φ⁻¹``. Only the excited directions
``range(D_φ V_φ)`` are determined: ``K`` is zero on their complement (the minimum-norm choice in
scaled units) and ``excited_directions_`` reports them. The rank ``r`` is the largest
singular-value gap among the first ``d_f`` (the action block adds no dimension of its own).

``fit="ls"`` fits by ridge least squares instead (errors in the actions only,
:mod:`primordial.least_squares`), the limit of TLS for exact features.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from calibration.factorization import choose_rank, factorize, gram_moments
from primordial.data import delay_embed, flatten_observations
from primordial.envelope import ActionEnvelope
from primordial.exceptions import PrimordialError
from primordial.features import FeatureMap, OnlineFeatures
from primordial.least_squares import RIDGE, check_ridge, fit_least_squares

__all__ = ["Primitive", "fit_primitive", "tls_from_moments", "resolve_rank", "check_fit",
           "COV_FLOOR", "FITS"]

#: The final fits of a primitive: total least squares (default) or ridge least squares.
FITS = ("tls", "ls")

#: Floor on the residual variance in scaled units (channel spread = 1), so noise-free data stay
#: well-posed for Mahalanobis scores.
COV_FLOOR = 1e-8

#: Iterations and relative floor of the per-channel noise estimate (:func:`channel_noise_weights`).
NOISE_ITER = 30
NOISE_FLOOR = 1e-4

#: A rank whose feature block ``V_φ`` has a singular value below this is not a graph over the
#: features (a direction of pure action noise): the rank is lowered.
MIN_GRAPH_SV = 0.05


def resolve_rank(rank: int | str | None, d_f: int) -> int | None:
    """The TLS rank asked for: ``None`` (choose by the gap), ``"full"`` -> ``d_f``, or an int
    ``1..d_f``; anything else is an error that says what to pass."""
    if rank is None:
        return None
    if isinstance(rank, str) and rank == "full":
        return int(d_f)
    if isinstance(rank, (int, np.integer)) and not isinstance(rank, bool) and 1 <= rank <= d_f:
        return int(rank)
    raise PrimordialError(f"rank={rank!r}: use None (the singular-value gap), 'full' or an int "
                          f"in 1..d_f = 1..{d_f}.")


def check_fit(fit: Any, ridge: Any = RIDGE) -> tuple[str, float]:
    """``(fit, λ)`` validated: ``fit`` in :data:`FITS`, ``ridge`` finite and ``>= 0``."""
    if not isinstance(fit, str) or fit not in FITS:
        raise PrimordialError(f"fit={fit!r}: use 'tls' (total least squares, errors in features "
                              "and actions) or 'ls' (ridge least squares, errors in the actions "
                              "only: exact features such as simulated range sensors).")
    return fit, check_ridge(ridge)


def tls_from_moments(
    mean: np.ndarray, scatter: np.ndarray, d_f: int, rank: int | None = None
) -> dict[str, Any]:
    """TLS controller in scaled units from ``x̄ (p,)`` and the centred scatter ``(p, p)``.

    Returns ``K (d_a, d_f)``, ``b (d_a,)``, ``rank``, ``basis V_r (p, r)``, ``sv (p,)`` (square
    roots of the scatter's eigenvalues, descending).
    """
    evals, evecs = np.linalg.eigh(scatter)
    order = np.argsort(evals)[::-1]
    sv = np.sqrt(np.clip(evals[order], 0.0, None))
    V = evecs[:, order]
    r = choose_rank(sv, max_rank=d_f) if rank is None else int(rank)
    while r > 1 and np.linalg.svd(V[:d_f, :r], compute_uv=False)[-1] < MIN_GRAPH_SV:
        r -= 1
    Vr = V[:, :r]
    K = Vr[d_f:] @ np.linalg.pinv(Vr[:d_f])
    b = mean[d_f:] - K @ mean[:d_f]
    return {"K": K, "b": b, "rank": r, "basis": Vr, "sv": sv}


def channel_noise_weights(
    Z: np.ndarray, d_f: int, rank: int, max_iter: int = NOISE_ITER
) -> tuple[np.ndarray, int]:
    """Per-channel noise weights ``ω (p,)`` of scaled data ``Z (n, p)`` for a rank-``r`` TLS.

    TLS is consistent when the noise is the same in every channel; the channel scaling only
    equalises the *spread*. Fixed point: fit on ``Z / ω``, take each channel's residual variance
    ``ρ_j`` off the rank-``r`` subspace ``V_r``, divide by ``1 - h_j`` (``h_j = ‖V_r[j]‖²``, the
    share of isotropic noise the subspace absorbs) for the noise variance ``ψ_j``, and set
    ``ω_j ← ω_j √ψ_j`` (geometric mean 1, at least ``√NOISE_FLOOR max ω``). Noisy sensors
    and actions keep ``ω ≈ 1`` (TLS); noise-free sensors get small ``ω`` and the fit tends to least
    squares of ``a`` on ``φ``. Returns ``ω`` and the iterations used.
    """
    p = Z.shape[1]
    w = np.ones(p)
    for it in range(1, max_iter + 1):
        gram, mean = gram_moments(Z / w, center=True)
        V = tls_from_moments(mean, gram, d_f, rank)["basis"]
        resid = gram - V @ (V.T @ gram)
        resid = resid - (resid @ V) @ V.T
        rho = np.clip(np.diag(resid), 0.0, None)
        h = np.sum(V * V, axis=1)
        psi = rho / np.maximum(1.0 - h, MIN_GRAPH_SV)
        if not np.any(psi > 0):
            return w, it
        new = w * np.sqrt(psi)  # noise std of each channel in the units of Z
        new = np.maximum(new, np.sqrt(NOISE_FLOOR) * new.max())
        new /= np.exp(np.mean(np.log(new)))
        change = np.max(np.abs(np.log(new / w)))
        w = new
        if change < 1e-3:
            return w, it
    return w, max_iter


def fit_primitive(
    F: np.ndarray,
    A: np.ndarray,
    feature_scale: np.ndarray,
    action_scale: np.ndarray,
    noise_weighting: bool = True,
    rank: int | str | None = None,
    fit: str = "tls",
    ridge: float = RIDGE,
    columns: Sequence[int] | None = None,
    **layout: Any,
) -> Primitive:
    """Fit one primitive on its steps: ``F (n, d_f)``, ``A (n, d_a)`` in input units.

    ``feature_scale (d_f,)`` and ``action_scale (d_a,)`` are the channel divisors ``σ``;
    ``noise_weighting``: re-weight channels by their estimated noise
    (:func:`channel_noise_weights`) after the rank is chosen on the spread-scaled data;
    ``rank``: ``None`` (the largest singular-value gap, module docstring), an int ``r`` in
    ``1..d_f`` or ``"full"`` (``r = min(d_f, n - 1)``: every feature direction the steps span, for
    exact full-rank features without a gap, e.g. range sensors); a rank whose feature block is
    not a graph over the features is still lowered (``MIN_GRAPH_SV``);
    ``fit``: ``"tls"`` (the above) or ``"ls"`` (ridge least squares with penalty ``ridge`` = ``λ``
    per step on the scaled features, :func:`primordial.least_squares.fit_least_squares`; ``rank``
    and ``noise_weighting`` do not apply);
    ``columns``: the columns of ``F`` the primitive may use (default all); the others (e.g.
    gate-only traces) get zero gain, the fit sees only these;
    ``layout`` (lags, obs_keys, obs_dims, d_s, feature_map) is passed to :class:`Primitive`.
    """
    n, d_f = F.shape
    if n < 3:
        raise PrimordialError(f"a primitive needs at least 3 steps, got {n}.")
    fit, ridge = check_fit(fit, ridge)
    if columns is not None:
        cols = np.asarray(columns, dtype=int).reshape(-1)
        if (cols.size == 0 or np.any(cols < 0) or np.any(cols >= d_f)
                or len(set(cols.tolist())) != cols.size):
            raise PrimordialError(f"columns {cols.tolist()}: give distinct indices in "
                                  f"0..{d_f - 1}.")
        sub = fit_primitive(F[:, cols], A, feature_scale[cols], action_scale, noise_weighting,
                            rank, fit, ridge)
        K = np.zeros((sub.d_a, d_f))
        K[:, cols] = sub.K_
        E = np.zeros((sub.excited_directions_.shape[0], d_f))
        E[:, cols] = sub.excited_directions_
        return Primitive(K, sub.b_, sub.residual_cov_, excited_directions=E, rank=sub.rank_,
                         singular_values=sub.singular_values_, gap=sub.gap_, n_samples=n,
                         noise_std=sub.noise_std_, **layout)
    if fit == "ls":
        res = fit_least_squares(F, A, feature_scale, action_scale, ridge, COV_FLOOR)
        return Primitive(res["K"], res["b"], res["cov"], excited_directions=res["excited"],
                         rank=res["rank"], singular_values=res["singular_values"], n_samples=n,
                         noise_std=res["noise_std"], **layout)
    scale = np.concatenate([feature_scale, action_scale])
    X = np.concatenate([F, A], axis=1)
    # centre directly (not through the Gram, whose cancellation would give a constant channel a
    # spurious variance), and make channels that are constant on these steps exactly zero
    x_mean = X.mean(axis=0)
    Z = (X - x_mean) / scale
    Z[:, np.ptp(X, axis=0) == 0] = 0.0
    gram, mean = gram_moments(Z, center=True)
    asked = resolve_rank(rank, d_f)
    if asked is not None and asked > n - 1:
        if rank != "full":
            raise PrimordialError(f"rank={rank} needs at least {asked + 1} steps; this primitive "
                                  f"has {n}: use a lower rank, 'full' or None.")
        asked = n - 1  # "full": every direction these n centred steps span
    rank = tls_from_moments(mean, gram, d_f, asked)["rank"]
    if noise_weighting:
        omega, _ = channel_noise_weights(Z, d_f, rank)
        scale = scale * omega
        Z = Z / omega
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fac = factorize(Z, rank=rank, center=True, method="gram", check_finite=False)
    Vr = fac.basis
    f_scale, a_scale = scale[:d_f], scale[d_f:]
    Ks = Vr[d_f:] @ np.linalg.pinv(Vr[:d_f])
    bc = fac.mean[d_f:] - Ks @ fac.mean[:d_f]  # offset of the centred data (about 0)
    bs = bc + x_mean[d_f:] / a_scale - Ks @ (x_mean[:d_f] / f_scale)
    R = Z[:, d_f:] - Z[:, :d_f] @ Ks.T - bc
    cov_s = R.T @ R / n
    K = a_scale[:, None] * Ks / f_scale[None, :]
    b = a_scale * bs
    cov = a_scale[:, None] * cov_s * a_scale[None, :]
    # the floor in units of the action spread (the weights may be far from 1)
    cov += COV_FLOOR * np.diag(action_scale**2)
    q, _ = np.linalg.qr(f_scale[:, None] * Vr[:d_f])
    return Primitive(
        K, b, cov, excited_directions=q.T, rank=fac.rank, singular_values=fac.singular_values,
        gap=fac.gap, n_samples=n, noise_std=fac.diagnostics["noise_std"], **layout,
    )


class Primitive:
    """``a = K φ + b`` with residual covariance ``Σ``; SB3-style ``predict``.

    Attributes
    ----------
    K_: ``(d_a, d_f)``; with ``lags=(0,)`` ``d_f = d_s``, else one ``d_s`` block per delay; with a
        ``feature_map`` ``d_f = L d_x + d_y`` (:mod:`primordial.features`).
    b_: ``(d_a,)``.
    residual_cov_: ``Σ (d_a, d_a)`` of ``a - K φ - b`` on the training steps.
    residual_rms_: ``(d_a,)``, ``sqrt(diag Σ)``.
    excited_directions_: ``(r, d_f)`` orthonormal rows spanning the feature directions the data
        excited (input units); ``K_`` is determined only on them.
    rank_, singular_values_ ``(p,)`` (scaled, centred ``[φ, a]``), gap_ ``σ_r/σ_(r+1)``,
    n_samples_, noise_std_ (per scaled channel, from the discarded singular values).
    name: the label the primitive was fitted on (``SkillExtractor.fit(..., labels=...)``), or
        ``None`` (unsupervised).
    feature_map: the :class:`primordial.features.FeatureMap` (bound) that turns observations
        into ``φ``, or ``None`` (``φ`` = the delay embedding of ``s``). Not part of
        :meth:`to_dict` (the library file keeps it once); pass it to :meth:`from_dict`.
    envelope: an :class:`primordial.envelope.ActionEnvelope` that bounds the actions when
        acting (:meth:`act_features`, :meth:`predict`), or ``None``.
    """

    def __init__(
        self,
        K: np.ndarray,
        b: np.ndarray,
        residual_cov: np.ndarray,
        *,
        lags: Sequence[int] = (0,),
        obs_keys: Sequence[str] | None = None,
        obs_dims: Sequence[int] | None = None,
        d_s: int | None = None,
        excited_directions: np.ndarray | None = None,
        rank: int | None = None,
        singular_values: np.ndarray | None = None,
        gap: float = float("nan"),
        n_samples: int = 0,
        noise_std: float = float("nan"),
        name: str | None = None,
        feature_map: FeatureMap | None = None,
        envelope: ActionEnvelope | None = None,
    ) -> None:
        self.name = None if name is None else str(name)
        self.K_ = np.array(K, dtype=np.float64)
        self.b_ = np.array(b, dtype=np.float64).reshape(-1)
        self.residual_cov_ = np.array(residual_cov, dtype=np.float64)
        d_a, d_f = self.K_.shape
        self.lags = tuple(int(v) for v in lags)
        fm = self.feature_map = feature_map
        if fm is not None and not fm.bound:
            raise PrimordialError("feature_map has no layout; bind(obs_keys, dims) it first.")
        if fm is not None:
            obs_keys = fm.obs_keys if obs_keys is None else obs_keys
            obs_dims = fm.input_dims[:len(fm.obs_keys)] if obs_dims is None else obs_dims
        self.obs_keys = None if obs_keys is None else tuple(obs_keys)
        self.obs_dims = None if obs_dims is None else tuple(int(v) for v in obs_dims)
        if fm is not None and (self.obs_keys != fm.obs_keys
                               or self.obs_dims != fm.input_dims[:len(fm.obs_keys)]):
            raise PrimordialError(f"obs_keys {self.obs_keys} / obs_dims {self.obs_dims} differ "
                                  f"from the feature map's {fm.obs_keys} / "
                                  f"{fm.input_dims[:len(fm.obs_keys)]}.")
        if fm is not None and d_s is None:
            d_s = sum(self.obs_dims)
        self.d_s = d_f // len(self.lags) if d_s is None else int(d_s)
        if self.b_.shape != (d_a,) or self.residual_cov_.shape != (d_a, d_a):
            raise PrimordialError(
                f"K {self.K_.shape}, b {self.b_.shape} and residual_cov "
                f"{self.residual_cov_.shape} do not match: expected (d_a, d_f), (d_a,), (d_a, d_a)."
            )
        if fm is not None and fm.n_features(self.lags) != d_f:
            raise PrimordialError(
                f"K has {d_f} columns but the feature map gives {fm.n_features(self.lags)} "
                f"features with {len(self.lags)} lags ({fm.describe(self.lags)})."
            )
        if fm is None and self.d_s * len(self.lags) != d_f:
            raise PrimordialError(
                f"K has {d_f} columns but d_s={self.d_s} with {len(self.lags)} lags needs "
                f"{self.d_s * len(self.lags)}."
            )
        if self.obs_dims is not None and sum(self.obs_dims) != self.d_s:
            raise PrimordialError(f"obs_dims {self.obs_dims} do not sum to d_s={self.d_s}.")
        self.excited_directions_ = (np.eye(d_f) if excited_directions is None
                                    else np.array(excited_directions, dtype=np.float64))
        self.rank_ = int(self.excited_directions_.shape[0]) if rank is None else int(rank)
        self.singular_values_ = (np.zeros(0) if singular_values is None
                                 else np.array(singular_values, dtype=np.float64))
        self.gap_ = float(gap)
        self.n_samples_ = int(n_samples)
        self.noise_std_ = float(noise_std)
        self._online: OnlineFeatures | None = None
        self._chol = np.linalg.cholesky(self.residual_cov_)
        if envelope is not None and envelope.d_a != d_a:
            raise PrimordialError(f"the action envelope has d_a={envelope.d_a}; K has {d_a}.")
        self.envelope = envelope

    @property
    def d_a(self) -> int:
        return self.K_.shape[0]

    @property
    def d_f(self) -> int:
        return self.K_.shape[1]

    @property
    def residual_rms_(self) -> np.ndarray:
        return np.sqrt(np.diag(self.residual_cov_))

    def __repr__(self) -> str:
        label = "" if self.name is None else f"{self.name!r}, "
        return (f"Primitive({label}d_a={self.d_a}, d_f={self.d_f}, rank={self.rank_}, "
                f"lags={self.lags}, n_samples={self.n_samples_})")

    # -- features ---------------------------------------------------------------------------
    def features(self, observations: Any) -> np.ndarray:
        """``Φ (T, d_f)`` of one observation sequence (dict of ``(T, ...)`` or ``(T, d_s)``;
        with a feature map, every key it reads, or ``(T, d_in)``)."""
        if self.feature_map is not None:
            return self.feature_map.transform(observations, self.lags)
        S = flatten_observations(observations, self.obs_keys, self.obs_dims, "observations")
        if S.shape[1] != self.d_s:
            raise PrimordialError(
                f"observations have {S.shape[1]} channels; this primitive needs d_s={self.d_s}."
            )
        return delay_embed(S, self.lags)

    def predict_features(self, F: np.ndarray) -> np.ndarray:
        """``A (T, d_a) = Φ Kᵀ + b`` for features ``Φ (T, d_f)``."""
        return F @ self.K_.T + self.b_

    def act_features(self, F: np.ndarray) -> np.ndarray:
        """The actions taken, ``(T, d_a)``: :meth:`predict_features` moved into the
        :attr:`envelope` when there is one (the residuals that :meth:`mahalanobis` scores are
        never clipped)."""
        return self._bounded(self.predict_features(F))

    def _bounded(self, a: np.ndarray) -> np.ndarray:
        return a if self.envelope is None else self.envelope.clip(a)

    def mahalanobis(self, F: np.ndarray, A: np.ndarray) -> np.ndarray:
        """``m_t = r_tᵀ Σ⁻¹ r_t (T,)`` of the residuals ``r = a - K φ - b``."""
        R = A - self.predict_features(F)
        W = np.linalg.solve(self._chol, R.T)
        return (W * W).sum(0)

    def score(self, observations: Any, actions: np.ndarray) -> np.ndarray:
        """Per-step ``m_t / d_a (T,)`` (about 1 on data this primitive explains)."""
        A = np.asarray(actions, dtype=np.float64).reshape(-1, self.d_a)
        return self.mahalanobis(self.features(observations), A) / self.d_a

    def _is_single(self, obs: Any) -> bool:
        if isinstance(obs, Mapping):
            fm = self.feature_map
            keys, dims = ((fm.input_keys, fm.input_dims) if fm is not None
                          else (self.obs_keys or (), self.obs_dims or ()))
            return all(np.ndim(obs[k]) <= 1 and np.size(obs[k]) == d
                       for k, d in zip(keys, dims, strict=False) if k in obs)
        return np.ndim(obs) == 1

    def predict(
        self,
        obs: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """SB3-style: one observation -> ``(a (d_a,), None)``; a sequence ``(T, ...)`` ->
        ``(A (T, d_a), None)``.

        A single observation goes through a history buffer of the last ``max(lags)``
        observations (reset by a truthy ``episode_start`` and filled with the first observation
        after a reset; with a feature map also the traces, zero before a reset's first step);
        a sequence is transformed on its own. ``deterministic`` is accepted for SB3
        compatibility: the primitive's action is its mean.
        """
        if not self._is_single(obs):
            return self.act_features(self.features(obs)), None
        fm = self.feature_map
        keys = fm.input_keys if fm is not None else self.obs_keys
        if isinstance(obs, Mapping):  # one step: each value (d_k,) becomes a row (1, d_k)
            obs = {k: np.asarray(obs[k], dtype=np.float64).reshape(1, -1)
                   for k in (keys or obs) if fm is None or k in obs}
        if fm is not None:
            S = fm.flatten(obs, "obs")
        else:
            S = flatten_observations(obs, self.obs_keys, self.obs_dims, "obs")
            if S.shape[1] != self.d_s:
                raise PrimordialError(f"obs has {S.shape[1]} channels; expected d_s={self.d_s}.")
        if self._online is None:
            self._online = OnlineFeatures(fm, self.lags, S.shape[1])
        phi, _ = self._online.step(S, bool(np.any(episode_start)))
        return self._bounded(self.K_ @ phi[0] + self.b_), None

    def reset(self) -> None:
        """Forget the history buffer (the next single observation starts an episode)."""
        self._online = None

    # -- serialisation ----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "K": self.K_.tolist(),
            "b": self.b_.tolist(),
            "residual_cov": self.residual_cov_.tolist(),
            "lags": list(self.lags),
            "obs_keys": None if self.obs_keys is None else list(self.obs_keys),
            "obs_dims": None if self.obs_dims is None else list(self.obs_dims),
            "d_s": self.d_s,
            "excited_directions": self.excited_directions_.tolist(),
            "rank": self.rank_,
            "singular_values": self.singular_values_.tolist(),
            "gap": self.gap_ if np.isfinite(self.gap_) else None,
            "n_samples": self.n_samples_,
            "noise_std": self.noise_std_ if np.isfinite(self.noise_std_) else None,
            "name": self.name,
            "envelope": None if self.envelope is None else self.envelope.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], feature_map: FeatureMap | None = None
                  ) -> Primitive:
        """From :meth:`to_dict`; ``feature_map``: the map the primitive was fitted with (kept in
        the library file, not in the primitive's dict)."""
        def num(v: Any) -> float:
            return float("inf") if v is None else float(v)

        return cls(
            d["K"], d["b"], d["residual_cov"], lags=d["lags"], obs_keys=d["obs_keys"],
            obs_dims=d["obs_dims"], d_s=d["d_s"], excited_directions=d["excited_directions"],
            rank=d["rank"], singular_values=d["singular_values"], gap=num(d["gap"]),
            n_samples=d["n_samples"],
            noise_std=float("nan") if d.get("noise_std") is None else d["noise_std"],
            name=d.get("name"), feature_map=feature_map,
            envelope=(None if d.get("envelope") is None
                      else ActionEnvelope.from_dict(d["envelope"])),
        )
