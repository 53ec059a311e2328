"""A sensor that is not linear: the diagnosis (thin excitation, nonlinear response or drift,
from the noise measured on the data itself) and shape from motion's warning and refusal."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calibration import (
    InsufficientExcitationError,
    NonlinearResponseError,
    NonlinearResponseWarning,
    SensorDriftError,
    ShapeFromMotionCalibrator,
)
from calibration.nonlinearity import NONLINEAR_WARN, diagnose_excess
from sfm_envs.sensors import SensorDrift, StrainGaugeSensor

G = 9.81
NOISE = 2.0
#: The thin-excitation wording of the gap test, kept as it was before the diagnosis.
THIN = ("the loads are confined to a plane or are too small for the noise. Apply them in all "
        "directions.")


def sphere(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def holds(rng: np.random.Generator, n_holds: int = 40, per_hold: int = 40,
          masses: tuple[float, ...] = (1.0, 2.0, 3.0)) -> tuple[np.ndarray, np.ndarray]:
    """Still holds of 1, 2 and 3 kg in directions over the sphere, in time order, as the real
    3-D printed sensor's data were taken: forces ``F (n, 3)`` and relative magnitudes ``(n,)``."""
    m = np.repeat(np.tile(masses, n_holds), per_hold)
    D = np.repeat(sphere(rng, n_holds * len(masses)), per_hold, axis=0)
    return G * D * m[:, None], m / max(masses)


def wrist(nonlinearity: float, force_range: float = 30.0, **kw) -> StrainGaugeSensor:
    return StrainGaugeSensor(seed=0, nonlinearity=nonlinearity, force_range=force_range,
                             noise_std=NOISE, **kw)


