"""The known-load baseline ``LeastSquaresCalibrator``."""

from __future__ import annotations

import numpy as np
import pytest

from calibration import LeastSquaresCalibrator, RankDeficiencyError
from sfm_envs.sensors import StrainGaugeSensor


def force_data(loads, seed: int, n: int, bias: bool = True):
    sensor = loads.clean_sensor(seed)
    rng = np.random.default_rng(seed)
    F = loads.sphere(rng, n) * rng.uniform(1.0, 30.0, size=(n, 1))
    Z = sensor.noise_free(loads.wrench(F)) - (0.0 if bias else sensor.true_bias)
    return sensor, rng, F, Z


@pytest.mark.parametrize("bias", [True, False])
def test_exact_force_recovery(loads, bias: bool) -> None:
    sensor, rng, F, Z = force_data(loads, 0, 200, bias)
    ls = LeastSquaresCalibrator(bias=bias).fit(Z, F)
    cal = ls.calibration_
    assert cal.matrix_.shape == (3, 8)
    assert cal.axes == ("fx", "fy", "fz")
    np.testing.assert_allclose(cal.matrix_ @ sensor.true_shape[:3].T, np.eye(3), atol=1e-10)
    F_test = loads.sphere(rng, 100) * 40.0
    Z_test = sensor.noise_free(loads.wrench(F_test)) - (0.0 if bias else sensor.true_bias)
    np.testing.assert_allclose(ls.predict(Z_test), F_test, atol=1e-9 * 40.0)
    if bias:
        # Only the bias seen through C is identifiable from force-only data (p > 3).
        np.testing.assert_allclose(cal.matrix_ @ (cal.bias_ - sensor.true_bias), 0.0,
                                   atol=1e-9)
    np.testing.assert_allclose(ls.diagnostics_["residual_rms"], 0.0, atol=1e-9)
    assert ls.diagnostics_["rank"] == 3


def test_exact_wrench_recovery_with_bias(loads) -> None:
    sensor = loads.clean_sensor(1)
    rng = np.random.default_rng(1)
    W = np.c_[rng.normal(scale=20.0, size=(300, 3)), rng.normal(scale=2.0, size=(300, 3))]
    ls = LeastSquaresCalibrator().fit(sensor.noise_free(W), W)
    cal = ls.calibration_
    assert cal.axes == ("fx", "fy", "fz", "tx", "ty", "tz")
    assert cal.units == ("N", "N", "N", "N·m", "N·m", "N·m")
    np.testing.assert_allclose(cal.matrix_, sensor.true_calibration_matrix, atol=1e-10)
    # With 6 outputs and 8 gauges the bias is still identifiable only through C.
    np.testing.assert_allclose(cal.matrix_ @ (cal.bias_ - sensor.true_bias), 0.0, atol=1e-9)
    W_test = np.c_[rng.normal(scale=20.0, size=(50, 3)), rng.normal(scale=2.0, size=(50, 3))]
    np.testing.assert_allclose(ls.predict(sensor.noise_free(W_test)), W_test,
                               atol=1e-9 * np.abs(W_test).max())


def test_minimum_sample_count_is_exact_without_noise(loads) -> None:
    """One sample per output (plus one for the bias) determines C on the load subspace."""
    sensor, rng, F, Z = force_data(loads, 2, 4, bias=True)
    ls = LeastSquaresCalibrator().fit(Z, F)
    F_test = loads.sphere(rng, 20) * 10.0
    np.testing.assert_allclose(ls.predict(sensor.noise_free(loads.wrench(F_test))), F_test,
                               atol=1e-7)


def test_ridge_shrinks_and_stays_accurate(loads) -> None:
    sensor = StrainGaugeSensor(seed=3, noise_std=2.0)
    rng = np.random.default_rng(3)
    F = loads.sphere(rng, 500) * 9.81
    Z = sensor.measure(loads.wrench(F), rng=rng)
    Zc, Fc = Z - Z.mean(axis=0), F - F.mean(axis=0)
    s = np.linalg.svd(Zc, compute_uv=False)
    norms, rmses = [], []
    for ridge in (0.0, 1e-6 * s[0] ** 2, 0.1 * s[2] ** 2, s[0] ** 2):
        ls = LeastSquaresCalibrator(ridge=ridge).fit(Z, F)
        assert ls.calibration_.metadata["ridge"] == ridge
        C = ls.calibration_.matrix_
        if ridge:
            # The ridge solution of the normal equations, (ZcᵀZc + λI) Cᵀ = ZcᵀFc. Solving them
            # loses κ_N ε normwise, κ_N = (s₀² + λ) / (s₇² + λ) (up to 2.7e5 here; measured
            # 0.3-3.7 κ_N ε on four OpenBLAS kernels); element-wise the small entries of C
            # carry that error relative to ‖C‖, not to themselves.
            Ct = np.linalg.solve(Zc.T @ Zc + ridge * np.eye(8), Zc.T @ Fc)
            kappa_n = (s[0] ** 2 + ridge) / (s[-1] ** 2 + ridge)
            err = np.linalg.norm(C - Ct.T) / np.linalg.norm(C)
            assert err <= 100 * kappa_n * np.finfo(float).eps, (ridge, err, kappa_n)
        norms.append(np.linalg.norm(C))
        rmses.append(np.sqrt(np.mean((ls.predict(Z) - F) ** 2)))
    assert all(a > b for a, b in zip(norms, norms[1:], strict=False)), norms
    # A tiny ridge leaves the fit essentially unchanged; a large one biases it.
    assert rmses[1] == pytest.approx(rmses[0], rel=1e-3)
    assert rmses[3] > 10 * rmses[0]


@pytest.mark.parametrize("columns", [3, 6])
def test_rank_deficient_loads_are_an_error(loads, columns: int) -> None:
    """Loads that never leave the xy plane cannot calibrate fz (or the torques)."""
    sensor = loads.clean_sensor(4)
    rng = np.random.default_rng(4)
    F = np.c_[rng.normal(size=(100, 2)) * 10.0, np.zeros(100)]
    W = loads.wrench(F)
    Z = sensor.noise_free(W)
    target = F if columns == 3 else W
    with pytest.raises(RankDeficiencyError, match="directions"):
        LeastSquaresCalibrator().fit(Z, target)


def test_planar_axes_naming(loads) -> None:
    sensor = loads.clean_sensor(5)
    rng = np.random.default_rng(5)
    W = np.zeros((100, 6))
    W[:, :2] = rng.normal(size=(100, 2)) * 10
    W[:, 5] = rng.normal(size=100)
    ls = LeastSquaresCalibrator(planar=True).fit(sensor.noise_free(W), W[:, [0, 1, 5]])
    assert ls.calibration_.axes == ("fx", "fy", "tz")
    assert ls.calibration_.units == ("N", "N", "N·m")
    np.testing.assert_allclose(ls.predict(sensor.noise_free(W)), W[:, [0, 1, 5]], atol=1e-9)
