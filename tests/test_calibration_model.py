"""``Calibration``: apply(), and the JSON file format (save/load, version, malformed files)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calibration import (
    Calibration,
    CalibrationError,
    CalibrationFileError,
    LeastSquaresCalibrator,
    ShapeFromMotionCalibrator,
)
from calibration.model import FORMAT, VERSION


def fitted_sfm(loads) -> tuple[ShapeFromMotionCalibrator, np.ndarray]:
    sensor = loads.clean_sensor(0)
    rng = np.random.default_rng(0)
    Z = sensor.noise_free(loads.wrench(loads.G * loads.sphere(rng, 400)))
    Fk = loads.G * np.eye(3)
    sfm = ShapeFromMotionCalibrator().fit(Z, known_loads=(sensor.noise_free(loads.wrench(Fk)),
                                                          Fk))
    return sfm, Z


def test_apply_is_c_times_z_minus_bias() -> None:
    rng = np.random.default_rng(1)
    C, z0 = rng.normal(size=(3, 8)), rng.normal(size=8)
    cal = Calibration(C, z0)
    Z = rng.normal(size=(5, 8))
    np.testing.assert_allclose(cal.apply(Z), (Z - z0) @ C.T, atol=1e-14)
    out = cal.apply(Z[0])
    assert out.shape == (3,)
    np.testing.assert_allclose(out, C @ (Z[0] - z0), atol=1e-14)
    assert cal.axes == ("fx", "fy", "fz")
    assert cal.units == ("N", "N", "N")
    assert (cal.n_outputs, cal.n_gauges) == (3, 8)


def test_inconsistent_calibration_is_rejected() -> None:
    with pytest.raises(CalibrationError, match="bias_"):
        Calibration(np.ones((3, 8)), np.ones(7))
    with pytest.raises(CalibrationError, match="NaN"):
        Calibration(np.full((3, 8), np.nan), np.zeros(8))
    with pytest.raises(CalibrationError, match="axes"):
        Calibration(np.ones((3, 8)), np.zeros(8), axes=("fx", "fy"))


def test_save_load_round_trip(loads, tmp_path) -> None:
    sfm, Z = fitted_sfm(loads)
    cal = sfm.calibration_
    path = tmp_path / "sub" / "cal.json"
    assert cal.save(path) == path
    back = Calibration.load(path)
    np.testing.assert_array_equal(back.matrix_, cal.matrix_)  # JSON floats round-trip exactly
    np.testing.assert_array_equal(back.bias_, cal.bias_)
    assert back.axes == cal.axes and back.units == cal.units and back.frame == cal.frame
    np.testing.assert_array_equal(back.apply(Z), sfm.predict(Z))
    assert back.metadata["method"] == "shape_from_motion"
    data = json.loads(path.read_text(encoding="utf-8"))
    assert data["format"] == FORMAT
    assert data["version"] == VERSION == 2 and data["degree"] == 1
    assert "quadratic" not in data and "offset" not in data
    assert np.shape(data["matrix"]) == (3, 8) and np.shape(data["bias"]) == (8,)
    assert not list(tmp_path.glob("**/*.tmp"))  # no leftover temporary file


def test_round_trip_of_an_unaligned_and_a_six_axis_calibration(loads, tmp_path) -> None:
    sensor = loads.clean_sensor(1)
    rng = np.random.default_rng(1)
    Z = sensor.noise_free(loads.wrench(loads.G * loads.sphere(rng, 300)))
    unaligned = ShapeFromMotionCalibrator().fit(Z).calibration_
    back = Calibration.load(unaligned.save(tmp_path / "unit.json"))
    assert back.frame == "arbitrary" and set(back.units) == {"unit"}
    np.testing.assert_array_equal(back.apply(Z), unaligned.apply(Z))
    W = rng.normal(size=(100, 6))
    ls = LeastSquaresCalibrator().fit(sensor.noise_free(W), W).calibration_
    back6 = Calibration.load(ls.save(tmp_path / "six.json"))
    assert back6.axes == ("fx", "fy", "fz", "tx", "ty", "tz")
    np.testing.assert_array_equal(back6.matrix_, ls.matrix_)


def test_metadata_with_numpy_values_is_saved(tmp_path) -> None:
    cal = Calibration(np.eye(3), np.zeros(3),
                      metadata={"sv": np.array([3.0, 2.0]), "n": np.int64(5),
                                "gap": float("inf"), "nested": {"x": (1, 2)}})
    back = Calibration.load(cal.save(tmp_path / "meta.json"))
    assert back.metadata["sv"] == [3.0, 2.0]
    assert back.metadata["n"] == 5
    assert back.metadata["nested"] == {"x": [1, 2]}


def test_missing_file_is_named(tmp_path) -> None:
    path = tmp_path / "nope.json"
    with pytest.raises(CalibrationFileError, match="nope.json"):
        Calibration.load(path)


def write(path, content) -> str:
    path.write_text(content if isinstance(content, str) else json.dumps(content),
                    encoding="utf-8")
    return str(path)


GOOD = {"format": FORMAT, "version": VERSION, "matrix": [[1.0, 0.0], [0.0, 1.0]],
        "bias": [0.0, 0.0]}


@pytest.mark.parametrize(
    ("content", "keyword"),
    [
        ("{not json", "JSON"),
        ("", "JSON"),
        ([1, 2, 3], "not an sfm-toolkit calibration"),
        ({**GOOD, "format": "something-else"}, "not an sfm-toolkit calibration"),
        ({**GOOD, "version": 99}, "version"),
        ({**GOOD, "version": True}, "version"),
        ({**GOOD, "version": "1"}, "version"),
        ({k: v for k, v in GOOD.items() if k != "version"}, "version"),
        ({k: v for k, v in GOOD.items() if k != "matrix"}, "matrix"),
        ({**GOOD, "bias": [0.0, 0.0, 0.0]}, "malformed"),
        ({**GOOD, "matrix": [["a", "b"], [1, 2]]}, "malformed"),
        ({**GOOD, "matrix": [[1.0, 2.0], [3.0]]}, "malformed"),
    ],
    ids=["bad-json", "empty", "list", "format", "version", "version-bool", "version-str",
         "no-version", "no-matrix",
         "bias-size", "strings", "ragged"],
)
def test_malformed_file_is_a_clear_error(tmp_path, content, keyword) -> None:
    path = write(tmp_path / "broken.json", content)
    with pytest.raises(CalibrationFileError, match=keyword) as info:
        Calibration.load(path)
    assert "broken.json" in str(info.value)
    assert isinstance(info.value, ValueError)


def test_unreadable_files_are_named(tmp_path) -> None:
    folder = tmp_path / "a_folder.json"
    folder.mkdir()
    with pytest.raises(CalibrationFileError, match="a_folder.json"):
        Calibration.load(folder)
    binary = tmp_path / "binary.json"
    binary.write_bytes(b'{"format": "\xff\xfe"}')
    with pytest.raises(CalibrationFileError, match="binary.json"):
        Calibration.load(binary)


def test_the_good_reference_file_loads(tmp_path) -> None:
    cal = Calibration.load(write(tmp_path / "good.json", GOOD))
    np.testing.assert_array_equal(cal.matrix_, np.eye(2))
    assert cal.axes == ("fx", "fy") and cal.frame == "sensor"
