"""Baselines for skill extraction, shared by the primordial benchmarks (synthetic, PUMA, Wander).

* :func:`fit_em` -- a switching linear regression fitted by EM: dynamax's
  ``LinearRegressionHMM`` (``a_t ~ N(W_z s_t + b_z, Σ_z)``, a Markov chain over ``z``), told the
  number of states, best of ``restarts`` random initialisations by marginal likelihood. Channels
  are standardised for the fit and the weights reported back in input units.
* :func:`fit_ols` -- one least-squares primitive ``a = K s + b`` for everything.
* :func:`fit_bc` -- behaviour cloning: a Stable-Baselines3 ``ActorCriticPolicy`` (Box spaces)
  trained by maximum likelihood of the demonstrated actions (minimise ``-log_prob`` from
  ``policy.evaluate_actions``) with torch Adam, on standardised observations and actions.

dynamax (and its jax) is the ``bench`` extra: ``pip install -c constraints.txt -e '.[bench]'``.
Every fit returns an object with ``predict(obs) -> (action, None)`` on ``(T, d_s)`` arrays and
the fit's wall-clock seconds.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["EMFit", "fit_em", "OLSFit", "fit_ols", "BCFit", "fit_bc"]


def _standardise(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mu = X.mean(0)
    sd = X.std(0)
    return mu, np.where(sd > 0, sd, 1.0)


@dataclass
class EMFit:
    """``K (k, d_a, d_s)``, ``b (k, d_a)``, ``cov (k, d_a, d_a)`` in input units; the dynamax
    model and parameters (standardised units) for :meth:`states`."""

    K: np.ndarray
    b: np.ndarray
    cov: np.ndarray
    seconds: float
    log_probs: list[float]
    model: Any = field(repr=False, default=None)
    params: Any = field(repr=False, default=None)
    scale: tuple = field(repr=False, default=())

    def states(self, S: np.ndarray, A: np.ndarray) -> np.ndarray:
        """Most likely state sequence ``(T,)`` (Viterbi) of one held-out sequence."""
        mu_s, sd_s, mu_a, sd_a = self.scale
        z = self.model.most_likely_states(self.params, (A - mu_a) / sd_a, inputs=(S - mu_s) / sd_s)
        return np.asarray(z)


def fit_em(
    observations: Sequence[np.ndarray],
    actions: Sequence[np.ndarray],
    n_states: int,
    restarts: int = 3,
    n_iters: int = 50,
    seed: int = 0,
) -> EMFit:
    """EM for a switching linear regression told ``n_states`` (sequences concatenated)."""
    import jax.numpy as jnp
    import jax.random as jr
    from dynamax.hidden_markov_model import LinearRegressionHMM

    S, A = np.concatenate(observations), np.concatenate(actions)
    mu_s, sd_s = _standardise(S)
    mu_a, sd_a = _standardise(A)
    Ss, As = jnp.asarray((S - mu_s) / sd_s), jnp.asarray((A - mu_a) / sd_a)
    model = LinearRegressionHMM(n_states, S.shape[1], A.shape[1])
    t0 = time.perf_counter()
    best, log_probs = None, []
    for r in range(restarts):
        params, props = model.initialize(jr.PRNGKey(seed * 1000 + r))
        params, lps = model.fit_em(params, props, As, inputs=Ss, num_iters=n_iters,
                                   verbose=False)
        lp = float(lps[-1])
        log_probs.append(lp)
        if best is None or lp > best[0]:
            best = (lp, params)
    seconds = time.perf_counter() - t0
    params = best[1]
    W = np.asarray(params.emissions.weights)  # (k, d_a, d_s) standardised
    bb = np.asarray(params.emissions.biases)
    C = np.asarray(params.emissions.covs)
    K = sd_a[None, :, None] * W / sd_s[None, None, :]
    b = sd_a * (bb - np.einsum("kij,j->ki", W, mu_s / sd_s)) + mu_a
    cov = sd_a[None, :, None] * C * sd_a[None, None, :]
    return EMFit(K, b, cov, seconds, log_probs, model, params, (mu_s, sd_s, mu_a, sd_a))


@dataclass
class OLSFit:
    """One primitive ``a = K s + b`` by least squares: ``K (d_a, d_s)``, ``b (d_a,)``."""

    K: np.ndarray
    b: np.ndarray
    seconds: float

    def predict(self, obs: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        return np.asarray(obs) @ self.K.T + self.b, None


def fit_ols(observations: Sequence[np.ndarray], actions: Sequence[np.ndarray]) -> OLSFit:
    t0 = time.perf_counter()
    S, A = np.concatenate(observations), np.concatenate(actions)
    X = np.c_[S, np.ones(len(S))]
    B = np.linalg.lstsq(X, A, rcond=None)[0]
    return OLSFit(B[:-1].T, B[-1], time.perf_counter() - t0)


@dataclass
class BCFit:
    """A behaviour-cloned SB3 ``ActorCriticPolicy``; ``predict`` returns the mean action."""

    policy: Any
    scale: tuple
    seconds: float
    final_nll: float

    def predict(self, obs: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        import torch

        mu_s, sd_s, mu_a, sd_a = self.scale
        x = torch.as_tensor((np.atleast_2d(obs) - mu_s) / sd_s, dtype=torch.float32)
        with torch.no_grad():
            dist = self.policy.get_distribution(x)
            a = dist.mode() if deterministic else dist.sample()
        out = a.numpy().astype(np.float64) * sd_a + mu_a
        return (out[0] if np.ndim(obs) == 1 else out), None


def fit_bc(
    observations: Sequence[np.ndarray],
    actions: Sequence[np.ndarray],
    epochs: int = 40,
    batch_size: int = 256,
    lr: float = 1e-3,
    net_arch: Sequence[int] = (64, 64),
    seed: int = 0,
) -> BCFit:
    """Behaviour cloning by maximum likelihood (Adam on ``-log π(a|s)``)."""
    import gymnasium as gym
    import torch
    from stable_baselines3.common.policies import ActorCriticPolicy

    torch.manual_seed(seed)
    S, A = np.concatenate(observations), np.concatenate(actions)
    mu_s, sd_s = _standardise(S)
    mu_a, sd_a = _standardise(A)
    Ss = torch.as_tensor((S - mu_s) / sd_s, dtype=torch.float32)
    As = torch.as_tensor((A - mu_a) / sd_a, dtype=torch.float32)
    obs_space = gym.spaces.Box(-np.inf, np.inf, shape=(S.shape[1],), dtype=np.float32)
    act_space = gym.spaces.Box(-np.inf, np.inf, shape=(A.shape[1],), dtype=np.float32)
    t0 = time.perf_counter()
    policy = ActorCriticPolicy(obs_space, act_space, lr_schedule=lambda _: lr,
                               net_arch=list(net_arch))
    opt = torch.optim.Adam(policy.parameters(), lr=lr)
    gen = torch.Generator().manual_seed(seed)
    n = len(Ss)
    nll = float("nan")
    for _ in range(epochs):
        perm = torch.randperm(n, generator=gen)
        for i in range(0, n, batch_size):
            idx = perm[i:i + batch_size]
            _, log_prob, _ = policy.evaluate_actions(Ss[idx], As[idx])
            loss = -log_prob.mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            nll = loss.item()
    return BCFit(policy, (mu_s, sd_s, mu_a, sd_a), time.perf_counter() - t0, nll)
