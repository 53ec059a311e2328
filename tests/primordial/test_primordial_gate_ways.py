"""Ways of one label in the observation gate (``ObservationGate(groups=)``, from
``SkillExtractor(split_modes=)``): each way's Gaussian with its label's as a prior counted in
runs, the label chain in the filter, the way chosen at the label's entry and held."""

import numpy as np
import pytest

import primordial.gate as gate_module
from primordial import ObservationGate

CRUISE, BACK, LEFT, RIGHT = 0, 1, 2, 3


def _runs(seed: int = 0):
    """Features ``[F (T, 2)]`` and labels ``[z (T,)]``: cruise near 0, back near (3, 0), then a
    turn near (0, 3) done left or right (the side not in the features), cruise again."""
    rng = np.random.default_rng(seed)
    F, z = [], []
    for side in (LEFT, RIGHT, LEFT, LEFT, RIGHT, LEFT):
        for label, centre, n in ((CRUISE, (0, 0), 60), (BACK, (3, 0), 10), (side, (0, 3), 15)):
            F.append(np.asarray(centre) + 0.3 * rng.standard_normal((n, 2)))
            z.append(np.full(n, label))
    return [np.concatenate(F + [rng.standard_normal((30, 2)) * 0.3])], \
        [np.concatenate(z + [np.zeros(30, dtype=int)])]


def _gates(**kw):
    F, z = _runs()
    ways = ObservationGate.fit(F, z, 4, np.ones(2), groups=[0, 1, 2, 2], **kw)
    merged = [np.minimum(zi, 2) for zi in z]  # the label chain: turn either way is one state
    whole = ObservationGate.fit(F, merged, 3, np.ones(2), **kw)
    return ways, whole, F


def test_each_way_has_its_own_gaussian_with_its_label_as_a_prior_of_one_run():
    ways, whole, F = _gates()
    z = _runs()[1][0]
    for way, runs in ((LEFT, 4), (RIGHT, 2)):  # shown 4 and 2 times
        w = runs / (runs + gate_module.WAY_PRIOR_RUNS)
        own = F[0][z == way].mean(0)
        np.testing.assert_allclose(ways.means[way], w * own + (1 - w) * whole.means[2],
                                   rtol=1e-12)
    np.testing.assert_allclose(ways.means[:2], whole.means[:2], rtol=1e-12)  # not ways: as is
    P = np.exp(ways._logP)
    np.testing.assert_allclose(P.sum(1), 1.0)
    assert P[LEFT, RIGHT] < 1e-200 and P[RIGHT, LEFT] < 1e-200  # ways never follow each other
    np.testing.assert_allclose(P[BACK, LEFT] + P[BACK, RIGHT], np.exp(whole._logP)[BACK, 2])
    assert ObservationGate.from_dict(ways.to_dict()).groups.tolist() == [0, 1, 2, 2]
    assert whole.to_dict()["groups"] is None  # files without ways stay as they were


def _two_contexts(jam_run: bool, seed: int = 1):
    """Cruise near 0 (spread 0.2), back near (3, -3), and a turn done in two ways: after
    backing off, near (0.4, 0.4) (spread 0.1, 6 runs), and against a wall, near (6, 6) (spread
    1, 6 runs); with ``jam_run``, one more way shown once, exactly where cruise is (features 0)."""
    rng = np.random.default_rng(seed)
    F, z = [], []
    for _ in range(6):
        for label, centre, spread in ((CRUISE, 0.0, 0.2), (BACK, (3.0, -3.0), 0.3),
                                      (LEFT, 0.4, 0.1), (CRUISE, 0.0, 0.2), (RIGHT, 6.0, 1.0)):
            F.append(np.asarray(centre) + spread * rng.standard_normal((20, 2)))
            z.append(np.full(20, label))
    if jam_run:
        F.append(np.zeros((20, 2)))
        z.append(np.full(20, 4))
    return [np.concatenate(F)], [np.concatenate(z)]


def _label_posterior(gate, f) -> np.ndarray:
    """``(G,)`` the labels' probabilities after 30 steps at features ``f``."""
    state = None
    for _ in range(30):
        state = gate.step(state, np.asarray(f, float)[None])
    return np.bincount(gate.groups, weights=gate.posterior(state)[0])


