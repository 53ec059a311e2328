"""Ways of one label in the observation gate (``ObservationGate(groups=)``, from
``SkillExtractor(split_modes=)``): a shared Gaussian, the label chain's probabilities, the way
chosen at the label's entry and held."""

import numpy as np
import pytest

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


def test_ways_share_their_label_gaussian_and_the_filter_is_the_label_chain():
    ways, whole, F = _gates()
    assert np.array_equal(ways.means[LEFT], ways.means[RIGHT])
    np.testing.assert_allclose(ways.means[:3], whole.means, rtol=1e-12)
    P = np.exp(ways._logP)
    np.testing.assert_allclose(P.sum(1), 1.0)
    assert P[LEFT, RIGHT] < 1e-200 and P[RIGHT, LEFT] < 1e-200  # ways never follow each other
    post = ways.filter(F[0])
    label = np.c_[post[:, :2], post[:, 2] + post[:, 3]]
    np.testing.assert_allclose(label, whole.filter(F[0]), atol=1e-9)
    assert ObservationGate.from_dict(ways.to_dict()).groups.tolist() == [0, 1, 2, 2]
    assert whole.to_dict()["groups"] is None  # files without ways stay as they were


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
