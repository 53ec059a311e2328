"""Bad input: every error is a ValueError subclass whose message names the problem; non-real
data is refused and every NaN remedy names the call that checked it."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calibration import (
    CalibrationError,
    CollaborativeCalibrator,
    DegenerateKnownLoadsError,
    InsufficientExcitationError,
    LeastSquaresCalibrator,
    NotFittedError,
    NotPositiveDefiniteError,
    RankDeficiencyError,
    ShapeFromMotionCalibrator,
)
from calibration.constraints import fit_quadric
from calibration.metrics import frame_free_rmse
from sfm_envs.sensors import StrainGaugeSensor

ERRORS = [CalibrationError, DegenerateKnownLoadsError, InsufficientExcitationError,
          NotFittedError, NotPositiveDefiniteError, RankDeficiencyError]


@pytest.mark.parametrize("exc", ERRORS)
def test_every_error_is_a_value_error(exc) -> None:
    assert issubclass(exc, ValueError)


@pytest.fixture(scope="module")
def data(loads):
    sensor = loads.clean_sensor(0)
    rng = np.random.default_rng(0)
    F = loads.G * loads.sphere(rng, 400)
    Z = sensor.noise_free(loads.wrench(F))
    Fk = loads.G * np.eye(3)
    return sensor, F, Z, sensor.noise_free(loads.wrench(Fk)), Fk


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_readings(data, bad) -> None:
    _, F, Z, _, _ = data
    Z = Z.copy()
    Z[17, 3] = bad
    with pytest.raises(CalibrationError, match="NaN/inf") as info:
        ShapeFromMotionCalibrator().fit(Z)
    assert "17" in str(info.value)  # the offending row is named
    with pytest.raises(CalibrationError, match="NaN/inf"):
        LeastSquaresCalibrator().fit(Z, F)


def test_non_finite_loads(data) -> None:
    _, F, Z, Zk, Fk = data
    F = F.copy()
    F[2, 0] = np.nan
    with pytest.raises(CalibrationError, match="NaN/inf"):
        LeastSquaresCalibrator().fit(Z, F)
    Fk = Fk.copy()
    Fk[0, 0] = np.inf
    with pytest.raises(CalibrationError, match="NaN/inf"):
        ShapeFromMotionCalibrator().fit(Z, known_loads=(Zk, Fk))


def test_one_dimensional_readings(data) -> None:
    _, F, Z, _, _ = data
    with pytest.raises(CalibrationError, match="2-D"):
        ShapeFromMotionCalibrator().fit(Z[:, 0])
    with pytest.raises(CalibrationError, match="2-D"):
        LeastSquaresCalibrator().fit(Z[:, 0], F)
    with pytest.raises(CalibrationError, match="numeric"):
        ShapeFromMotionCalibrator().fit([["a", "b"]])


def test_loads_with_wrong_columns(data) -> None:
    _, F, Z, Zk, Fk = data
    with pytest.raises(CalibrationError, match="columns"):
        LeastSquaresCalibrator().fit(Z, np.c_[F, F[:, :1]])  # 4 columns
    with pytest.raises(CalibrationError, match="columns"):
        ShapeFromMotionCalibrator().fit(Z, known_loads=(Zk, Fk[:, :2]))
    with pytest.raises(CalibrationError, match="columns"):
        ShapeFromMotionCalibrator().fit(Z, known_loads=(Zk[:, :7], Fk))


def test_mismatched_rows(data) -> None:
    _, F, Z, Zk, Fk = data
    with pytest.raises(CalibrationError, match="samples"):
        LeastSquaresCalibrator().fit(Z, F[:-1])
    with pytest.raises(DegenerateKnownLoadsError, match="rows"):
        ShapeFromMotionCalibrator().fit(Z, known_loads=(Zk[:2], Fk))


def test_predict_with_wrong_gauge_count(data) -> None:
    _, _, Z, _, _ = data
    sfm = ShapeFromMotionCalibrator().fit(Z)
    with pytest.raises(CalibrationError, match="columns"):
        sfm.predict(Z[:, :6])


@pytest.mark.parametrize("bias", [True, False])
def test_fewer_samples_than_unknowns(data, bias: bool) -> None:
    _, F, Z, _, _ = data
    with pytest.raises(RankDeficiencyError, match="samples"):
        ShapeFromMotionCalibrator(bias=bias).fit(Z[:6])
    # Least squares needs one sample per output, plus one for the bias.
    n = 3 if bias else 2
    with pytest.raises(RankDeficiencyError, match="samples"):
        LeastSquaresCalibrator(bias=bias).fit(Z[:n], F[:n])


def test_fewer_gauges_than_the_rank(data) -> None:
    _, _, Z, _, _ = data
    with pytest.raises(RankDeficiencyError, match="gauge"):
        ShapeFromMotionCalibrator().fit(Z[:, :2])


def test_bad_settings() -> None:
    Z = np.random.default_rng(0).normal(size=(100, 8))
    with pytest.raises(CalibrationError, match="refine"):
        ShapeFromMotionCalibrator(refine="best").fit(Z)
    with pytest.raises(CalibrationError, match="force_dim"):
        ShapeFromMotionCalibrator(force_dim=4).fit(Z)
    with pytest.raises(CalibrationError, match="ridge"):
        LeastSquaresCalibrator(ridge=-1.0).fit(Z, Z[:, :3])


def great_circle(loads, rng, n: int) -> np.ndarray:
    theta = rng.uniform(0.0, 2 * np.pi, n)
    R = Rotation.random(random_state=1).as_matrix()
    return loads.G * np.c_[np.cos(theta), np.sin(theta), np.zeros(n)] @ R.T


def cone(loads, rng, n: int, half_angle_deg: float) -> np.ndarray:
    cos_max = np.cos(np.radians(half_angle_deg))
    ct = rng.uniform(cos_max, 1.0, n)
    phi = rng.uniform(0.0, 2 * np.pi, n)
    st = np.sqrt(1.0 - ct**2)
    R = Rotation.random(random_state=2).as_matrix()
    return loads.G * np.c_[st * np.cos(phi), st * np.sin(phi), ct] @ R.T


@pytest.mark.parametrize("noise", [0.0, 2.0])
@pytest.mark.parametrize("bias", [True, False])
def test_loads_in_a_plane_are_insufficient(loads, noise: float, bias: bool) -> None:
    sensor = StrainGaugeSensor(seed=1, noise_std=noise, quantize=noise > 0)
    rng = np.random.default_rng(1)
    Z = sensor.measure(loads.wrench(great_circle(loads, rng, 1000)), rng=rng)
    if not bias:
        Z = Z - sensor.true_bias
    with pytest.raises(InsufficientExcitationError, match="plane"):
        ShapeFromMotionCalibrator(bias=bias).fit(Z)


@pytest.mark.parametrize("noise", [0.0, 2.0])
@pytest.mark.parametrize("bias", [True, False])
def test_loads_in_a_small_cone_are_insufficient(loads, noise: float, bias: bool) -> None:
    sensor = StrainGaugeSensor(seed=1, noise_std=noise, quantize=noise > 0)
    rng = np.random.default_rng(2)
    Z = sensor.measure(loads.wrench(cone(loads, rng, 1000, 20.0)), rng=rng)
    if not bias:
        Z = Z - sensor.true_bias
    with pytest.raises(InsufficientExcitationError, match="cone"):
        ShapeFromMotionCalibrator(bias=bias).fit(Z)


def test_a_hemisphere_is_enough(loads) -> None:
    """The coverage check must not reject honest data: half the sphere calibrates fine."""
    sensor = loads.clean_sensor(1)
    rng = np.random.default_rng(3)
    F = loads.G * loads.hemisphere(rng, 800)
    Z = sensor.noise_free(loads.wrench(F))
    sfm = ShapeFromMotionCalibrator().fit(Z)
    assert sfm.diagnostics_["direction_coverage"] > 0.05


def hyperboloid(rng, n: int) -> np.ndarray:
    """Points with x² + y² - z² = 1 (a hyperboloid of one sheet)."""
    u = rng.uniform(-1.5, 1.5, n)
    phi = rng.uniform(0.0, 2 * np.pi, n)
    return np.c_[np.cosh(u) * np.cos(phi), np.cosh(u) * np.sin(phi), np.sinh(u)]


@pytest.mark.parametrize("bias", [True, False])
def test_loads_on_a_hyperboloid_give_a_non_positive_definite_metric(loads, bias: bool) -> None:
    """Loads whose magnitude is not constant but obeys fx² + fy² - fz² = g²: the only quadric
    through the readings is a hyperboloid, and clipping its negative eigenvalue would be a lie."""
    sensor = StrainGaugeSensor(seed=2, noise_std=2.0)
    rng = np.random.default_rng(4)
    Z = sensor.measure(loads.wrench(loads.G * hyperboloid(rng, 1000)), rng=rng)
    if not bias:
        Z = Z - sensor.true_bias
    with pytest.raises(NotPositiveDefiniteError, match="negative eigenvalue"):
        ShapeFromMotionCalibrator(bias=bias).fit(Z)


@pytest.mark.parametrize("centered", [False, True])
def test_fit_quadric_rejects_a_hyperboloid(centered: bool) -> None:
    rng = np.random.default_rng(5)
    x = hyperboloid(rng, 500) + (np.array([1.0, -2.0, 0.5]) if centered else 0.0)
    with pytest.raises(NotPositiveDefiniteError, match="eigenvalue"):
        fit_quadric(x, centered=centered)


@pytest.mark.parametrize("centered", [False, True])
def test_fit_quadric_recovers_an_ellipsoid(centered: bool) -> None:
    """The same linear fit on an exact ellipsoid returns it (Q and centre)."""
    rng = np.random.default_rng(6)
    A = rng.normal(size=(3, 3)) + 3 * np.eye(3)
    c = np.array([0.3, -1.0, 2.0]) if centered else np.zeros(3)
    u = rng.normal(size=(500, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    x = u @ A.T + c  # (x - c)ᵀ Q (x - c) = 1 with Q = A⁻ᵀ A⁻¹
    ell = fit_quadric(x, centered=centered)
    Ainv = np.linalg.inv(A)
    np.testing.assert_allclose(ell.Q, Ainv.T @ Ainv, atol=1e-10)
    np.testing.assert_allclose(ell.center, c, atol=1e-10)
    np.testing.assert_allclose(ell.radial_residuals(x), 0.0, atol=1e-10)


def test_predict_before_fit() -> None:
    Z = np.zeros((3, 8))
    for est in (ShapeFromMotionCalibrator(), LeastSquaresCalibrator()):
        with pytest.raises(NotFittedError, match="fit"):
            est.predict(Z)
        with pytest.raises(AttributeError):  # NotFittedError is also an AttributeError
            est.predict(Z)
    with pytest.raises(NotFittedError, match="fit"):
        ShapeFromMotionCalibrator().align(Z, np.eye(3))


def test_a_load_too_small_for_the_noise_is_insufficient(loads) -> None:
    """0.05 N swings each gauge by ~3 counts, about the 2-count noise: no clear rank-3 gap."""
    sensor = StrainGaugeSensor(seed=3, noise_std=2.0)
    rng = np.random.default_rng(3)
    Z = sensor.measure(loads.wrench(0.05 * loads.sphere(rng, 2000)), rng=rng)
    with pytest.raises(InsufficientExcitationError, match="noise"):
        ShapeFromMotionCalibrator().fit(Z)


# -- non-real data and NaN remedies worded for the call -------------------------------------------
@pytest.fixture(scope="module")
def sfm(data):
    _, F, Z, Zk, Fk = data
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
    _, _, Z, _, _ = data
    bad = convert(Z)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning on the way to the error
        with pytest.raises(CalibrationError) as info:
            ShapeFromMotionCalibrator().fit(bad)
    msg = str(info.value)
    assert msg.startswith("Z must be a real numeric array"), msg
    assert str(bad.dtype) in msg and needle in msg, msg


def test_every_entry_point_rejects_complex(data, sfm) -> None:
    _, F, Z, Zk, Fk = data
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
    _, F, Z, _, _ = data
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
    _, F, Z, Zk, Fk = data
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
    _, _, Z, Zk, Fk = data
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
    _, _, Z, Zk, Fk = data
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
