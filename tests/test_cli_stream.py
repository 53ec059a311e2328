"""``sfm-calibrate --stream`` on a real recorded dataset of a drifting PumaWrist-v0 sensor.

One 40 s recording (2000 steps, fast sweep: ``sweep_time=12 s``, ``spin_speed=2 rad/s``) with
the bias drifting by 100 % of full scale per hour (2.8 counts/s rms per gauge: strong
enough that forgetting visibly matters within 40 s). Known loads: 5-sample averages nearest
±x, ±y, ±z of the first 12 s with their true forces.
"""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
from calibration_recording import axis_holds, fast_sweep

from calibration import Calibration, ShapeFromMotionCalibrator
from calibration.known_loads import save_known_loads
from sfm_cli.calibrate import main
from sfm_envs.recording import calibration_trials, record
from sfm_toolkit.stream_calibration import stream_datasets

DATASET = "cli/stream-drift-v0"
STEPS = 2000
DRIFT = {"bias_rate": 1.0, "bias_walk": 0.0, "gain_drift": 0.0}


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> SimpleNamespace:
    root = tmp_path_factory.mktemp("cli_stream")
    path = root / "datasets"
    record("sfm_envs/PumaWrist-v0", DATASET, task="calibrate", device=fast_sweep,
           data_path=path, env_kwargs={"sensor_drift": DRIFT}, max_episode_steps=STEPS,
           progress=False)
    trial = calibration_trials(DATASET, data_path=path)[0]
    known = root / "known.npz"
    save_known_loads(known, *axis_holds(trial, samples=600))
    return SimpleNamespace(path=path, trial=trial, known=known, root=root)


def test_stream_prints_error_over_time_and_writes_the_calibration(data, capsys) -> None:
    out = data.root / "stream.json"
    rep = data.root / "report.json"
    code = main([DATASET, "--method", "sfm", "--stream", "--known-loads", str(data.known),
                 "--half-life", "8", "--bias-half-life", "3", "--lag-compensation",
                 "--data-path", str(data.path),
                 "-o", str(out), "--json-report", str(rep)])
    text = capsys.readouterr().out
    assert code == 0
    assert "force error of the estimate over time" in text and "RMSE per axis" in text
    report = json.loads(rep.read_text())
    over = report["over_time"]
    n = data.trial.Z.shape[0]  # the reset's observation too
    assert len(over) == -(-n // 250) - 1  # 5 s chunks; the first has nothing to predict it
    cal = Calibration.load(out)
    assert cal.frame == "sensor" and cal.metadata["tool"] == "sfm-calibrate --stream"
    # the final calibration predicts the last second against the recorded truth, far better
    # than the same stream without forgetting (the bias drifted by ~110 counts in 40 s)
    tr = data.trial
    err = np.sqrt(np.mean((cal.apply(tr.Z[-50:]) - tr.wrench[-50:, :3]) ** 2))
    plain = stream_datasets(DATASET, known_loads=data.known, data_path=data.path).calibration
    err_plain = np.sqrt(np.mean((plain.apply(tr.Z[-50:]) - tr.wrench[-50:, :3]) ** 2))
    assert err < 0.1 and err < 0.5 * err_plain  # measured 0.076 N against 0.25 N
    # the truth of the drifted bias was recorded (info), never observed
    assert report["samples"] == n


def test_forgetting_tracks_the_recorded_drift(data) -> None:
    plain = stream_datasets(DATASET, known_loads=data.known, data_path=data.path)
    tracked = stream_datasets(DATASET, known_loads=data.known, data_path=data.path,
                              half_life=8.0, bias_half_life=3.0, lag_compensation=True)
    late = slice(-3, None)
    assert np.all(np.isfinite(tracked.errors[late]))
    assert np.sqrt(np.mean(tracked.errors[late] ** 2)) < 0.5 * np.sqrt(
        np.mean(plain.errors[late] ** 2))


def test_stream_without_forgetting_equals_the_batch_linear_fit(data) -> None:
    res = stream_datasets(DATASET, data_path=data.path)
    batch = ShapeFromMotionCalibrator(refine="none").fit(data.trial.Z)
    C, Cb = res.calibration.matrix_, batch.calibration_.matrix_
    assert np.allclose(C.T @ C, Cb.T @ Cb, rtol=1e-8)
    assert np.allclose(res.calibration.bias_, batch.calibration_.bias_, atol=1e-6)
    assert res.frame_free and "frame-free" in res.report()


@pytest.mark.parametrize("args, needle", [
    (["--method", "ls", "--stream"], "--stream streams shape from motion"),
    (["--method", "sfm", "--half-life", "5"], "apply to --stream only"),
    (["--method", "sfm", "--stream", "--half-life", "-1"], "positive number of seconds"),
])
def test_stream_bad_input_exit_2(data, capsys, args, needle) -> None:
    code = main([DATASET, *args, "--data-path", str(data.path)])
    err = capsys.readouterr().err
    assert code == 2 and needle in err and err.count("\n") == 1
