"""CollaborativeCalibrator on exact and noisy synthetic pressing sessions."""

from __future__ import annotations

import numpy as np
import pytest

from calibration import (
    CalibrationError,
    CollaborativeCalibrator,
    DegenerateKnownLoadsError,
    NotFittedError,
    ShapeFromMotionCalibrator,
    UnidentifiableError,
)
from sfm_envs.sensors import StrainGaugeSensor


def rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def pad(F: np.ndarray) -> np.ndarray:
    return np.c_[F, np.zeros_like(F)]


def session(varying: bool, noise: float, n: int = 3000, seed: int = 0,
            bias: bool = True) -> dict:
    """Two sensors pressing: |f_b| = |f_a|, relative rotation constant or varying."""
    rng = np.random.default_rng(seed)
    kw = dict(noise_std=noise, quantize=noise > 0, force_range=40.0, torque_range=2.0,
              bias_range=2000.0 if bias else 0.0)
    sa, sb = StrainGaugeSensor(seed=10 + seed, **kw), StrainGaugeSensor(seed=20 + seed, **kw)
    u = rng.normal(size=(n, 3))
    Fa = u / np.linalg.norm(u, axis=1, keepdims=True) * rng.uniform(0.5, 30.0, (n, 1))
    R0 = rotation(rng)
    Fb = np.array([-rotation(rng) @ f for f in Fa]) if varying else -Fa @ R0.T
    Fk = np.array([[10.0, 0, 0], [0, 10.0, 0], [0, 0, 10.0], [-6.0, -6.0, 6.0]])
    Ft = rng.normal(size=(400, 3)) * 10.0
    return {
        "sa": sa, "sb": sb, "R0": R0, "Fk": Fk, "Ft": Ft,
        "Za": sa.measure(pad(Fa)), "Zb": sb.measure(pad(Fb)),
        "Zk": sa.measure(pad(Fk)), "Zk_b": sb.measure(pad(Fk)),
        "tare": sa.measure(np.zeros((30, 6))).mean(0),
        "tare_b": sb.measure(np.zeros((30, 6))).mean(0),
    }


@pytest.mark.parametrize("varying, expected", [(True, 1), (False, 9)])
def test_null_space_dimension_with_bias(varying: bool, expected: int) -> None:
    s = session(varying, 0.0)
    cc = CollaborativeCalibrator().fit(s["Za"], s["Zb"], (s["Zk"][:3], s["Fk"][:3]),
                                       tare=s["tare"])
    assert cc.diagnostics_["null_space_dim"] == expected


def test_null_space_dimension_without_bias_is_six_for_constant_rotation() -> None:
    s = session(False, 0.0, bias=False)
    cc = CollaborativeCalibrator(bias=False).fit(s["Za"], s["Zb"], (s["Zk"][:3], s["Fk"][:3]))
    assert cc.diagnostics_["null_space_dim"] == 6
    assert cc.diagnostics_["n_unknowns"] == 12


@pytest.mark.parametrize("method", ["direct", "alternating"])
@pytest.mark.parametrize("varying", [True, False])
@pytest.mark.parametrize("info", ["tare3", "four"])
def test_exact_recovery(method: str, varying: bool, info: str) -> None:
    s = session(varying, 0.0)
    kw = ({"known_loads": (s["Zk"][:3], s["Fk"][:3]), "tare": s["tare"]} if info == "tare3"
          else {"known_loads": (s["Zk"], s["Fk"])})
    cc = CollaborativeCalibrator(method=method).fit(
        s["Za"], s["Zb"], known_loads_b=(s["Zk_b"], s["Fk"]), **kw)
    Fa, Fb = cc.predict(s["sa"].noise_free(pad(s["Ft"])), s["sb"].noise_free(pad(s["Ft"])))
    scale = np.abs(s["Ft"]).max()
    assert np.abs(Fa - s["Ft"]).max() < 1e-8 * scale
    assert np.abs(Fb - s["Ft"]).max() < 1e-8 * scale
    assert cc.calibrations_[0].frame == cc.calibrations_[1].frame == "sensor"
    assert cc.calibrations_[0].units == ("N", "N", "N")
    np.testing.assert_allclose(cc.calibrations_[0].bias_, s["sa"].true_bias, atol=1e-6)


def test_sensor_b_in_a_frame_through_relative_rotation() -> None:
    s = session(False, 0.0)
    cc = CollaborativeCalibrator().fit(s["Za"], s["Zb"], (s["Zk"][:3], s["Fk"][:3]),
                                       tare=s["tare"])
    assert cc.calibrations_[1].frame == "sensor_a"
    Ft = s["Ft"]
    _, Fb = cc.predict(s["Za"][:1], s["sb"].noise_free(pad(-Ft @ s["R0"].T)))
    # b's forces come out in a's axes: the press -R0 f seen by b reads as -f
    np.testing.assert_allclose(Fb, -Ft, atol=1e-8 * np.abs(Ft).max())
    assert cc.relative_rotation_ is not None


def test_varying_rotation_without_b_frame_stays_arbitrary() -> None:
    s = session(True, 0.0)
    cc = CollaborativeCalibrator().fit(s["Za"], s["Zb"], (s["Zk"][:3], s["Fk"][:3]),
                                       tare=s["tare"])
    assert cc.calibrations_[1].frame == "arbitrary"
    assert cc.relative_rotation_ is None
    # magnitudes are still right: that is all equal magnitudes can say about b
    _, Fb = cc.predict(s["Za"][:1], s["sb"].noise_free(pad(s["Ft"])))
    np.testing.assert_allclose(np.linalg.norm(Fb, axis=1), np.linalg.norm(s["Ft"], axis=1),
                               rtol=1e-8)


