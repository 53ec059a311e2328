"""SkillExtractor on synthetic switching data with a known truth."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from conftest import excited_error, match_labels

from primordial import PrimordialError, SkillExtractor
from primordial.data import robust_scale
from primordial.primitive import fit_primitive
from primordial.synthetic import make_primitives, simulate


def test_number_of_primitives_found_without_being_told(switching):
    assert len(switching.lib) == 3
    path = switching.ext.diagnostics_["segmentation"]["bic_path"]
    # the evidence: BIC rises when any two of the three are merged
    assert path[0]["k"] == 3 and path[1]["bic"] > path[0]["bic"]


def test_controllers_close_to_truth_on_excited_directions(switching):
    mapping, _ = match_labels(np.concatenate(switching.ext.labels_), np.concatenate(switching.z))
    for i, j in mapping.items():
        p = switching.lib[i]
        assert p.rank_ == 8
        # 30 dB noise on every channel (3.2 % of the signal), ~2,000 steps per primitive:
        # measured 0.003-0.0045; the bound is ~3x that.
        assert excited_error(p.K_, switching.truth.K[j], p.excited_directions_) < 0.015
        assert np.allclose(p.b_, switching.truth.b[j], atol=0.05)


def test_training_labels_match_truth(switching):
    _, acc = match_labels(np.concatenate(switching.ext.labels_), np.concatenate(switching.z))
    assert acc > 0.99  # measured 1.000
    assert [z.shape for z in switching.ext.labels_] == [z.shape for z in switching.z]


def test_held_out_recognition_matches_truth(switching):
    S, A, z = switching.held_out
    mapping, _ = match_labels(np.concatenate(switching.ext.labels_), np.concatenate(switching.z))
    seg = switching.lib.recognize(S, A)
    assert seg.scores.shape == (len(z), 3)
    pred = np.array([mapping.get(int(v), -1) for v in seg.labels])
    assert np.mean(pred == z) > 0.98  # measured 1.000
    assert seg.novel_fraction < 0.02  # measured 0.0
    assert seg.segments[0][0] == 0 and seg.segments[-1][1] == len(z)


def test_unseen_primitive_flagged_as_novel(switching):
    S, A, z = switching.novel
    seg = switching.lib.recognize(S, A)
    unseen = z == 3
    assert np.mean(seg.labels[unseen] == -1) > 0.95  # measured 1.000
    assert np.mean(seg.labels[~unseen] == -1) < 0.05  # measured 0.010, at the switches
    assert np.all(seg.novelty[unseen].mean() > 10)


def test_gate_chooses_from_observations_alone(switching):
    S, _, z = switching.held_out
    mapping, _ = match_labels(np.concatenate(switching.ext.labels_), np.concatenate(switching.z))
    g = np.array([mapping[int(v)] for v in switching.lib.gate(S)])
    # the primitives' sensor contexts overlap (means 2/sqrt(8) apart per channel): measured 0.79
    assert np.mean(g == z) > 0.7
    proba = switching.lib.gate_proba(S)
    assert np.allclose(proba.sum(1), 1.0)


def test_one_primitive_when_there_is_one():
    rng = np.random.default_rng(3)
    truth = make_primitives(rng, 2, 5, 3)
    S, A, _ = simulate(rng, truth, 3000, snr_db=30, primitives=[1])
    ext = SkillExtractor().fit(S, A)
    assert len(ext.library_) == 1
    assert np.all(ext.labels_[0] == 0)
    assert excited_error(ext.library_[0].K_, truth.K[1], np.eye(5)) < 0.01


def test_rank_deficient_excitation_reports_the_excited_subspace():
    rng = np.random.default_rng(4)
    truth = make_primitives(rng, 3, 8, 6, rank=4)
    S, A, z = simulate(rng, truth, 6000, snr_db=30, n_sequences=2)
    ext = SkillExtractor().fit(S, A)
    lib = ext.library_
    assert len(lib) == 3
    mapping, acc = match_labels(np.concatenate(ext.labels_), np.concatenate(z))
    assert acc > 0.99
    for i, j in mapping.items():
        p = lib[i]
        assert p.rank_ == 4 and p.excited_directions_.shape == (4, 8)
        # the excited subspace is the truth's: cosines of the principal angles near 1
        cos = np.linalg.svd(p.excited_directions_ @ truth.E[j], compute_uv=False)
        assert cos.min() > 0.99
        assert excited_error(p.K_, truth.K[j], p.excited_directions_) < 0.015


def test_tls_is_exact_on_noise_free_data_and_ols_is_biased_with_noisy_sensors():
    rng = np.random.default_rng(5)
    truth = make_primitives(rng, 1, 6, 3, rank=3)
    S, A, _ = simulate(rng, truth, 500, snr_db=None)
    p = fit_primitive(S[0], A[0], robust_scale(S[0])[0], robust_scale(A[0])[0])
    assert p.rank_ == 3
    assert excited_error(p.K_, truth.K[0], p.excited_directions_) < 1e-9
    assert np.allclose(p.predict(S[0])[0], A[0], atol=1e-9)
    # Errors in the sensor readings as well as in the actions (20 dB): TLS stays consistent,
    # least squares is attenuated. Measured over 5 seeds: TLS 0.006-0.008, OLS 0.012-0.014.
    truth = make_primitives(rng, 1, 8, 6)
    S, A, _ = simulate(rng, truth, 3000, snr_db=20)
    p = fit_primitive(S[0], A[0], robust_scale(S[0])[0], robust_scale(A[0])[0])
    X = np.c_[S[0], np.ones(len(S[0]))]
    K_ols = np.linalg.lstsq(X, A[0], rcond=None)[0][:-1].T
    e_tls = excited_error(p.K_, truth.K[0], np.eye(8))
    e_ols = excited_error(K_ols, truth.K[0], np.eye(8))
    assert e_tls < 0.8 * e_ols


def test_lags_recover_a_controller_that_depends_on_the_past():
    rng = np.random.default_rng(6)
    truth = make_primitives(rng, 2, 4, 2, lag_gain=1.0, lag=1)
    S, A, z = simulate(rng, truth, 5000, snr_db=30, n_sequences=2)
    ext = SkillExtractor(lags=1).fit(S, A)
    lib = ext.library_
    assert len(lib) == 2 and lib.lags == (0, 1)
    mapping, acc = match_labels(np.concatenate(ext.labels_), np.concatenate(z))
    assert acc > 0.99
    for i, j in mapping.items():
        K_true = np.concatenate([truth.K[j], truth.K_lag[j]], axis=1)
        assert lib[i].K_.shape == (2, 8)
        assert excited_error(lib[i].K_, K_true, lib[i].excited_directions_) < 0.03
    # without the delay the same data are explained much worse
    flat = SkillExtractor().fit(S, A).library_
    rms_lag = max(p.residual_rms_.max() for p in lib)
    rms_flat = min(p.residual_rms_.min() for p in flat)
    assert rms_flat > 3 * rms_lag
    # a single-step predict with its history buffer equals the sequence prediction
    p = lib[0]
    seq = p.predict(S[0][:50])[0]
    steps = [p.predict(S[0][t], episode_start=(t == 0))[0] for t in range(50)]
    assert np.allclose(seq, np.array(steps))


def test_rescaling_a_channel_rescales_its_column_only(switching):
    S = [s.copy() for s in switching.S]
    for s in S:
        s[:, 2] *= 1000.0
    A = [a.copy() for a in switching.A]
    for a in A:
        a[:, 4] *= 0.01
    ext2 = SkillExtractor().fit(S, A)
    assert len(ext2.library_) == 3
    for z1, z2 in zip(switching.ext.labels_, ext2.labels_, strict=True):
        assert np.array_equal(z1, z2)
    for p1, p2 in zip(switching.lib, ext2.library_, strict=True):
        expect = p1.K_.copy()
        expect[:, 2] /= 1000.0
        expect[4] *= 0.01
        assert np.allclose(p2.K_, expect, rtol=1e-6, atol=1e-12)
        pred1 = p1.predict(switching.S[0])[0]
        pred2 = p2.predict(S[0])[0]
        pred2[:, 4] /= 0.01
        assert np.allclose(pred1, pred2, rtol=1e-6, atol=1e-9)


def test_constant_channel_is_reported_and_harmless(switching):
    S = [np.c_[s[:, :3], np.full(len(s), 4096.0), s[:, 3:]] for s in switching.S]
    ext = SkillExtractor().fit(S, switching.A)
    assert ext.diagnostics_["constant_channels"]["observations"] == [3]
    assert len(ext.library_) == 3
    for p in ext.library_:
        assert np.all(np.isfinite(p.K_)) and np.allclose(p.K_[:, 3], 0.0, atol=1e-9)
    a0 = ext.library_[0].predict(S[0])[0]
    assert np.all(np.isfinite(a0))


def test_recorded_episodes_and_dict_observations_are_accepted(switching):
    S, A = switching.S, switching.A
    # SkillSequence-like: flattened sensors in the recording's key order with slices
    eps = [SimpleNamespace(sensors=s[:, [5, 6, 7, 0, 1, 2, 3, 4]], actions=a,
                           sensor_keys=("wrench", "gauges"),
                           sensor_slices={"wrench": slice(0, 3), "gauges": slice(3, 8)})
           for s, a in zip(S, A, strict=True)]
    ext = SkillExtractor().fit(eps)
    lib = ext.library_
    assert lib.obs_keys == ("gauges", "wrench") and lib.obs_dims == (5, 3)  # sorted by default
    for p1, p2 in zip(switching.lib, lib, strict=True):
        assert np.allclose(p1.K_, p2.K_, rtol=1e-8, atol=1e-10)
    # dict observations of (T, ...) arrays, keys chosen and ordered by obs_keys
    dicts = [{"gauges": s[:, :5], "wrench": s[:, 5:], "junk": np.zeros((len(s), 2))} for s in S]
    ext2 = SkillExtractor(obs_keys=["gauges", "wrench"]).fit(dicts, A)
    assert ext2.library_.obs_keys == ("gauges", "wrench")
    obs = {"gauges": S[0][:3, :5], "wrench": S[0][:3, 5:]}
    assert np.allclose(ext2.library_[0].predict(obs)[0], switching.lib[0].predict(S[0][:3])[0])
    # one step as an env gives it: each key a (d_k,) vector (float32, as Gymnasium's Box)
    p2 = ext2.library_[0]
    p2.reset()
    step = {"gauges": S[0][0, :5].astype(np.float32), "wrench": S[0][0, 5:].astype(np.float32)}
    a_step, state = p2.predict(step, episode_start=np.array([True]))
    assert state is None and a_step.shape == (A[0].shape[1],)
    assert np.allclose(a_step, switching.lib[0].predict(S[0][:1])[0][0], rtol=1e-5, atol=1e-6)
    # Minari-style episodes: T + 1 observations for T actions
    minari = [SimpleNamespace(observations=np.r_[s, s[-1:]], actions=a)
              for s, a in zip(S, A, strict=True)]
    assert len(SkillExtractor().fit(minari).library_) == 3


@pytest.mark.parametrize(
    "obs, act, message",
    [
        ([np.zeros((10, 3))], [np.zeros((9, 2))], "10 observations but 9 actions"),
        ([np.full((300, 3), np.nan)], [np.zeros((300, 2))], "NaN"),
        ([np.ones((300, 3)), np.ones((300, 4))], [np.ones((300, 2))] * 2, "channels"),
        ([np.ones((300, 3))], [np.ones((300, 2)), np.ones((300, 2))], "1 observation sequences"),
        ([np.random.default_rng(0).normal(size=(12, 3))], [np.arange(24.0).reshape(12, 2)],
         "too few"),
        ([{"a": np.ones((300, 2))}, np.ones((300, 2))], [np.ones((300, 2))] * 2, "mix of dict"),
    ],
)
def test_bad_input_errors(obs, act, message):
    with pytest.raises(PrimordialError, match=message):
        SkillExtractor().fit(obs, act)


def test_bad_settings_and_missing_actions():
    rng = np.random.default_rng(0)
    S, A = [rng.normal(size=(400, 3))], [rng.normal(size=(400, 2))]
    with pytest.raises(PrimordialError, match="lags"):
        SkillExtractor(lags=[1, 1]).fit(S, A)
    with pytest.raises(PrimordialError, match="window"):
        SkillExtractor(window=3).fit(S, A)
    with pytest.raises(PrimordialError, match="actions is missing"):
        SkillExtractor().fit(S)
    with pytest.raises(PrimordialError, match="obs_keys"):
        SkillExtractor(obs_keys=["x"]).fit(S, A)
    with pytest.raises(AttributeError, match="not fitted"):
        SkillExtractor().predict(S, A)


def test_noise_weighting_tends_to_least_squares_when_the_sensors_are_clean():
    rng = np.random.default_rng(8)
    truth = make_primitives(rng, 1, 8, 6)
    errs = []
    for _ in range(3):
        S, A, _ = simulate(rng, truth, 3000, snr_db=20, sensor_noise=False)
        fs, fa = robust_scale(S[0])[0], robust_scale(A[0])[0]
        weighted = fit_primitive(S[0], A[0], fs, fa)
        plain = fit_primitive(S[0], A[0], fs, fa, noise_weighting=False)
        K_ols = np.linalg.lstsq(np.c_[S[0], np.ones(3000)], A[0], rcond=None)[0][:-1].T
        errs.append([excited_error(K, truth.K[0], np.eye(8))
                     for K in (weighted.K_, plain.K_, K_ols)])
    w, p, o = np.mean(errs, axis=0)
    # measured: weighted 1.01x least squares, plain TLS 1.31x (it treats the clean sensors as noisy)
    assert w < 1.1 * o and p > 1.2 * o


def test_a_primitive_acting_in_runs_shorter_than_a_window_is_found():
    rng = np.random.default_rng(11)
    truth = make_primitives(rng, 3, 6, 3)
    pieces = []
    for piece in range(40):  # long runs of 0 and 1, each followed by a 10-19 step burst of 2
        pieces.append(simulate(rng, truth, int(rng.integers(150, 300)), snr_db=30,
                               primitives=[piece % 2]))
        pieces.append(simulate(rng, truth, int(rng.integers(10, 20)), snr_db=30, primitives=[2]))
    S, A, z = (np.concatenate([p[i][0] for p in pieces]) for i in range(3))
    ext = SkillExtractor().fit([S], [A])
    assert ext.diagnostics_["segmentation"]["greedy_clusters"] == 2  # the bursts seed nothing
    assert len(ext.library_) == 3 and len(ext.diagnostics_["segmentation"]["splits"]) == 1
    _, acc = match_labels(ext.labels_[0], z)
    assert acc > 0.99  # measured 1.000


def _guarded_moves(rng, n_seq=6, T=140, contact=25, d_s=8, d_a=6):
    """One primitive as in a few guarded moves: the sensor at rest (noise only) for most steps,
    then a contact force building up in the last ``contact`` steps of each demonstration (the
    only steps that excite the 6 force directions ``E (d_s, 6)``)."""
    K = rng.normal(size=(d_a, d_s)) / np.sqrt(d_s)
    b = rng.normal(size=d_a)
    E = np.linalg.qr(rng.normal(size=(d_s, 6)))[0]
    S_list, A_list = [], []
    for _ in range(n_seq):
        xi = np.zeros((T, 6))
        xi[-contact:] = (np.linspace(0, 1, contact)[:, None] * rng.normal(scale=30.0, size=6)
                         + rng.normal(scale=4.0, size=(contact, 6)).cumsum(0))
        S = xi @ E.T
        S_list.append(S + rng.normal(size=S.shape))
        A_list.append(S @ K.T + b + rng.normal(size=(T, d_a)))
    return K, E, S_list, A_list


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_few_demonstrations_keep_the_steps_that_excite_the_controller(seed):
    # Outliers used to be judged by a fit that left them out: the greedy cover's cluster holds
    # the rest steps only, its rank-1 fit flags every contact step, and refits without them
    # never learn the directions they excite (measured before: ~145 of 840 steps dropped, rank
    # 1-2, K err 0.97-1.01; after: none dropped, rank 6, K err as the fit on all steps).
    K, E, S, A = _guarded_moves(np.random.default_rng(seed))
    ext = SkillExtractor().fit(S, A)
    lib = ext.library_
    assert len(lib) == 1 and lib[0].n_samples_ == 840
    assert ext.diagnostics_["segmentation"]["outliers"] == 0
    Sc, Ac = np.concatenate(S), np.concatenate(A)
    ref = fit_primitive(Sc, Ac, robust_scale(Sc)[0], robust_scale(Ac)[0])
    assert lib[0].rank_ == ref.rank_ == 6
    err = excited_error(lib[0].K_, K, E.T)
    assert err < 0.05 and np.isclose(err, excited_error(ref.K_, K, E.T), rtol=1e-6)


def test_supervised_fit_one_named_primitive_per_label(switching):
    S, A, z = switching.S, switching.A, switching.z
    names = np.array(["reach", "press", "lift"])
    text = [names[zi].astype(object) for zi in z]
    text[0][:50] = ""  # unlabelled steps are left out
    ext = SkillExtractor().fit(S, A, labels=text)
    lib = ext.library_
    # first-seen order of the strings, each primitive named after its label
    first = list(dict.fromkeys(names[np.concatenate(z)].tolist()))
    assert [p.name for p in lib] == first
    assert [int(np.sum(np.concatenate(text) == n)) for n in first] == [p.n_samples_ for p in lib]
    assert np.all(ext.labels_[0][:50] == -1)
    for p in lib:
        j = int(np.flatnonzero(names == p.name)[0])
        assert excited_error(p.K_, switching.truth.K[j], np.eye(8)) < 0.02
    # the same kind of library as the unsupervised fit: thresholds, calibrated penalty, gate
    assert lib.gate_model is not None and lib.thresholds.shape == (3,)
    evidence = ext.diagnostics_["novelty_penalty"]["evidence"]
    assert lib.novelty_penalty == evidence[-1][0] and evidence[-1][1] <= 0.002
    _, acc = match_labels(lib.recognize(*switching.held_out[:2]).best, switching.held_out[2])
    assert acc > 0.99
    # int labels: ascending order, so labels 0..K-1 come back as given; -1 = unlabelled
    zi = [v.copy() for v in z]
    zi[1][:10] = -1
    ext_i = SkillExtractor().fit(S, A, labels=zi)
    assert [p.name for p in ext_i.library_] == ["0", "1", "2"]
    assert all(np.array_equal(a, b) for a, b in zip(ext_i.labels_, zi, strict=True))


@pytest.mark.parametrize("labels, message", [
    ([np.zeros(10, dtype=int)], "one .* label array per sequence"),
    ("abc", "one .* label array per sequence"),
    (None, "shape"),  # replaced below by a wrong-length array
    ([np.full(2000, 0.5)] * 3, "dtype float64"),
    ([np.full(2000, -1)] * 3, "every step is unlabelled"),
    ([np.r_[np.zeros(1998, int), 1, 1]] * 3 , None),  # 6 steps of label 1: fine
    ([np.r_[np.zeros(1999, int), 1], np.zeros(2000, int), np.zeros(2000, int)], "fewer than 3"),
    ([np.zeros(2000, int), np.array(["a"] * 2000), np.zeros(2000, int)], "mix ints and strings"),
])
def test_bad_labels_are_refused_with_a_remedy(switching, labels, message):
    if labels is None:
        labels = [np.zeros(1999, dtype=int)] * 3
    if message is None:
        assert len(SkillExtractor().fit(switching.S, switching.A, labels=labels).library_) == 2
        return
    with pytest.raises(PrimordialError, match=message):
        SkillExtractor().fit(switching.S, switching.A, labels=labels)


def _wandering_operator(seed, second_controller=False, T=4000, d_f=4, d_a=3):
    """Augmented scaled steps of one controller whose command wanders (OU, 0.99 per step, 3x
    the white noise), labelled by the wander's sign; or of two controllers (time halves)."""
    rng = np.random.default_rng(seed)
    F = rng.normal(size=(T, d_f)).cumsum(0) * 0.1
    K = rng.normal(size=(2, d_a, d_f))
    o = np.zeros((T, d_a))
    for t in range(1, T):
        o[t] = 0.99 * o[t - 1] + np.sqrt(1 - 0.99**2) * rng.normal(size=d_a)
    half = np.arange(T) >= T // 2
    A = (np.where(half[:, None], F @ K[1].T, F @ K[0].T) if second_controller else F @ K[0].T)
    A = A + 0.5 + 0.1 * rng.normal(size=(T, d_a)) + 0.3 * o
    Z = np.concatenate([F, A], 1)
    X = np.c_[(Z - Z.mean(0)) / Z.std(0), np.ones(T)]
    z = half.astype(int) if second_controller else (o[:, 0] > 0).astype(int)
    return X, z, d_f, d_a


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bic_merges_a_controller_split_by_its_wandering_offset(seed):
    from primordial.segmentation import Model, _lag_grams, _merge_path

    # the i.i.d. BIC counts every step of an autocorrelated residual as independent evidence
    # (measured: it keeps the split by 1,100-2,600); the VAR(1) innovations merge (by 850-2,300)
    X, z, d_f, d_a = _wandering_operator(seed)
    models = [Model(X[z == c].T @ X[z == c], d_f) for c in (0, 1)]
    iid = _merge_path(models, [z], d_f, d_a, len(z))
    var = _merge_path(models, [z], d_f, d_a, len(z), _lag_grams([X], [z], 2))
    assert iid[1]["bic"] > iid[0]["bic"] and var[1]["bic"] < var[0]["bic"] - 500
    # two controllers with the same wander stay two
    X, z, d_f, d_a = _wandering_operator(seed, second_controller=True)
    models = [Model(X[z == c].T @ X[z == c], d_f) for c in (0, 1)]
    var = _merge_path(models, [z], d_f, d_a, len(z), _lag_grams([X], [z], 2))
    assert var[1]["bic"] > var[0]["bic"] + 1000


