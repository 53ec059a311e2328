"""The gate's duration limits (``ObservationGate`` ``min_duration`` / ``max_duration``,
``fit(duration_factor=...)``, ``SkillExtractor(gate_durations=...)``)."""

from __future__ import annotations

import numpy as np
import pytest

from primordial import ObservationGate, SkillExtractor
from primordial.gate import run_lengths


def _runs(z: np.ndarray) -> list[tuple[int, int]]:
    """``[(label, length)]`` of the runs of ``z``."""
    edges = np.flatnonzero(np.diff(z)) + 1
    return [(int(z[a]), int(b - a)) for a, b in zip(np.r_[0, edges], np.r_[edges, z.size],
                                                      strict=True)]


def _labels(rng: np.random.Generator, T: int) -> np.ndarray:
    """A left-to-right cycle 0 (long), 1 (20-30 steps), 2 (10-15 steps), repeated."""
    z, k = [], 0
    while len(z) < T:
        n = {0: rng.integers(100, 200), 1: rng.integers(20, 31), 2: rng.integers(10, 16)}[k]
        z += [k] * int(n)
        k = (k + 1) % 3
    return np.array(z[:T])


def _gate(duration_factor=None):
    rng = np.random.default_rng(0)
    z = _labels(rng, 3000)
    F = np.eye(3)[z] * 3.0 + 0.3 * rng.normal(size=(z.size, 3))
    return ObservationGate.fit([F], [z], 3, np.ones(3), duration_factor=duration_factor), F, z


def test_run_lengths_take_the_shortest_inner_run_and_the_longest_of_all():
    z = np.array([1, 0, 0, 0, 1, 1, 0, 0, 0, 0, 0, 2, 2])
    short, long_ = run_lengths([z, np.array([2])], 3)
    # label 1: runs 1 (cut by the start: not counted for the shortest) and 2 (inner)
    assert short.tolist() == [3, 2, 0] and long_.tolist() == [5, 2, 2]


def _chosen(gate: ObservationGate, F: np.ndarray, ood: bool = False) -> np.ndarray:
    """What the policy runs on ``F (T, d_f)``: filter, then :meth:`ObservationGate.choose`
    (``ood``: told where the features are out of distribution, as the policy does)."""
    state, choice, out = None, None, []
    for t in range(len(F)):
        state = gate.step(state, F[t:t + 1])
        flags = gate.out_of_distribution(F[t:t + 1]) if ood else None
        z, choice = gate.choose(state, choice, flags)
        out.append(int(z[0]))
    return np.array(out)


def test_without_limits_the_choice_is_the_most_probable_primitive():
    gate, F, _ = _gate()
    assert not gate.min_duration.any() and not gate.max_duration.any()
    assert gate.to_dict()["max_duration"] is None
    np.testing.assert_array_equal(_chosen(gate, F[:300]), gate.predict(F[:300]))


def test_limits_hold_whatever_the_features_say():
    """Features that say 'primitive 1' at every step: without limits the gate runs 1 for ever.
    With them it runs 1 for exactly its longest demonstrated run, hands over to the
    demonstrated successor (1 -> 2), and keeps out of 1 for the successor's shortest inner run
    (the features are against 2), then returns to 1: a cycle within the demonstrated range."""
    gate, _, z = _gate(duration_factor=1.0)
    short, long_ = run_lengths([z], 3)
    assert gate.min_duration.tolist() == short.tolist() and short[2] >= 10
    assert gate.max_duration.tolist() == long_.tolist() and long_[1] <= 30
    F = np.tile([0.0, 3.0, 0.0], (400, 1))
    runs = _runs(_chosen(gate, F))
    cycle = [(1, int(long_[1])), (2, int(short[2]))]
    assert len(runs) > 10 and runs[:-1] == (cycle * len(runs))[:len(runs) - 1]
    np.testing.assert_array_equal(gate.filter(F).argmax(1), 1)  # the filter is unchanged
    unlimited, _, _ = _gate()
    assert np.all(_chosen(unlimited, F) == 1)


