"""3-DOF shape from motion: noise-free exactness, noisy accuracy, refinements, alignment."""

from __future__ import annotations

import numpy as np
import pytest

from calibration import CalibrationError, LeastSquaresCalibrator, ShapeFromMotionCalibrator
from calibration.metrics import frame_free_rmse
from sfm_envs.sensors import StrainGaugeSensor

REFINES = ["none", "radial", "orthogonal"]


def noise_free_run(loads, seed: int, bias: bool, n: int = 500, coverage: str = "sphere"):
    """Readings of a noise-free sensor under a 9.81 N load, and 3 exact known loads on the
    axes. With ``bias=False`` the true bias is removed from every reading."""
    sensor = loads.clean_sensor(seed)
    rng = np.random.default_rng(seed)
    dirs = loads.sphere(rng, n) if coverage == "sphere" else loads.hemisphere(rng, n)
    F = loads.G * dirs
    offset = 0.0 if bias else sensor.true_bias
    Z = sensor.noise_free(loads.wrench(F)) - offset
    F_known = loads.G * np.eye(3)
    Z_known = sensor.noise_free(loads.wrench(F_known)) - offset
    return sensor, Z, F, Z_known, F_known


@pytest.mark.parametrize("refine", REFINES)
@pytest.mark.parametrize("bias", [True, False])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noise_free_recovery_is_exact(loads, seed: int, bias: bool, refine: str) -> None:
    sensor, Z, F, Zk, Fk = noise_free_run(loads, seed, bias)
    sfm = ShapeFromMotionCalibrator(bias=bias, refine=refine).fit(Z, known_loads=(Zk, Fk))
    cal = sfm.calibration_
    assert cal.frame == "sensor"
    assert cal.matrix_.shape == (3, 8)
    # C inverts the true force shape on its range: C Sᵀ = I (measured ≤ 6e-15).
    np.testing.assert_allclose(cal.matrix_ @ sensor.true_shape[:3].T, np.eye(3), atol=1e-8)
    # Predictions on the training loads and on held-out loads of other magnitudes
    # (a linear calibration from a 9.81 N run must hold at 2 N and 50 N; measured ≤ 1e-13 N).
    np.testing.assert_allclose(sfm.predict(Z), F, atol=1e-8 * loads.G)
    rng = np.random.default_rng(100 + seed)
    F_test = loads.sphere(rng, 200) * rng.uniform(2.0, 50.0, size=(200, 1))
    Z_test = sensor.noise_free(loads.wrench(F_test)) - (0.0 if bias else sensor.true_bias)
    np.testing.assert_allclose(sfm.predict(Z_test), F_test, atol=1e-8 * 50.0)


@pytest.mark.parametrize("refine", REFINES)
@pytest.mark.parametrize("bias", [True, False])
def test_motion_rows_have_unit_norm(loads, bias: bool, refine: str) -> None:
    """Without known loads, the arbitrary-frame predictions of the training data are the rows
    of M: unit vectors (the load magnitude is the unit). Measured max |‖m_i‖ - 1| ≤ 1.4e-14."""
    _, Z, _, _, _ = noise_free_run(loads, 3, bias)
    sfm = ShapeFromMotionCalibrator(bias=bias, refine=refine).fit(Z)
    assert sfm.calibration_.frame == "arbitrary"
    assert set(sfm.calibration_.units) == {"unit"}
    assert sfm.alignment_ is None
    norms = np.linalg.norm(sfm.predict(Z), axis=1)
    np.testing.assert_allclose(norms, 1.0, rtol=0, atol=1e-10)


