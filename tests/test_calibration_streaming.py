"""Streaming shape from motion: partial_fit equals the batch linear fit, merge equals
concatenation, forgetting tracks a known drift, thin updates are held back, memory is flat."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

from calibration import CalibrationError, ShapeFromMotionCalibrator
from calibration.streaming import MomentStatistics, bias_solution, linear_solution, monomial_map
from sfm_envs.sensors import StrainGaugeSensor

G = 10.0
ARM = np.array([0.0, 0.0, 0.1])


def directions(rng: np.random.Generator, n: int, cone_deg: float | None = None) -> np.ndarray:
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    if cone_deg is not None:  # within cone_deg of +z
        tilt = np.radians(cone_deg) * np.sqrt(rng.uniform(size=n))
        az = rng.uniform(0, 2 * np.pi, size=n)
        u = np.c_[np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)]
    return u


def readings(sensor: StrainGaugeSensor, u: np.ndarray, rng: np.random.Generator,
             bias_offset: np.ndarray | None = None) -> np.ndarray:
    f = G * u
    Z = sensor.measure(np.c_[f, np.cross(ARM, f)], rng=rng)
    return Z if bias_offset is None else Z + bias_offset


def known(sensor: StrainGaugeSensor) -> tuple[np.ndarray, np.ndarray]:
    F = G * np.vstack([np.eye(3), -np.eye(3)])
    return sensor.noise_free(np.c_[F, np.cross(ARM, F)]), F


def metric(C: np.ndarray) -> np.ndarray:
    """``CᵀC``: the calibration up to its orthogonal frame."""
    return C.T @ C


@pytest.fixture(scope="module")
def data():
    sensor = StrainGaugeSensor(seed=4, quantize=False)
    rng = np.random.default_rng(0)
    Z = readings(sensor, directions(rng, 12_000), rng)
    return sensor, Z


def test_monomial_map_is_exact():
    rng = np.random.default_rng(1)
    B, c, y = rng.normal(size=(3, 5)), rng.normal(size=3), rng.normal(size=(4, 5))
    T = monomial_map(B, c)

    def m(v):
        q = v.size
        j, k = np.triu_indices(q)
        return np.r_[1.0, v, v[j] * v[k]]

    for row in y:
        assert np.allclose(T @ m(row), m(B @ row + c), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("bias", [True, False])
def test_partial_fit_equals_batch_linear_fit(data, bias):
    sensor, Z = data
    if not bias:
        Z = Z - sensor.true_bias
    batch = ShapeFromMotionCalibrator(bias=bias, refine="none").fit(Z)
    stream = ShapeFromMotionCalibrator(bias=bias, refine="none")
    for chunk in np.array_split(Z, 17):  # uneven chunks, some smaller than BLOCK_ROWS
        stream.partial_fit(chunk)
    Cb, Cs = batch.calibration_.matrix_, stream.calibration_.matrix_
    assert np.allclose(metric(Cs), metric(Cb), rtol=1e-9, atol=1e-12 * np.abs(metric(Cb)).max())
    assert np.allclose(stream.calibration_.bias_, batch.calibration_.bias_, rtol=0, atol=1e-8)
    # The stream takes singular values from the eigenvalues of the moment matrix (s²): s_k loses
    # ε (s₀ / s_k)² relatively, 1.6e-10 for the noise-level ones here (measured up to 4.4 times
    # that on three OpenBLAS kernels); the batch SVD loses only ε s₀ / s_k.
    sv = np.asarray(batch.diagnostics_["singular_values"])
    tol = 100 * np.finfo(float).eps * (sv[0] / sv) ** 2
    assert np.all(np.abs(np.asarray(stream.diagnostics_["singular_values"]) - sv) <= tol * sv)
    for key, k in (("gap", 3), ("noise_std_counts", -1), ("relative_noise", -1),
                   ("constraint_condition", 2)):  # each as conditioned as the s_k it rests on
        assert stream.diagnostics_[key] == pytest.approx(batch.diagnostics_[key], rel=tol[k])
    # moment-based coverage agrees with the sample version where |u| = 1 (to the noise)
    assert stream.diagnostics_["direction_coverage"] == pytest.approx(
        batch.diagnostics_["direction_coverage"], abs=1e-3)
    assert stream.diagnostics_["n_samples"] == Z.shape[0]
    # oriented by the same known loads, the two calibrations are the same matrix
    Zk, Fk = known(sensor)
    if bias:
        batch_k = ShapeFromMotionCalibrator(refine="none").fit(Z, known_loads=(Zk, Fk))
        stream.align(Zk, Fk)
        assert np.allclose(stream.calibration_.matrix_, batch_k.calibration_.matrix_,
                           rtol=1e-9, atol=1e-12)


def test_frame_is_kept_after_known_loads(data):
    sensor, Z = data
    Zk, Fk = known(sensor)
    stream = ShapeFromMotionCalibrator(refine="none")
    chunks = np.array_split(Z, 12)
    stream.partial_fit(chunks[0], known_loads=(Zk, Fk))
    assert stream.calibration_.frame == "sensor"
    for c in chunks[1:]:
        stream.partial_fit(c)
        assert stream.calibration_.frame == "sensor"
        assert stream.diagnostics_["frame_change_deg"] < 1.0
    # the loads the fixture applied (its generator draws the directions first)
    F_true = G * directions(np.random.default_rng(0), 12_000)[:500]
    F_hat = stream.predict(Z[:500])
    assert np.sqrt(np.mean((F_hat - F_true) ** 2)) < 0.01 * G


def test_merge_equals_concatenation(data):
    _, Z = data
    a, b = Z[:5000], Z[5000:]
    sa = ShapeFromMotionCalibrator(refine="none").partial_fit(a[:2000]).partial_fit(a[2000:])
    sb = ShapeFromMotionCalibrator(refine="none").partial_fit(b)
    whole = MomentStatistics(Z.shape[1]).update(Z)
    summed = sa.stats_ + sb.stats_  # different origins: b's moments are shifted exactly
    assert not np.array_equal(sa.stats_.origin, sb.stats_.origin)
    assert summed.samples_seen == Z.shape[0]
    shifted = summed.shifted(whole.origin)
    assert np.allclose(shifted.P, whole.P, rtol=1e-10, atol=1e-10 * np.abs(whole.P).max())
    merged = sa.merge(sb)
    batch = ShapeFromMotionCalibrator(refine="none").fit(Z)
    assert np.allclose(metric(merged.calibration_.matrix_), metric(batch.calibration_.matrix_),
                       rtol=1e-9)
    assert np.allclose(merged.calibration_.bias_, batch.calibration_.bias_, atol=1e-8)
    # statistics travel as plain JSON between the workers of a map-reduce
    again = MomentStatistics.from_dict(json.loads(json.dumps(sb.stats_.to_dict())))
    assert np.array_equal(again.P, sb.stats_.P)


def test_merge_refuses_other_sensors(data):
    _, Z = data
    st = MomentStatistics(8).update(Z[:100])
    with pytest.raises(CalibrationError, match="different sensors"):
        st.merge(MomentStatistics(6).update(Z[:100, :6]))
    with pytest.raises(CalibrationError, match="gauge columns"):
        ShapeFromMotionCalibrator().partial_fit(Z[:100]).partial_fit(Z[:100, :6])


def test_forgetting_weights_and_effective_samples():
    rng = np.random.default_rng(2)
    Z = rng.normal(size=(3000, 8))
    h = 200.0
    st = MomentStatistics(8, half_life=h)
    for c in np.array_split(Z, 7):
        st.update(c)
    w = 0.5 ** (np.arange(Z.shape[0])[::-1] / h)  # the newest sample weighs 1
    assert st.weight == pytest.approx(w.sum(), rel=1e-12)
    assert st.effective_samples == pytest.approx(w.sum() ** 2 / (w @ w), rel=1e-12)
    assert np.allclose(st.mean(), Z[0] * 0 + (w @ Z) / w.sum(), rtol=1e-10)
    # steady state: 2h/ln2 effective samples
    assert st.effective_samples == pytest.approx(2 * h / np.log(2), rel=0.01)


def test_forgetting_tracks_a_known_bias_drift():
    """A bias ramp of 5 counts per 1000 samples: without forgetting the estimate lags by half
    the elapsed time; with a half-life of 1000 samples it lags by h/ln2 and with lag
    compensation by far less."""
    sensor = StrainGaugeSensor(seed=2, quantize=False)
    rng = np.random.default_rng(3)
    n, chunk = 20_000, 500
    v = rng.normal(size=sensor.n_gauges)
    v *= 5.0 / 1000.0 / np.sqrt(np.mean(v * v))  # counts per sample
    h = 1000.0
    ests = {"none": ShapeFromMotionCalibrator(refine="none"),
            "h": ShapeFromMotionCalibrator(refine="none", half_life=h),
            "comp": ShapeFromMotionCalibrator(refine="none", half_life=h, lag_compensation=True)}
    for start in range(0, n, chunk):
        idx = np.arange(start, start + chunk)
        Z = readings(sensor, directions(rng, chunk), rng, bias_offset=idx[:, None] * v)
        for est in ests.values():
            est.partial_fit(Z)
    truth = sensor.true_bias + (n - 1) * v
    lag = {k: float(-(e.calibration_.bias_ - truth) @ v / (v @ v)) for k, e in ests.items()}
    assert lag["none"] == pytest.approx(n / 2, rel=0.05)
    assert lag["h"] == pytest.approx(h / np.log(2), rel=0.1)
    assert abs(lag["comp"]) < 0.1 * h
    assert not any(e.diagnostics_["held"] for e in ests.values())


def test_bias_stream_tracks_with_a_known_shape():
    sensor = StrainGaugeSensor(seed=5, quantize=False)
    rng = np.random.default_rng(4)
    Z = readings(sensor, directions(rng, 6000), rng)
    est = ShapeFromMotionCalibrator(refine="none").fit(Z, known_loads=known(sensor))
    offset = np.linspace(-30, 30, sensor.n_gauges)
    Z2 = readings(sensor, directions(rng, 800, cone_deg=60), rng, bias_offset=offset)
    st = MomentStatistics(sensor.n_gauges).update(Z2)
    z0, info = bias_solution(st, est.calibration_.matrix_, est.calibration_.bias_,
                             radius=est.alignment_.scale,
                             noise_std=est.diagnostics_["noise_std_counts"])
    C = est.calibration_.matrix_
    err_before = np.linalg.norm(C @ (est.calibration_.bias_ - sensor.true_bias - offset))
    err_after = np.linalg.norm(C @ (z0 - sensor.true_bias - offset))
    assert err_before > 0.1 and err_after < 0.02 * err_before
    # a still robot cannot place the centre
    still = MomentStatistics(sensor.n_gauges).update(
        readings(sensor, np.tile([[0.0, 0.0, 1.0]], (500, 1)), rng))
    with pytest.raises(CalibrationError, match="bias excitation|did not converge"):
        bias_solution(still, C, est.calibration_.bias_, radius=est.alignment_.scale)


def test_thin_updates_are_held_back(data):
    sensor, Z = data
    Zk, Fk = known(sensor)
    rng = np.random.default_rng(5)
    est = ShapeFromMotionCalibrator(refine="none", half_life=1500.0)
    est.partial_fit(Z[:6000], known_loads=(Zk, Fk))
    assert not est.diagnostics_["held"]
    good = est.calibration_
    F_check = G * directions(rng, 400)
    Z_check = sensor.noise_free(np.c_[F_check, np.cross(ARM, F_check)])
    err_good = np.sqrt(np.mean((good.apply(Z_check) - F_check) ** 2))
    # a long still period: with forgetting the data become one point, the update is held
    still = readings(sensor, np.tile([[0.0, 0.0, 1.0]], (20_000, 1)), rng)
    held_seen = False
    for c in np.array_split(still, 40):
        est.partial_fit(c)
        err = np.sqrt(np.mean((est.calibration_.apply(Z_check) - F_check) ** 2))
        assert err < 2 * err_good + 0.01  # never degraded
        held_seen |= est.diagnostics_["held"]
    assert held_seen and est.diagnostics_["held"]
    reason = est.diagnostics_["hold_reason"]
    assert "InsufficientExcitationError" in reason
    assert est.calibration_ is good or np.allclose(est.calibration_.matrix_, good.matrix_,
                                                   rtol=0.05)
    assert est.diagnostics_["updates_held"] > 0
    # then a cone of orientations: still held
    cone = readings(sensor, directions(rng, 8000, cone_deg=20), rng)
    for c in np.array_split(cone, 8):
        est.partial_fit(c)
        err = np.sqrt(np.mean((est.calibration_.apply(Z_check) - F_check) ** 2))
        assert err < 2 * err_good + 0.01
    assert est.diagnostics_["held"]
    assert any(w in est.diagnostics_["hold_reason"] for w in ("coverage", "gap", "ellipsoid",
                                                               "eigenvalue"))
    # rich motion again: accepted
    est.partial_fit(readings(sensor, directions(rng, 8000), rng))
    assert not est.diagnostics_["held"] and est.calibration_.frame == "sensor"


def test_fresh_thin_stream_has_no_calibration_but_says_why(data):
    sensor, _ = data
    rng = np.random.default_rng(6)
    est = ShapeFromMotionCalibrator().partial_fit(
        readings(sensor, directions(rng, 3000, cone_deg=15), rng), known_loads=known(sensor))
    assert est.diagnostics_["held"] and not hasattr(est, "calibration_")
    assert est.diagnostics_["hold_reason"]
    # the known loads wait for the first accepted update
    est.partial_fit(readings(sensor, directions(rng, 5000), rng))
    assert not est.diagnostics_["held"] and est.calibration_.frame == "sensor"


def test_memory_is_flat(data):
    _, Z = data
    est = ShapeFromMotionCalibrator(refine="none", half_life=500.0)
    sizes = []
    for c in np.array_split(np.vstack([Z] * 4), 24):
        est.partial_fit(c)
        sizes.append(len(pickle.dumps(est)))
    assert max(sizes) - min(sizes) < 0.02 * max(sizes)
    assert est.stats_.nbytes == (45 * 45 + 8) * 8


def test_linear_solution_refuses_thin_statistics():
    rng = np.random.default_rng(7)
    st = MomentStatistics(8).update(rng.normal(size=(50, 8)) + 100.0)
    with pytest.raises(CalibrationError):
        linear_solution(st, 3, min_gap=5.0)
    with pytest.raises(CalibrationError, match="half_life"):
        MomentStatistics(8, half_life=-1)
    with pytest.raises(CalibrationError, match="no samples"):
        MomentStatistics(8).mean()


def test_bias_half_life_tracks_a_drift_with_a_long_shape_window():
    """Shape on a long window (the tracked drift removed from its statistics), bias on a short
    one: the force error after a 100-count ramp stays near the noise, a single forgetting rate
    of the same length lags."""
    sensor = StrainGaugeSensor(seed=6, quantize=False)
    rng = np.random.default_rng(8)
    Zk, Fk = known(sensor)
    v = rng.normal(size=sensor.n_gauges)
    v *= 5.0 / 1000.0 / np.sqrt(np.mean(v * v))
    ests = {"long": ShapeFromMotionCalibrator(refine="none", half_life=5000.0),
            "split": ShapeFromMotionCalibrator(refine="none", half_life=5000.0,
                                               bias_half_life=300.0, lag_compensation=True)}
    n, chunk = 20_000, 250
    for start in range(0, n, chunk):
        idx = np.arange(start, start + chunk)
        Z = readings(sensor, directions(rng, chunk), rng, bias_offset=idx[:, None] * v)
        for est in ests.values():
            est.partial_fit(Z, known_loads=(Zk, Fk) if start == 0 else None)
    F = G * directions(rng, 500)
    Z_now = sensor.noise_free(np.c_[F, np.cross(ARM, F)]) + n * v
    err = {k: np.sqrt(np.mean((e.predict(Z_now) - F) ** 2)) for k, e in ests.items()}
    assert err["split"] < 0.2 * err["long"]
    assert err["split"] < 0.02
    assert ests["split"].diagnostics_["bias_held"] is False


def test_bias_fit_refuses_readings_off_the_sphere():
    """A changed load (e.g. contact) does not lie on the calibration's sphere: held."""
    sensor = StrainGaugeSensor(seed=5, quantize=False)
    rng = np.random.default_rng(9)
    est = ShapeFromMotionCalibrator(refine="none").fit(
        readings(sensor, directions(rng, 6000), rng), known_loads=known(sensor))
    u = directions(rng, 2000)
    f = G * u * rng.uniform(0.5, 1.5, size=(2000, 1))  # magnitudes vary by ±50 %
    Z = sensor.measure(np.c_[f, np.cross(ARM, f)], rng=rng)
    st = MomentStatistics(sensor.n_gauges).update(Z)
    with pytest.raises(CalibrationError, match="do not lie on the sphere"):
        bias_solution(st, est.calibration_.matrix_, est.calibration_.bias_,
                      radius=est.alignment_.scale)


def test_forgetting_streams_merge_after_ageing(data):
    """With forgetting, shard 1 aged by the length of shard 2 plus shard 2 equals one stream
    over both: the map-reduce recipe of docs/insitu.md."""
    _, Z = data
    h = 3000.0
    one = MomentStatistics(8, half_life=h).update(Z[:7000]).update(Z[7000:])
    first = MomentStatistics(8, half_life=h).update(Z[:7000]).age(Z.shape[0] - 7000)
    second = MomentStatistics(8, half_life=h).update(Z[7000:])
    merged = (first + second).shifted(one.origin)
    assert merged.weight == pytest.approx(one.weight, rel=1e-12)
    assert merged.effective_samples == pytest.approx(one.effective_samples, rel=1e-12)
    assert np.allclose(merged.P, one.P, rtol=1e-9, atol=1e-10 * np.abs(one.P).max())
