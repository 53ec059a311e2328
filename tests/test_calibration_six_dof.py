"""6-DOF force/torque from trials at different moment arms (paper eq. 11-12), and the planar
case (fx, fy, tz)."""

from __future__ import annotations

import numpy as np
import pytest

from calibration import (
    AmbiguousOrientationError,
    CalibrationError,
    InsufficientExcitationError,
    ShapeFromMotionCalibrator,
)
from calibration.shape_from_motion import cross_matrix
from sfm_envs.sensors import StrainGaugeSensor

ARMS = [np.array([0.10, 0.0, 0.05]), np.array([0.0, 0.10, 0.05]), np.array([0.0, 0.0, 0.15])]


def trials(loads, sensor, arms, rng, n: int = 600, n_known: int = 3):
    """One trial per arm: the proof mass waved over the sphere at that arm, and ``n_known``
    exact known forces along the axes applied at the same arm."""
    Zs, known = [], []
    for r in arms:
        F = loads.G * loads.sphere(rng, n)
        Zs.append(sensor.noise_free(loads.wrench(F, r)))
        Fk = loads.G * np.eye(3)[:n_known]
        known.append((sensor.noise_free(loads.wrench(Fk, r)), Fk))
    return Zs, known


def random_wrenches(rng, n: int) -> np.ndarray:
    return np.c_[rng.normal(scale=20.0, size=(n, 3)), rng.normal(scale=2.0, size=(n, 3))]


def test_cross_matrix_is_the_cross_product() -> None:
    rng = np.random.default_rng(0)
    r, f = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(cross_matrix(r) @ f, np.cross(r, f), atol=1e-15)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noise_free_six_dof_recovery(loads, seed: int) -> None:
    sensor = loads.clean_sensor(seed)
    rng = np.random.default_rng(seed)
    Zs, known = trials(loads, sensor, ARMS, rng)
    sfm = ShapeFromMotionCalibrator().fit_trials(Zs, moment_arms=ARMS, known_loads=known)
    cal = sfm.calibration_
    assert cal.matrix_.shape == (6, 8)
    assert cal.axes == ("fx", "fy", "fz", "tx", "ty", "tz")
    assert cal.units == ("N", "N", "N", "N·m", "N·m", "N·m")
    # Held-out wrenches, forces and torques mixed freely (not seen in any trial):
    # measured relative error ≤ 1e-14.
    W = random_wrenches(rng, 300)
    P = sfm.predict(sensor.noise_free(W))
    assert P.shape == (300, 6)
    np.testing.assert_allclose(P, W, rtol=0, atol=1e-8 * np.abs(W).max())
    np.testing.assert_allclose(cal.matrix_ @ sensor.true_shape.T, np.eye(6), atol=1e-8)
    np.testing.assert_allclose(cal.bias_, sensor.true_bias, atol=1e-8 * 2000)
    assert len(sfm.diagnostics_["trials"]) == 3
    assert sfm.diagnostics_["bias_spread_counts"] < 1e-8 * 2000


def test_noisy_six_dof_accuracy(loads) -> None:
    """noise_std = 2 counts, 2000 samples of 9.81 N per trial, 3 known forces per trial each
    averaged over a 50-sample hold; held-out forces at random arms within ±0.15 m (noise-free
    readings, so only the calibration error counts). Measured over 20 seeds: force RMSE
    median 0.0020 N (max 0.0030 N), torque RMSE median 2.0e-4 N·m (max 2.8e-4 N·m), i.e. the
    known-load noise (~0.002 N per hold) times arms of ~0.1 m. Bounds: 0.01 N and 1e-3 N·m."""
    for seed in range(3):
        sensor = StrainGaugeSensor(seed=seed, noise_std=2.0)
        rng = np.random.default_rng(seed)
        Zs, known = [], []
        for r in ARMS:
            Zs.append(sensor.measure(loads.wrench(loads.G * loads.sphere(rng, 2000), r), rng=rng))
            Fk = loads.G * np.eye(3)
            Zk = np.stack([sensor.measure(loads.wrench(np.repeat(f[None], 50, axis=0), r),
                                          rng=rng).mean(axis=0) for f in Fk])
            known.append((Zk, Fk))
        sfm = ShapeFromMotionCalibrator().fit_trials(Zs, moment_arms=ARMS, known_loads=known)
        F = loads.G * loads.sphere(rng, 1000)
        W = np.c_[F, np.cross(rng.uniform(-0.15, 0.15, size=(1000, 3)), F)]
        err = np.sqrt(np.mean((sfm.predict(sensor.noise_free(W)) - W) ** 2, axis=0))
        assert np.all(err[:3] < 0.01), (seed, err)
        assert np.all(err[3:] < 1e-3), (seed, err)


