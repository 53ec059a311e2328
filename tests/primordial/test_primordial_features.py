"""FeatureMap: hinge and trace maths, offline == online, the layout and its errors."""

from __future__ import annotations

import numpy as np
import pytest

from primordial import FeatureMap, PrimordialError
from primordial.data import delay_embed
from primordial.features import OnlineFeatures


def _obs(T: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {"r": rng.uniform(0.0, 1.0, size=(T, 2)),
            "f": (rng.uniform(size=(T, 1)) < 0.3).astype(float),
            "w": rng.normal(size=(T, 2))}


def _map(**kw) -> FeatureMap:
    spec = {"hinges": {"r": [0.25, 0.5]}, "traces": {"f": [2.0], "w": [1.0, 4.0]}}
    spec.update(kw)
    return FeatureMap(**spec).bind(["r", "f"], {"r": 2, "f": 1, "w": 2})


def test_hinges_and_traces_against_a_hand_computation():
    fm = _map()
    assert fm.input_keys == ("r", "f", "w") and fm.d_in == 5
    assert fm.d_x == 2 * 2 + 1 and fm.d_y == 1 + 2 * 2
    obs = {"r": np.array([[0.1, 0.6], [0.3, 0.2], [0.5, 0.0]]),
           "f": np.array([[1.0], [0.0], [1.0]]),
           "w": np.array([[2.0, -1.0], [0.0, 3.0], [1.0, 1.0]])}
    F = fm.transform(obs, lags=[0])
    # knot 0.25: max(0, 0.25 - r) / 0.25, then knot 0.5, then f raw
    np.testing.assert_allclose(F[:, 0:2], [[0.6, 0.0], [0.0, 0.2], [0.0, 1.0]])
    np.testing.assert_allclose(F[:, 2:4], [[0.8, 0.0], [0.4, 0.6], [0.0, 1.0]])
    np.testing.assert_array_equal(F[:, 4], [1.0, 0.0, 1.0])
    a = np.exp(-1 / 2.0)  # trace of f, tau 2: y_0 = (1 - a) f_0, y_t = a y_(t-1) + (1 - a) f_t
    y = [(1 - a) * 1.0]
    y += [a * y[-1] + (1 - a) * 0.0]
    y += [a * y[-1] + (1 - a) * 1.0]
    np.testing.assert_allclose(F[:, 5], y, rtol=1e-14)
    for j, tau in enumerate([1.0, 4.0]):  # w: both values per tau, tau by tau
        a = np.exp(-1 / tau)
        Y = np.zeros((3, 2))
        prev = np.zeros(2)
        for t in range(3):
            prev = a * prev + (1 - a) * obs["w"][t]
            Y[t] = prev
        np.testing.assert_allclose(F[:, 6 + 2 * j:8 + 2 * j], Y, rtol=1e-14)
    assert fm.step_columns("f") == [4] and fm.trace_columns("w") == [1, 2, 3, 4]
    assert fm.primitive_columns([0, 3]) == list(range(10)) + [10]  # f's trace, not w's
    assert fm.gate_columns(["f", "trace:w"], [0, 3]) == [4, 9, 11, 12, 13, 14]


def test_delays_apply_to_step_features_only():
    fm = _map()
    obs = _obs(30)
    F = fm.transform(obs, lags=[0, 5])
    X = fm.step_features(fm.flatten(obs))
    np.testing.assert_array_equal(F[:, :10], delay_embed(X, [0, 5]))
    np.testing.assert_array_equal(F[:, 10:], fm.transform(obs, lags=[0])[:, 5:])
    assert F.shape == (30, fm.n_features([0, 5])) == (30, 2 * 5 + 5)


def test_online_equals_offline_with_per_env_resets_and_batch_change():
    fm = _map()
    lags = [0, 2, 7]
    T, B = 60, 3
    streams = [_obs(T, seed=s) for s in range(B)]
    resets = [{0, 25}, {0}, {0, 10, 11, 40}]  # env 2 resets twice in a row
    online = fm.online(lags)
    got = np.empty((B, T, fm.n_features(lags)))
    for t in range(T):
        S = np.stack([fm.flatten({k: v[t:t + 1] for k, v in s.items()})[0] for s in streams])
        start = np.array([t in r for r in resets])
        got[:, t], starts = online.step(S, start)
        assert starts.tolist() == ([True] * B if t == 0 else start.tolist())
    for b, s in enumerate(streams):
        edges = sorted(resets[b]) + [T]
        for a, c in zip(edges[:-1], edges[1:], strict=True):
            want = fm.transform({k: v[a:c] for k, v in s.items()}, lags)
            np.testing.assert_allclose(got[b, a:c], want, rtol=0, atol=1e-12)
    # a new batch size starts every environment afresh
    S2 = np.stack([fm.flatten({k: v[:1] for k, v in s.items()})[0] for s in streams[:2]])
    F2, starts = online.step(S2)
    assert starts.all()
    np.testing.assert_allclose(F2[0], fm.transform({k: v[:1] for k, v in streams[0].items()},
                                                   lags)[0], atol=1e-15)


def test_online_without_a_map_is_the_delay_buffer():
    rng = np.random.default_rng(1)
    S = rng.normal(size=(12, 3))
    online = OnlineFeatures(None, [0, 1, 4], 3)
    rows = [online.step(S[t:t + 1], t == 0)[0][0] for t in range(12)]
    np.testing.assert_array_equal(np.array(rows), delay_embed(S, [0, 1, 4]))


def test_round_trip_and_description():
    fm = _map()
    back = FeatureMap.from_dict(fm.to_dict())
    assert back == fm and back.input_dims == (2, 1, 2)
    obs = _obs(20)
    np.testing.assert_array_equal(back.transform(obs, [0, 1]), fm.transform(obs, [0, 1]))
    text = fm.describe([0, 1])
    assert "r hinges at 0.25, 0.5" in text and "trace:w tau 1, 4 steps (gate only)" in text
    assert "d_f=15" in text
    assert FeatureMap().is_identity and not fm.is_identity


@pytest.mark.parametrize(("kw", "message"), [
    ({"hinges": {"r": [0.5, 0.25]}}, "strictly ascending"),
    ({"hinges": {"r": [0.0, 0.5]}}, "finite and > 0"),
    ({"hinges": {"r": []}}, "is empty"),
    ({"hinges": {"r": "abc"}}, "list of numbers"),
    ({"hinges": [0.1]}, "give a dict"),
    ({"traces": {"f": [-3.0]}}, "finite and > 0"),
    ({"traces": {"f": [5, 5]}}, "repeat"),
])
def test_bad_specs_say_what_is_wrong(kw, message):
    with pytest.raises(PrimordialError, match=message):
        FeatureMap(**kw)


def test_bad_layouts_say_what_to_do():
    dims = {"r": 2, "f": 1, "w": 2}
    with pytest.raises(PrimordialError, match="hinges on \\['w'\\].*add it to obs_keys"):
        FeatureMap(hinges={"w": [1.0]}).bind(["r", "f"], dims)
    with pytest.raises(PrimordialError, match="traces of \\['speed'\\]: no such observation key"):
        FeatureMap(traces={"speed": [3.0]}).bind(["r"], dims)
    with pytest.raises(PrimordialError, match="need dict observations"):
        FeatureMap(traces={"f": [3.0]}).bind(None, None)
    fm = _map()
    with pytest.raises(PrimordialError, match="use 'trace:w'"):
        fm.gate_columns(["w"], [0])
    with pytest.raises(PrimordialError, match="'r' has no traces"):
        fm.gate_columns(["trace:r"], [0])
    with pytest.raises(PrimordialError, match="not among the observation keys"):
        fm.gate_columns(["nope"], [0])
    with pytest.raises(PrimordialError, match="bind"):
        FeatureMap(traces={"f": [3.0]}).transform(_obs(3), [0])
    with pytest.raises(PrimordialError, match="has no key"):
        fm.transform({"r": np.zeros((3, 2)), "f": np.zeros((3, 1))}, [0])


def test_minima_join_their_key_before_the_hinges():
    fm = FeatureMap(hinges={"r": [0.5]}, minima={"r": [[0, 2], [1]]}).bind(["r"], {"r": 3})
    assert fm.d_x == (3 + 2) * 1 and fm.step_columns("r") == list(range(5))
    obs = {"r": np.array([[0.4, 0.1, 0.2], [0.9, 0.6, 0.3]])}
    F = fm.transform(obs, lags=[0])
    # hinge 0.5 of r_0, r_1, r_2, then of min(r_0, r_2) and of min(r_1)
    want = np.maximum(0.0, 0.5 - np.array([[0.4, 0.1, 0.2, 0.2, 0.1],
                                           [0.9, 0.6, 0.3, 0.3, 0.6]])) / 0.5
    np.testing.assert_allclose(F, want, rtol=1e-15)
    raw = FeatureMap(minima={"r": [[0, 1, 2]]}).bind(["r"], {"r": 3})
    np.testing.assert_array_equal(raw.transform(obs, [0])[:, 3], [0.1, 0.3])
    back = FeatureMap.from_dict(fm.to_dict())
    assert back == fm and back.minima == {"r": ((0, 2), (1,))}
    assert "r + min of [0, 2] + min of [1] hinges at 0.5" in fm.describe()
    assert "minima" not in _map().to_dict()  # files without minima are as before
    online = fm.online([0, 2])
    rows = [online.step(fm.flatten({"r": obs["r"][t:t + 1]}), t == 0)[0][0] for t in range(2)]
    np.testing.assert_allclose(np.array(rows), fm.transform(obs, [0, 2]), atol=1e-15)


def test_a_gate_key_min_picks_a_keys_minima_at_every_delay():
    fm = FeatureMap(hinges={"r": [0.5, 0.8]}, traces={"b": [10]},
                    minima={"r": [[0, 2], [1]]}).bind(["r"], {"r": 3, "b": 1})
    # per knot: r_0, r_1, r_2, min(r_0, r_2), min(r_1); two knots, d_x = 10, then the trace
    assert fm.minimum_columns("r") == [3, 4, 8, 9]
    assert fm.gate_columns(["min:r"], [0, 2]) == [3, 4, 8, 9, 13, 14, 18, 19]
    assert fm.gate_columns(["min:r", "trace:b"], [0]) == [3, 4, 8, 9, 10]
    obs = {"r": np.array([[0.4, 0.1, 0.2], [0.9, 0.6, 0.7]]), "b": np.zeros((2, 1))}
    F = fm.transform(obs, lags=[0])
    m = np.array([[0.2, 0.1], [0.7, 0.6]])
    want = np.concatenate([np.maximum(0.0, c - m) / c for c in (0.5, 0.8)], axis=1)
    np.testing.assert_allclose(F[:, fm.minimum_columns("r")], want, rtol=1e-15)
    raw = FeatureMap(minima={"r": [[0, 1, 2]]}).bind(["r"], {"r": 3})
    assert raw.gate_columns(["min:r"], [0]) == [3]
    with pytest.raises(PrimordialError, match="'b' has no minima"):
        fm.gate_columns(["min:b"], [0])


@pytest.mark.parametrize(("minima", "message"), [
    ({"r": [[]]}, "non-empty list of whole component indices"),
    ({"r": [[0.5]]}, "whole component indices"),
    ({"r": [[-1]]}, ">= 0"),
    ({"r": [[1, 1]]}, "repeats within a group"),
    ({"r": "abc"}, "groups of component indices"),
    ([[0]], "give a dict"),
])
def test_bad_minima_say_what_is_wrong(minima, message):
    with pytest.raises(PrimordialError, match=message):
        FeatureMap(minima=minima)


def test_minima_layout_errors():
    dims = {"r": 2, "f": 1}
    with pytest.raises(PrimordialError, match="minima of \\['f'\\]: not among"):
        FeatureMap(minima={"f": [[0]]}).bind(["r"], dims)
    with pytest.raises(PrimordialError, match="names component 2, but 'r' has 2"):
        FeatureMap(minima={"r": [[0, 2]]}).bind(["r"], dims)