def readings(sensor: StrainGaugeSensor, F: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return sensor.measure(np.c_[F, np.zeros_like(F)], rng=rng)


def test_strongly_quadratic_sensor_gets_the_nonlinearity_diagnosis() -> None:
    """The gap fails as on the real 3-D printed sensor, but the readings are far above the noise
    in every discarded direction: the message names the nonlinearity, not the excitation."""
    rng = np.random.default_rng(0)
    F, mags = holds(rng)
    Z = readings(wrist(1.0), F, rng)
    diag = diagnose_excess(Z, 3)
    # the noise measured on the data: 2 counts of gauge noise plus 1/12 count² of rounding,
    # within the ~4 % a median-based estimate of 4800 differences scatters by
    assert diag.noise_source == "consecutive differences"
    assert diag.noise_counts == pytest.approx(np.hypot(NOISE, np.sqrt(1 / 12)), rel=0.05)
    assert diag.cause == "nonlinear" and diag.excess > 100
    with pytest.raises(NonlinearResponseError) as info:
        ShapeFromMotionCalibrator().fit(Z, magnitudes=mags)
    msg = str(info.value)
    assert "is not separated from singular value 4" in msg
    assert "not linear in the load" in msg and "LeastSquaresCalibrator(degree=2)" in msg
    assert "counts of noise measured on the data itself (from consecutive differences)" in msg
    assert "Apply them in all directions" not in msg  # the experiment was fine
    # fit_trials says which trial
    with pytest.raises(NonlinearResponseError, match=r"^trial 0: singular value 3"):
        ShapeFromMotionCalibrator().fit_trials(
            [Z, Z, Z], [np.zeros(3), np.r_[0.1, 0, 0], np.r_[0, 0.1, 0]],
            [(Z[:3], F[:3])] * 3, magnitudes=[mags] * 3)


def test_shuffled_samples_still_get_the_nonlinearity_diagnosis() -> None:
    """Without time order the differences see the signal; the quadratic residual bounds the
    noise instead (looser at 100 % nonlinearity, where the inverse is not quadratic)."""
    rng = np.random.default_rng(1)
    F, mags = holds(rng)
    order = rng.permutation(len(F))
    Z = readings(wrist(1.0), F[order], rng)
    with pytest.raises(NonlinearResponseError, match="from quadratic residual"):
        ShapeFromMotionCalibrator().fit(Z, magnitudes=mags[order])


def test_a_drifting_sensor_gets_the_drift_diagnosis() -> None:
    rng = np.random.default_rng(2)
    F, mags = holds(rng)
    sensor = wrist(0.0, drift=SensorDrift(bias_rate=100.0, bias_walk=0.0, gain_drift=0.0))
    Z = np.empty((len(F), sensor.n_gauges))
    for i, f in enumerate(F):
        Z[i] = readings(sensor, f[None, :], rng)[0]
        sensor.advance(0.01)
    with pytest.raises(SensorDriftError, match="drifted during the run.*bias_half_life"):
        ShapeFromMotionCalibrator().fit(Z, magnitudes=mags)
    assert diagnose_excess(Z, 3).explained_by_time > 0.9


def great_circle(rng: np.random.Generator, n: int) -> np.ndarray:
    theta = rng.uniform(0.0, 2 * np.pi, n)
    R = Rotation.random(random_state=1).as_matrix()
    return G * np.c_[np.cos(theta), np.sin(theta), np.zeros(n)] @ R.T


def cone(rng: np.random.Generator, n: int, half_angle_deg: float) -> np.ndarray:
    ct = rng.uniform(np.cos(np.radians(half_angle_deg)), 1.0, n)
    phi = rng.uniform(0.0, 2 * np.pi, n)
    st = np.sqrt(1.0 - ct**2)
    R = Rotation.random(random_state=2).as_matrix()
    return G * np.c_[st * np.cos(phi), st * np.sin(phi), ct] @ R.T


@pytest.mark.parametrize("nonlinearity", [0.0, 0.3])
def test_a_plane_keeps_the_thin_excitation_message(nonlinearity: float) -> None:
    rng = np.random.default_rng(3)
    Z = StrainGaugeSensor(seed=1, noise_std=NOISE, nonlinearity=nonlinearity).measure(
        np.c_[great_circle(rng, 1000), np.zeros((1000, 3))], rng=rng)
    assert diagnose_excess(Z, 3).cause == "noise"
    with pytest.raises(InsufficientExcitationError) as info:
        ShapeFromMotionCalibrator().fit(Z)
    assert str(info.value).endswith(THIN)


@pytest.mark.parametrize("nonlinearity", [0.0, 0.3])
def test_a_small_cone_keeps_its_message(nonlinearity: float) -> None:
    rng = np.random.default_rng(4)
    Z = StrainGaugeSensor(seed=1, noise_std=NOISE, nonlinearity=nonlinearity).measure(
        np.c_[cone(rng, 1000, 20.0), np.zeros((1000, 3))], rng=rng)
    with pytest.raises(InsufficientExcitationError, match="a plane or a small cone"):
        ShapeFromMotionCalibrator().fit(Z)


def sphere_fit(nonlinearity: float, force_range: float = 30.0, seed: int = 5, **kw):
    rng = np.random.default_rng(seed)
    n = 3000
    mags = np.repeat([1.0, 2.0, 3.0], n // 3)
    F = G * sphere(rng, n) * mags[:, None]
    Z = readings(wrist(nonlinearity, force_range), F, rng)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        est = ShapeFromMotionCalibrator(**kw).fit(Z, magnitudes=mags / 3,
                                                  known_loads=(Z[:4], F[:4]))
    return est, [w for w in caught if issubclass(w.category, NonlinearResponseWarning)]


@pytest.mark.parametrize("nonlinearity, force_range", [(0.0, 30.0), (0.005, 40.0)])
def test_no_warning_on_a_linear_sensor_or_at_the_fingertips_default(
        nonlinearity: float, force_range: float) -> None:
    """Linear, and FingerPress-v0's 0.5 % at 40 N full scale: no word."""
    est, caught = sphere_fit(nonlinearity, force_range)
    assert not caught
    assert est.diagnostics_["nonlinear_share"] < NONLINEAR_WARN


@pytest.mark.parametrize("nonlinearity", [0.02, 0.1])
def test_a_nonlinear_sensor_warns_with_the_figure(nonlinearity: float) -> None:
    est, caught = sphere_fit(nonlinearity)
    assert len(caught) == 1
    share = est.diagnostics_["nonlinear_share"]
    assert share > NONLINEAR_WARN
    msg = str(caught[0].message)
    assert f"{share:.2%} of the load signal" in msg and "degree=2" in msg
    assert est.diagnostics_["excess"]["cause"] == "nonlinear"


def test_past_the_limit_the_fit_refuses_and_none_never_does() -> None:
    with pytest.raises(NonlinearResponseError, match=r"exceeds max_nonlinearity=0.005.*"
                                                     r"not linear in the load"):
        sphere_fit(0.1, max_nonlinearity=0.005)
    est, caught = sphere_fit(0.3, max_nonlinearity=None)
    assert len(caught) == 1 and est.diagnostics_["nonlinear_share"] > 0.03
    with pytest.raises(ValueError, match="max_nonlinearity=0"):
        sphere_fit(0.0, max_nonlinearity=0)


# -- ShapeFromMotionCalibrator(degree=2): the quadratic map from magnitudes and known loads ----
def quadratic_case(nonlinearity: float, k: int, seed: int = 6):
    """1-3 kg waved over the sphere, ``k`` known holds, a held-out set."""
    rng = np.random.default_rng(seed)
    sensor = wrist(nonlinearity)
    mags = np.repeat([1.0, 2.0, 3.0], 1000)
    F = G * sphere(rng, mags.size) * mags[:, None]
    Z = readings(sensor, F, rng)
    Fk = G * sphere(rng, k) * rng.choice([1.0, 2.0, 3.0], k)[:, None]
    Zk = readings(sensor, np.repeat(Fk, 50, axis=0), rng).reshape(k, 50, -1).mean(axis=1)
    Ft = G * sphere(rng, 1000) * rng.choice([1.0, 2.0, 3.0], 1000)[:, None]
    return Z, mags / 3, (Zk, Fk), readings(sensor, Ft, rng), Ft


def force_rmse(P: np.ndarray, F: np.ndarray) -> float:
    return float(np.sqrt(np.mean((P - F) ** 2)))


def test_quadratic_map_beats_least_squares_with_the_same_known_loads(tmp_path) -> None:
    from calibration import Calibration, LeastSquaresCalibrator

    Z, mags, known, Zt, Ft = quadratic_case(0.1, 16)
    with warnings.catch_warnings():
        warnings.simplefilter("error", NonlinearResponseWarning)  # degree 2 is the remedy
        quad = ShapeFromMotionCalibrator(degree=2).fit(Z, known_loads=known, magnitudes=mags)
    lin = ShapeFromMotionCalibrator(max_nonlinearity=None)
    with pytest.warns(NonlinearResponseWarning):
        lin.fit(Z, known_loads=known, magnitudes=mags)
    ls = LeastSquaresCalibrator().fit(*known)
    e_quad, e_lin, e_ls = (force_rmse(est.predict(Zt), Ft) for est in (quad, lin, ls))
    # measured (benchmarks/nonlinear_sensor.py, 5 seeds): 0.020, 0.47 and 0.068 N
    assert e_quad < e_ls / 2 and e_quad < e_lin / 10, (e_quad, e_ls, e_lin)
    cal = quad.calibration_
    assert cal.degree == 2 and cal.frame == "sensor" and cal.metadata["degree"] == 2
    assert quad.diagnostics_["quadratic"]["magnitude_rms"] < \
        quad.diagnostics_["quadratic"]["magnitude_rms_start"] / 5
    back = Calibration.load(cal.save(tmp_path / "quad.json"))
    np.testing.assert_array_equal(back.apply(Zt), quad.predict(Zt))


def test_quadratic_map_on_a_linear_sensor_stays_at_the_noise() -> None:
    Z, mags, known, Zt, Ft = quadratic_case(0.0, 16)
    quad = ShapeFromMotionCalibrator(degree=2).fit(Z, known_loads=known, magnitudes=mags)
    lin = ShapeFromMotionCalibrator().fit(Z, known_loads=known, magnitudes=mags)
    # measured 0.0045 N both: the quadratic terms stay near zero
    assert force_rmse(quad.predict(Zt), Ft) < 1.5 * force_rmse(lin.predict(Zt), Ft)


def test_quadratic_map_needs_enough_known_loads() -> None:
    from calibration import CalibrationError, DegenerateKnownLoadsError

    Z, mags, (Zk, Fk), _, _ = quadratic_case(0.1, 8)
    with pytest.raises(DegenerateKnownLoadsError, match="give known_loads"):
        ShapeFromMotionCalibrator(degree=2).fit(Z, magnitudes=mags)
    with pytest.raises(DegenerateKnownLoadsError, match="4 known loads are too few.*at least 8"):
        ShapeFromMotionCalibrator(degree=2).fit(Z, known_loads=(Zk[:4], Fk[:4]),
                                                magnitudes=mags)
    with pytest.raises(CalibrationError, match="degree=3"):
        ShapeFromMotionCalibrator(degree=3).fit(Z, known_loads=(Zk, Fk))
    with pytest.raises(CalibrationError, match="fit_trials is linear"):
        ShapeFromMotionCalibrator(degree=2).fit_trials([Z] * 3, [np.zeros(3)] * 3,
                                                       [(Zk, Fk)] * 3)
    with pytest.raises(CalibrationError, match="partial_fit streams the linear"):
        ShapeFromMotionCalibrator(degree=2).partial_fit(Z)
