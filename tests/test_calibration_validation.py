"""Non-real input is refused, and every NaN message's remedy names the call that checked it."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from calibration import (
    CalibrationError,
    CollaborativeCalibrator,
    LeastSquaresCalibrator,
    ShapeFromMotionCalibrator,
)
from calibration.metrics import frame_free_rmse


@pytest.fixture(scope="module")
def data(loads):
    sensor = loads.clean_sensor(0)
    rng = np.random.default_rng(0)
    F = loads.G * loads.sphere(rng, 400)
    Z = sensor.noise_free(loads.wrench(F))
    Fk = loads.G * np.eye(3)
    Zk = sensor.noise_free(loads.wrench(Fk))
    return F, Z, Zk, Fk


@pytest.fixture(scope="module")
def sfm(data):
    F, Z, Zk, Fk = data
    return ShapeFromMotionCalibrator().fit(Z, known_loads=(Zk, Fk))


def _with_nan(a: np.ndarray, row: int = 3) -> np.ndarray:
    a = np.array(a, dtype=float)
    a[row, 0] = np.nan
    return a


# -- non-real data -------------------------------------------------------------------------------
@pytest.mark.parametrize("kind, convert, needle", [
    ("complex", lambda Z: Z + 1e-3j, "complex"),
    ("bool", lambda Z: Z > Z.mean(), "boolean"),
    ("str", lambda Z: Z.astype(str), "strings"),
    ("object", lambda Z: Z.astype(object), "objects"),
])
def test_fit_rejects_non_real_readings(data, kind, convert, needle) -> None:
    _, Z, _, _ = data
    bad = convert(Z)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning on the way to the error
        with pytest.raises(CalibrationError) as info:
            ShapeFromMotionCalibrator().fit(bad)
    msg = str(info.value)
    assert msg.startswith("Z must be a real numeric array"), msg
    assert str(bad.dtype) in msg and needle in msg, msg


def test_every_entry_point_rejects_complex(data, sfm) -> None:
    F, Z, Zk, Fk = data
    Zc, Fc = Z.astype(complex), F.astype(complex)
    cases = [
        ("F ", lambda: LeastSquaresCalibrator().fit(Z, Fc)),
        ("Z ", lambda: LeastSquaresCalibrator().fit(Zc, F)),
        ("Z ", lambda: sfm.predict(Zc[:5])),
        ("Z ", lambda: sfm.calibration_.apply(Zc[0])),
        ("F_known ", lambda: ShapeFromMotionCalibrator().fit(Z, known_loads=(Zk, Fk + 0j))),
        ("magnitudes ", lambda: ShapeFromMotionCalibrator().fit(
            Z, magnitudes=np.ones(len(Z), complex))),
        ("Z_a ", lambda: CollaborativeCalibrator().fit(Zc, Z)),
        ("F_pred ", lambda: frame_free_rmse(Fc, F)),
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for name, call in cases:
            with pytest.raises(CalibrationError, match="complex") as info:
                call()
            assert str(info.value).startswith(name), (name, info.value)


def test_real_integer_and_float32_input_still_fit(data) -> None:
    F, Z, _, _ = data
    counts = np.round(Z).astype(np.int64)  # ADC counts are integers
    got = LeastSquaresCalibrator().fit(counts, F).calibration_.matrix_
    ref = LeastSquaresCalibrator().fit(counts.astype(float), F).calibration_.matrix_
    np.testing.assert_array_equal(got, ref)
    assert LeastSquaresCalibrator().fit(Z.astype(np.float32), F).calibration_.n_outputs == 3


def test_ragged_rows_are_named(data) -> None:
    with pytest.raises(CalibrationError, match="equal-length rows"):
        ShapeFromMotionCalibrator().fit([[1.0, 2.0], [3.0]])


# -- NaN remedies worded for the call ------------------------------------------------------------
def test_nan_messages_fit_the_call(data, sfm) -> None:
    F, Z, Zk, Fk = data
    cases = [
        ("before fitting", lambda: ShapeFromMotionCalibrator().fit(_with_nan(Z))),
        ("known loads before fitting", lambda: ShapeFromMotionCalibrator().fit(
            Z, known_loads=(Zk, _with_nan(Fk, 1)))),
        ("samples before predicting", lambda: sfm.predict(_with_nan(Z[:5]))),
        ("samples before applying the calibration",
         lambda: sfm.calibration_.apply(_with_nan(Z[:5]))),
        ("samples before fitting", lambda: LeastSquaresCalibrator().fit(_with_nan(Z), F)),
        ("samples before fitting", lambda: LeastSquaresCalibrator().fit(Z, _with_nan(F))),
        ("samples before predicting",
         lambda: LeastSquaresCalibrator().fit(Z, F).predict(_with_nan(Z[:5]))),
        ("samples before fitting", lambda: CollaborativeCalibrator().fit(Z, _with_nan(Z))),
        ("before computing errors", lambda: frame_free_rmse(_with_nan(F), F)),
    ]
    for needle, call in cases:
        with pytest.raises(CalibrationError, match="NaN/inf") as info:
            call()
        assert needle in str(info.value), (needle, str(info.value))
        assert "(first rows: [" in str(info.value)


def test_align_nan_says_aligning(data) -> None:
    _, Z, Zk, Fk = data
    est = ShapeFromMotionCalibrator().fit(Z)
    with pytest.raises(CalibrationError, match="known loads before aligning"):
        est.align(_with_nan(Zk, 0), Fk)
    est.align(Zk, Fk)  # the failed call left the arbitrary-frame fit usable
    assert est.calibration_.frame == "sensor"


def test_fit_trials_known_loads_nan(loads) -> None:
    sensor = loads.clean_sensor(1)
    rng = np.random.default_rng(1)
    arms = [np.array([0.0, 0.0, 0.1]), np.array([0.06, 0.0, 0.1]), np.array([0.0, 0.06, 0.1])]
    trials, known = [], []
    for r in arms:
        F = loads.G * loads.sphere(rng, 300)
        trials.append(sensor.noise_free(loads.wrench(F, r)))
        Fk = loads.G * np.eye(3)
        known.append((sensor.noise_free(loads.wrench(Fk, r)), Fk))
    known[2] = (known[2][0], _with_nan(known[2][1], 2))
    with pytest.raises(CalibrationError) as info:
        ShapeFromMotionCalibrator().fit_trials(trials, arms, known)
    msg = str(info.value)
    assert "known_loads[2] loads" in msg and "known loads before fitting" in msg, msg


def test_collaborative_known_loads_and_tare_nan(data) -> None:
    _, Z, Zk, Fk = data
    with pytest.raises(CalibrationError, match="known loads before fitting"):
        CollaborativeCalibrator().fit(Z, Z, known_loads=(_with_nan(Zk, 0), Fk))
    with pytest.raises(CalibrationError, match="tare readings before fitting"):
        CollaborativeCalibrator().fit(Z, Z, known_loads=(Zk, Fk),
                                      tare=np.full(Z.shape[1], np.nan))


def test_collaborative_predict_nan(loads) -> None:
    """A real fit (two sensors whose relative rotation varies), then NaN readings to predict."""
    rng = np.random.default_rng(2)
    sa, sb = loads.clean_sensor(10), loads.clean_sensor(20)
    Fa = loads.sphere(rng, 600) * rng.uniform(1.0, 20.0, (600, 1))
    Fb = -np.array([_rotation(rng) @ f for f in Fa])
    cc = CollaborativeCalibrator().fit(sa.noise_free(loads.wrench(Fa)),
                                       sb.noise_free(loads.wrench(Fb)))
    Za, Zb = sa.noise_free(loads.wrench(Fa[:5])), sb.noise_free(loads.wrench(Fb[:5]))
    assert np.all(np.isfinite(cc.predict(Za, Zb)[1]))
    with pytest.raises(CalibrationError, match="samples before predicting"):
        cc.predict(Za, _with_nan(Zb, 1))


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q