def test_supervised_novelty_thresholds_from_held_out_folds(switching):
    # 6 sequences (each training sequence cut in two): each scored by primitives fitted on the
    # other folds, whose residuals are larger than in-sample ones
    S = [h for s in switching.S for h in np.array_split(s, 2)]
    A = [h for a in switching.A for h in np.array_split(a, 2)]
    z = [h for v in switching.z for h in np.array_split(v, 2)]
    held = SkillExtractor().fit(S, A, labels=z)
    insample = SkillExtractor(novelty_folds=0).fit(S, A, labels=z)
    assert held.diagnostics_["novelty_scores"] == "held-out folds"
    assert insample.diagnostics_["novelty_scores"] == "in-sample"
    assert np.all(held.library_.thresholds > insample.library_.thresholds)
    for p, q in zip(held.library_, insample.library_, strict=True):  # same primitives
        assert np.array_equal(p.K_, q.K_)
    # fewer sequences than folds: in-sample
    three = SkillExtractor().fit(switching.S, switching.A, labels=switching.z)
    assert three.diagnostics_["novelty_scores"] == "in-sample"


def test_exactly_fitted_primitive_gets_the_models_novelty_threshold():
    # label 1 has 4 steps for 3 features: its fit is exact, its residuals round-off, Σ only its
    # floor; its quantile of scores (3e-17 here) would call every step it does not fit exactly
    # novel, and a zero one divided by zero in the novelty ratios
    import warnings

    from scipy.stats import chi2

    rng = np.random.default_rng(0)
    S = rng.normal(size=(300, 3))
    z = np.zeros(300, int)
    z[100:104] = 1
    K = rng.normal(size=(2, 2, 3))
    A = np.einsum("tij,tj->ti", K[z], S) + 0.01 * rng.normal(size=(300, 2)) * (z == 0)[:, None]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ext = SkillExtractor().fit([S], [A], labels=[z])
    tau = ext.library_.thresholds
    w, d_a = ext.library_.window, 2
    assert tau[1] == pytest.approx(chi2.ppf(0.99, w * d_a) / (w * d_a))
    assert 0.5 < tau[0] < 3  # the fitted one keeps its own quantile
