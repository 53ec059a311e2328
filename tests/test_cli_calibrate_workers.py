"""``sfm-calibrate --workers N``: shape from motion's moment statistics sharded per dataset.

Three real PumaWrist-v0 recordings (600 steps = 12 s each, reset seeds 0, 1, 2, the proof mass at
the default arm (0, 0, 0.1) m; the scripted operator's fast sweep of ``tests/test_cli_calibrate``)
and two more for the refusals: one at another arm, one with another proof mass. Known loads are
5-sample averages of the first recording near ±x, ±y, ±z with their recorded true forces.

What is checked: ``--workers 2`` gives the calibration of the same sharded path on one worker
(``calibrate_sharded(..., workers=1)``, in this process); the sharded solution equals the batch
linear fit (``ShapeFromMotionCalibrator(refine="none").fit``) of all the samples to the bound
``tests/test_cli_stream.py`` asserts for the streamed solution (``CᵀC`` relative 1e-8, bias 1e-6
counts); against the ordinary ``--method sfm`` (``--workers 1``: the maximum-likelihood
refinement) it agrees to the statistical difference of the two estimators, which is measured and
bounded here; the report's errors, formed from each shard's sums, equal
``ground_truth_errors`` on all the samples; ``--workers 1`` is today's path; and the refusals.
The Ray engine is tested in ``tests/test_parallel_ray.py``.
"""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
from calibration_recording import axis_holds, fast_sweep

from calibration import Calibration, ShapeFromMotionCalibrator
from calibration.known_loads import save_known_loads
from calibration.trial_fits import ground_truth_errors
from sfm_cli.calibrate import calibrate_sharded, main
from sfm_envs.recording import calibration_trials, record
from sfm_toolkit.calibrate import dataset_statistics, load_groups

IDS = tuple(f"cli/shard{k}-v0" for k in range(3))
SIDE = "cli/shard-side-v0"
LIGHT = "cli/shard-light-v0"
STEPS = 600


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> SimpleNamespace:
    root = tmp_path_factory.mktemp("cli_calibrate_workers")
    path = root / "datasets"
    for k, dataset_id in enumerate(IDS):
        record("sfm_envs/PumaWrist-v0", dataset_id, task="calibrate", device=fast_sweep,
               data_path=path, max_episode_steps=STEPS, seed=k, progress=False)
    record("sfm_envs/PumaWrist-v0", SIDE, task="calibrate", device=fast_sweep, data_path=path,
           env_kwargs={"payload_offset": [0.06, 0.0, 0.1]}, max_episode_steps=300,
           progress=False)
    record("sfm_envs/PumaWrist-v0", LIGHT, task="calibrate", device=fast_sweep, data_path=path,
           env_kwargs={"payload_mass": 0.5}, max_episode_steps=300, progress=False)
    Zk, Fk = axis_holds(calibration_trials(IDS[0], data_path=path)[0])
    known = save_known_loads(root / "known.npz", Zk, Fk)
    groups, sensor, _ = load_groups(IDS, data_path=path)
    return SimpleNamespace(root=root, path=str(path), known=str(known), Zk=Zk, Fk=Fk,
                           groups=groups, sensor=sensor)


def _cli(data: SimpleNamespace, *args: str) -> int:
    return main([*IDS, "--method", "sfm", *args, "--data-path", data.path])