def test_anchor_calibrates_both() -> None:
    s = session(False, 0.0)
    rng = np.random.default_rng(5)
    u = rng.normal(size=(2000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    loads = np.eye(3) * 9.81
    anchor = ShapeFromMotionCalibrator().fit(s["sa"].measure(pad(9.81 * u)),
                                             known_loads=(s["sa"].measure(pad(loads)), loads))
    cc = CollaborativeCalibrator().fit(s["Za"], s["Zb"], anchor=anchor)
    Fa, _ = cc.predict(s["sa"].noise_free(pad(s["Ft"])), s["Zb"][:1])
    assert np.abs(Fa - s["Ft"]).max() < 1e-7 * np.abs(s["Ft"]).max()
    assert cc.calibrations_[0].frame == "sensor"


def test_noisy_accuracy() -> None:
    # measured: RMSE ~0.013-0.016 N per axis for loads of ~10 N (2 counts of noise)
    s = session(True, 2.0)
    cc = CollaborativeCalibrator().fit(s["Za"], s["Zb"], (s["Zk"], s["Fk"]),
                                       known_loads_b=(s["Zk_b"], s["Fk"]))
    Fa, Fb = cc.predict(s["sa"].noise_free(pad(s["Ft"])), s["sb"].noise_free(pad(s["Ft"])))
    assert np.sqrt(np.mean((Fa - s["Ft"]) ** 2)) < 0.05
    assert np.sqrt(np.mean((Fb - s["Ft"]) ** 2)) < 0.05


def test_alternation_reaches_the_direct_solution() -> None:
    s = session(True, 2.0)
    args = (s["Za"], s["Zb"], (s["Zk"], s["Fk"]))
    direct = CollaborativeCalibrator(method="direct").fit(*args)
    alt = CollaborativeCalibrator(method="alternating").fit(*args)
    Fd, _ = direct.predict(s["sa"].noise_free(pad(s["Ft"])), s["Zb"][:1])
    Fl, _ = alt.predict(s["sa"].noise_free(pad(s["Ft"])), s["Zb"][:1])
    assert alt.diagnostics_["iterations"] >= 1
    assert np.sqrt(np.mean((Fd - Fl) ** 2)) < 0.02


def test_constant_rotation_without_information_is_unidentifiable() -> None:
    s = session(False, 0.0)
    with pytest.raises(UnidentifiableError, match="9-dimensional"):
        CollaborativeCalibrator().fit(s["Za"], s["Zb"])


def test_three_loads_without_tare_are_not_enough_with_bias() -> None:
    s = session(False, 0.0)
    with pytest.raises(DegenerateKnownLoadsError, match="four affinely independent"):
        CollaborativeCalibrator().fit(s["Za"], s["Zb"], (s["Zk"][:3], s["Fk"][:3]))


def test_coplanar_known_loads_are_reported() -> None:
    s = session(False, 0.0)
    Fk = np.array([[10.0, 0, 0], [0, 10.0, 0], [7.0, 7.0, 0]])
    Zk = s["sa"].measure(pad(Fk))
    with pytest.raises(DegenerateKnownLoadsError, match="coplanar"):
        CollaborativeCalibrator().fit(s["Za"], s["Zb"], (Zk, Fk), tare=s["tare"])


def test_varying_rotation_without_information_gives_unit_arbitrary_result() -> None:
    s = session(True, 0.0)
    cc = CollaborativeCalibrator().fit(s["Za"], s["Zb"])
    assert cc.calibrations_[0].frame == "arbitrary"
    assert cc.calibrations_[0].units[0] == "unit"
    Fa, Fb = cc.predict(s["Za"], s["Zb"])
    np.testing.assert_allclose(np.linalg.norm(Fa, axis=1), np.linalg.norm(Fb, axis=1),
                               rtol=1e-8)


def test_bad_input() -> None:
    s = session(True, 0.0, n=200)
    with pytest.raises(CalibrationError, match="synchronous"):
        CollaborativeCalibrator().fit(s["Za"], s["Zb"][:-1])
    with pytest.raises(CalibrationError, match="samples"):
        CollaborativeCalibrator().fit(s["Za"][:20], s["Zb"][:20])
    with pytest.raises(CalibrationError, match="method"):
        CollaborativeCalibrator(method="magic").fit(s["Za"], s["Zb"])
    with pytest.raises(NotFittedError):
        CollaborativeCalibrator().predict(s["Za"], s["Zb"])


def test_weakly_excited_directions_are_not_counted_as_null() -> None:
    from calibration.collaborative import _null_dimension

    # the FingerPress session's smallest values: one null direction, then a cone's weak ones
    sv = np.array([1.0, 0.3, 0.075, 0.056, 0.043, 0.029, 0.020, 5.9e-4])
    assert _null_dimension(sv, tol=0.055) == 1
    # no clear gap below the tolerance: every candidate counts
    assert _null_dimension(np.array([1.0, 0.3, 0.04, 0.03, 0.02]), tol=0.055) == 3
    # round-off zeros of different sizes are one null space
    assert _null_dimension(np.array([1.0, 0.3, 1e-8, 3e-9, 0.0]), tol=3e-7) == 3
