"""Property-based tests (hypothesis): invariances and equivariances of the calibrators."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from calibration import LeastSquaresCalibrator, ShapeFromMotionCalibrator
from sfm_envs.sensors import StrainGaugeSensor

FAST = settings(max_examples=12, deadline=None, derandomize=True)

seeds = st.integers(min_value=0, max_value=10_000)
refines = st.sampled_from(["none", "radial", "orthogonal"])
noise = st.sampled_from([0.0, 2.0])


def dataset(loads, seed: int, noise_std: float, bias: bool, n: int = 600):
    sensor = StrainGaugeSensor(seed=seed, noise_std=noise_std, quantize=noise_std > 0)
    rng = np.random.default_rng(seed)
    F = loads.G * loads.sphere(rng, n)
    offset = 0.0 if bias else sensor.true_bias
    Z = sensor.measure(loads.wrench(F), rng=rng) - offset
    Fk = loads.G * np.eye(3)
    Zk = sensor.noise_free(loads.wrench(Fk)) - offset
    Z_test = sensor.noise_free(loads.wrench(loads.G * loads.sphere(rng, 100))) - offset
    return rng, Z, Zk, Fk, Z_test


@FAST
@given(seed=seeds, perm_seed=seeds, bias=st.booleans(), refine=refines, noise_std=noise)
def test_sample_order_does_not_matter(loads, seed, perm_seed, bias, refine, noise_std) -> None:
    """Permuted rows give the same calibration (measured difference ≤ 1e-10 N, from the
    summation order in the moments and where the refinement stops)."""
    _, Z, Zk, Fk, Z_test = dataset(loads, seed, noise_std, bias)
    perm = np.random.default_rng(perm_seed).permutation(Z.shape[0])
    a = ShapeFromMotionCalibrator(bias=bias, refine=refine).fit(Z, known_loads=(Zk, Fk))
    b = ShapeFromMotionCalibrator(bias=bias, refine=refine).fit(Z[perm], known_loads=(Zk, Fk))
    np.testing.assert_allclose(b.predict(Z_test), a.predict(Z_test), rtol=0,
                               atol=1e-8 * loads.G)
    np.testing.assert_allclose(b.predict(Z[perm]), a.predict(Z)[perm], rtol=0,
                               atol=1e-8 * loads.G)


@FAST
@given(seed=seeds, k=st.floats(min_value=1e-3, max_value=1e3), bias=st.booleans(),
       refine=refines, noise_std=noise)
def test_units_of_the_known_loads_scale_the_predictions(loads, seed, k, bias, refine,
                                                        noise_std) -> None:
    """Known loads given in other units (kN, mN, lbf...) scale every prediction by k."""
    _, Z, Zk, Fk, Z_test = dataset(loads, seed, noise_std, bias)
    a = ShapeFromMotionCalibrator(bias=bias, refine=refine).fit(Z, known_loads=(Zk, Fk))
    b = ShapeFromMotionCalibrator(bias=bias, refine=refine).fit(Z, known_loads=(Zk, k * Fk))
    np.testing.assert_allclose(b.predict(Z_test), k * a.predict(Z_test), rtol=0,
                               atol=1e-8 * k * loads.G)
    np.testing.assert_allclose(b.calibration_.bias_, a.calibration_.bias_, rtol=1e-10,
                               atol=1e-8)


@FAST
@given(seed=seeds, c=st.floats(min_value=1e-4, max_value=1e2), bias=st.booleans(),
       refine=refines)
def test_units_of_the_readings_do_not_matter(loads, seed, c, bias, refine) -> None:
    """Readings in other units (counts → volts) give the same forces."""
    _, Z, Zk, Fk, Z_test = dataset(loads, seed, 2.0, bias)
    a = ShapeFromMotionCalibrator(bias=bias, refine=refine).fit(Z, known_loads=(Zk, Fk))
    b = ShapeFromMotionCalibrator(bias=bias, refine=refine).fit(c * Z,
                                                                known_loads=(c * Zk, Fk))
    np.testing.assert_allclose(b.predict(c * Z_test), a.predict(Z_test), rtol=0,
                               atol=1e-8 * loads.G)


@FAST
@given(seed=seeds, rot_seed=seeds, refine=refines)
def test_frame_of_the_known_loads_rotates_the_predictions(loads, seed, rot_seed,
                                                          refine) -> None:
    """Known loads expressed in a rotated frame give predictions in that frame."""
    _, Z, Zk, Fk, Z_test = dataset(loads, seed, 2.0, True)
    R = Rotation.random(random_state=rot_seed).as_matrix()
    a = ShapeFromMotionCalibrator(refine=refine).fit(Z, known_loads=(Zk, Fk))
    b = ShapeFromMotionCalibrator(refine=refine).fit(Z, known_loads=(Zk, Fk @ R.T))
    np.testing.assert_allclose(b.predict(Z_test), a.predict(Z_test) @ R.T, rtol=0,
                               atol=1e-8 * loads.G)


@FAST
@given(seed=seeds, perm_seed=seeds, k=st.floats(min_value=1e-3, max_value=1e3),
       bias=st.booleans(), ridge=st.sampled_from([0.0, 1e3]))
def test_least_squares_order_and_units(loads, seed, perm_seed, k, bias, ridge) -> None:
    sensor = StrainGaugeSensor(seed=seed, noise_std=2.0)
    rng = np.random.default_rng(seed)
    F = loads.sphere(rng, 200) * rng.uniform(1.0, 20.0, size=(200, 1))
    Z = sensor.measure(loads.wrench(F), rng=rng) - (0.0 if bias else sensor.true_bias)
    perm = np.random.default_rng(perm_seed).permutation(200)
    a = LeastSquaresCalibrator(bias=bias, ridge=ridge).fit(Z, F)
    b = LeastSquaresCalibrator(bias=bias, ridge=ridge).fit(Z[perm], F[perm])
    np.testing.assert_allclose(b.predict(Z), a.predict(Z), rtol=0, atol=1e-9 * 20.0)
    # Ridge penalises C, which scales with the loads: equivariance holds without it.
    if ridge == 0.0:
        c = LeastSquaresCalibrator(bias=bias).fit(Z, k * F)
        np.testing.assert_allclose(c.predict(Z), k * a.predict(Z), rtol=0, atol=1e-9 * k * 20)


@FAST
@given(seed=seeds, rot_seed=seeds, bias=st.booleans(), refine=refines,
       magnitude=st.floats(min_value=0.5, max_value=80.0))
def test_any_sensor_and_any_known_frame_is_exact(loads, seed, rot_seed, bias, refine,
                                                 magnitude) -> None:
    """Noise-free: whatever the sensor, the proof mass and the directions of three orthogonal
    known loads, the recovered calibration inverts the true force shape (C Sᵀ = I)."""
    sensor = loads.clean_sensor(seed)
    rng = np.random.default_rng(seed)
    offset = 0.0 if bias else sensor.true_bias
    Z = sensor.noise_free(loads.wrench(magnitude * loads.sphere(rng, 400))) - offset
    Fk = 9.81 * Rotation.random(random_state=rot_seed).as_matrix()
    Zk = sensor.noise_free(loads.wrench(Fk)) - offset
    sfm = ShapeFromMotionCalibrator(bias=bias, refine=refine).fit(Z, known_loads=(Zk, Fk))
    np.testing.assert_allclose(sfm.calibration_.matrix_ @ sensor.true_shape[:3].T, np.eye(3),
                               atol=1e-8)
    if bias:
        np.testing.assert_allclose(sfm.calibration_.bias_, sensor.true_bias,
                                   atol=1e-8 * np.abs(sensor.true_bias).max())