def test_workers_2_equals_one_worker_of_the_sharded_path(data, tmp_path, capsys) -> None:
    out, rep = tmp_path / "w2.json", tmp_path / "r2.json"
    assert _cli(data, "--known-loads", data.known, "--workers", "2", "-o", str(out),
                "--json-report", str(rep)) == 0
    text = capsys.readouterr().out
    assert "trials by moment arm (1)" in text and "sharded per dataset (3 shard(s))" in text
    assert "vs ground truth" in text and f"wrote {out}" in text
    cal2 = Calibration.load(out)
    one = calibrate_sharded(IDS, known_loads=data.known, data_path=data.path, workers=1)
    C1, C2 = one.calibration.matrix_, cal2.matrix_
    # the same shards (same code, same order of the merge): equal to round-off of the sums,
    # which is far below 1e-12 of the matrix at this conditioning (gap ~400, constraint
    # condition ~10); measured bit-identical
    rel = float(np.max(np.abs(C2 - C1)) / np.max(np.abs(C1)))
    same = np.array_equal(C1, C2) and np.array_equal(one.calibration.bias_, cal2.bias_)
    print(f"\n--workers 2 vs 1 worker: max |ΔC| / max |C| = {rel:.3g}, bit-identical {same}")
    assert rel <= 1e-12
    assert np.allclose(cal2.bias_, one.calibration.bias_, rtol=0, atol=1e-9)
    assert cal2.frame == "sensor" and cal2.metadata["tool"] == "sfm-calibrate"
    report = json.loads(rep.read_text())
    assert report["ground_truth"]["rmse"] == pytest.approx(one.errors["rmse"], rel=1e-10)
    assert report["dof"] == 3 and report["diagnostics"]["trials"][0]["refinement"] == "none"
    # the statistics the workers merged are dataset_statistics's, for any number of workers
    stats = dataset_statistics(IDS, data_path=data.path, workers=2)
    assert np.allclose(stats.P, one.estimator.stats_.P, rtol=1e-13, atol=0)
    assert stats.samples_seen == sum(g.n for g in data.groups)


def test_sharded_equals_the_batch_linear_fit(data) -> None:
    """The bound tests/test_cli_stream.py asserts between the streamed and the batch linear
    solution (docs/insitu.md: equal to round-off, measured 5e-15 in CᵀC)."""
    Z = data.groups[0].Z  # every unsaturated sample of the three datasets, in order
    res = calibrate_sharded(IDS, data_path=data.path, workers=2)
    batch = ShapeFromMotionCalibrator(refine="none").fit(Z)
    C, Cb = res.calibration.matrix_, batch.calibration_.matrix_
    rel = float(np.max(np.abs(C.T @ C - Cb.T @ Cb)) / np.max(np.abs(Cb.T @ Cb)))
    dz0 = float(np.max(np.abs(res.calibration.bias_ - batch.calibration_.bias_)))
    print(f"\nsharded vs batch linear fit: max |Δ CᵀC| / max |CᵀC| = {rel:.3g}, "
          f"bias {dz0:.3g} counts")
    assert np.allclose(C.T @ C, Cb.T @ Cb, rtol=1e-8)
    assert np.allclose(res.calibration.bias_, batch.calibration_.bias_, atol=1e-6)
    assert res.calibration.frame == "arbitrary"
    # oriented by the same known loads, the matrices themselves agree
    res_k = calibrate_sharded(IDS, known_loads=data.known, data_path=data.path, workers=2)
    batch_k = ShapeFromMotionCalibrator(refine="none").fit(Z, known_loads=(data.Zk, data.Fk))
    assert np.allclose(res_k.calibration.matrix_, batch_k.calibration_.matrix_, rtol=1e-8,
                       atol=1e-8 * np.max(np.abs(batch_k.calibration_.matrix_)))
    # the errors formed from the shards' sums are ground_truth_errors on all the samples
    for r in (res, res_k):
        ref = ground_truth_errors(r.calibration, data.groups, data.sensor.force_range,
                                  data.sensor.torque_range)
        assert ref.keys() == r.errors.keys()
        for key, value in ref.items():
            if key in ("samples", "axes"):
                assert r.errors[key] == value
            else:
                assert r.errors[key] == pytest.approx(value, rel=1e-9), key