def test_coplanar_but_not_collinear_arm_endpoints_suffice(loads) -> None:
    """Only the differences of the arms matter (S_j - S_k = (X_k - X_j) S_t): three arms in one
    plane through the origin work as long as their end points are not on one line."""
    sensor = loads.clean_sensor(3)
    rng = np.random.default_rng(3)
    arms = [np.array([0.1, 0.0, 0.0]), np.array([0.0, 0.1, 0.0]), np.array([-0.1, 0.0, 0.0])]
    Zs, known = trials(loads, sensor, arms, rng)
    sfm = ShapeFromMotionCalibrator().fit_trials(Zs, moment_arms=arms, known_loads=known)
    W = random_wrenches(rng, 200)
    np.testing.assert_allclose(sfm.predict(sensor.noise_free(W)), W, atol=1e-8 * np.abs(W).max())


def test_six_dof_with_two_known_loads_per_trial_and_a_prior(loads) -> None:
    sensor = loads.clean_sensor(4)
    rng = np.random.default_rng(4)
    Zs, known = trials(loads, sensor, ARMS, rng, n_known=2)
    with pytest.raises(AmbiguousOrientationError, match="prior"):
        ShapeFromMotionCalibrator().fit_trials(Zs, moment_arms=ARMS, known_loads=known)
    prior = sensor.true_calibration_matrix * (1.0 + 0.03 * rng.normal(size=(6, 8)))
    sfm = ShapeFromMotionCalibrator().fit_trials(Zs, moment_arms=ARMS, known_loads=known,
                                                 prior=prior)
    W = random_wrenches(rng, 200)
    np.testing.assert_allclose(sfm.predict(sensor.noise_free(W)), W, atol=1e-8 * np.abs(W).max())


@pytest.mark.parametrize(
    "arms",
    [
        [[0.1, 0.0, 0.0], [0.2, 0.0, 0.0], [0.3, 0.0, 0.0]],  # on a line through the origin
        [[0.1, 0.0, 0.05], [0.1, 0.1, 0.05], [0.1, 0.2, 0.05]],  # on a line off the origin
        [[0.0, 0.0, 0.1], [0.0, 0.0, 0.1], [0.0, 0.0, 0.1]],  # all the same
    ],
    ids=["through-origin", "offset-line", "identical"],
)
def test_collinear_arm_end_points_are_insufficient(loads, arms) -> None:
    sensor = loads.clean_sensor(5)
    rng = np.random.default_rng(5)
    arms = [np.asarray(a) for a in arms]
    Zs, known = trials(loads, sensor, arms, rng, n=300)
    with pytest.raises(InsufficientExcitationError, match="arms"):
        ShapeFromMotionCalibrator().fit_trials(Zs, moment_arms=arms, known_loads=known)


def test_fewer_than_three_trials_is_an_error(loads) -> None:
    sensor = loads.clean_sensor(6)
    rng = np.random.default_rng(6)
    Zs, known = trials(loads, sensor, ARMS[:2], rng, n=300)
    with pytest.raises(InsufficientExcitationError, match="trials"):
        ShapeFromMotionCalibrator().fit_trials(Zs, moment_arms=ARMS[:2], known_loads=known)


