"""Supervised PUMA-style extraction with per-episode offsets (``sfm_toolkit.episode_offsets``:
an operator that re-tares on each episode's first reading). Synthetic episodes with a known
controller, in the recorded layout."""

from __future__ import annotations

import numpy as np
import pytest

from sfm_envs.recording.loaders import SkillSequence
from sfm_toolkit.episode_offsets import library_with_per_episode_offsets, with_per_episode_offsets
from sfm_toolkit.skills import library_from_labels

D_S, D_A = 6, 3


def tared_episodes(rng: np.random.Generator, K: np.ndarray, n: int, steps: int = 120,
                   tare_spread: float = 5.0) -> list[SkillSequence]:
    """``a_t = K (z_t - z_tare) + c + noise`` with ``z_tare`` the episode's first reading: the
    episodes start apart (``tare_spread``, as far as they move within themselves)."""
    c = np.array([0.1, -0.2, 0.05])
    out = []
    for i in range(n):
        start = rng.normal(scale=tare_spread, size=D_S)
        walk = np.cumsum(rng.normal(scale=0.5, size=(steps, D_S)), axis=0)
        Z = start + walk + rng.normal(scale=0.05, size=(steps, D_S))
        A = (Z - Z[0]) @ K.T + c + rng.normal(scale=0.02, size=(steps, D_A))
        out.append(SkillSequence("synthetic/tared-v0", i, Z, A, np.full(steps, "move"),
                                 ("gauges",), {"gauges": slice(0, D_S)}))
    return out


def test_per_episode_offsets_recover_the_controller_a_pooled_offset_misfits():
    rng = np.random.default_rng(2)
    K = rng.normal(scale=0.1, size=(D_A, D_S))
    seqs = tared_episodes(rng, K, 12)
    pooled = library_from_labels(seqs)[0]
    within_lib = library_with_per_episode_offsets(seqs)
    within = within_lib[0]
    err = {name: np.linalg.norm(p.K_ - K) / np.linalg.norm(K)
           for name, p in (("pooled", pooled), ("within", within))}
    assert err["within"] < 0.02, err
    assert err["pooled"] > 5 * err["within"], err
    # the pooled offset is kept for replay: by definition the mean action at the mean reading
    # (b = ā - K φ̄, a few roundings of O(1) means)
    F = np.concatenate([sq.sensors for sq in seqs])
    A = np.concatenate([sq.actions for sq in seqs])
    np.testing.assert_allclose(within.b_, A.mean(0) - within.K_ @ F.mean(0), atol=1e-12)
    # one episode has no other to be centred against: the same fit either way
    one = seqs[:1]
    np.testing.assert_allclose(library_with_per_episode_offsets(one)[0].K_,
                               library_from_labels(one)[0].K_, atol=1e-9)
    # the library acts with the refitted primitive: right up to the episode's own offset, which
    # the pooled offset cannot know (an unseen episode has to be tared for it)
    d = within_lib.act({"gauges": seqs[0].sensors}) - seqs[0].actions
    assert np.sqrt(np.mean((d - d.mean(0)) ** 2)) < 0.03
    assert np.abs(d.mean(0)).max() > 0.1
    assert within_lib.metadata["per_episode_offsets"] is True


def test_per_episode_offsets_need_labelled_primitives():
    rng = np.random.default_rng(3)
    seqs = tared_episodes(rng, rng.normal(scale=0.1, size=(D_A, D_S)), 2)
    lib = library_from_labels(seqs)
    lib.metadata.pop("primitive_labels")
    with pytest.raises(ValueError, match="primitive_labels"):
        with_per_episode_offsets(lib, seqs)