def test_sharded_against_the_ordinary_refined_fit(data, tmp_path) -> None:
    """``--workers 1`` refines by maximum likelihood, the merged statistics give the linear
    (noise-corrected) solution: two consistent estimators, equal only to their statistical
    difference on 1803 samples; measured and bounded."""
    o1, o2 = tmp_path / "w1.json", tmp_path / "w2.json"
    r1, r2 = tmp_path / "r1.json", tmp_path / "r2.json"
    assert _cli(data, "--known-loads", data.known, "-o", str(o1), "--json-report", str(r1)) == 0
    assert _cli(data, "--known-loads", data.known, "--workers", "2", "-o", str(o2),
                "--json-report", str(r2)) == 0
    rep1, rep2 = json.loads(r1.read_text()), json.loads(r2.read_text())
    assert rep1.keys() == rep2.keys()  # the same report
    cal1, cal2 = Calibration.load(o1), Calibration.load(o2)
    Z = data.groups[0].Z
    W = np.vstack([g.wrench for g in data.groups])[:, :3]
    e1 = np.sqrt(np.mean((cal1.apply(Z) - W) ** 2))
    e2 = np.sqrt(np.mean((cal2.apply(Z) - W) ** 2))
    gap = np.sqrt(np.mean((cal1.apply(Z) - cal2.apply(Z)) ** 2))
    rel = float(np.linalg.norm(cal2.matrix_ - cal1.matrix_) / np.linalg.norm(cal1.matrix_))
    print(f"\nforce RMSE vs truth: ordinary (ML) {e1:.4g} N, sharded (linear) {e2:.4g} N; "
          f"between them {gap:.3g} N rms, ‖ΔC‖/‖C‖ = {rel:.3g}")
    # measured 0.01427 N (ML) and 0.0143 N (linear), 0.000503 N rms between them, relative
    # matrix difference 7.2e-05: bounded with a margin of about 10
    assert e2 <= 1.1 * e1
    assert gap <= 0.005  # N, against 10.8 N of load
    assert rel <= 1e-3


def test_workers_1_is_todays_path(data, tmp_path, capsys) -> None:
    o0, o1 = tmp_path / "w0.json", tmp_path / "w1.json"
    r0, r1 = tmp_path / "r0.json", tmp_path / "r1.json"
    assert _cli(data, "-o", str(o0), "--json-report", str(r0)) == 0
    assert _cli(data, "--workers", "1", "-o", str(o1), "--json-report", str(r1)) == 0
    capsys.readouterr()
    c0, c1 = Calibration.load(o0), Calibration.load(o1)
    assert np.array_equal(c0.matrix_, c1.matrix_) and np.array_equal(c0.bias_, c1.bias_)
    rep0, rep1 = json.loads(r0.read_text()), json.loads(r1.read_text())
    rep0.pop("output"), rep1.pop("output")
    assert rep0 == rep1 and rep1["diagnostics"]["trials"][0]["refinement"] == "orthogonal"


@pytest.mark.parametrize("args, needle", [
    (["--method", "ls", "--workers", "2"], "use --method sfm"),
    (["--method", "sfm", "--dof", "6", "--workers", "2"], "use --dof 3"),
    (["--method", "sfm", "--degree", "2", "--workers", "2"], "use --degree 1"),
    (["--method", "sfm", "--stream", "--workers", "2"], "drop --stream"),
    (["--method", "sfm", "--workers", "0"], "use 1 (serial) or more worker processes"),
])
def test_refusals_exit_2(data, capsys, args, needle) -> None:
    code = main([IDS[0], *args, "--data-path", data.path])
    err = capsys.readouterr().err
    assert code == 2 and needle in err and err.count("\n") == 1, err


def test_refused_logs_arms_and_masses(data, tmp_path, capsys) -> None:
    log = tmp_path / "log.csv"
    log.write_text("g0,g1\n1,2\n")
    cases = [
        ([str(log), "--gauge-columns", "g*"], "for log files drop --workers/--ray"),
        ([IDS[0], SIDE, "--data-path", data.path], "a 3-DOF fit needs one arm"),
        ([IDS[0], LIGHT, "--data-path", data.path], "solve one constant load"),
        ([IDS[0], "cli/missing-v0", "--data-path", data.path], "not found"),
    ]
    for args, needle in cases:
        code = main([*args, "--method", "sfm", "--workers", "2"])
        err = capsys.readouterr().err
        assert code == 2 and needle in err and err.count("\n") == 1, err
