"""The demonstrator's reaction delay (``primordial.reaction``,
``SkillExtractor(reaction_delay=...)``): observations paired with the actions they caused."""

import numpy as np
import pytest

from primordial import PrimordialError, SkillExtractor
from primordial.reaction import estimate_reaction_delay, shift_pairs

K_TRUE = np.array([[0.8, -0.5, 0.0], [0.3, 0.6, -0.4]])


def _operator(delay: int, seed: int = 0, T: int = 1500, noise: float = 0.02):
    """A smooth observation ``S (T, 3)`` (AR(1), correlation 0.9 per step) and an operator
    acting on it ``delay`` steps late: ``a_t = K s_(t-delay) + 0.1`` (two labels, one gain)."""
    rng = np.random.default_rng(seed)
    S = np.zeros((T, 3))
    for t in range(1, T):
        S[t] = 0.9 * S[t - 1] + 0.3 * rng.standard_normal(3)
    seen = np.r_[np.repeat(S[:1], delay, axis=0), S[:T - delay]] if delay else S
    A = seen @ K_TRUE.T + 0.1 + noise * rng.standard_normal((T, 2))
    z = (np.arange(T) // 150) % 2
    return S, A, z


def test_the_held_out_fit_finds_the_delay_the_operator_acted_with():
    for delay in (0, 3, 7):
        S, A, z = _operator(delay, seed=delay)
        d, table = estimate_reaction_delay([S], [A], [z], np.ones(3), 1e-3)
        assert d == delay, table
        assert table[delay] < 0.5 * min(v for k, v in table.items() if k != delay)


def test_shifted_pairs_recover_the_operator_and_the_unshifted_fit_does_not():
    S, A, z = _operator(5)
    kw = {"fit": "ls", "ridge": 0.0, "novelty_folds": 0}  # no shrinkage: the gains as fitted
    plain = SkillExtractor(**kw).fit([S], [A], labels=[z]).library_
    auto = SkillExtractor(reaction_delay="auto", **kw).fit([S], [A], labels=[z])
    assert auto.reaction_delays_.tolist() == [5]
    assert auto.library_.metadata["reaction_delays"] == {"0": 5}
    for p_plain, p_auto in zip(plain, auto.library_, strict=True):
        assert np.linalg.norm(p_auto.K_ - K_TRUE) < 0.02  # noise 0.02: standard errors ~0.001
        assert np.linalg.norm(p_plain.K_ - K_TRUE) > 0.3  # the gains of a stale observation
    # labels_ keeps each sequence's length: the last d steps have no action paired
    assert auto.labels_[0].shape == (len(z),) and np.all(auto.labels_[0][-5:] == -1)


def test_each_group_gets_its_own_delay():
    (S1, A1, z1), (S2, A2, z2) = _operator(2, seed=1), _operator(6, seed=2)
    ext = SkillExtractor(fit="ls", reaction_delay="auto", novelty_folds=0).fit(
        [S1, S2], [A1, A2], labels=[z1, z2], delay_groups=["demo", "corrections"])
    assert ext.reaction_delays_.tolist() == [2, 6]
    assert ext.diagnostics_["reaction_delay"]["delays"] == {"demo": 2, "corrections": 6}


def test_a_given_delay_is_used_as_is_and_shift_pairs_aligns_the_arrays():
    S, A, z = _operator(4)
    ext = SkillExtractor(fit="ls", reaction_delay=4, novelty_folds=0).fit([S], [A], labels=[z])
    assert ext.reaction_delays_.tolist() == [4]
    F, A2, z2 = shift_pairs(S, A, z, 4)
    assert F.shape[0] == A2.shape[0] == z2.shape[0] == len(z) - 4
    assert np.array_equal(A2[0], A[4]) and np.array_equal(F[0], S[0])


@pytest.mark.parametrize("bad", [-1, 2.5, "soon", True])
def test_a_bad_delay_says_what_to_give(bad):
    S, A, z = _operator(0, T=300)
    with pytest.raises(PrimordialError, match="reaction_delay"):
        SkillExtractor(fit="ls", reaction_delay=bad).fit([S], [A], labels=[z])


def test_without_labels_or_with_too_few_steps_it_is_refused():
    S, A, z = _operator(2, T=300)
    with pytest.raises(PrimordialError, match="give labels"):
        SkillExtractor(reaction_delay=2).fit([S], [A])
    with pytest.raises(PrimordialError, match="too few to estimate"):
        estimate_reaction_delay([S[:100]], [A[:100]], [z[:100]], np.ones(3), 1e-3)
    with pytest.raises(PrimordialError, match="one per sequence"):
        SkillExtractor(fit="ls", reaction_delay="auto").fit(
            [S], [A], labels=[z], delay_groups=["a", "b"])


def test_a_short_session_takes_the_delay_of_all_sequences_together():
    (S1, A1, z1), (S2, A2, z2) = _operator(5, seed=1), _operator(5, seed=2, T=150)
    ext = SkillExtractor(fit="ls", reaction_delay="auto", novelty_folds=0).fit(
        [S1, S2], [A1, A2], labels=[z1, z2], delay_groups=["demo", "corrections"])
    assert ext.reaction_delays_.tolist() == [5, 5]
    assert ext.diagnostics_["reaction_delay"]["pooled"] == ["corrections"]


def test_recognition_scores_each_action_against_what_was_seen_before_it():
    """Two labels with their own gains, acted on 6 steps late: the library (delay 6) recognises
    the recorded labels; scoring each action against the view of its own step does not."""
    rng = np.random.default_rng(4)
    T, d = 3000, 6
    S = np.zeros((T, 3))
    for t in range(1, T):
        S[t] = 0.9 * S[t - 1] + 0.3 * rng.standard_normal(3)
    z = (np.arange(T) // 250) % 2
    gains = np.stack([K_TRUE, -K_TRUE[::-1]])
    seen = np.r_[np.repeat(S[:1], d, axis=0), S[:T - d]]
    A = np.einsum("tij,tj->ti", gains[z], seen) + 0.02 * rng.standard_normal((T, 2))
    lib = SkillExtractor(fit="ls", reaction_delay="auto", novelty_folds=0).fit(
        [S], [A], labels=[z]).library_
    assert lib.reaction_delay == d
    aligned = lib.recognize(S, A).labels
    stale = lib.recognize(S, A, reaction_delay=0).labels
    assert np.mean(aligned == z) > 0.95
    assert np.mean(stale == z) < np.mean(aligned == z) - 0.1
    with pytest.raises(PrimordialError, match="reaction_delay"):
        lib.recognize(S, A, reaction_delay=-1)


def test_too_short_a_demonstration_keeps_the_pairs_as_recorded_and_says_so():
    S, A, z = _operator(3, T=150)
    ext = SkillExtractor(fit="ls", reaction_delay="auto", novelty_folds=0).fit(
        [S], [A], labels=[z])
    assert ext.reaction_delays_.tolist() == [0]
    assert ext.diagnostics_["reaction_delay"]["too_few_steps"] == ["0"]