def test_a_hand_over_leaves_even_when_the_features_lie_far_out():
    """Features far from every Gaussian (a bumper pressed from behind, on Wander): the
    log-posteriors differ by thousands of nats. At its limit the primitive is still handed
    over, and kept out for the successor's shortest run (it once handed over to itself, so a
    skill backing into a wall backed on for ever in runs of L)."""
    gate, _, _ = _gate(duration_factor=1.0)
    F = np.tile([0.0, 300.0, 0.0], (200, 1))
    log_post = np.sort(gate.step(None, F[:1])[0])
    assert log_post[-1] - log_post[-2] > 1e3
    runs = _runs(_chosen(gate, F))
    (p, n), (j, m) = runs[0], runs[1]
    assert n == gate.max_duration[p] and j != p and m >= gate.min_duration[j] > 1
    assert runs[2] == runs[0]  # then back: the features still say p


def test_after_a_hand_over_only_the_way_back_is_closed():
    """Handed over 1 -> 2, the gate may still go on to 0 at once if the features say so; only
    the return to 1 waits for 2's shortest run."""
    gate, _, _ = _gate(duration_factor=1.0)
    state = np.log(np.array([[0.1, 0.8, 0.1]]))
    z, choice = gate.choose(state, np.array([[1, gate.max_duration[1], -1]]))
    assert z[0] == 2 and choice[0].tolist() == [2, 1, 1]  # over the limit: to the successor
    z, nxt = gate.choose(np.log(np.array([[0.2, 0.7, 0.1]])), choice)
    assert z[0] == 0 and nxt[0].tolist() == [0, 1, -1]  # 1 is closed, 0 is not
    z, nxt = gate.choose(np.log(np.array([[0.05, 0.8, 0.15]])), choice)
    assert z[0] == 2 and nxt[0].tolist() == [2, 2, 1]


def test_limits_do_not_change_what_the_features_decide_within_them():
    gate, F, z = _gate(duration_factor=1.5)
    free, _, _ = _gate()
    ok = np.mean(_chosen(gate, F) == z)
    assert ok >= np.mean(free.predict(F) == z) - 0.01 and ok > 0.9


def test_choose_restarts_rows_and_limits_round_trip():
    gate, F, _ = _gate(duration_factor=1.0)
    again = ObservationGate.from_dict(gate.to_dict())
    assert again.max_duration.tolist() == gate.max_duration.tolist()
    assert again.min_duration.tolist() == gate.min_duration.tolist()
    state = again.step(None, np.repeat(F[:1], 2, axis=0))
    L = int(gate.max_duration[0])
    z, choice = again.choose(state, np.array([[0, L, -1], [-1, 0, -1]]))
    # row 0 has run 0 for its longest: handed over; row 1 restarts: the most probable, 1 step
    assert z[0] != 0 and choice[0, 2] == 0
    assert z[1] == np.argmax(state[1]) and choice[1].tolist() == [z[1], 1, -1]


def test_bad_limits_are_refused_with_the_fix():
    gate, F, z = _gate()
    with pytest.raises(ValueError, match="duration_factor"):
        ObservationGate.fit([F], [z], 3, np.ones(3), duration_factor=0.5)
    d = gate.to_dict()
    d["max_duration"], d["min_duration"] = [5, 5, 5], [10, 0, 0]
    with pytest.raises(ValueError, match="below min_duration"):
        ObservationGate.from_dict(d)
    d["max_duration"], d["min_duration"] = [5, -1, 5], None
    with pytest.raises(ValueError, match="non-negative whole"):
        ObservationGate.from_dict(d)


def test_extractor_option_reaches_the_gate_and_the_metadata():
    rng = np.random.default_rng(2)
    z = _labels(rng, 2000)
    S = np.eye(3)[z] + 0.05 * rng.normal(size=(z.size, 3))
    A = (S @ rng.normal(size=(3, 2))) + 0.01 * rng.normal(size=(z.size, 2))
    lib = SkillExtractor(gate_durations=1.0, fit="ls").fit([S], [A], labels=[z]).library_
    assert lib.metadata["gate_durations"] == 1.0
    assert lib.gate_model.max_duration.tolist() == run_lengths([z], 3)[1].tolist()


