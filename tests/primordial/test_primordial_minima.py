"""``SkillExtractor(minima=...)``: a demonstrator who acts on the nearest of several ranges."""

from __future__ import annotations

import numpy as np

from primordial import PrimitiveLibrary, SkillExtractor

KNOTS = [0.2, 0.5]


def _slow_for_the_nearest(T: int, seed: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Speed ``clip((min(r_0, r_1, r_2) - 0.1) / 0.4, 0.25, 1)`` from 6 ranges: piecewise
    linear in the minimum, which no linear map of the single ranges' hinges forms."""
    rng = np.random.default_rng(seed)
    r = rng.uniform(0.0, 1.0, size=(T, 6))
    near = r[:, :3].min(axis=1)
    v = np.clip((near - 0.1) / 0.4, 0.25, 1.0)
    return {"ranges": r}, np.c_[v, v]


def _held_out_rms(minima: dict | None, tmp_path) -> float:
    obs, A = _slow_for_the_nearest(3000, 0)
    ext = SkillExtractor(obs_keys=["ranges"], fit="ls", ridge=0.0, hinges={"ranges": KNOTS},
                         minima=minima).fit([obs], [A], labels=[np.full(3000, "go")])
    path = tmp_path / f"lib{minima is not None}.json"
    ext.library_.save(path)  # what the policy acts on is what the file holds
    policy = PrimitiveLibrary.load(path).policy()
    test, want = _slow_for_the_nearest(400, 1)
    got = np.array([policy.predict({"ranges": test["ranges"][t]}, episode_start=t == 0)[0]
                    for t in range(400)])
    return float(np.sqrt(np.mean((got - want) ** 2)))


def test_the_minimum_of_a_group_is_learnt_where_single_hinges_are_not(tmp_path):
    with_min = _held_out_rms({"ranges": [[0, 1, 2]]}, tmp_path)
    without = _held_out_rms(None, tmp_path)
    # knots at the clip's corners (0.2, 0.5): v = 1 - 1.25 h_0.5 + 0.5 h_0.2 of the minimum,
    # exact for plain least squares (to round-off, scaled features of order 1)
    assert with_min < 1e-8, with_min
    assert without > 5 * with_min and without > 0.05, (without, with_min)