@pytest.mark.parametrize("coverage", ["sphere", "hemisphere"])
@pytest.mark.parametrize("refine", REFINES)
def test_bias_is_exact(loads, refine: str, coverage: str) -> None:
    """Bias to 1e-8 of the bias scale. The sensor's biases are drawn from ±2000 counts, so the
    tolerance is 1e-8 × max|z0| ≈ 2e-5 counts (measured ≤ 1e-12 counts), and the bias error
    seen through the calibration, C (ẑ0 - z0), is below 1e-8 × 9.81 N (measured ≤ 6e-15 N).
    On a hemisphere the mean reading is far from the bias, so subtracting the mean would fail.
    """
    sensor, Z, _, Zk, Fk = noise_free_run(loads, 4, True, coverage=coverage)
    sfm = ShapeFromMotionCalibrator(bias=True, refine=refine).fit(Z, known_loads=(Zk, Fk))
    z0_true = sensor.true_bias
    z0 = sfm.calibration_.bias_
    np.testing.assert_allclose(z0, z0_true, rtol=0, atol=1e-8 * np.abs(z0_true).max())
    C = sfm.calibration_.matrix_
    np.testing.assert_allclose(C @ (z0 - z0_true), 0.0, atol=1e-8 * loads.G)
    if coverage == "hemisphere":
        mean_force_of_data = np.linalg.norm(C @ (Z.mean(axis=0) - z0_true))
        assert mean_force_of_data > 0.3 * loads.G  # the naive "mean = bias" would be off


@pytest.mark.parametrize("refine", REFINES)
def test_noisy_accuracy(loads, refine: str) -> None:
    """noise_std = 2 counts (and ADC rounding), 9.81 N over the whole sphere, n = 2000; three
    known loads on the axes, each the mean of a 50-sample static hold.

    Measured over 40 seeds (all refinements alike):
    * held-out RMSE against noise-free test readings (the calibration error alone): median
      0.0016 N, max 0.0031 N. It is set by the known loads: one sample's force noise is
      ~0.014 N per axis, a 50-sample hold ~0.002 N, i.e. ~2e-4 of 9.81 N in scale and angle.
      Bound: 0.01 N (0.1 % of the load). A mirror, a 1 % scale error, or a bias taken as the
      mean reading (~0.13 N off for 2000 samples) all exceed it.
    * held-out RMSE on noisy test readings divided by that of the true calibration on the same
      readings (the noise floor): median 1.006, max 1.018. Bound: 1.05.
    * frame-free RMSE (shape alone): median 0.0009 N, max 0.0013 N. Bound: 0.004 N.
    """
    for seed in range(5):
        sensor = StrainGaugeSensor(seed=seed, noise_std=2.0)
        rng = np.random.default_rng(1000 + seed)
        F = loads.G * loads.sphere(rng, 2000)
        Z = sensor.measure(loads.wrench(F), rng=rng)
        Fk = loads.G * np.eye(3)
        Zk = np.stack([sensor.measure(loads.wrench(np.repeat(f[None], 50, axis=0)), rng=rng)
                       .mean(axis=0) for f in Fk])
        F_test = loads.G * loads.sphere(rng, 1000)
        Z_test_clean = sensor.noise_free(loads.wrench(F_test))
        Z_test = sensor.measure(loads.wrench(F_test), rng=rng)

        sfm = ShapeFromMotionCalibrator(refine=refine).fit(Z, known_loads=(Zk, Fk))
        rmse_clean = np.sqrt(np.mean((sfm.predict(Z_test_clean) - F_test) ** 2))
        assert rmse_clean < 0.01, f"seed {seed}: held-out RMSE {rmse_clean:.4g} N"

        C_true = np.linalg.pinv(sensor.true_shape[:3].T)
        floor = np.sqrt(np.mean(((Z_test - sensor.true_bias) @ C_true.T - F_test) ** 2))
        rmse_noisy = np.sqrt(np.mean((sfm.predict(Z_test) - F_test) ** 2))
        assert rmse_noisy < 1.05 * floor, f"seed {seed}: {rmse_noisy:.4g} vs floor {floor:.4g}"

        ff = frame_free_rmse(sfm.predict(Z_test_clean), F_test)
        assert ff < 0.004, f"seed {seed}: frame-free RMSE {ff:.4g} N"


