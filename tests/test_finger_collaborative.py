"""The fingertips' own weight in collaborative calibration (issue 19, item 6):
``sfm_toolkit.finger_collaborative`` on the real ``FingerPress-v0`` (PyBullet DIRECT)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import sfm_envs  # noqa: F401
from sfm_toolkit.finger_collaborative import (
    G,
    GravityTare,
    dome_weight_readings,
    record,
    tare_sweep,
)


@pytest.fixture(scope="module")
def quiet_env():
    """Noise-free, linear gauges, so that what is left is the physics and the model."""
    env = gym.make("sfm_envs/FingerPress-v0",
                   sensor_kwargs={"noise_std": 0.0, "nonlinearity": 0.0})
    yield env
    env.close()


@pytest.fixture(scope="module")
def sweep(quiet_env):
    return tare_sweep(quiet_env, np.random.default_rng(3), poses=8, settle=60, average=20)


def test_sweep_is_apart_and_reads_the_dome_weight(quiet_env, sweep) -> None:
    base = quiet_env.unwrapped
    assert sweep["in_contact"].max() == 0.0
    for n in "ab":
        g, w = sweep[f"g{n}"], sweep[f"w{n}"]
        np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0, atol=1e-6)
        # with nothing touching, the force on the sensor is its dome's weight, R^T m g
        np.testing.assert_allclose(w[:, :3], base.finger_a.dome_mass * G * g, atol=2e-4)
    # the poses differ: the gravity direction moved by tens of degrees across the sweep
    cos = sweep["ga"] @ sweep["ga"].T
    assert np.degrees(np.arccos(np.clip(cos.min(), -1, 1))) > 30.0


def test_gravity_tare_models_each_sensors_load(quiet_env, sweep) -> None:
    base = quiet_env.unwrapped
    for n, sensor in (("a", base.sensor_a), ("b", base.sensor_b)):
        tare = GravityTare.fit(sweep[f"z{n}"], sweep[f"g{n}"])
        assert tare.rank == 2  # yaw-then-pitch wrists keep gravity in the sensor's x-z plane
        weight = np.array([sensor.noise_free(w) for w in sweep[f"w{n}"]]) - sensor.noise_free(
            np.zeros(6))
        assert np.sqrt(np.mean(weight**2)) > 3.0  # counts: the weight is well above zero
        model = tare.reading(sweep[f"g{n}"]) + tare.zero
        fit_err = np.sqrt(np.mean((model - (weight + sensor.noise_free(np.zeros(6)))) ** 2))
        assert fit_err < 0.05 * np.sqrt(np.mean(weight**2))
        # its zero-load reading is the hidden bias, up to the extrapolation from the poses
        # (the gauges' 1-count quantization, undithered here): well below the dome weight,
        # which a single tare in one pose reads as zero load
        zero_n = sensor.true_calibration_matrix[:3] @ (tare.zero - sensor.true_bias)
        assert np.linalg.norm(zero_n) < 0.5 * base.finger_a.dome_mass * G


def test_removing_the_load_restores_equal_magnitudes(quiet_env, sweep) -> None:
    """Through each sensor's true linear map, the pressing session's magnitudes differ by the
    domes' weight; with the tare sweep's load removed they are equal again."""
    base = quiet_env.unwrapped
    s = record(quiet_env, 0, 1500)
    tares = [GravityTare.fit(sweep[f"z{n}"], sweep[f"g{n}"]) for n in "ab"]
    mags_raw, mags_fixed = [], []
    for t, sensor, n in zip(tares, (base.sensor_a, base.sensor_b), "ab", strict=True):
        C = sensor.true_calibration_matrix[:3]
        mags_raw.append(np.linalg.norm((s[f"z{n}"] - sensor.true_bias) @ C.T, axis=1))
        mags_fixed.append(np.linalg.norm((t.remove(s[f"z{n}"], s[f"g{n}"]) - t.zero) @ C.T,
                                         axis=1))
    loaded = mags_raw[0] > 0.5
    assert loaded.sum() > 300
    raw = np.median(np.abs(mags_raw[0] - mags_raw[1])[loaded])
    fixed = np.median(np.abs(mags_fixed[0] - mags_fixed[1])[loaded])
    assert raw > 0.01  # N: the weight breaks equal magnitudes
    assert fixed < 0.2 * raw, (raw, fixed)


def test_dome_model_matches_the_sweep(quiet_env, sweep) -> None:
    """Knowing the dome mass and a force calibration (here: the true one), the modelled reading
    of the weight reads back as the weight; the sweep's measured reading, through the same
    calibration, is that weight too."""
    base = quiet_env.unwrapped
    m = base.finger_a.dome_mass

    class TrueCalibration:
        matrix_ = base.sensor_a.true_calibration_matrix[:3]

    modelled = dome_weight_readings(TrueCalibration, sweep["ga"], m)
    np.testing.assert_allclose(modelled @ TrueCalibration.matrix_.T, m * G * sweep["ga"],
                               atol=1e-9)
    tare = GravityTare.fit(sweep["za"], sweep["ga"])
    measured = (tare.reading(sweep["ga"]) + tare.zero - base.sensor_a.true_bias) @ \
        TrueCalibration.matrix_.T
    err = np.linalg.norm(measured - m * G * sweep["ga"], axis=1)
    assert err.max() < 0.5 * m * G, err
    # and not by accident: the gravity directions differ, so does the weight's reading
    assert np.ptp(modelled, axis=0).max() > 3.0


def test_gravity_tare_refuses_poses_that_do_not_spread() -> None:
    rng = np.random.default_rng(0)
    g = np.tile([0.0, 0.0, -1.0], (8, 1))
    with pytest.raises(ValueError, match="span 0 dimension"):
        GravityTare.fit(rng.normal(size=(8, 8)), g)
    with pytest.raises(ValueError, match=r"\(k, 3\)"):
        GravityTare.fit(rng.normal(size=(8, 8)), g[:5])
