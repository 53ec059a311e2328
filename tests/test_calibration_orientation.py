"""Orientation and scale from known loads, and the mirror ambiguity of two loads."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calibration import (
    AmbiguousOrientationError,
    CalibrationError,
    DegenerateKnownLoadsError,
    ShapeFromMotionCalibrator,
)
from calibration.orientation import procrustes_align, rotation_angle_deg

SEEDS = range(8)


def run(loads, seed: int, n: int = 500):
    sensor = loads.clean_sensor(seed)
    rng = np.random.default_rng(seed)
    F = loads.G * loads.sphere(rng, n)
    return sensor, rng, F, sensor.noise_free(loads.wrench(F))


@pytest.mark.parametrize("seed", SEEDS)
def test_two_known_loads_without_prior_are_ambiguous(loads, seed: int) -> None:
    sensor, _, _, Z = run(loads, seed)
    Fk = loads.G * np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    Zk = sensor.noise_free(loads.wrench(Fk))
    with pytest.raises(AmbiguousOrientationError, match="prior"):
        ShapeFromMotionCalibrator().fit(Z, known_loads=(Zk, Fk))


@pytest.mark.parametrize("seed", SEEDS)
def test_two_known_loads_with_prior_pick_the_right_handedness(loads, seed: int) -> None:
    sensor, rng, F, Z = run(loads, seed)
    Fk = loads.G * np.array([[0.0, 0.6, 0.8], [1.0, 0.0, 0.0]])
    Zk = sensor.noise_free(loads.wrench(Fk))
    # A nominal calibration: the true force rows with 5 % independent errors in every entry.
    prior = sensor.true_calibration_matrix[:3] * (1.0 + 0.05 * rng.normal(size=(3, 8)))
    sfm = ShapeFromMotionCalibrator().fit(Z, known_loads=(Zk, Fk), prior=prior)
    assert sfm.alignment_.mirror_resolved_by == "prior"
    T = sfm.calibration_.matrix_ @ sensor.true_shape[:3].T  # I when right, a mirror when not
    assert np.linalg.det(T) > 0
    np.testing.assert_allclose(T, np.eye(3), atol=1e-8)
    np.testing.assert_allclose(sfm.predict(Z), F, atol=1e-8 * loads.G)


def test_the_prior_decides_the_handedness(loads) -> None:
    """A prior that is itself mirrored through the plane of the two loads (z → -z) yields the
    mirror-image calibration: the choice really comes from the prior, not from chance."""
    sensor, _, F, Z = run(loads, 11)
    Fk = loads.G * np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    Zk = sensor.noise_free(loads.wrench(Fk))
    mirror = np.diag([1.0, 1.0, -1.0])
    true_rows = sensor.true_calibration_matrix[:3]
    right = ShapeFromMotionCalibrator().fit(Z, known_loads=(Zk, Fk), prior=true_rows)
    wrong = ShapeFromMotionCalibrator().fit(Z, known_loads=(Zk, Fk), prior=mirror @ true_rows)
    np.testing.assert_allclose(right.predict(Z), F, atol=1e-8 * loads.G)
    np.testing.assert_allclose(wrong.predict(Z), F @ mirror, atol=1e-8 * loads.G)
    # Both fit the two known loads equally well.
    np.testing.assert_allclose(wrong.predict(Zk), Fk, atol=1e-8 * loads.G)


def test_a_useless_prior_is_reported_not_guessed(loads) -> None:
    sensor, _, _, Z = run(loads, 12)
    Fk = loads.G * np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    Zk = sensor.noise_free(loads.wrench(Fk))
    # A prior that only sees forces in the plane of the known loads cannot tell z from -z.
    flat_prior = np.diag([1.0, 1.0, 0.0]) @ sensor.true_calibration_matrix[:3]
    with pytest.raises(AmbiguousOrientationError, match="prior"):
        ShapeFromMotionCalibrator().fit(Z, known_loads=(Zk, Fk), prior=flat_prior)
    with pytest.raises(CalibrationError, match="prior"):
        ShapeFromMotionCalibrator().fit(Z, known_loads=(Zk, Fk), prior=np.ones((3, 5)))


@pytest.mark.parametrize("seed", SEEDS)
def test_three_non_coplanar_loads_fix_the_frame_without_prior(loads, seed: int) -> None:
    sensor, _, F, Z = run(loads, seed)
    # Three loads along a random rotation of the axes, with magnitudes unlike the proof mass.
    R = Rotation.random(random_state=seed).as_matrix()
    Fk = (R * np.array([5.0, 12.0, 30.0])).T
    Zk = sensor.noise_free(loads.wrench(Fk))
    sfm = ShapeFromMotionCalibrator().fit(Z, known_loads=(Zk, Fk))
    assert sfm.alignment_.mirror_resolved_by == "loads"
    T = sfm.calibration_.matrix_ @ sensor.true_shape[:3].T
    assert np.linalg.det(T) > 0
    np.testing.assert_allclose(T, np.eye(3), atol=1e-8)
    np.testing.assert_allclose(sfm.predict(Z), F, atol=1e-8 * loads.G)
    np.testing.assert_allclose(sfm.predict(Zk), Fk, atol=1e-8 * 30.0)


def test_three_coplanar_loads_are_ambiguous(loads) -> None:
    sensor, _, _, Z = run(loads, 13)
    Fk = loads.G * np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.6, -0.8, 0.0]])
    Zk = sensor.noise_free(loads.wrench(Fk))
    with pytest.raises(AmbiguousOrientationError, match="coplanar"):
        ShapeFromMotionCalibrator().fit(Z, known_loads=(Zk, Fk))


@pytest.mark.parametrize(
    "F_known",
    [
        [[9.81, 0.0, 0.0]],  # one load
        [[0.0, 0.0, 9.81], [0.0, 0.0, -9.81]],  # antiparallel
        [[1.0, 2.0, 2.0], [2.0, 4.0, 4.0], [-3.0, -6.0, -6.0]],  # collinear, three of them
    ],
    ids=["one", "antiparallel", "collinear3"],
)
def test_one_or_collinear_known_loads_are_degenerate(loads, F_known) -> None:
    sensor, _, _, Z = run(loads, 14)
    Fk = np.asarray(F_known)
    Zk = sensor.noise_free(loads.wrench(Fk))
    prior = sensor.true_calibration_matrix[:3]
    with pytest.raises(DegenerateKnownLoadsError, match="collinear"):
        ShapeFromMotionCalibrator().fit(Z, known_loads=(Zk, Fk))
    # A prior does not rescue a single direction: the rotation about it stays free.
    with pytest.raises(DegenerateKnownLoadsError, match="collinear"):
        ShapeFromMotionCalibrator().fit(Z, known_loads=(Zk, Fk), prior=prior)


def test_planar_force_sensor(loads) -> None:
    """force_dim=2 on forces in the xy plane: two non-collinear known loads suffice."""
    sensor = loads.clean_sensor(15)
    rng = np.random.default_rng(15)
    theta = rng.uniform(0.0, 2 * np.pi, 400)
    F = loads.G * np.c_[np.cos(theta), np.sin(theta), np.zeros(400)]
    Z = sensor.noise_free(loads.wrench(F))
    sfm0 = ShapeFromMotionCalibrator(force_dim=2).fit(Z)
    np.testing.assert_allclose(np.linalg.norm(sfm0.predict(Z), axis=1), 1.0, atol=1e-10)
    Fk = np.array([[3.0, 1.0], [-1.0, 4.0]])
    Zk = sensor.noise_free(loads.wrench(np.c_[Fk, np.zeros(2)]))
    sfm = ShapeFromMotionCalibrator(force_dim=2).fit(Z, known_loads=(Zk, Fk))
    assert sfm.calibration_.axes == ("fx", "fy")
    np.testing.assert_allclose(sfm.predict(Z), F[:, :2], atol=1e-8 * loads.G)
    np.testing.assert_allclose(sfm.calibration_.bias_, sensor.true_bias, atol=1e-8 * 2000)
    with pytest.raises(DegenerateKnownLoadsError, match="collinear"):
        ShapeFromMotionCalibrator(force_dim=2).fit(Z, known_loads=(Zk[:1], Fk[:1]))


def test_procrustes_recovers_rotation_reflection_and_scale() -> None:
    rng = np.random.default_rng(16)
    U = rng.normal(size=(6, 3))
    for det_sign in (1.0, -1.0):
        R = Rotation.random(random_state=3).as_matrix() @ np.diag([1.0, 1.0, det_sign])
        F = 2.5 * U @ R.T
        a = procrustes_align(U, F)
        np.testing.assert_allclose(a.R, R, atol=1e-12)
        assert a.scale == pytest.approx(2.5, rel=1e-12)
        assert a.rms_residual < 1e-12
        np.testing.assert_allclose(a.transform, 2.5 * R, atol=1e-12)
    Rz = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    assert rotation_angle_deg(Rz) == pytest.approx(30.0, abs=1e-9)
    assert rotation_angle_deg(Rz[:2, :2]) == pytest.approx(30.0, abs=1e-9)
    with pytest.raises(DegenerateKnownLoadsError, match="pair"):
        procrustes_align(U[:3], U[:2])


def test_align_later_with_two_loads_and_a_prior(loads) -> None:
    """``fit(Z)`` then ``align(Z_known, F_known, prior=...)`` must resolve the mirror as
    ``fit(Z, known_loads=..., prior=...)`` does. The prior's handedness cannot be judged on the
    two known readings alone (the mirror through their plane leaves both unchanged), so a
    default that compares on them can never decide; readings off that plane are needed."""
    sensor, _, F, Z = run(loads, 11)
    Fk = loads.G * np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    Zk = sensor.noise_free(loads.wrench(Fk))
    prior = sensor.true_calibration_matrix[:3]
    explicit = ShapeFromMotionCalibrator().fit(Z).align(Zk, Fk, prior=prior, Z_prior=Z)
    np.testing.assert_allclose(explicit.predict(Z), F, atol=1e-8 * loads.G)
    later = ShapeFromMotionCalibrator().fit(Z).align(Zk, Fk, prior=prior)
    np.testing.assert_allclose(later.predict(Z), F, atol=1e-8 * loads.G)