def test_partly_labelled_sequences_do_not_lower_the_shortest_runs():
    """Corrections: a sequence labelled only on the operator's steps (-1 elsewhere) with runs
    shorter than any demonstrated leaves the demonstration's shortest runs as they were; its
    longer runs still raise the longest. Alone (nothing fully labelled) its runs count."""
    rng = np.random.default_rng(3)
    z = _labels(rng, 2000)
    zc = np.full(400, -1)
    zc[100:112] = [0, 1, 1, 1, 2, 2, 0, 0, 0, 0, 0, 0]  # a takeover: 3 steps of 1, 2 of 2
    zc[200:260] = 1  # a 60-step run of 1: longer than any demonstrated (20-30)
    zc[260:262] = 2

    def fit(labels: list[np.ndarray]) -> ObservationGate:
        S = [np.eye(3)[np.maximum(lab, 0)] + 0.05 * rng.normal(size=(lab.size, 3))
             for lab in labels]
        A = [s @ np.array([[1.0, 0.0], [0.0, 1.0], [1.0, -1.0]]) for s in S]
        return SkillExtractor(gate_durations=1.0, fit="ls").fit(S, A, labels=labels
                                                                ).library_.gate_model

    demo_short, demo_long = run_lengths([z], 3)
    both = fit([z, zc])
    assert both.min_duration.tolist() == demo_short.tolist()
    assert both.max_duration[1] == 60 > demo_long[1]
    pieces = [zc[100:112], zc[200:262]]  # what the gate is fitted on: the labelled runs
    alone = fit([zc])
    assert alone.min_duration.tolist() == run_lengths(pieces, 3)[0].tolist()
    assert alone.min_duration[1] == 3


def test_out_of_distribution_is_the_chi_square_tail_of_the_nearest_gaussian():
    gate, F, _ = _gate(duration_factor=1.0)
    # the demonstrated features: about 1 in 1000 steps beyond the 0.999 quantile
    assert gate.out_of_distribution(F).mean() < 0.005
    assert gate.out_of_distribution(np.array([[0.0, 300.0, 0.0], [0.0, 3.0, 0.0]])).tolist() \
        == [True, False]


def test_out_of_distribution_the_demonstrated_successor_takes_over_and_holds():
    """Far-out features that favour one primitive p (a bumper pressed from behind): at p's
    limit the gate follows the demonstrated chain (p -> argmax_j A_pj) whatever they say,
    holds the successor while they stay out for at most L_p steps (or its own limit), and only
    then lets them choose again. Told nothing (the previous test) it hands p over to the
    successor the features favour and returns to p; within distribution nothing changes."""
    gate, _, _ = _gate(duration_factor=1.0)
    L, A = gate.max_duration, gate.transitions
    F = np.tile([0.0, 300.0, 0.0], (200, 1))
    runs = _runs(_chosen(gate, F, ood=True))
    p = runs[0][0]
    j = int(np.argmax(np.where(np.arange(3) == p, -1.0, A[p])))
    assert runs[0] == (p, L[p]) and runs[1] == (j, min(L[p], L[j]))
    told_nothing = _runs(_chosen(gate, F))
    assert told_nothing[1][0] != j and told_nothing[2] == told_nothing[0]  # the cycle
    calm, F_in, _ = _gate(duration_factor=1.0)
    np.testing.assert_array_equal(_chosen(calm, F_in[:600], ood=True), _chosen(calm, F_in[:600]))


def test_the_hold_ends_with_the_predecessor_s_longest_run():
    gate, _, _ = _gate(duration_factor=1.0)
    L = gate.max_duration
    state = np.log(np.array([[0.1, 0.8, 0.1]]))
    out = np.array([True])
    z, choice = gate.choose(state, np.array([[2, L[2], -1]]), out)
    assert z[0] == 0 and choice[0].tolist() == [0, 1, 2]  # 2 -> 0 by the chain (A_20)
    for c in range(1, L[2]):
        z, choice = gate.choose(state, choice, out)
        assert z[0] == 0 and choice[0, 1] == c + 1  # held: the features say 1
    z, _ = gate.choose(state, choice, out)
    assert z[0] == 1  # held for L_2 steps: the features choose again
    z, _ = gate.choose(state, np.array([[0, 1, 2]]), np.array([False]))
    assert z[0] == 1  # back in distribution: no hold