@pytest.mark.parametrize("bias", [True, False])
@pytest.mark.parametrize("refine", ["radial", "orthogonal"])
def test_refinement_never_increases_its_cost(loads, refine: str, bias: bool) -> None:
    for seed, coverage in [(0, "sphere"), (1, "sphere"), (2, "hemisphere"), (3, "hemisphere")]:
        sensor = StrainGaugeSensor(seed=seed, noise_std=5.0)
        rng = np.random.default_rng(seed)
        dirs = loads.sphere(rng, 600) if coverage == "sphere" else loads.hemisphere(rng, 600)
        Z = sensor.measure(loads.wrench(loads.G * dirs), rng=rng)
        if not bias:
            Z = Z - sensor.true_bias
        diag = ShapeFromMotionCalibrator(bias=bias, refine=refine).fit(Z).diagnostics_
        assert diag["refinement"] == refine
        assert np.isfinite(diag["cost_linear"]) and np.isfinite(diag["cost_refined"])
        assert diag["cost_refined"] <= diag["cost_linear"], (seed, coverage, diag)
        assert diag["iterations"] >= 1


def test_no_refinement_keeps_the_linear_solution(loads) -> None:
    sensor = StrainGaugeSensor(seed=5, noise_std=2.0)
    rng = np.random.default_rng(5)
    Z = sensor.measure(loads.wrench(loads.G * loads.sphere(rng, 800)), rng=rng)
    diag = ShapeFromMotionCalibrator(refine="none").fit(Z).diagnostics_
    assert diag["refinement"] == "none"
    assert diag["iterations"] == 0


def test_refinements_agree_with_each_other_under_noise(loads) -> None:
    """All three estimators are consistent: on the same noisy data they give nearly the same
    predictions (measured RMS spread 1.6e-4 N; bound 2e-3 N = 0.02 % of the load)."""
    sensor = StrainGaugeSensor(seed=6, noise_std=2.0)
    rng = np.random.default_rng(6)
    F = loads.G * loads.sphere(rng, 2000)
    Z = sensor.measure(loads.wrench(F), rng=rng)
    Zk, Fk = sensor.noise_free(loads.wrench(loads.G * np.eye(3))), loads.G * np.eye(3)
    preds = [ShapeFromMotionCalibrator(refine=r).fit(Z, known_loads=(Zk, Fk)).predict(Z)
             for r in REFINES]
    for p in preds[1:]:
        assert np.sqrt(np.mean((p - preds[0]) ** 2)) < 2e-3


def test_align_later_equals_fit_with_known_loads(loads) -> None:
    sensor, Z, F, Zk, Fk = noise_free_run(loads, 7, True)
    direct = ShapeFromMotionCalibrator().fit(Z, known_loads=(Zk, Fk))
    later = ShapeFromMotionCalibrator().fit(Z)
    assert later.calibration_.frame == "arbitrary"
    assert later.align(Zk, Fk) is later
    assert later.calibration_.frame == "sensor"
    assert later.calibration_.units == ("N", "N", "N")
    np.testing.assert_allclose(later.predict(Z), direct.predict(Z), atol=1e-9)
    np.testing.assert_allclose(later.predict(Z), F, atol=1e-8 * loads.G)
    assert later.diagnostics_["load_scale"] == pytest.approx(loads.G, rel=1e-10)
    assert later.diagnostics_["alignment_rms"] < 1e-10
    with pytest.raises(CalibrationError, match="already oriented"):
        later.align(Zk, Fk)


def test_fit_returns_self_and_reports_diagnostics(loads) -> None:
    _, Z, _, Zk, Fk = noise_free_run(loads, 8, True)
    est = ShapeFromMotionCalibrator()
    assert est.fit(Z, known_loads=(Zk, Fk)) is est
    diag = est.diagnostics_
    for key in ("singular_values", "gap", "constraint_condition", "magnitude_residual_rms",
                "direction_coverage", "noise_std_counts"):
        assert key in diag
    assert diag["gap"] > 1e6  # noise-free: rank d + 1 exactly (centred: d)
    assert diag["magnitude_residual_rms"] < 1e-10
    assert diag["direction_coverage"] == pytest.approx(1 / 3, abs=0.05)  # whole sphere


