"""SkillExtractor's optional ``rank=`` and ``gate_keys=`` (defaults: today's behaviour)."""

from __future__ import annotations

import numpy as np
import pytest

from primordial import PrimitiveLibrary, PrimordialError, SkillExtractor
from primordial.data import robust_scale
from primordial.gate import ObservationGate
from primordial.primitive import fit_primitive
from primordial.synthetic import make_primitives, simulate


@pytest.fixture(scope="module")
def low_rank():
    """One primitive whose 8 sensors are excited in 3 directions (30 dB noise elsewhere)."""
    rng = np.random.default_rng(3)
    truth = make_primitives(rng, 1, 8, 2, rank=3)
    S, A, _ = simulate(rng, truth, 1500, snr_db=30)
    return S[0], A[0]


def _fit(S, A, rank):
    return fit_primitive(S, A, robust_scale(S)[0], robust_scale(A)[0], rank=rank)


def test_rank_default_is_the_gap_full_keeps_every_direction(low_rank):
    S, A = low_rank
    assert _fit(S, A, None).rank_ == 3  # the gap rule, as before
    full = _fit(S, A, "full")
    assert full.rank_ == 8 and full.excited_directions_.shape == (8, 8)
    assert _fit(S, A, 5).rank_ == 5


def test_rank_full_is_capped_by_the_steps_and_bad_ranks_are_refused(low_rank):
    S, A = low_rank
    assert _fit(S[:6], A[:6], "full").rank_ <= 5  # 6 centred steps span at most 5 directions
    for bad in (0, 9, "all", 2.0, True):
        with pytest.raises(PrimordialError, match="rank="):
            _fit(S, A, bad)
    with pytest.raises(PrimordialError, match="needs at least"):
        _fit(S[:6], A[:6], 7)


def test_extractor_rank_option_reaches_every_primitive_and_the_file(low_rank, tmp_path):
    S, A = low_rank
    z = (np.arange(len(S)) // 300) % 2
    default = SkillExtractor().fit([S], [A], labels=[z]).library_
    full = SkillExtractor(rank="full").fit([S], [A], labels=[z]).library_
    assert [p.rank_ for p in default] == [3, 3]
    # 750 steps each: every direction but, at most, one the graph check drops (MIN_GRAPH_SV)
    ranks = [p.rank_ for p in full]
    assert min(ranks) >= 7
    back = PrimitiveLibrary.load(full.save(tmp_path / "lib.json"))
    assert back.metadata["rank"] == "full" and [p.rank_ for p in back] == ranks
    assert np.allclose(back[0].K_, full[0].K_)


@pytest.fixture(scope="module")
def two_keys():
    """Dict observations: ``a`` (3,) the same for both labels, ``b`` (2,) tells them apart."""
    rng = np.random.default_rng(5)
    obs, acts, labels = [], [], []
    for _ in range(3):
        z = (np.arange(600) // 150) % 2
        b = np.c_[z, 1 - z] + 0.05 * rng.normal(size=(600, 2))
        a = rng.normal(size=(600, 3))
        obs.append({"a": a, "b": b})
        acts.append(np.c_[a[:, 0] * (1 + z), a[:, 1] - z] + 0.01 * rng.normal(size=(600, 2)))
        labels.append(z)
    return obs, acts, labels


def test_gate_keys_restrict_the_gate_to_those_features(two_keys, tmp_path):
    obs, acts, labels = two_keys
    lib = SkillExtractor(obs_keys=["a", "b"], lags=[0, 2], gate_keys=["b"]).fit(
        obs, acts, labels=labels).library_
    g = lib.gate_model
    # φ = [a_t, b_t, a_(t-2), b_(t-2)]: b at columns 3, 4 and 8, 9
    assert g.features.tolist() == [3, 4, 8, 9] and g.means.shape == (2, 4)
    F = lib.features(obs[0])
    z0 = g.predict(F)
    assert np.mean(z0 == labels[0]) > 0.95
    F2 = F.copy()
    F2[:, [0, 1, 2, 5, 6, 7]] = 100.0 * np.random.default_rng(0).normal(size=(len(F), 6))
    assert np.array_equal(g.predict(F2), z0)  # the other key cannot move the gate
    back = PrimitiveLibrary.load(lib.save(tmp_path / "lib.json"))
    assert back.gate_model.features.tolist() == [3, 4, 8, 9]
    assert back.metadata["gate_keys"] == ["b"]
    policy = back.policy()
    a, _ = policy.predict({"a": obs[0]["a"][0], "b": obs[0]["b"][0]})
    assert a.shape == (2,)


def test_gate_keys_default_reads_every_feature_and_old_files_load(two_keys):
    obs, acts, labels = two_keys
    lib = SkillExtractor(obs_keys=["a", "b"]).fit(obs, acts, labels=labels).library_
    assert lib.gate_model.features is None and lib.gate_model.means.shape == (2, 5)
    d = lib.to_dict()
    assert d["gate"]["features"] is None
    del d["gate"]["features"]  # a version-2 file written before the field existed
    old = PrimitiveLibrary.from_dict(d)
    assert old.gate_model.features is None
    assert np.array_equal(old.gate(obs[0]), lib.gate(obs[0]))


def test_gate_keys_errors_say_what_to_do(two_keys):
    obs, acts, labels = two_keys
    with pytest.raises(PrimordialError, match="not among the observation keys"):
        SkillExtractor(obs_keys=["a", "b"], gate_keys=["c"]).fit(obs, acts, labels=labels)
    with pytest.raises(PrimordialError, match="non-empty list"):
        SkillExtractor(obs_keys=["a", "b"], gate_keys="b").fit(obs, acts, labels=labels)
    with pytest.raises(ValueError, match="feature index"):
        ObservationGate.fit([np.zeros((4, 3))], [np.array([0, 0, 1, 1])], 2, np.ones(3), [3])
