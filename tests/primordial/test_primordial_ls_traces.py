"""``fit="ls"``, hinge and trace features in SkillExtractor, the library file v3, the policy."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from primordial import (
    FeatureMap,
    ObservationSpaceError,
    PrimitiveLibrary,
    PrimordialError,
    SkillExtractor,
)
from primordial.data import robust_scale
from primordial.primitive import COV_FLOOR, fit_primitive

KNOTS = [0.2, 0.5]
TAU = 5.0


def test_ls_recovers_k_and_b_on_exact_features_where_tls_does_not():
    """Exact features, one exact and one noisy action: LS is unbiased (row 0 to round-off);
    TLS (rank by the gap, the default) attributes the action noise to the features."""
    rng = np.random.default_rng(1)
    T = 400
    E = rng.normal(size=(T, 3))
    S = np.c_[E, 0.8 * E[:, 0] + 0.6 * E[:, 1] + 0.3 * rng.normal(size=T)]
    S = S * np.array([1.0, 2.0, 0.5, 3.0]) + np.array([1.0, 0.0, 2.0, -1.0])
    K = np.array([[0.5, -1.0, 2.0, 0.3], [1.0, 0.4, -0.7, 0.2]])
    b = np.array([0.1, -0.3])
    A = S @ K.T + b
    A[:, 1] += 0.5 * rng.normal(size=T)
    fs, fa = robust_scale(S)[0], robust_scale(A)[0]
    ls = fit_primitive(S, A, fs, fa, fit="ls", ridge=0.0)
    assert np.abs(ls.K_[0] - K[0]).max() < 1e-10 and abs(ls.b_[0] - b[0]) < 1e-10
    assert np.abs(ls.K_[1] - K[1]).max() < 0.15  # the noisy row: statistical error only
    R = A - S @ ls.K_.T - ls.b_
    # by definition: the residuals' second moment plus the documented floor (COV_FLOOR in
    # scaled units), which keeps a noise-free action's covariance invertible
    np.testing.assert_allclose(ls.residual_cov_, R.T @ R / T + COV_FLOOR * np.diag(fa**2))
    assert ls.rank_ == 4 and ls.excited_directions_.shape == (4, 4)
    tls = fit_primitive(S, A, fs, fa)
    assert np.abs(tls.K_ - K).max() > 0.3


def test_ridge_is_the_penalised_least_squares_in_scaled_units():
    rng = np.random.default_rng(2)
    F = rng.normal(size=(50, 3)) * [1.0, 10.0, 0.1] + [0.0, 5.0, 1.0]
    A = rng.normal(size=(50, 2))
    scale = np.array([2.0, 20.0, 0.5])
    lam = 0.05
    p = fit_primitive(F, A, scale, np.ones(2), fit="ls", ridge=lam)
    # min ||A - U B - 1 c||² + λ n ||B||², U = F / scale, c free (not penalised)
    X = np.c_[F / scale, np.ones(50)]
    P = np.diag([lam * 50] * 3 + [0.0])
    B = np.linalg.solve(X.T @ X + P, X.T @ A)
    np.testing.assert_allclose(p.K_, (B[:3] / scale[:, None]).T, rtol=1e-9)
    np.testing.assert_allclose(p.b_, B[3], rtol=1e-9, atol=1e-12)
    for bad in (-1.0, float("nan"), "x", True):
        with pytest.raises(PrimordialError, match="ridge="):
            fit_primitive(F, A, scale, np.ones(2), fit="ls", ridge=bad)
    with pytest.raises(PrimordialError, match="fit='svd'"):
        fit_primitive(F, A, scale, np.ones(2), fit="svd")


def _hinge(r: np.ndarray) -> np.ndarray:
    return np.concatenate([np.maximum(0.0, k - r) / k for k in KNOTS], axis=1)


def _trace(x: np.ndarray, tau: float) -> np.ndarray:
    a, y, out = np.exp(-1.0 / tau), np.zeros(x.shape[1]), np.empty_like(x)
    for t in range(len(x)):
        y = a * y + (1 - a) * x[t]
        out[t] = y
    return out


@pytest.fixture(scope="module")
def demo():
    """Two labelled controllers on hinge features of ``r (2,)``, a flag ``f`` and its trace;
    ``w`` (not an obs key) carries the label, so only its trace (gate-only) tells them apart."""
    rng = np.random.default_rng(11)
    K = [np.array([[1.0, -0.5, 2.0, 0.3, 0.4, 0.8], [0.2, 1.5, -1.0, 0.7, -0.6, 0.5]]),
         np.array([[-0.8, 0.6, 0.1, -1.2, 0.9, -0.4], [0.5, 0.3, 1.1, 0.2, 0.1, 1.0]])]
    b = [np.array([0.1, -0.2]), np.array([-0.3, 0.4])]
    obs, acts, labels = [], [], []
    for _ in range(4):
        T = 500
        z = (np.arange(T) // 125) % 2
        # a random walk folded into [0, 1] (a triangle wave): near and far ranges alike
        r = np.abs((0.5 + np.cumsum(rng.normal(0, 0.05, size=(T, 2)), 0)) % 2.0 - 1.0)
        f = (rng.uniform(size=(T, 1)) < 0.1).astype(float)
        w = np.c_[2.0 * z - 1.0, rng.normal(size=T)] + 0.3 * rng.normal(size=(T, 2))
        phi = np.c_[_hinge(r), f, _trace(f, TAU)]
        a = np.stack([phi[t] @ K[z[t]].T + b[z[t]] for t in range(T)])
        obs.append({"r": r, "f": f, "w": w})
        acts.append(a + 0.01 * rng.normal(size=a.shape))
        labels.append(z)
    return obs, acts, labels, K, b


def _extract(demo, **kw):
    obs, acts, labels, _, _ = demo
    opts = {"obs_keys": ["r", "f"], "hinges": {"r": KNOTS}, "traces": {"f": [TAU], "w": [10.0]},
            "fit": "ls", "ridge": 0.0, "gate_keys": ["trace:w"]}
    opts.update(kw)
    return SkillExtractor(**opts).fit(obs, acts, labels=labels).library_


def test_extractor_with_hinges_traces_and_ls_recovers_the_controllers(demo):
    _, _, _, K, b = demo
    lib = _extract(demo)
    fm = lib.feature_map
    assert fm.input_keys == ("r", "f", "w") and lib.d_f == 4 + 1 + 1 + 2
    assert lib.metadata["fit"] == "ls"
    for k in range(2):
        p = lib[k]
        np.testing.assert_allclose(p.K_[:, :6], K[k], atol=0.02)
        np.testing.assert_allclose(p.b_, b[k], atol=0.01)
        assert np.all(p.K_[:, 6:] == 0.0)  # w's traces are gate-only: exactly zero gain
        assert np.all(p.excited_directions_[:, 6:] == 0.0)
    # the gate reads w's traces alone and follows the label
    assert lib.gate_model.features.tolist() == [6, 7]
    obs, _, labels, _, _ = demo
    assert np.mean(lib.gate(obs[0]) == labels[0]) > 0.9
    # raw ranges (no hinges) cannot represent these controllers
    raw = _extract(demo, hinges=None)
    assert raw[0].residual_rms_.max() > 5 * lib[0].residual_rms_.max()


def test_gate_only_columns_get_zero_gain_with_tls_too(demo):
    lib = _extract(demo, fit="tls")
    assert all(np.all(p.K_[:, 6:] == 0.0) for p in lib) and lib.metadata["fit"] == "tls"


def test_unsupervised_fit_with_a_feature_map_runs_on_primitive_columns(demo):
    obs, acts, _, _, _ = demo
    ext = SkillExtractor(obs_keys=["r", "f"], hinges={"r": KNOTS}, traces={"w": [10.0]},
                         fit="ls").fit(obs, acts)
    lib = ext.library_
    assert len(lib) >= 2 and lib.d_f == 5 + 2
    assert all(np.all(p.K_[:, 5:] == 0.0) for p in lib)
    assert ext.diagnostics_["feature_map"].startswith("r hinges at 0.2, 0.5; f raw")


def test_extractor_errors_name_the_fix(demo):
    obs, acts, labels, _, _ = demo
    fit = {"labels": labels}
    with pytest.raises(PrimordialError, match="traces of \\['speed'\\]: no such observation"):
        SkillExtractor(obs_keys=["r"], traces={"speed": [3]}).fit(obs, acts, **fit)
    with pytest.raises(PrimordialError, match="hinges on \\['w'\\]"):
        SkillExtractor(obs_keys=["r"], hinges={"w": [1.0]}).fit(obs, acts, **fit)
    with pytest.raises(PrimordialError, match="strictly ascending"):
        SkillExtractor(hinges={"r": [0.5, 0.1]}).fit(obs, acts, **fit)
    with pytest.raises(PrimordialError, match="use 'trace:w'"):
        SkillExtractor(obs_keys=["r"], traces={"w": [3]}, gate_keys=["w"]).fit(obs, acts, **fit)
    with pytest.raises(PrimordialError, match="no traces; add traces="):
        SkillExtractor(obs_keys=["r"], gate_keys=["trace:r"]).fit(obs, acts, **fit)
    with pytest.raises(PrimordialError, match="need dict observations"):
        SkillExtractor(traces={"f": [3]}).fit([o["r"] for o in obs], acts, **fit)
    with pytest.raises(PrimordialError, match="fit='lsq'"):
        SkillExtractor(fit="lsq").fit(obs, acts, **fit)
    with pytest.raises(PrimordialError, match="does not apply to fit='ls'"):
        SkillExtractor(fit="ls", rank="full").fit(obs, acts, **fit)


def test_library_v3_round_trip_with_a_feature_map(demo, tmp_path):
    obs, acts, _, _, _ = demo
    lib = _extract(demo)
    path = lib.save(tmp_path / "skills.json")
    data = json.loads(path.read_text())
    assert data["version"] == 3 and data["feature_map"]["input_keys"] == ["r", "f", "w"]
    back = PrimitiveLibrary.load(path)
    assert back.feature_map == lib.feature_map and back.to_dict() == lib.to_dict()
    np.testing.assert_array_equal(back.act(obs[1]), lib.act(obs[1]))
    s1, s2 = lib.recognize(obs[1], acts[1]), back.recognize(obs[1], acts[1])
    assert np.array_equal(s1.labels, s2.labels)
    np.testing.assert_array_equal(back[0].predict(obs[1])[0], lib[0].predict(obs[1])[0])
    with pytest.raises(PrimordialError, match="has no key"):
        lib.features({"r": obs[0]["r"], "f": obs[0]["f"]})  # w is needed for its traces


def test_version_2_file_loads_and_acts_identically(switching, tmp_path):
    lib = switching.lib
    old = lib.to_dict()
    old["version"] = 2
    del old["feature_map"]
    path = tmp_path / "v2.json"
    path.write_text(json.dumps(old))
    back = PrimitiveLibrary.load(path)
    assert back.feature_map is None
    S, A, _ = switching.novel
    np.testing.assert_array_equal(back.act(S), lib.act(S))
    np.testing.assert_array_equal(back.recognize(S, A).labels, lib.recognize(S, A).labels)
    p1, p2 = lib.policy(), back.policy()
    for t in range(50):
        a1, _ = p1.predict(S[t], episode_start=np.array([t == 0]))
        a2, _ = p2.predict(S[t], episode_start=np.array([t == 0]))
        np.testing.assert_array_equal(a1, a2)
    missing = {k: v for k, v in lib.to_dict().items() if k != "feature_map"}
    path.write_text(json.dumps(missing))
    with pytest.raises(Exception, match="lacks \\['feature_map'\\]"):
        PrimitiveLibrary.load(path)


def _space(dims: dict[str, int]) -> gym.spaces.Dict:
    return gym.spaces.Dict({k: gym.spaces.Box(-np.inf, np.inf, shape=(d,)) for k, d in
                            dims.items()})


def test_policy_on_a_batched_dict_stream_equals_the_offline_library(demo):
    obs, _, _, _, _ = demo
    lib = _extract(demo, lags=[0, 3])
    policy = lib.policy(observation_space=_space({"r": 2, "f": 1, "w": 2, "extra": 4}),
                        action_space=gym.spaces.Box(-10.0, 10.0, shape=(2,)))
    T, resets = 200, [{0, 80}, {0}]
    streams = [obs[0], obs[2]]
    acted = np.empty((2, T, 2))
    chosen = np.empty((2, T), dtype=int)
    for t in range(T):
        batch = {k: np.stack([s[k][t] for s in streams]) for k in ("r", "f", "w")}
        batch["extra"] = np.zeros((2, 4))
        a, state = policy.predict(batch, episode_start=np.array([t in r for r in resets]))
        assert state is None and a.shape == (2, 2)
        acted[:, t], chosen[:, t] = a, policy.last_primitive
    for b, s in enumerate(streams):
        edges = sorted(resets[b]) + [T]
        for a, c in zip(edges[:-1], edges[1:], strict=True):
            piece = {k: v[a:c] for k, v in s.items()}
            np.testing.assert_array_equal(chosen[b, a:c], lib.gate(piece))
            np.testing.assert_allclose(acted[b, a:c], np.clip(lib.act(piece), -10, 10),
                                       atol=1e-10)
    # one observation (no batch axis) acts like a batch of one
    single = {k: obs[0][k][0] for k in ("r", "f", "w")}
    a1, _ = policy.predict(single, episode_start=True)
    assert a1.shape == (2,)


def test_policy_checks_the_gate_only_trace_key_in_the_space(demo):
    lib = _extract(demo)
    with pytest.raises(ObservationSpaceError, match="lacks key\\(s\\) \\['w'\\].*traces \\['w'\\]"):
        lib.policy(observation_space=_space({"r": 2, "f": 1}))
    with pytest.raises(ObservationSpaceError, match="'w' has 3 values"):
        lib.policy(observation_space=_space({"r": 2, "f": 1, "w": 3}))


def test_single_primitive_predict_steps_through_the_map(demo):
    obs, _, _, _, _ = demo
    p = _extract(demo, lags=[0, 2])[1]
    seq = {k: v[:30] for k, v in obs[3].items()}
    online = np.array([p.predict({k: v[t] for k, v in seq.items()}, episode_start=t == 0)[0]
                       for t in range(30)])
    np.testing.assert_allclose(online, p.predict(seq)[0], atol=1e-12)
    assert isinstance(p.feature_map, FeatureMap)


def test_extractor_penalises_gains_in_units_of_each_features_range(demo):
    obs, acts, labels, _, _ = demo
    lam = 0.01
    lib = _extract(demo, ridge=lam, traces=None, gate_keys=None)
    F = [lib.features(o) for o in obs]
    Fc, Ac, zc = np.concatenate(F), np.concatenate(acts), np.concatenate(labels)
    rho = np.ptp(Fc, axis=0)
    rho[rho == 0] = 1.0
    for k in range(2):
        X, Y = Fc[zc == k], Ac[zc == k]
        U = np.c_[X / rho, np.ones(len(X))]
        P = np.diag([lam * len(X)] * X.shape[1] + [0.0])
        B = np.linalg.solve(U.T @ U + P, U.T @ Y)
        np.testing.assert_allclose(lib[k].K_, (B[:-1] / rho[:, None]).T, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(lib[k].b_, B[-1], rtol=1e-8, atol=1e-10)


def test_frame_change_refuses_a_primitive_on_hinge_features(demo):
    from primordial.transform import change_frame

    p = _extract(demo)[0]
    with pytest.raises(PrimordialError, match="re-extract"):
        change_frame(p, np.eye(3), act=slice(0, 2))


def test_segment_model_of_an_indefinite_residual_gram_is_projected_back():
    """Moment sums with huge TLS gains can leave ``W G Wᵀ / n`` indefinite by cancellation (the
    unsupervised Wander extraction on hinge features crashed so); the model projects it back.

    Whether round-off makes a given Gram indefinite depends on the BLAS kernel, so the case is
    built indefinite by construction: a scatter with eigenvalues (4, 1, 0.3, -μ), μ = 1e-2,
    whose last two eigenvectors are the residual directions of the rank-2 TLS. Then ``W S Wᵀ``
    has one eigenvalue of order -μ, 1e4 times the covariance floor and far above round-off."""
    from primordial.segmentation import Model

    rng = np.random.default_rng(7)
    n, mean = 200.0, np.array([0.5, -1.0, 2.0, 0.3])
    Q = np.linalg.qr(rng.normal(size=(4, 4)))[0]
    scatter = (Q * np.array([4.0, 1.0, 0.3, -1e-2])) @ Q.T
    gram = np.block([[scatter + n * np.outer(mean, mean), n * mean[:, None]],
                     [n * mean[None, :], np.array([[n]])]])
    m = Model(gram, d_f=2, rank=2)
    raw = m.W @ gram @ m.W.T / n + COV_FLOOR * np.eye(2)
    w_raw = np.linalg.eigvalsh(raw)
    assert w_raw[0] < -1e3 * COV_FLOOR  # the case the projection is for, on any rounding
    w = np.linalg.eigvalsh(m.cov)
    assert np.all(w > 0) and np.isfinite(m.logdet)
    # The projection floors the negative eigenvalue and keeps the positive one (to κ ε).
    assert w[1] == pytest.approx(w_raw[1], rel=1e-10)


def test_segment_model_of_the_captured_wander_gram_stays_defined():
    """The Gram captured from that crash (5-min demonstration, seed 500). Its TLS is so ill-posed
    that the gains depend on the BLAS kernel (largest |W| 3 on Sandybridge, 6e10 on Haswell,
    6e18 on Prescott, 3e26 on SkylakeX), and so does whether ``W G Wᵀ`` comes out indefinite or
    merely beyond double precision's resolution. On every kernel the model is a proper Gaussian
    whose covariance has a condition number of at most ~1e12 (the crash was a LinAlgError)."""
    from pathlib import Path

    from primordial.segmentation import COV_RELATIVE_FLOOR, Model

    data = np.load(Path(__file__).parent / "data" / "indefinite_gram.npz")
    m = Model(data["gram"], int(data["d_f"]))
    w = np.linalg.eigvalsh(m.cov)  # resolvable: κ ≤ 1e12 is far below 1 / ε
    assert np.all(w > 0) and w[0] >= 0.5 * COV_RELATIVE_FLOOR * w[-1]
    assert np.isfinite(m.logdet)


def test_robust_scale_of_a_rare_event_trace_is_its_spread_not_its_decayed_tail():
    """A trace of one event early in a long record sits at its decayed tail more than half the
    time (median ~exp(-300)): the MAD is that tail, not a spread. The standard deviation is
    taken instead; an ordinary heavy-tailed channel keeps its MAD."""
    T = 6000
    f = np.zeros((T, 1))
    f[100:110] = 1.0
    y = _trace(f, 10.0)
    assert 0 < np.median(y) < 1e-100  # the premise: the MAD would be ~1e-130
    s, const = robust_scale(y)
    np.testing.assert_allclose(s, y.std(axis=0))
    assert not const.any()
    rng = np.random.default_rng(3)
    x = rng.normal(0.0, 0.01, size=(T, 1))
    x[::20] += 5.0  # quiet most of the time, rare large excursions: the MAD is the noise
    np.testing.assert_allclose(robust_scale(x)[0], 1.4826 * np.median(np.abs(x - np.median(x))))
    assert robust_scale(x)[0][0] < 0.02


def test_a_trace_takes_its_inputs_scale_and_a_rare_event_gate_stays_finite():
    """Traces have unit DC gain: each is scaled by its input's spread (the same at every τ).
    A gate on the trace of an event seen once in 6000 steps is then fitted in ordinary units
    (the trace's own robust spread was 1e-130 and the gate's covariances overflowed)."""
    rng = np.random.default_rng(5)
    T = 6000
    obs, acts, labels = [], [], []
    z = np.zeros(T, dtype=int)
    f = np.zeros((T, 1))
    f[200:205] = 1.0
    z[200:260] = 1
    r = rng.uniform(size=(T, 1))
    a = np.where(z[:, None] == 1, -0.5, 0.5) + 0.2 * r + 0.01 * rng.normal(size=(T, 1))
    obs.append({"r": r, "f": f})
    acts.append(a)
    labels.append(z)
    lib = SkillExtractor(obs_keys=["r"], traces={"f": [10.0, 40.0]}, fit="ls",
                         gate_keys=["trace:f"]).fit(obs, acts, labels=labels).library_
    tr = lib.feature_map.trace_columns("f")
    scale = lib.feature_scale[lib.d_f - len(tr):]
    np.testing.assert_allclose(scale, f.std())  # the input's spread (MAD 0 -> std), each τ
    g = lib.gate_model
    assert np.all(np.isfinite(g.means)) and np.all(np.isfinite(g.covs))
    assert np.abs(g.means).max() < 1e3
    post = lib.gate_proba(obs[0])
    assert np.all(np.isfinite(post))
    assert np.mean(lib.gate(obs[0]) == z) > 0.95
