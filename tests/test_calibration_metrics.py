"""``calibration.metrics``: the Table-1 protocol, held-out errors, the frame-free error."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calibration import ShapeFromMotionCalibrator
from calibration.metrics import (
    best_similarity,
    frame_free_rmse,
    percent_of_full_scale,
    rmse_per_axis,
    smoothed_magnitude,
    table1,
)


def slow_reorientation(n: int = 600) -> np.ndarray:
    """Unit directions along a slow, smooth path over the sphere (a spiral)."""
    t = np.linspace(0.0, 1.0, n)
    theta = np.arccos(1.0 - 2.0 * t)
    phi = 12.0 * np.pi * t
    return np.c_[np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)]


def test_table1_of_a_perfect_calibration(loads) -> None:
    sensor = loads.clean_sensor(0)
    rng = np.random.default_rng(0)
    Z = sensor.noise_free(loads.wrench(loads.G * loads.sphere(rng, 500)))
    Fk = loads.G * np.eye(3)
    sfm = ShapeFromMotionCalibrator().fit(Z, known_loads=(sensor.noise_free(loads.wrench(Fk)),
                                                          Fk))
    true_mass = 9.26
    path = true_mass * slow_reorientation()
    row = table1(sfm.predict(sensor.noise_free(loads.wrench(path))), true_mass)
    assert row["mean"] == pytest.approx(true_mass, rel=1e-10)
    assert row["error_pct"] == pytest.approx(0.0, abs=1e-8)
    assert row["acc"] == pytest.approx(0.0, abs=1e-9)


def test_table1_sees_a_scale_and_a_shape_error() -> None:
    F = 10.0 * slow_reorientation()
    scaled = table1(1.02 * F, 10.0)
    assert scaled["mean"] == pytest.approx(10.2, rel=1e-12)
    assert scaled["error_pct"] == pytest.approx(2.0, rel=1e-9)
    assert scaled["acc"] == pytest.approx(0.0, abs=1e-9)  # a pure scale error is not "acc"
    squashed = table1(F * np.array([1.0, 1.0, 0.95]), 10.0)
    assert squashed["acc"] > 0.05  # an anisotropic (shape) error makes |f| wobble
    with pytest.raises(ValueError, match="true_magnitude"):
        table1(F, 0.0)


def test_smoothed_magnitude_is_a_moving_average() -> None:
    F = np.c_[np.arange(1.0, 11.0), np.zeros(10), np.zeros(10)]
    np.testing.assert_allclose(smoothed_magnitude(F, window=3), np.arange(2.0, 10.0))
    assert smoothed_magnitude(F, window=50).shape == (1,)


def test_rmse_per_axis_and_percent_of_full_scale() -> None:
    T = np.zeros((4, 3))
    P = np.array([[1.0, 0.0, 2.0], [-1.0, 0.0, 2.0], [1.0, 0.0, -2.0], [-1.0, 0.0, -2.0]])
    np.testing.assert_allclose(rmse_per_axis(P, T), [1.0, 0.0, 2.0])
    np.testing.assert_allclose(percent_of_full_scale([1.0, 0.0, 2.0], 100.0), [1.0, 0.0, 2.0])
    np.testing.assert_allclose(percent_of_full_scale([1.0, 2.0], np.array([10.0, 4.0])),
                               [10.0, 50.0])
    with pytest.raises(ValueError, match="columns"):
        rmse_per_axis(P, T[:, :2])
    with pytest.raises(ValueError, match="shape"):
        rmse_per_axis(P, T[:3])


@pytest.mark.parametrize("reflect", [False, True])
def test_frame_free_rmse_ignores_rotation_reflection_and_scale(reflect: bool) -> None:
    rng = np.random.default_rng(1)
    F_true = rng.normal(size=(300, 3)) * 10.0
    F_pred = F_true + 0.05 * rng.normal(size=(300, 3))
    base = frame_free_rmse(F_pred, F_true)
    assert 0.02 < base < 0.06  # it does measure the residual noise
    R = Rotation.random(random_state=2).as_matrix()
    if reflect:
        R = R @ np.diag([1.0, -1.0, 1.0])
    for k in (0.001, 1.0, 250.0):
        moved = k * F_pred @ R.T
        assert frame_free_rmse(moved, F_true) == pytest.approx(base, rel=1e-9)
        s, R_fit = best_similarity(moved, F_true)
        assert s == pytest.approx(1.0 / k, rel=1e-3)
        np.testing.assert_allclose(R_fit, R.T, atol=1e-3)
    # Exact predictions in any frame have zero frame-free error.
    assert frame_free_rmse(3.0 * F_true @ R.T, F_true) < 1e-12


def test_frame_free_rmse_counts_bias_and_shape_errors() -> None:
    rng = np.random.default_rng(3)
    F_true = rng.normal(size=(300, 3)) * 10.0
    assert frame_free_rmse(F_true + np.array([1.0, 0.0, 0.0]), F_true) > 0.5
    assert frame_free_rmse(F_true * np.array([1.0, 1.0, 1.1]), F_true) > 0.1