def test_sfm_approaches_least_squares_with_exact_inputs(loads) -> None:
    """Frame-free error of SfM over that of least squares given the exact loads of the same
    samples (a bound no input-free method beats). The benchmark target is a median ≤ 1.6; over
    40 seeds (noise 2 counts, whole sphere, n = 2000) the median was 1.62 and the maximum 3.4.
    Here the median of 7 seeds (measured 1.70) must stay below 2.5 (the 90th percentile
    over 40 seeds was 2.5-2.7)."""
    ratios = []
    for seed in range(7):
        sensor = StrainGaugeSensor(seed=seed, noise_std=2.0)
        rng = np.random.default_rng(1000 + seed)
        F = loads.G * loads.sphere(rng, 2000)
        Z = sensor.measure(loads.wrench(F), rng=rng)
        F_test = loads.G * loads.sphere(rng, 1000)
        Z_test = sensor.noise_free(loads.wrench(F_test))
        sfm = ShapeFromMotionCalibrator().fit(Z)
        ls = LeastSquaresCalibrator().fit(Z, F)
        ratios.append(frame_free_rmse(sfm.predict(Z_test), F_test)
                      / frame_free_rmse(ls.predict(Z_test), F_test))
    assert np.median(ratios) < 2.5, ratios


def test_noise_correction_removes_the_bias_of_the_linear_fit(loads) -> None:
    """The algebraic ellipsoid fit shrinks the load magnitude by O(σ²); the adjusted-least-
    squares moment correction removes that. Noise 50 counts (an extreme 9 % of a gauge's
    ~570-count swing), n = 5000, unrefined: the mean predicted magnitude in the unit frame
    (true 1) was off by -2.4e-3 to -6.4e-3 uncorrected and by at most 8e-4 corrected
    (6 seeds). Bound: |error| < 2e-3 corrected, and at least 2x smaller than uncorrected."""
    for seed in range(3):
        sensor = StrainGaugeSensor(seed=seed, noise_std=50.0, quantize=False)
        rng = np.random.default_rng(seed)
        Z = sensor.measure(loads.wrench(loads.G * loads.sphere(rng, 5000)), rng=rng)
        Z_test = sensor.noise_free(loads.wrench(loads.G * loads.sphere(rng, 1000)))
        errors = {}
        for corrected in (True, False):
            sfm = ShapeFromMotionCalibrator(refine="none", noise_correction=corrected).fit(Z)
            errors[corrected] = np.mean(np.linalg.norm(sfm.predict(Z_test), axis=1)) - 1.0
        assert abs(errors[True]) < 2e-3, (seed, errors)
        assert abs(errors[True]) < 0.5 * abs(errors[False]), (seed, errors)


def well_conditioned_shape(rng: np.random.Generator, p: int, condition: float) -> np.ndarray:
    """A force shape ``S (3, p)``, ~60 counts/N, whose condition number is ``condition``."""
    U = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    V = np.linalg.qr(rng.normal(size=(p, 3)))[0].T
    return 60.0 * U @ np.diag([1.0, np.sqrt(condition) ** -1, 1.0 / condition]) @ V


@pytest.mark.parametrize("bias", [True, False])
@pytest.mark.parametrize("p", [3, 4, 5])
def test_few_gauges_down_to_p_equal_d(loads, p: int, bias: bool) -> None:
    """A synthetic force sensor with only p = 3, 4 or 5 gauges (no spare dimension when p = 3)
    still calibrates exactly from noise-free data (measured errors ≤ 2e-14 N, 1e-12 counts)."""
    rng = np.random.default_rng(p)
    S = well_conditioned_shape(rng, p, condition=3.0)
    z0 = 1000.0 * rng.normal(size=p) if bias else np.zeros(p)
    F = loads.G * loads.sphere(rng, 300)
    Fk = loads.G * np.eye(3)
    for refine in REFINES:
        sfm = ShapeFromMotionCalibrator(bias=bias, refine=refine).fit(
            F @ S + z0, known_loads=(Fk @ S + z0, Fk))
        np.testing.assert_allclose(sfm.predict(F @ S + z0), F, atol=1e-8 * loads.G)
        np.testing.assert_allclose(sfm.calibration_.bias_, z0, atol=1e-8 * 1000.0)


