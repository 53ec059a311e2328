"""Synthetic switching demonstrations with a known truth (for tests and benchmarks).

Primitive ``j`` acts as ``a* = K_j s* + b_j`` on a sensor signal ``s* = μ_j + E_j ξ`` whose
excitation ``ξ (r_j,)`` is a smooth AR(1) process of unit variance (``E_j (d_s, r_j)``: the
excited directions; ``r_j = d_s`` for full excitation). The recorded ``s = s* + n_s`` and
``a = a* + n_a`` carry white noise whose standard deviation per channel is the channel's signal
standard deviation (pooled over the primitives, from the truth) times ``10^(-snr_db/20)`` (an
operator's command and a gauge reading are both noisy). The controller may also depend on the
past: ``a* = K_j s*_t + K'_j s*_(t-lag) + b_j``.
Channel units: ``obs_units (d_s,)`` and ``act_units (d_a,)`` multiply the channels, so the truth
in input units is ``diag(act_units) K diag(obs_units)⁻¹``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SwitchingTruth", "make_primitives", "simulate"]


@dataclass
class SwitchingTruth:
    """Known primitives: ``K (k, d_a, d_s)``, ``b (k, d_a)``, ``mu (k, d_s)``,
    ``E (k, d_s, r)`` excitation, optional ``K_lag (k, d_a, d_s)`` on ``s_(t-lag)``."""

    K: np.ndarray
    b: np.ndarray
    mu: np.ndarray
    E: list[np.ndarray]
    K_lag: np.ndarray | None = None
    lag: int = 1

    @property
    def n_primitives(self) -> int:
        return self.K.shape[0]

    def signal_std(self, smooth: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
        """Per-channel standard deviations ``(d_s,)``, ``(d_a,)`` of the noise-free signals,
        pooled over the primitives with equal weight (the scale the SNR refers to)."""
        k = self.n_primitives
        ms, vs, ma, va = [], [], [], []
        for j in range(k):
            C = self.E[j] @ self.E[j].T
            m_a = self.K[j] @ self.mu[j] + self.b[j]
            C_a = self.K[j] @ C @ self.K[j].T
            if self.K_lag is not None:
                m_a = m_a + self.K_lag[j] @ self.mu[j]
                cross = smooth**self.lag * self.K[j] @ C @ self.K_lag[j].T
                C_a = C_a + self.K_lag[j] @ C @ self.K_lag[j].T + cross + cross.T
            ms.append(self.mu[j])
            vs.append(np.diag(C))
            ma.append(m_a)
            va.append(np.diag(C_a))

        def pooled(means: list, variances: list) -> np.ndarray:
            m = np.array(means)
            return np.sqrt(np.mean(np.array(variances) + m**2, 0) - m.mean(0) ** 2)

        return pooled(ms, vs), pooled(ma, va)


def make_primitives(rng: np.random.Generator, k: int, d_s: int, d_a: int,
                    rank: int | None = None, lag_gain: float = 0.0,
                    lag: int = 1, context: float = 2.0) -> SwitchingTruth:
    """``k`` random primitives; ``rank`` excited directions each (default all ``d_s``)."""
    K = rng.normal(size=(k, d_a, d_s)) / np.sqrt(d_s)
    b = rng.normal(size=(k, d_a)) * 0.5
    mu = rng.normal(size=(k, d_s)) * context / np.sqrt(d_s)
    r = d_s if rank is None else rank
    E = [np.linalg.qr(rng.normal(size=(d_s, r)))[0] for _ in range(k)]
    K_lag = rng.normal(size=(k, d_a, d_s)) * lag_gain / np.sqrt(d_s) if lag_gain else None
    return SwitchingTruth(K, b, mu, E, K_lag, lag)


def simulate(
    rng: np.random.Generator,
    truth: SwitchingTruth,
    n_steps: int,
    snr_db: float | None = 30.0,
    dwell: tuple[int, int] = (100, 400),
    n_sequences: int = 1,
    smooth: float = 0.9,
    obs_units: np.ndarray | None = None,
    act_units: np.ndarray | None = None,
    primitives: list[int] | None = None,
    sensor_noise: bool = True,
) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """``([S_i (T_i, d_s)], [A_i (T_i, d_a)], [z_i (T_i,)])`` switching among ``primitives``
    (default all), ``n_steps`` in total split into ``n_sequences``; ``snr_db=None``: no noise;
    ``sensor_noise=False``: noise on the actions only (the case least squares is made for)."""
    k, d_a, d_s = truth.K.shape
    use = list(range(k)) if primitives is None else list(primitives)
    lengths = np.full(n_sequences, n_steps // n_sequences)
    lengths[: n_steps % n_sequences] += 1
    S_out, A_out, z_out = [], [], []
    sd_s, sd_a = truth.signal_std(smooth)
    for T in lengths:
        z = np.empty(T, dtype=int)
        t, prev = 0, -1
        while t < T:
            choices = [j for j in use if j != prev] or use
            j = int(rng.choice(choices))
            d = int(rng.integers(dwell[0], dwell[1] + 1))
            z[t: t + d] = j
            t += d
            prev = j
        S = np.empty((T, d_s))
        A = np.empty((T, d_a))
        xi_state = {j: rng.normal(size=truth.E[j].shape[1]) for j in use}
        innov = np.sqrt(1 - smooth**2)
        for t in range(T):
            j = z[t]
            xi_state[j] = smooth * xi_state[j] + innov * rng.normal(size=xi_state[j].shape)
            S[t] = truth.mu[j] + truth.E[j] @ xi_state[j]
        for t in range(T):
            j = z[t]
            A[t] = truth.K[j] @ S[t] + truth.b[j]
            if truth.K_lag is not None:
                A[t] += truth.K_lag[j] @ S[max(t - truth.lag, 0)]
        if snr_db is not None:
            gain = 10 ** (-snr_db / 20)
            if sensor_noise:
                S = S + rng.normal(size=S.shape) * sd_s * gain
            A = A + rng.normal(size=A.shape) * sd_a * gain
        if obs_units is not None:
            S = S * obs_units
        if act_units is not None:
            A = A * act_units
        S_out.append(S)
        A_out.append(A)
        z_out.append(z)
    return S_out, A_out, z_out
