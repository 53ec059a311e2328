"""Known, varying load magnitudes (e.g. inertial forces compensated from the robot's motion)."""

from __future__ import annotations

import numpy as np
import pytest

from calibration import CalibrationError, ShapeFromMotionCalibrator
from calibration.metrics import frame_free_rmse
from sfm_envs.sensors import StrainGaugeSensor


def _data(noise: float, n: int = 2000, seed: int = 0):
    rng = np.random.default_rng(seed)
    sensor = StrainGaugeSensor(seed=seed + 3, noise_std=noise, quantize=noise > 0)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    s = 1.0 + 0.15 * np.sin(np.arange(n) / 25.0)  # +-15 %: a fast wave's inertial forces
    Z = sensor.measure(np.c_[9.81 * u * s[:, None], np.zeros((n, 3))])
    Ft = rng.normal(size=(400, 3)) * 10.0
    return sensor, Z, s, Ft, sensor.noise_free(np.c_[Ft, np.zeros_like(Ft)])


@pytest.mark.parametrize("refine", ["orthogonal", "radial", "auto"])
def test_known_magnitudes_give_an_exact_shape(refine: str) -> None:
    _, Z, s, Ft, Zt = _data(0.0)
    fit = ShapeFromMotionCalibrator(refine=refine).fit(Z, magnitudes=s)
    assert frame_free_rmse(fit.predict(Zt), Ft) < 1e-9 * 10.0
    # without them the varying magnitude is a model error of the constant-magnitude fit
    ignored = ShapeFromMotionCalibrator(refine=refine).fit(Z)
    assert frame_free_rmse(ignored.predict(Zt), Ft) > 1e-3


def test_known_magnitudes_with_noise_beat_ignoring_them() -> None:
    # measured: 0.0005 N compensated vs 0.07-0.15 N ignored (2 counts of noise)
    _, Z, s, Ft, Zt = _data(2.0)
    good = frame_free_rmse(ShapeFromMotionCalibrator().fit(Z, magnitudes=s).predict(Zt), Ft)
    bad = frame_free_rmse(ShapeFromMotionCalibrator().fit(Z).predict(Zt), Ft)
    assert good < 0.005
    assert good < bad / 10


def test_magnitudes_need_a_refinement_and_the_right_shape() -> None:
    _, Z, s, _, _ = _data(0.0, n=300)
    with pytest.raises(CalibrationError, match="refinement"):
        ShapeFromMotionCalibrator(refine="none").fit(Z, magnitudes=s)
    with pytest.raises(CalibrationError, match="magnitudes"):
        ShapeFromMotionCalibrator().fit(Z, magnitudes=s[:-1])
    with pytest.raises(CalibrationError, match="magnitudes"):
        ShapeFromMotionCalibrator().fit(Z, magnitudes=-s)
