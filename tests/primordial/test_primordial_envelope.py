"""``ActionEnvelope`` and ``SkillExtractor(action_envelope=q)``: acting within the demonstration."""

from __future__ import annotations

import numpy as np
import pytest

from primordial import PrimitiveLibrary, PrimordialError, SkillExtractor
from primordial.envelope import ActionEnvelope


def _elongated_actions(n: int = 2000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Actions spread along a rotated axis (forward speed, turn rate of a drive), and the
    rotation whose rows are those axes."""
    rng = np.random.default_rng(seed)
    c, s = np.cos(0.6), np.sin(0.6)
    R = np.array([[c, s], [-s, c]])
    P = np.c_[rng.uniform(0.15, 0.6, n), rng.normal(0.0, 0.05, n)]
    return P @ R + np.array([0.1, -0.2]), R


def test_envelope_bounds_each_principal_axis_at_its_quantiles():
    A, R = _elongated_actions()
    env = ActionEnvelope.fit(A, 0.0)
    # the axes are the rotation's rows up to sign
    assert np.allclose(np.abs(env.axes @ R.T), np.eye(2), atol=0.02)
    inside = A[:50]
    assert np.allclose(env.clip(inside), inside, atol=1e-12)  # min/max envelope: no change
    # an action far beyond the slowest demonstrated speed is moved onto the envelope's face
    far = A.mean(0) - 3.0 * R[0]
    P = (env.clip(far) - env.mean) @ env.axes.T
    assert np.all(P >= env.low - 1e-12) and np.all(P <= env.high + 1e-12)
    assert np.isclose(np.abs(P[0]), np.abs(env.low[0] if P[0] < 0 else env.high[0]))
    q = ActionEnvelope.fit(A, 0.05)
    proj = (A - q.mean) @ q.axes.T
    assert np.all(q.high - q.low < proj.max(0) - proj.min(0))
    assert abs(np.mean((proj[:, 0] < q.low[0]) | (proj[:, 0] > q.high[0])) - 0.10) < 0.01


@pytest.mark.parametrize("bad", [-0.1, 0.5, 2, "x", float("nan")])
def test_a_bad_quantile_is_refused_with_the_fix(bad):
    with pytest.raises(PrimordialError, match=r"\[0, 0.5\)"):
        SkillExtractor(action_envelope=bad).fit([np.zeros((50, 2))], [np.zeros((50, 1))])


def _demonstration(seed: int = 3) -> tuple[list[np.ndarray], list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    S = [rng.uniform(0.0, 1.0, size=(400, 3)) for _ in range(3)]
    K = np.array([[1.0, -0.5, 0.2], [0.3, 0.8, -1.0]])
    A = [s @ K.T + 0.1 + 0.02 * rng.normal(size=(400, 2)) for s in S]
    return S, A


def test_extracted_primitives_act_within_their_envelope_and_score_unclipped(tmp_path):
    S, A = _demonstration()
    lib = SkillExtractor(fit="ls", action_envelope=0.01).fit(S, A).library_
    plain = SkillExtractor(fit="ls").fit(S, A).library_
    p, p0 = lib[0], plain[0]
    assert p.envelope is not None and p0.envelope is None
    assert np.allclose(p.K_, p0.K_) and np.allclose(p.b_, p0.b_)
    # observations far outside the demonstration: the plain map extrapolates, the bounded one
    # stays within its demonstrated actions along both axes
    X = np.array([[5.0, -4.0, 3.0], [0.5, 0.5, 0.5]])
    raw = p0.predict_features(X)
    acted = lib.act(X)
    Pd = (np.concatenate(A) - p.envelope.mean) @ p.envelope.axes.T
    Pa = (acted - p.envelope.mean) @ p.envelope.axes.T
    assert np.all(Pa >= Pd.min(0) - 1e-9) and np.all(Pa <= Pd.max(0) + 1e-9)
    assert not np.allclose(acted[0], raw[0])
    # recognition scores the linear map's residuals, not the clipped actions
    assert np.allclose(p.mahalanobis(X, raw), 0.0, atol=1e-12)
    # the single-step SB3 path and the file round trip act the same
    a_step = p.predict(X[0], episode_start=True)[0]
    assert np.allclose(a_step, acted[0])
    lib.save(tmp_path / "skills.json")
    back = PrimitiveLibrary.load(tmp_path / "skills.json")
    assert np.allclose(back.act(X), acted, atol=1e-12)
    assert back.metadata["action_envelope"] == 0.01
