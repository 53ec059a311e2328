"""The sensor drift model: default off, seeded, of the documented size, hidden from the
observation (truth in info and on env.unwrapped), not reset with the episode."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import sfm_envs  # noqa: F401  (registers the environments)
from sfm_envs.sensors import SensorDrift, StrainGaugeSensor

ENV_ID = "sfm_envs/PumaWrist-v0"
WRENCH = np.array([3.0, -2.0, 9.0, 0.1, 0.2, -0.05])


def test_default_is_off_and_unchanged():
    plain, off = StrainGaugeSensor(seed=3), StrainGaugeSensor(seed=3, drift=None)
    assert not plain.drifting and not off.drifting
    plain.advance(100.0)  # no drift: nothing moves
    assert plain.time == 0.0
    assert np.array_equal(plain.true_bias, StrainGaugeSensor(seed=3).true_bias)
    assert np.array_equal(plain.true_gain, np.ones(plain.n_gauges))
    # a drifting sensor reads exactly like the plain one until its clock moves
    drifting = StrainGaugeSensor(seed=3, drift=True)
    a = np.array([plain.measure(WRENCH) for _ in range(5)])
    b = np.array([drifting.measure(WRENCH) for _ in range(5)])
    assert np.array_equal(a, b)


def test_drift_is_seeded_and_of_the_documented_size():
    drift = {"bias_rate": 0.05, "bias_walk": 0.0, "gain_drift": 0.005, "gain_period": 7200.0}
    s1, s2 = StrainGaugeSensor(seed=1, drift=drift), StrainGaugeSensor(seed=1, drift=drift)
    other = StrainGaugeSensor(seed=2, drift=drift)
    b0 = s1.true_bias
    for s in (s1, s2, other):
        for _ in range(3600):
            s.advance(1.0)
    assert np.array_equal(s1.true_bias, s2.true_bias)
    assert not np.allclose(s1.true_bias - b0, other.true_bias - other._bias0)
    moved = s1.true_bias - b0
    # rms over the gauges: 5 % of full scale per hour
    assert np.sqrt(np.mean(moved**2)) == pytest.approx(0.05 * s1.full_scale_counts, rel=1e-9)
    g = s1.true_gain
    assert np.all(np.abs(g - 1.0) <= 2 * 0.005 + 1e-12) and np.any(g != 1.0)
    assert np.allclose(s1.true_shape, s1._shape0 * g)
    # with the random walk the path is still seeded
    w1 = StrainGaugeSensor(seed=1, drift=True)
    w2 = StrainGaugeSensor(seed=1, drift=True)
    for _ in range(100):
        w1.advance(0.02)
        w2.advance(0.02)
    assert np.array_equal(w1.true_bias, w2.true_bias)
    # the readings follow the drifted truth
    s1.noise_std = 0.0
    s1.quantize = False
    # odd part of the response: the drifted linear strain; even part: the drifted bias plus a
    # per-gauge square no larger than the documented nonlinearity at full scale
    z_pos, z_neg = s1.measure(WRENCH), s1.measure(-WRENCH)
    strain = WRENCH @ s1.true_shape
    np.testing.assert_allclose((z_pos - z_neg) / 2, strain, rtol=1e-12,
                               atol=1e-12 * np.abs(z_pos).max())
    square = (z_pos + z_neg) / 2 - s1.true_bias
    assert np.all(np.abs(square) <= s1.nonlinearity * strain**2 / s1.full_scale_counts
                  + 1e-12 * np.abs(z_pos).max())


def test_bad_drift_settings_are_refused():
    with pytest.raises(ValueError, match="bias_rate"):
        StrainGaugeSensor(drift={"bias_rate": -1.0})
    with pytest.raises(ValueError, match="unknown drift settings"):
        StrainGaugeSensor(drift={"bias_speed": 0.1})
    with pytest.raises(ValueError, match="gain_period"):
        SensorDrift(gain_period=0.0)
    with pytest.raises(ValueError, match="not both"):
        gym.make(ENV_ID, sensor_drift=True, sensor_kwargs={"drift": True})


def test_env_hides_the_drift_and_keeps_it_across_resets():
    plain = gym.make(ENV_ID)
    env = gym.make(ENV_ID, sensor_drift={"bias_rate": 0.5, "bias_walk": 0.01},
                   sensor_kwargs={"noise_std": 0.0, "quantize": False})
    try:
        obs_p, info_p = plain.reset(seed=0)
        obs, info = env.reset(seed=0)
        assert set(obs) == set(obs_p) and env.observation_space == plain.observation_space
        assert "sensor_bias" not in info_p
        sensor = env.unwrapped.sensor
        b0 = sensor.true_bias
        assert np.array_equal(info["sensor_bias"], b0) and info["sensor_time"] == 0.0
        zero = np.zeros(6, dtype=np.float32)
        for _ in range(50):
            obs, _, _, _, info = env.step(zero)
        dt = env.unwrapped.sim.control_dt
        assert info["sensor_time"] == pytest.approx(50 * dt)
        assert np.array_equal(info["sensor_bias"], sensor.true_bias)
        assert np.array_equal(info["sensor_gain"], sensor.true_gain)
        assert not np.allclose(info["sensor_bias"], b0)
        # the observation is the drifted sensor's reading of the true wrench
        expect = sensor.noise_free(info["wrench"])
        assert np.allclose(obs["gauges"], expect.astype(np.float32), rtol=1e-6, atol=1e-2)
        # a reset restores the scene, not the sensor
        _, info = env.reset(seed=0)
        assert info["sensor_time"] == pytest.approx(50 * dt)
        assert np.array_equal(info["sensor_bias"], sensor.true_bias)
    finally:
        env.close()
        plain.close()