def test_a_way_shown_in_many_runs_is_recognised_where_the_shared_gaussian_is_not():
    F, z = _two_contexts(jam_run=False)
    ways = ObservationGate.fit(F, z, 4, np.ones(2), groups=[0, 1, 2, 2])
    shared = ObservationGate.fit(F, [np.where(zi == RIGHT, LEFT, zi) for zi in z], 4,
                                 np.ones(2), groups=[0, 1, 2, 2])
    after_backing = [0.4, 0.4]
    assert _label_posterior(ways, after_backing)[2] > 0.99
    assert _label_posterior(shared, after_backing)[0] > 0.9  # one broad turn loses to cruise
    assert _label_posterior(ways, [0.0, 0.0])[0] > 0.99


def test_a_way_shown_once_stays_near_its_label_and_does_not_win_where_cruise_is(monkeypatch):
    F, z = _two_contexts(jam_run=True)
    groups = [0, 1, 2, 2, 2]
    ways = ObservationGate.fit(F, z, 5, np.ones(2), groups=groups)
    assert _label_posterior(ways, [0.0, 0.0])[0] > 0.9
    monkeypatch.setattr(gate_module, "WAY_PRIOR_RUNS", 0.0)  # each way fitted apart
    apart = ObservationGate.fit(F, z, 5, np.ones(2), groups=groups)
    assert _label_posterior(apart, [0.0, 0.0])[2] > 0.9  # the one jam run wins over cruise


def test_the_way_is_chosen_on_entry_and_held_for_the_label_run():
    ways, _, _ = _gates()
    # demonstrated: back -> left 4 times, back -> right twice
    assert ways.transitions[BACK, LEFT] > ways.transitions[BACK, RIGHT]
    seq = np.r_[np.zeros((5, 2)), np.tile([3.0, 0.0], (5, 1)), np.tile([0.0, 3.0], (12, 1))]
    state, choice, chosen = None, None, []
    for f in seq:
        state = ways.step(state, f[None])
        z, choice = ways.choose(state, choice)
        chosen.append(int(z[0]))
    assert chosen[:5] == [CRUISE] * 5 and chosen[5:10] == [BACK] * 5
    assert chosen[10:] == [LEFT] * 12  # the most frequent way after back, for the whole turn
    # entered from the right way's own run, it is held however the filter splits the two
    held = ways._pick(np.log([[0.1, 0.1, 0.5, 0.3]]), np.array([RIGHT]))
    assert held.tolist() == [RIGHT]
    assert ways._pick(np.log([[0.5, 0.1, 0.25, 0.15]]), np.array([RIGHT])).tolist() == [CRUISE]
    # two ways summed beat a label neither way beats alone
    assert ways._pick(np.log([[0.4, 0.0001, 0.3, 0.2999]]), np.array([BACK])).tolist() == [LEFT]


def test_a_limit_hands_the_label_over_not_the_other_way():
    ways, _, _ = _gates(duration_factor=1.0)
    assert ways.max_duration[LEFT] == ways.max_duration[RIGHT] == 15
    turn = np.tile([0.0, 3.0], (40, 1))  # features that say "turn" for ever
    state, choice, chosen = None, None, []
    for f in np.r_[np.tile([3.0, 0.0], (3, 1)), turn]:
        state = ways.step(state, f[None])
        z, choice = ways.choose(state, choice)
        chosen.append(int(z[0]))
    run = chosen[3:]
    assert run[:15] == [LEFT] * 15
    assert run[15] not in (LEFT, RIGHT)  # handed over to another label at the limit


def test_bad_groups_are_refused():
    F, z = _runs()
    for bad in ([0, 1, 2], [0, 1, 3, 3], [0.0, 1.0, 2.0, 2.0]):
        with pytest.raises(ValueError, match="groups"):
            ObservationGate.fit(F, z, 4, np.ones(2), groups=bad)


def test_offline_prediction_picks_labels_then_holds_the_way():
    ways, whole, F = _gates()
    z = ways.predict(F[0])
    label = np.minimum(z, 2)
    np.testing.assert_array_equal(label, whole.predict(F[0]))
    turning = np.flatnonzero(label == 2)
    starts = turning[np.r_[True, np.diff(turning) > 1]]
    for a in starts:  # one way for each whole turn run
        b = a
        while b + 1 < len(z) and label[b + 1] == 2:
            b += 1
        assert len(set(z[a:b + 1].tolist())) == 1
