"""Recognition with the training label process (transitions and first label, kept in the gate)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from primordial import ObservationGate, PrimitiveLibrary
from primordial.gate import label_process
from primordial.primitive import fit_primitive
from primordial.recognition import viterbi_hmm

K_G = np.array([[0.8, -0.3, 0.0, 0.0], [0.2, 0.5, 0.0, 0.0]])
K_A = K_G + np.array([[0.0, 0.0, 0.9, -0.4], [0.0, 0.0, 0.3, 0.7]])


def mating_like(rng: np.random.Generator, n: int) -> tuple[list, list, list]:
    """Episodes ``0 (approach) -> 1 (contact)``: channels 2-3 are excited only in a contact
    stretch, so the two controllers ``K_G``, ``K_A`` act alike on the approach and after it; the
    label switches a few steps into the contact and never back."""
    S, A, Z = [], [], []
    for _ in range(n):
        t_free = int(rng.integers(80, 160))
        t_sw = t_free + int(rng.integers(8, 15))
        t_contact = t_free + int(rng.integers(40, 60))
        t_end = t_contact + int(rng.integers(40, 80))
        s = np.zeros((t_end, 4))
        s[:, :2] = rng.normal(size=(t_end, 2))
        s[t_free:t_contact, 2:] = rng.normal(size=(t_contact - t_free, 2)) * 1.5
        z = (np.arange(t_end) >= t_sw).astype(int)
        a = np.where(z[:, None] == 0, s @ K_G.T, s @ K_A.T) + 0.05 * rng.normal(size=(t_end, 2))
        S.append(s + 0.01 * rng.normal(size=s.shape))
        A.append(a)
        Z.append(z)
    return S, A, Z


def library(S: list, A: list, Z: list) -> PrimitiveLibrary:
    F, Ac, z = np.concatenate(S), np.concatenate(A), np.concatenate(Z)
    fs, as_ = F.std(0), Ac.std(0)
    prims = [fit_primitive(F[z == k], Ac[z == k], fs, as_) for k in (0, 1)]
    return PrimitiveLibrary(prims, obs_keys=None, obs_dims=None, lags=(0,), feature_scale=fs,
                            action_scale=as_, thresholds=np.ones(2),
                            switch_penalty=float(np.log(len(z))), window=20,
                            gate_model=ObservationGate.fit(S, Z, 2, fs))


def test_label_process_counts_with_a_dirichlet_prior():
    A, pi0 = label_process([np.array([0, 0, 0, 1, 1]), np.array([0, 1, 1])], 2)
    # transitions 0->0: 2, 0->1: 2, 1->1: 2, 1->0: 0; each +1
    np.testing.assert_allclose(A, [[3 / 6, 3 / 6], [1 / 4, 3 / 4]])
    np.testing.assert_allclose(pi0, [3 / 4, 1 / 4])
    with pytest.raises(ValueError, match="labels must be in 0..1"):
        label_process([np.array([0, 2])], 2)


def test_viterbi_hmm_is_the_most_probable_path():
    rng = np.random.default_rng(3)
    T, k = 6, 3
    ll = rng.normal(size=(T, k))
    P = rng.dirichlet(np.ones(k), size=k)
    pi = rng.dirichlet(np.ones(k))

    def logp(path: tuple) -> float:
        return (np.log(pi[path[0]]) + sum(ll[t, s] for t, s in enumerate(path))
                + sum(np.log(P[a, b]) for a, b in zip(path[:-1], path[1:], strict=True)))

    best = max(itertools.product(range(k), repeat=T), key=logp)
    np.testing.assert_array_equal(viterbi_hmm(ll, np.log(P), np.log(pi)), best)


def test_label_process_tells_apart_labels_whose_controllers_act_alike():
    rng = np.random.default_rng(11)
    lib = library(*mating_like(rng, 16))
    S, A, Z = mating_like(rng, 10)
    z = np.concatenate(Z)
    got = np.concatenate([lib.recognize(s, a, novelty=False).labels for s, a in zip(S, A,
                                                                                   strict=True)])
    plain = np.concatenate([lib.recognize(s, a, novelty=False, temporal=False).labels
                            for s, a in zip(S, A, strict=True)])
    # where the controllers differ (the contact stretch) both are right; elsewhere only the
    # temporal model knows that an episode starts with 0 and never goes back
    assert np.mean(got == z) > 0.99
    assert np.mean(plain == z) < np.mean(got == z) - 0.01


def test_gate_file_keeps_the_label_process_and_reads_older_files():
    rng = np.random.default_rng(5)
    gate = library(*mating_like(rng, 6)).gate_model
    again = ObservationGate.from_dict(gate.to_dict())
    np.testing.assert_array_equal(again.transitions, gate.transitions)
    np.testing.assert_array_equal(again.initial, gate.initial)
    assert gate.transitions[1, 0] < 0.01 and gate.initial[0] > 0.8
    old = {k: v for k, v in gate.to_dict().items() if k not in ("transitions", "initial")}
    legacy = ObservationGate.from_dict(old)  # a file written before the label process
    np.testing.assert_allclose(np.diag(legacy.transitions), legacy.stay)
    np.testing.assert_allclose(legacy.initial, np.exp(legacy.log_prior))
    bad = {**gate.to_dict(), "transitions": [[0.5, 0.6], [0.5, 0.5]]}
    with pytest.raises(ValueError, match="summing to 1"):
        ObservationGate.from_dict(bad)