def test_mismatched_trial_lists_are_an_error(loads) -> None:
    sensor = loads.clean_sensor(7)
    rng = np.random.default_rng(7)
    Zs, known = trials(loads, sensor, ARMS, rng, n=300)
    with pytest.raises(CalibrationError, match="moment arm"):
        ShapeFromMotionCalibrator().fit_trials(Zs, moment_arms=ARMS[:2], known_loads=known)
    with pytest.raises(CalibrationError, match="3 components"):
        ShapeFromMotionCalibrator().fit_trials(
            Zs, moment_arms=[np.array([0.1, 0.0])] * 3, known_loads=known)


def test_a_bad_trial_is_named(loads) -> None:
    """An unexcited trial (the load kept in a plane) is reported with its index."""
    sensor = loads.clean_sensor(8)
    rng = np.random.default_rng(8)
    Zs, known = trials(loads, sensor, ARMS, rng, n=400)
    theta = rng.uniform(0, 2 * np.pi, 400)
    F_flat = loads.G * np.c_[np.cos(theta), np.sin(theta), np.zeros(400)]
    Zs[1] = sensor.noise_free(loads.wrench(F_flat, ARMS[1]))
    with pytest.raises(InsufficientExcitationError, match="trial 1"):
        ShapeFromMotionCalibrator().fit_trials(Zs, moment_arms=ARMS, known_loads=known)


def planar_trial(loads, sensor, r, rng, n: int = 500):
    """Forces in the xy plane at planar arm r (2,): w = [fx, fy, 0, 0, 0, r_x f_y - r_y f_x]."""
    def wrenches(F2):
        W = np.zeros((len(F2), 6))
        W[:, :2] = F2
        W[:, 5] = r[0] * F2[:, 1] - r[1] * F2[:, 0]
        return W
    theta = rng.uniform(0.0, 2 * np.pi, n)
    F2 = loads.G * np.c_[np.cos(theta), np.sin(theta)]
    Fk = loads.G * np.eye(2)
    return sensor.noise_free(wrenches(F2)), (sensor.noise_free(wrenches(Fk)), Fk)


@pytest.mark.parametrize("seed", [0, 1])
def test_planar_force_torque_recovery(loads, seed: int) -> None:
    sensor = loads.clean_sensor(seed)
    rng = np.random.default_rng(seed)
    arms = [np.array([0.10, 0.02]), np.array([-0.03, 0.12])]
    runs = [planar_trial(loads, sensor, r, rng) for r in arms]
    sfm = ShapeFromMotionCalibrator(force_dim=2).fit_trials(
        [z for z, _ in runs], moment_arms=arms, known_loads=[k for _, k in runs])
    cal = sfm.calibration_
    assert cal.axes == ("fx", "fy", "tz")
    assert cal.units == ("N", "N", "N·m")
    W = np.zeros((300, 6))
    W[:, :2] = rng.normal(scale=20.0, size=(300, 2))
    W[:, 5] = rng.normal(scale=2.0, size=300)
    P = sfm.predict(sensor.noise_free(W))
    assert P.shape == (300, 3)
    T = W[:, [0, 1, 5]]
    np.testing.assert_allclose(P, T, rtol=0, atol=1e-8 * np.abs(T).max())
    np.testing.assert_allclose(cal.bias_, sensor.true_bias, atol=1e-8 * 2000)


def test_planar_needs_two_different_arms(loads) -> None:
    sensor = loads.clean_sensor(2)
    rng = np.random.default_rng(2)
    r = np.array([0.1, 0.0])
    runs = [planar_trial(loads, sensor, r, rng, n=300) for _ in range(2)]
    with pytest.raises(InsufficientExcitationError, match="arms"):
        ShapeFromMotionCalibrator(force_dim=2).fit_trials(
            [z for z, _ in runs], moment_arms=[r, r], known_loads=[k for _, k in runs])
    with pytest.raises(InsufficientExcitationError, match="trial"):
        ShapeFromMotionCalibrator(force_dim=2).fit_trials(
            [runs[0][0]], moment_arms=[r], known_loads=[runs[0][1]])