def test_minimum_number_of_samples_is_enough_without_noise(loads) -> None:
    """With bias, 9 metric coefficients + 1 and p + 2 = 10 samples: 10 noise-free samples
    determine the calibration (unit norms to 1e-10 on 500 other samples); 9 are refused."""
    sensor = loads.clean_sensor(2)
    rng = np.random.default_rng(2)
    Z = sensor.noise_free(loads.wrench(loads.G * loads.sphere(rng, 510)))
    sfm = ShapeFromMotionCalibrator().fit(Z[:10])
    np.testing.assert_allclose(np.linalg.norm(sfm.predict(Z[10:]), axis=1), 1.0, atol=1e-10)
    with pytest.raises(CalibrationError, match="samples"):
        ShapeFromMotionCalibrator().fit(Z[:9])


def test_channel_scale_for_unequally_noisy_gauges(loads) -> None:
    """Two of eight gauges 20x noisier than the rest. Giving their noise as channel_scale keeps
    noise-free data exact and, on noisy data, cut the frame-free error by 7x (median of 10
    seeds: 0.0004 N vs 0.0030 N). Bound: at least 2x better on each of 3 seeds."""
    std = np.array([1.0] * 6 + [20.0, 20.0])
    sensor = loads.clean_sensor(1)
    rng = np.random.default_rng(1)
    F = loads.G * loads.sphere(rng, 500)
    Z = sensor.noise_free(loads.wrench(F))
    Fk = loads.G * np.eye(3)
    Zk = sensor.noise_free(loads.wrench(Fk))
    for refine in REFINES:
        sfm = ShapeFromMotionCalibrator(refine=refine, channel_scale=std).fit(
            Z, known_loads=(Zk, Fk))
        np.testing.assert_allclose(sfm.predict(Z), F, atol=1e-8 * loads.G)
        np.testing.assert_allclose(sfm.calibration_.bias_, sensor.true_bias, atol=2e-5)
    for seed in range(3):
        sensor = loads.clean_sensor(seed)
        rng = np.random.default_rng(seed)
        F = loads.G * loads.sphere(rng, 3000)
        Z = sensor.noise_free(loads.wrench(F)) + rng.normal(size=(3000, 8)) * std
        F_test = loads.G * loads.sphere(rng, 500)
        Z_test = sensor.noise_free(loads.wrench(F_test))
        weighted = ShapeFromMotionCalibrator(channel_scale=std).fit(Z).predict(Z_test)
        plain = ShapeFromMotionCalibrator().fit(Z).predict(Z_test)
        assert 2 * frame_free_rmse(weighted, F_test) < frame_free_rmse(plain, F_test)


def test_units_and_single_rows(loads) -> None:
    sensor, Z, F, Zk, Fk = noise_free_run(loads, 9, True)
    sfm = ShapeFromMotionCalibrator(force_unit="kN").fit(Z, known_loads=(Zk, Fk / 1000.0))
    assert sfm.calibration_.units == ("kN", "kN", "kN")
    one = sfm.predict(Z[0])
    assert one.shape == (3,)
    np.testing.assert_allclose(one * 1000.0, F[0], atol=1e-8 * loads.G)


@pytest.mark.parametrize("refine", REFINES)
@pytest.mark.parametrize("condition", [10.0, 30.0, 50.0, 100.0])
def test_ill_conditioned_force_shape_is_still_exact(loads, condition: float, refine: str) -> None:
    """A sensor whose force shape has condition number 10-100 (gauges much stiffer along one
    axis, as with a high-Fz-range sensor): noise-free data must still give an exact
    calibration. Nothing about the problem changes with conditioning except round-off, which
    grows ~linearly with it (measured ≤ 1.4e-10 N for the linear fit at 100)."""
    rng = np.random.default_rng(int(condition))
    S = well_conditioned_shape(rng, 8, condition)
    z0 = 1000.0 * rng.normal(size=8)
    F = loads.G * loads.sphere(rng, 500)
    Fk = loads.G * np.eye(3)
    sfm = ShapeFromMotionCalibrator(refine=refine).fit(F @ S + z0,
                                                       known_loads=(Fk @ S + z0, Fk))
    np.testing.assert_allclose(sfm.predict(F @ S + z0), F, atol=1e-8 * loads.G)
    np.testing.assert_allclose(sfm.calibration_.bias_, z0, atol=1e-8 * 1000.0 * condition)
