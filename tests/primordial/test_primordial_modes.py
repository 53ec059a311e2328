"""A label whose runs act in separate ways becomes one primitive per way (``primordial.modes``,
``SkillExtractor(split_modes=...)``)."""

import numpy as np
import pytest

from primordial import PrimitiveLibrary, PrimordialError, SkillExtractor
from primordial.modes import label_runs, split_modes

CRUISE, TURN, BACK = 0, 1, 2


def _escapes(seed: int = 0, sides: tuple[int, ...] = (1, -1, 1, -1), noise: float = 0.05):
    """Observations ``S (T, 3)``, wheel actions ``A (T, 2)`` and labels ``z (T,)``: cruise
    steering with what it sees, then per escape a back-up and a turn in place to the side of
    ``sides`` (+1 left, -1 right) held for the whole turn whatever is seen."""
    rng = np.random.default_rng(seed)
    S, A, z = [], [], []
    for side in sides:
        s = rng.uniform(-1, 1, (120, 3))
        S.append(s)
        A.append(np.c_[0.4 + 0.2 * s[:, 0] - 0.2 * s[:, 1], 0.4 + 0.2 * s[:, 0] + 0.2 * s[:, 1]])
        z.append(np.full(120, CRUISE))
        S.append(rng.uniform(-1, 1, (15, 3)))
        A.append(np.full((15, 2), -0.4))
        z.append(np.full(15, BACK))
        S.append(rng.uniform(-1, 1, (25, 3)))
        A.append(np.tile([-0.5 * side, 0.5 * side], (25, 1)))
        z.append(np.full(25, TURN))
    S, A, z = np.concatenate(S), np.concatenate(A), np.concatenate(z)
    return S, A + noise * rng.standard_normal(A.shape), z


def test_label_runs_are_the_maximal_stretches_of_one_label():
    z = np.array([0, 0, 1, 1, 1, -1, 1, 0])
    assert label_runs(z) == [(0, 0, 2), (1, 2, 5), (1, 6, 7), (0, 7, 8)]
    assert label_runs(np.zeros(0, dtype=int)) == []


def test_turns_to_either_side_split_and_a_steering_cruise_stays_whole():
    S, A, z = _escapes()
    new, names, parents = split_modes([z], [A], ["cruise", "turn", "back"], 8.0)
    assert names == ["cruise", "turn/1", "turn/2", "back"] and parents == [0, 1, 1, 2]
    w = (A[:, 1] - A[:, 0]) / 2  # turn rate
    turn_rates = [w[new[0] == k] for k in (1, 2)]
    assert all(len(t) == 50 for t in turn_rates)
    # each way holds one side only, and the ways are ordered along a fixed-sign axis
    assert {np.sign(t).mean().round() for t in turn_rates} == {-1.0, 1.0}
    # the order does not follow the SVD's arbitrary sign: turning right first, turn/1 is the
    # same side
    _, A2, z2 = _escapes(seed=1, sides=(-1, 1, -1, 1))
    new2 = split_modes([z2], [A2], ["cruise", "turn", "back"], 8.0)[0]
    w2 = (A2[:, 1] - A2[:, 0]) / 2
    assert np.sign(w2[new2[0] == 1].mean()) == np.sign(turn_rates[0].mean())
    assert np.array_equal(new[0] == 0, z == CRUISE) and np.array_equal(new[0] == 3, z == BACK)


def test_ways_closer_than_the_separation_stay_one_label():
    S, A, z = _escapes(sides=(1, 1, 1, 1))
    turn = np.flatnonzero(z == TURN)
    A[turn[:50]] += 0.1  # two turn speeds 0.1 apart: 2 within-run sigmas, one way
    new, names, _ = split_modes([z], [A], ["cruise", "turn", "back"], 8.0)
    assert names == ["cruise", "turn", "back"] and np.array_equal(new[0], z)
    # a run shorter than min_steps is no evidence of a way
    S, A, z = _escapes(sides=(1, 1, -1, -1))
    assert split_modes([z], [A], ["c", "t", "b"], 8.0, min_steps=26)[1] == ["c", "t", "b"]
    assert split_modes([z], [A], ["c", "t", "b"], 8.0, min_steps=25)[1] == ["c", "t/1", "t/2", "b"]
    # a way shown once is a way: one turn to the right among three to the left
    S, A, z = _escapes(sides=(1, 1, 1, -1))
    assert split_modes([z], [A], ["c", "t", "b"], 8.0)[1] == ["c", "t/1", "t/2", "b"]


def test_blips_at_switches_join_the_nearest_way():
    """1-step cruise runs acting like the turn around them do not make a cruise way."""
    S, A, z = _escapes()
    z, A = z.copy(), A.copy()
    cruise = z == CRUISE
    A[cruise] = 0.4 + 0.02 * np.random.default_rng(1).standard_normal((cruise.sum(), 2))
    turns = np.flatnonzero(np.diff((z == TURN).astype(int)) == -1)  # last step of each turn
    for t in turns[:3]:
        z[t - 3] = CRUISE  # a 1-step cruise inside the turn, acting as the turn does
    names = ["cruise", "turn", "back"]
    # counted as runs, the blips would be a cruise way of their own
    assert split_modes([z], [A], names, 8.0, min_steps=1)[1][:2] == ["cruise/1", "cruise/2"]
    new, ways, _ = split_modes([z], [A], names, 8.0)
    assert ways == ["cruise", "turn/1", "turn/2", "back"]
    assert np.array_equal(new[0] == 0, z == CRUISE)


def test_unlabelled_steps_stay_unlabelled_and_bad_separations_are_refused():
    S, A, z = _escapes()
    z = z.copy()
    z[:60] = -1
    new, _, _ = split_modes([z], [A], ["cruise", "turn", "back"], 8.0)
    assert np.all(new[0][:60] == -1) and np.all(new[0][60:] >= 0)
    for bad in (0, -1, np.nan):
        with pytest.raises(ValueError, match="separation"):
            split_modes([z], [A], ["cruise", "turn", "back"], bad)


def test_the_extractor_fits_one_turning_primitive_per_side():
    """One primitive over both sides predicts hardly any turn; one per side turns as shown."""
    S, A, z = _escapes()
    names = np.array(["cruise", "turn", "back"])[z]
    whole = SkillExtractor(fit="ls").fit([S], [A], labels=[names]).library_
    ways = SkillExtractor(fit="ls", split_modes=8.0).fit([S], [A], labels=[names]).library_
    assert [p.name for p in whole] == ["cruise", "back", "turn"]  # first seen first
    assert [p.name for p in ways] == ["cruise", "back", "turn/1", "turn/2"]
    assert ways.metadata["split_modes"] == 8.0
    probe = np.random.default_rng(5).uniform(-1, 1, (200, 3))
    rate = [np.mean(np.abs(np.diff(p.predict(probe)[0], axis=1))) / 2
            for p in (whole[2], *ways[2:4])]
    assert rate[0] < 0.15 and min(rate[1:]) > 0.4
    assert [p.name for p in PrimitiveLibrary.from_dict(ways.to_dict())] == [p.name for p in ways]
    with pytest.raises(PrimordialError, match="give labels"):
        SkillExtractor(split_modes=8.0, lags=0).fit([S], [A])
