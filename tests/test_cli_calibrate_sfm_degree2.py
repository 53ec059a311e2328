"""``sfm-calibrate --method sfm --degree 2``: shape from motion's quadratic map
(``ShapeFromMotionCalibrator(degree=2)``) through the command line, on a real recorded dataset of
a sensor that is not linear, and its refusals where it cannot apply.

The dataset is recorded as in ``tests/test_cli_calibrate.py`` (PumaWrist-v0, DIRECT PyBullet,
the scripted calibrate operator sweeping fast, 800 steps = 16 s, proof mass at (0, 0, 0.1) m),
with a sensor whose gauges see products of the load components as a 3-D printed flexure's do
(``StrainGaugeSensor(cross_terms=0.1)``, 30 N full scale, ``docs/design.md``, "Nonlinear
sensors"). Known loads: 5-sample averages of the recording nearest to 14 directions (the 6 axes
and the 8 diagonals), their true force perturbed like a real reference (0.3° about a random axis,
+0.2 %). Errors are recomputed from the saved files against the recorded true wrench on the
calibration samples. The log path (``calibrate_logs``) is checked on an ``.npz`` log written from
the simulated sensor.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from calibration_recording import fast_sweep, perturbed_holds

from calibration import Calibration, CalibrationError, DegenerateKnownLoadsError
from sfm_cli.calibrate import main, save_known_loads
from sfm_envs.recording import calibration_trials, record
from sfm_envs.sensors import StrainGaugeSensor
from sfm_toolkit import calibrate_datasets

G = 9.81
SENSOR = {"cross_terms": 0.1, "force_range": 30.0}
ID = "cli2/cross-v0"
SIDE_IDS = ("cli2/cross-arm1-v0", "cli2/cross-arm2-v0")
SIDE_ARMS = ([0.06, 0.0, 0.1], [0.0, 0.06, 0.1])
#: The 6 axis directions and the 8 diagonals.
DIRECTIONS = np.vstack([np.eye(3), -np.eye(3),
                        np.array([[a, b, c] for a in (1, -1) for b in (1, -1) for c in (1, -1)])
                        / np.sqrt(3)])


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> SimpleNamespace:
    """The recorded nonlinear-sensor dataset at one arm, two short ones at side arms (only for
    the 6-DOF refusal) and known-load files of 14 and of 6 loads."""
    root = tmp_path_factory.mktemp("cli_calibrate_sfm_degree2")
    path = root / "datasets"
    record("sfm_envs/PumaWrist-v0", ID, task="calibrate", device=fast_sweep, data_path=path,
           env_kwargs={"sensor_kwargs": SENSOR}, max_episode_steps=800, progress=False)
    for dataset_id, arm in zip(SIDE_IDS, SIDE_ARMS, strict=True):
        record("sfm_envs/PumaWrist-v0", dataset_id, task="calibrate", device=fast_sweep,
               data_path=path, env_kwargs={"sensor_kwargs": SENSOR, "payload_offset": arm},
               max_episode_steps=100, progress=False)
    trial = calibration_trials(ID, data_path=path)[0]
    Zk, Fk = perturbed_holds(trial, DIRECTIONS)
    known14 = save_known_loads(root / "known14.npz", Zk, Fk)
    known6 = save_known_loads(root / "known6.npz", Zk[:6], Fk[:6])
    return SimpleNamespace(path=str(path), trial=trial, known14=known14, known6=known6)


def _run(data: SimpleNamespace, *args: str) -> int:
    return main([*args, "--data-path", data.path])


def _rmse(cal_path: Path, trial) -> float:  # noqa: ANN001
    cal = Calibration.load(cal_path)
    return float(np.sqrt(np.mean((cal.apply(trial.Z) - trial.wrench[:, :3]) ** 2)))


def test_sfm_degree_two_beats_degree_one_on_a_nonlinear_sensor(data, tmp_path, capsys) -> None:
    files = {d: (tmp_path / f"sfm{d}.json", tmp_path / f"report{d}.json") for d in (1, 2)}
    text = {}
    for degree, (out, rep) in files.items():
        assert _run(data, ID, "--method", "sfm", "--degree", str(degree), "--known-loads",
                    str(data.known14), "-o", str(out), "--json-report", str(rep)) == 0
        text[degree] = capsys.readouterr().out
    cal1, cal2 = (Calibration.load(files[d][0]) for d in (1, 2))
    assert cal1.degree == 1 and cal2.degree == 2
    assert cal2.frame == "sensor" and cal2.axes == ("fx", "fy", "fz")
    assert cal2.metadata["degree"] == 2 and cal2.metadata["tool"] == "sfm-calibrate"
    assert cal2.metadata["method"] == "shape_from_motion" and cal2.metadata["known_loads"] == 14
    # the linear fit itself says the sensor is not linear; the quadratic one reports its fit
    assert "not linear in the load" in text[1] and "note: degree 2" not in text[1]
    assert "note: degree 2: the oriented linear solution refined" in text[2]
    assert "14 known loads" in text[2] and "not linear in the load" not in text[2]
    rep1, rep2 = (json.loads(files[d][1].read_text()) for d in (1, 2))
    assert (rep1["degree"], rep2["degree"]) == (1, 2)
    assert (rep1["diagnostics"]["degree"], rep2["diagnostics"]["degree"]) == (1, 2)
    quad = rep2["diagnostics"]["quadratic"]
    assert quad["magnitude_rms"] < quad["magnitude_rms_start"]
    assert quad["known_load_rms"] < quad["known_load_rms_start"]
    # errors recomputed from the saved files against the recorded true wrench
    e1, e2 = _rmse(files[1][0], data.trial), _rmse(files[2][0], data.trial)
    print(f"\nsfm force RMSE on the nonlinear sensor: degree 1 {e1:.4f} N, degree 2 {e2:.4f} N")
    np.testing.assert_allclose(np.sqrt(np.mean(np.square(rep2["ground_truth"]["rmse"]))), e2,
                               rtol=1e-9)
    assert e2 < 0.5 * e1, (e1, e2)  # measured 0.069 -> 0.021 N


def test_sfm_degree_two_from_the_library(data) -> None:
    result = calibrate_datasets(ID, "sfm", known_loads=data.known14, data_path=data.path,
                                degree=2)
    assert result.calibration.degree == 2 and result.dof == 3
    assert result.diagnostics["degree"] == 2 and "quadratic" in result.diagnostics
    assert result.to_dict()["degree"] == 2
    assert "note: degree 2" in result.report()
    with pytest.raises(DegenerateKnownLoadsError, match="give known_loads"):
        calibrate_datasets(ID, "sfm", data_path=data.path, degree=2)
    with pytest.raises(CalibrationError, match="for 6-DOF use degree 1"):
        calibrate_datasets(ID, "sfm", known_loads=data.known14, data_path=data.path,
                           degree=2, dof=6)


def _one_line_error(capsys: pytest.CaptureFixture, *needles: str) -> None:
    err = capsys.readouterr().err
    assert err.startswith("sfm-calibrate: error:") and err.count("\n") == 1, err
    assert "Traceback" not in err and all(n in err for n in needles), err


@pytest.mark.parametrize("args, needles", [
    (("--dof", "6"), ("3-DOF force fit at one moment arm", "--dof 3", "--degree 1")),
    (("--stream",), ("drop --stream", "--degree 1")),
])
def test_sfm_degree_two_refuses_6dof_and_stream(data, capsys, args, needles) -> None:
    assert _run(data, ID, "--method", "sfm", "--degree", "2", "--known-loads",
                str(data.known14), *args) == 2
    _one_line_error(capsys, *needles)


def test_sfm_degree_two_refuses_without_enough_known_loads(data, capsys) -> None:
    assert _run(data, ID, "--method", "sfm", "--degree", "2") == 2
    _one_line_error(capsys, "give --known-loads FILE (at least 8", "--degree 1")
    assert _run(data, ID, "--method", "sfm", "--degree", "2", "--known-loads",
                str(data.known6)) == 2
    _one_line_error(capsys, "6 known loads are too few", "at least 8", "degree 1")


def test_sfm_degree_two_refuses_three_arms(data, capsys) -> None:
    """Three non-collinear arms make ``--dof auto`` 6-DOF, which has no quadratic form."""
    assert _run(data, ID, *SIDE_IDS, "--method", "sfm", "--degree", "2", "--known-loads",
                str(data.known14)) == 2
    _one_line_error(capsys, "3-DOF force fit at one moment arm", "one arm's trials",
                    "for 6-DOF use degree 1")


def test_sfm_degree_two_from_an_npz_log(tmp_path: Path, capsys) -> None:
    """``calibrate_logs``: the same fit from an ``.npz`` log and known loads, without bias on a
    bias-free sensor too (the bias is then the quadratic map's reference, zero)."""
    rng = np.random.default_rng(7)
    errors = {}
    for bias in (True, False):
        sensor = StrainGaugeSensor(seed=3, bias_range=2000.0 if bias else 0.0, **SENSOR)

        def waved(n: int, sensor: StrainGaugeSensor = sensor) -> tuple[np.ndarray, np.ndarray]:
            v = rng.normal(size=(n, 3))
            F = G * v / np.linalg.norm(v, axis=1, keepdims=True)
            return sensor.measure(np.c_[F, np.zeros_like(F)], rng=rng), F

        Z, F = waved(2000)
        log = tmp_path / f"wave_{bias}.npz"
        np.savez(log, gauges=Z, force=F)
        Fk = G * DIRECTIONS
        Zk = sensor.measure(np.repeat(np.c_[Fk, np.zeros_like(Fk)], 20, axis=0),
                            rng=rng).reshape(len(Fk), 20, -1).mean(axis=1)
        known = save_known_loads(tmp_path / f"known_{bias}.npz", Zk, Fk)
        Zt, Ft = waved(500)
        for degree in (1, 2):
            out = tmp_path / f"log{degree}_{bias}.json"
            assert main([str(log), "--method", "sfm", "--gauge-columns", "gauges",
                         "--wrench-columns", "force", "--known-loads", str(known),
                         "--degree", str(degree), "-o", str(out),
                         *([] if bias else ["--no-bias"])]) == 0, capsys.readouterr().err
            cal = Calibration.load(out)
            assert cal.degree == degree
            errors[bias, degree] = float(np.sqrt(np.mean((cal.apply(Zt) - Ft) ** 2)))
    capsys.readouterr()
    for bias in (True, False):  # measured 0.062 -> 0.0047 N (without bias 0.10 -> 0.0046)
        assert errors[bias, 2] < 0.2 * errors[bias, 1], errors
