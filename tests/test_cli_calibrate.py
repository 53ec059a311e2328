"""``sfm-calibrate`` and its library call ``sfm_toolkit.calibrate_datasets`` on real recorded
datasets (PumaWrist-v0, scripted calibrate operator).

Three short datasets (800 steps = 16 s each) with the proof mass at the moment arms
(0, 0, 0.1), (0.06, 0, 0.1) and (0, 0.06, 0.1) m. The operator sweeps faster than its default
(``sweep_time=12 s``, ``spin_speed=2 rad/s``) so that 16 s cover part of the sphere (direction
coverage 0.166 of the sphere's 0.333); the faster spin adds centripetal forces at the side arms
(true |f| std 0.025 N against 0.003 N on the axis). Known loads are 5-sample averages of the
recording at the six samples nearest to ±x, ±y, ±z, with the true force perturbed like a real
reference (rotated 0.3° about a random axis, scaled by 1.002) as the known force.

Errors are recomputed here from the saved JSON file against the recorded true wrench (not taken
from the report). Figures measured when the tests were written (seed 0): sfm 3-DOF frame-free
0.014 N; sfm 3-DOF with known loads ≤ 0.030 N per axis; sfm 6-DOF ≤ 0.062 N and ≤ 0.0057 N·m
(0.045 N·m when the 0.1 kg tool adapter is ignored, ``--tool-mass 0``: the moment arm of a trial
is the centre of mass of adapter and proof mass, not the proof mass's position);
ls 6-DOF exact reference ≤ 0.018 N and ≤ 0.0019 N·m; ls with 1° and +1 % reference errors
≤ 0.081 N, mean magnitude error +0.107 N.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from calibration_recording import fast_sweep, perturbed_holds

from calibration import (
    Calibration,
    CalibrationError,
    DegenerateKnownLoadsError,
    InsufficientExcitationError,
    TrialSetupError,
)
from sfm_cli.calibrate import main, save_known_loads
from sfm_envs.recording import calibration_trials, record
from sfm_toolkit import CalibrationResult, calibrate_datasets

ARMS = ([0.0, 0.0, 0.1], [0.06, 0.0, 0.1], [0.0, 0.06, 0.1])
IDS = tuple(f"cli/arm{k}-v0" for k in range(3))
STEPS = 800


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> SimpleNamespace:
    """The three recorded datasets, their trials and known-load files."""
    root = tmp_path_factory.mktemp("cli_calibrate")
    path = root / "datasets"
    for dataset_id, arm in zip(IDS, ARMS, strict=True):
        record("sfm_envs/PumaWrist-v0", dataset_id, task="calibrate", device=fast_sweep,
               data_path=path, env_kwargs={"payload_offset": arm}, max_episode_steps=STEPS,
               progress=False)
    trials = [calibration_trials(i, data_path=path)[0] for i in IDS]
    loads = [perturbed_holds(t, seed=k) for k, t in enumerate(trials)]
    Z = np.vstack([z for z, _ in loads])
    F = np.vstack([f for _, f in loads])
    A = np.repeat(np.array(ARMS), 6, axis=0)
    known3 = save_known_loads(root / "known3.npz", loads[0][0], loads[0][1])
    known6 = save_known_loads(root / "known6.npz", Z, F, A)
    return SimpleNamespace(root=root, path=str(path), trials=trials, known3=known3,
                           known6=known6)


def _run(data: SimpleNamespace, *args: str) -> int:
    return main([*args, "--data-path", data.path])


def _errors(cal_path: Path, trials: list) -> np.ndarray:
    cal = Calibration.load(cal_path)
    Z = np.vstack([t.Z for t in trials])
    W = np.vstack([t.wrench for t in trials])[:, : cal.n_outputs]
    return np.sqrt(np.mean((cal.apply(Z) - W) ** 2, axis=0))


# -- shape from motion ---------------------------------------------------------------------------
def test_sfm_3dof_without_known_loads_is_arbitrary_frame(data, tmp_path, capsys) -> None:
    out, rep = tmp_path / "w.json", tmp_path / "r.json"
    assert _run(data, IDS[0], "--method", "sfm", "-o", str(out), "--json-report", str(rep)) == 0
    text = capsys.readouterr().out
    assert "ARBITRARY frame" in text and "frame-free force RMSE" in text
    assert "gap σ3/σ4" in text and "direction coverage" in text
    cal = Calibration.load(out)
    assert cal.frame == "arbitrary" and cal.units == ("unit",) * 3
    report = json.loads(rep.read_text())
    assert report["dof"] == 3 and report["frame"] == "arbitrary"
    trial = report["diagnostics"]["trials"][0]
    assert trial["gap"] > 100  # measured 386: a clear rank-3 load subspace
    assert len(trial["singular_values_rel"]) == 5 and trial["singular_values_rel"][0] == 1.0
    # independent check: best similarity of the unit-frame forces to the true ones
    from calibration.metrics import frame_free_rmse

    t = data.trials[0]
    ff = frame_free_rmse(cal.apply(t.Z), t.wrench[:, :3])
    assert ff == pytest.approx(report["ground_truth"]["frame_free_rmse"], rel=1e-9)
    assert ff < 0.05  # measured 0.014 N (0.014 % of the 100 N full scale)


def test_sfm_3dof_with_known_loads(data, tmp_path) -> None:
    out = tmp_path / "w.json"
    assert _run(data, IDS[0], "--method", "sfm", "--known-loads", str(data.known3),
                "-o", str(out)) == 0
    cal = Calibration.load(out)
    assert cal.frame == "sensor" and cal.axes == ("fx", "fy", "fz")
    err = _errors(out, data.trials[:1])
    assert err.max() < 0.06, err  # measured <= 0.030 N


def test_sfm_6dof_from_three_arms(data, tmp_path, capsys) -> None:
    out, rep = tmp_path / "w6.json", tmp_path / "r6.json"
    assert _run(data, *IDS, "--method", "sfm", "--known-loads", str(data.known6), "-o", str(out),
                "--json-report", str(rep)) == 0
    text = capsys.readouterr().out
    assert "6-DOF" in text and "moment-arm condition" in text and "% of FS" in text
    cal = Calibration.load(out)
    assert cal.axes == ("fx", "fy", "fz", "tx", "ty", "tz") and cal.frame == "sensor"
    err = _errors(out, data.trials)
    torque_rms = np.sqrt(np.mean(np.vstack([t.wrench for t in data.trials])[:, 3:] ** 2))
    assert err[:3].max() < 0.15, err  # measured <= 0.062 N
    assert err[3:].max() < 0.015, err  # measured <= 0.0057 N·m (torque signal rms ~0.47 N·m)
    assert err[3:].max() < 0.05 * torque_rms
    report = json.loads(rep.read_text())
    assert report["diagnostics"]["known_loads_per_trial"] == [6, 6, 6]
    np.testing.assert_allclose(report["ground_truth"]["rmse"], err, rtol=1e-9)
    arms = [g["load_arm"] for g in report["groups"]]
    np.testing.assert_allclose(arms[1], [0.06 / 1.1, 0.0, (0.1 + 0.003) / 1.1], rtol=1e-12)


def test_sfm_6dof_torque_needs_the_tool_side(data, tmp_path) -> None:
    """Ignoring the adapter (arms = proof-mass positions) scales the torque rows wrongly."""
    out = tmp_path / "w6_no_tool.json"
    assert _run(data, *IDS, "--method", "sfm", "--known-loads", str(data.known6), "-o", str(out),
                "--tool-mass", "0") == 0
    err = _errors(out, data.trials)
    assert err[3:].max() > 0.02, err  # measured 0.045 N·m, against 0.0057 with the adapter


def test_sfm_6dof_needs_known_loads_with_arms(data, capsys) -> None:
    assert _run(data, *IDS, "--method", "sfm") == 2
    assert "needs known loads" in capsys.readouterr().err
    assert _run(data, *IDS, "--method", "sfm", "--known-loads", str(data.known3)) == 2
    assert "moment arm of every known load" in capsys.readouterr().err
    # 3-DOF at arm 0 with loads taken at the other arms too
    assert _run(data, IDS[0], "--method", "sfm", "--known-loads", str(data.known6)) == 2
    assert "holds only at its own arm" in capsys.readouterr().err


def test_sfm_too_few_or_mixed_arms(data, capsys) -> None:
    assert _run(data, IDS[0], "--method", "sfm", "--dof", "6") == 2
    assert "too few trials" in capsys.readouterr().err
    # two arms: neither one 3-D load subspace nor enough for 6-DOF
    assert _run(data, IDS[0], IDS[1], "--method", "sfm") == 2
    err = capsys.readouterr().err
    assert "2 distinct moment arms" in err and err.count("\n") == 1


# -- least squares -------------------------------------------------------------------------------
def test_ls_6dof_exact_and_perturbed_reference(data, tmp_path, capsys) -> None:
    exact, noisy = tmp_path / "ls.json", tmp_path / "ls_noisy.json"
    rep = tmp_path / "r.json"
    assert _run(data, *IDS, "--method", "ls", "-o", str(exact)) == 0
    assert "6-DOF" in capsys.readouterr().out
    e_exact = _errors(exact, data.trials)
    assert e_exact[:3].max() < 0.05 and e_exact[3:].max() < 0.006, e_exact  # 0.018 N, 0.0019 N·m
    assert _run(data, *IDS, "--method", "ls", "--reference-error-deg", "1", "--mass-error",
                "0.01", "--seed", "3", "-o", str(noisy), "--json-report", str(rep)) == 0
    e_noisy = _errors(noisy, data.trials)
    assert np.all(e_noisy > e_exact), (e_noisy, e_exact)
    report = json.loads(rep.read_text())
    # a +1 % mass error on a 10.8 N load shows as a ~+0.108 N mean magnitude error
    assert 0.07 < report["ground_truth"]["force_magnitude_error_mean"] < 0.14
    assert report["diagnostics"]["torque_excitation"] > 0.05  # measured 0.145 N·m


def test_ls_one_arm_is_3dof(data, tmp_path) -> None:
    rep = tmp_path / "r.json"
    assert _run(data, IDS[0], "--method", "ls", "--json-report", str(rep)) == 0
    report = json.loads(rep.read_text())
    assert report["dof"] == 3 and report["axes"] == ["fx", "fy", "fz"]
    assert report["diagnostics"]["torque_excitation"] < 1e-3  # measured 1.2e-6 N·m
    assert max(report["ground_truth"]["rmse"]) < 0.05  # measured 0.015 N
    assert _run(data, IDS[0], "--method", "ls", "--dof", "6") == 2


# -- the one-liner (sfm_toolkit.calibrate_datasets) ----------------------------------------------
def test_one_liner_sfm_6dof(data) -> None:
    result = calibrate_datasets(list(IDS), method="sfm", known_loads=data.known6,
                                data_path=data.path)
    assert isinstance(result, CalibrationResult) and result.dof == 6
    cal = result.calibration
    assert isinstance(cal, Calibration) and cal.axes == ("fx", "fy", "fz", "tx", "ty", "tz")
    # errors recomputed here from the recorded true wrench, not taken from the result
    Z = np.vstack([t.Z for t in data.trials])
    W = np.vstack([t.wrench for t in data.trials])
    err = np.sqrt(np.mean((cal.apply(Z) - W) ** 2, axis=0))
    np.testing.assert_allclose(result.errors["rmse"], err, rtol=1e-9)
    assert err[:3].max() < 0.15 and err[3:].max() < 0.015, err  # as the CLI: 0.062 N, 0.0057 N·m
    assert [g.n for g in result.groups] == [len(t.Z) for t in data.trials]
    np.testing.assert_allclose(result.groups[1].load_arm, [0.06 / 1.1, 0.0, 0.103 / 1.1])
    assert result.diagnostics["known_loads_per_trial"] == [6, 6, 6]
    text = result.report()
    assert text.startswith("calibrate_datasets: shape from motion") and "% of FS" in text
    rep = result.to_dict()
    assert rep["dof"] == 6 and rep["ground_truth"] == result.errors
    json.dumps(rep)  # plain data
    # the known loads as arrays instead of a file give the same calibration
    with np.load(data.known6) as k:
        again = calibrate_datasets(IDS, "sfm", known_loads=(k["Z"], k["F"], k["arm"]),
                                   data_path=data.path)
    np.testing.assert_array_equal(again.calibration.matrix_, cal.matrix_)


def test_one_liner_sfm_3dof_and_ls(data) -> None:
    free = calibrate_datasets(IDS[0], data_path=data.path)  # one id, method "sfm" by default
    assert free.calibration.frame == "arbitrary" and free.dof == 3
    assert any("ARBITRARY frame" in n for n in free.notes)
    from calibration.metrics import frame_free_rmse

    t = data.trials[0]
    ff = frame_free_rmse(free.calibration.apply(t.Z), t.wrench[:, :3])
    assert ff == pytest.approx(free.errors["frame_free_rmse"], rel=1e-9) and ff < 0.05
    ls = calibrate_datasets(IDS, method="ls", reference_error_deg=1.0, mass_error=0.01, seed=3,
                            data_path=data.path)
    assert ls.dof == 6 and ls.calibration.metadata["reference"]["mass_error"] == 0.01
    assert 0.07 < ls.errors["force_magnitude_error_mean"] < 0.14  # +1 % of 10.8 N


def test_one_liner_errors_are_calibration_errors(data) -> None:
    with pytest.raises(TrialSetupError, match="needs known loads"):
        calibrate_datasets(IDS, "sfm", data_path=data.path)
    with pytest.raises(InsufficientExcitationError, match="2 distinct moment arms"):
        calibrate_datasets(IDS[:2], "sfm", data_path=data.path)
    with pytest.raises(DegenerateKnownLoadsError, match="holds only at its own arm"):
        calibrate_datasets(IDS[0], "sfm", known_loads=data.known6, data_path=data.path)
    with pytest.raises(TrialSetupError, match="repeat a dataset"):
        calibrate_datasets([IDS[0], IDS[0]], "ls", data_path=data.path)
    with pytest.raises(CalibrationError, match="method='fit'"):
        calibrate_datasets(IDS, "fit", data_path=data.path)
    with pytest.raises(CalibrationError, match="apply to method='ls' only"):
        calibrate_datasets(IDS, "sfm", mass_error=0.01, data_path=data.path)
    with pytest.raises(CalibrationError, match="a .npz path or a tuple"):
        calibrate_datasets(IDS[0], "sfm", known_loads={"Z": 1}, data_path=data.path)


# -- files and bad input -------------------------------------------------------------------------
def test_overwrite_guard(data, tmp_path, capsys) -> None:
    out = tmp_path / "w.json"
    out.write_text("keep me")
    assert _run(data, IDS[0], "--method", "ls", "-o", str(out)) == 2
    assert "already exists" in capsys.readouterr().err
    assert out.read_text() == "keep me"
    assert _run(data, IDS[0], "--method", "ls", "-o", str(out), "--overwrite") == 0
    assert Calibration.load(out).n_outputs == 3


def _one_line_error(capsys: pytest.CaptureFixture, needle: str) -> None:
    err = capsys.readouterr().err
    assert err.startswith("sfm-calibrate: error:") and err.count("\n") == 1, err
    assert "Traceback" not in err and needle in err, err


def test_bad_input_exit_2(data, tmp_path, capsys, monkeypatch) -> None:
    assert _run(data, "cli/missing-v0", "--method", "sfm") == 2
    _one_line_error(capsys, "not found")
    assert _run(data, "not an id", "--method", "sfm") == 2
    _one_line_error(capsys, "malformed")
    assert _run(data, IDS[0], "--method", "sfm", "--known-loads", str(tmp_path / "no.npz")) == 2
    _one_line_error(capsys, "does not exist")
    bad = tmp_path / "bad.npz"
    Zk, Fk = perturbed_holds(data.trials[0])
    Fk[2, 1] = np.nan
    save_known_loads(bad, Zk, Fk)
    assert _run(data, IDS[0], "--method", "sfm", "--known-loads", str(bad)) == 2
    _one_line_error(capsys, "NaN")
    wrong = save_known_loads(tmp_path / "wrong.npz", Zk[:, :5], Fk)
    assert _run(data, IDS[0], "--method", "sfm", "--known-loads", str(wrong)) == 2
    _one_line_error(capsys, "expected (k, 8)")
    # a NaN in the recorded gauges
    import sfm_envs.recording as recording  # the CLI imports its loader from here, lazily

    original = recording.calibration_trials

    def with_nan(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        trials = original(*args, **kwargs)
        trials[0].Z[10, 3] = np.nan
        return trials

    monkeypatch.setattr(recording, "calibration_trials", with_nan)
    assert _run(data, IDS[0], "--method", "ls") == 2
    _one_line_error(capsys, "NaN")


def test_dataset_without_gauges(tmp_path, capsys) -> None:
    path = tmp_path / "datasets"
    record("sfm_envs/Wander-v0", "cli/wander-v0", max_episode_steps=5, data_path=path,
           progress=False)
    capsys.readouterr()
    assert main(["cli/wander-v0", "--method", "sfm", "--data-path", str(path)]) == 2
    _one_line_error(capsys, "no 'gauges' observations")


def test_help_documents_known_loads_format(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "Z    (k, p)" in text and "F    (k, 3)" in text and "arm  (k, 3)" in text


def test_former_public_names_still_work(tmp_path) -> None:
    """Everything sfm_cli.calibrate exported before the library moved out still imports and
    behaves: the helpers are the library's, load_known_loads still raises CLIError."""
    import calibration.trials as trials
    import sfm_cli.calibrate as cli

    for name in cli.__all__:
        assert hasattr(cli, name), name
    assert cli.TrialGroup is trials.TrialGroup and cli.ARM_TOLERANCE == trials.ARM_TOLERANCE
    assert cli.MIN_TORQUE_EXCITATION == trials.MIN_TORQUE_EXCITATION
    with pytest.raises(cli.CLIError, match="does not exist"):
        cli.load_known_loads(tmp_path / "none.npz", 8)
    path = cli.save_known_loads(tmp_path / "k.npz", np.ones((3, 8)), np.eye(3))
    Z, F, arm = cli.load_known_loads(path, 8)
    assert Z.shape == (3, 8) and arm is None
