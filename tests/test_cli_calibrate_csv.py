"""``sfm-calibrate`` on logs of a real sensor: CSV and .npz files read by column name.

The public 3-D printed sensor's logs cannot be downloaded here (no network), so the logs are
written from the simulated sensor (``StrainGaugeSensor``, seeded) in the layout a user would
have: one sample per line, named gauge columns, the proof mass's arm and mass, optionally a
reference wrench, and a separate file of static known loads.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from calibration import Calibration
from sfm_cli.calibrate import main
from sfm_envs.sensors import StrainGaugeSensor

G = 9.81
GAUGES = [f"g{j}" for j in range(8)]
ARMS = ([0.0, 0.0, 0.1], [0.06, 0.0, 0.1], [0.0, 0.06, 0.1])


def sphere(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def write_csv(path: Path, columns: dict[str, np.ndarray]) -> Path:
    names = list(columns)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for row in zip(*(columns[c] for c in names), strict=True):
            w.writerow([f"{v:.10g}" if isinstance(v, float) else v for v in row])
    return path


def waved(sensor: StrainGaugeSensor, rng: np.random.Generator, n: int, arm, mass: float = 1.0
          ) -> tuple[np.ndarray, np.ndarray]:
    F = G * mass * sphere(rng, n)
    W = np.c_[F, np.cross(np.asarray(arm, float), F)]
    return sensor.measure(W, rng=rng), W


def log_columns(Z, W, arm=None, mass=None, trial=None) -> dict[str, np.ndarray]:
    cols: dict[str, np.ndarray] = {}
    if trial is not None:
        cols["trial"] = trial
    cols.update({g: Z[:, j] for j, g in enumerate(GAUGES)})
    cols.update({a: W[:, j] for j, a in enumerate(("fx", "fy", "fz", "tx", "ty", "tz"))})
    if arm is not None:
        cols.update({a: arm[:, j] for j, a in enumerate(("rx", "ry", "rz"))})
    if mass is not None:
        cols["mass"] = mass
    return cols


def known_holds(sensor: StrainGaugeSensor, rng: np.random.Generator, arm, k: int = 6,
                hold: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """``k`` static holds of 1 kg, each averaged over ``hold`` samples: ``Z (k, p)``, ``F``."""
    F = G * sphere(rng, k)
    W = np.c_[F, np.cross(np.asarray(arm, float), F)]
    Z = sensor.measure(np.repeat(W, hold, axis=0), rng=rng).reshape(k, hold, -1).mean(axis=1)
    return Z, F


def run(argv: list[str], capsys) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_three_dof_from_a_csv_log_and_csv_known_loads(tmp_path: Path, capsys) -> None:
    sensor = StrainGaugeSensor(seed=2)
    rng = np.random.default_rng(2)
    Z, W = waved(sensor, rng, 1500, [0, 0, 0])
    log = write_csv(tmp_path / "wave.csv", log_columns(Z, W))
    Zk, Fk = known_holds(sensor, rng, [0, 0, 0])
    known = write_csv(tmp_path / "known.csv", {**{g: Zk[:, j] for j, g in enumerate(GAUGES)},
                                               "fx": Fk[:, 0], "fy": Fk[:, 1], "fz": Fk[:, 2]})
    out_file = tmp_path / "cal.json"
    code, out, err = run([log, "--method", "sfm", "--gauge-columns", "g*", "--known-loads",
                          known, "--wrench-columns", "fx,fy,fz", "-o", out_file], capsys)
    assert code == 0, err
    assert f"log {log}: 1 trial(s), 1500 samples (gauge columns g0, g1" in out
    assert "the logs' reference wrench" in out
    cal = Calibration.load(out_file)
    assert cal.frame == "sensor" and cal.n_outputs == 3
    # errors recomputed from the file on fresh readings: noise-limited (2 counts, ~333 counts/N)
    Zt, Wt = waved(sensor, rng, 500, [0, 0, 0])
    rmse = np.sqrt(np.mean((cal.apply(Zt) - Wt[:, :3]) ** 2, axis=0))
    assert np.all(rmse < 0.05), rmse


def test_six_dof_from_one_csv_split_by_a_trial_column(tmp_path: Path, capsys) -> None:
    sensor = StrainGaugeSensor(seed=3)
    rng = np.random.default_rng(3)
    parts, known_Z, known_F, known_arm = [], [], [], []
    for k, arm in enumerate(ARMS):
        Z, W = waved(sensor, rng, 1500, arm)
        parts.append((Z, W, np.tile(arm, (len(Z), 1)), np.full(len(Z), f"arm{k}")))
        Zk, Fk = known_holds(sensor, rng, arm)
        known_Z.append(Zk)
        known_F.append(Fk)
        known_arm.append(np.tile(arm, (len(Zk), 1)))
    Z, W, A, T = (np.concatenate([p[i] for p in parts]) for i in range(4))
    log = write_csv(tmp_path / "session.csv",
                    log_columns(Z, W, arm=A, mass=np.ones(len(Z)), trial=T))
    known = tmp_path / "known.npz"
    np.savez(known, Z=np.vstack(known_Z), F=np.vstack(known_F), arm=np.vstack(known_arm))
    report = tmp_path / "report.json"
    code, out, err = run([log, "--method", "sfm", "--gauge-columns", ",".join(GAUGES),
                          "--trial-column", "trial", "--arm-columns", "rx,ry,rz",
                          "--mass-column", "mass", "--wrench-columns", "fx,fy,fz,tx,ty,tz",
                          "--known-loads", known, "--json-report", report], capsys)
    assert code == 0, err
    rep = json.loads(report.read_text())
    assert rep["dof"] == 6 and len(rep["groups"]) == 3
    assert rep["datasets"][0]["episodes"] == 3
    rmse = np.asarray(rep["ground_truth"]["rmse"])
    # 6-DOF from three arms 6 cm apart: forces and torques noise-limited
    assert np.all(rmse[:3] < 0.1) and np.all(rmse[3:] < 0.01), rmse


def test_least_squares_from_an_npz_log_degree_two_on_a_nonlinear_sensor(tmp_path: Path,
                                                                         capsys) -> None:
    sensor = StrainGaugeSensor(seed=4, nonlinearity=0.1, force_range=30.0, torque_range=3.0)
    rng = np.random.default_rng(4)
    W = np.c_[rng.uniform(-20, 20, (3000, 3)), rng.uniform(-2, 2, (3000, 3))]
    Z = sensor.measure(W, rng=rng)
    log = tmp_path / "log.npz"
    np.savez(log, gauges=Z, wrench=W)  # (n, 8) and (n, 6) arrays stand for their columns
    rmse = {}
    for degree in (1, 2):
        out_file = tmp_path / f"ls{degree}.json"
        code, out, err = run([log, "--method", "ls", "--gauge-columns", "gauges",
                              "--wrench-columns", "wrench", "--degree", degree, "-o", out_file],
                             capsys)
        assert code == 0, err
        assert "gauge columns gauges[0], gauges[1]" in out
        assert ("of the monomials of degree <= 2" in out) == (degree == 2)
        cal = Calibration.load(out_file)
        assert cal.degree == degree and cal.n_outputs == 6
        Wt = np.c_[rng.uniform(-20, 20, (500, 3)), rng.uniform(-2, 2, (500, 3))]
        rmse[degree] = float(np.sqrt(np.mean((cal.apply(sensor.measure(Wt, rng=rng))
                                              - Wt)[:, :3] ** 2)))
    assert rmse[2] < rmse[1] / 5, rmse


@pytest.fixture()
def small_log(tmp_path: Path) -> Path:
    sensor = StrainGaugeSensor(seed=5)
    Z, W = waved(sensor, np.random.default_rng(5), 300, [0, 0, 0])
    return write_csv(tmp_path / "small.csv", log_columns(Z, W))


@pytest.mark.parametrize("extra, expected", [
    ([], "log files need --gauge-columns"),
    (["--gauge-columns", "h*"], r"small.csv: no column 'h\*' \(--gauge-columns\); its columns "
                                r"are \['fx', 'fy', 'fz', 'g0'"),
    (["--gauge-columns", "g*", "--wrench-columns", "fx,fy"], "give 3 forces"),
    (["--gauge-columns", "g*", "--trial-column", "run"], "no column 'run' \\(--trial-column\\)"),
    (["--gauge-columns", "g*", "--data-path", "x"], "--data-path locates datasets"),
    (["--gauge-columns", "g*", "--stream"], "--stream reads recorded datasets"),
])
def test_log_errors_name_the_file_the_column_and_the_fix(small_log: Path, extra: list[str],
                                                         expected: str, capsys) -> None:
    code, _, err = run([small_log, "--method", "sfm", *extra], capsys)
    assert code == 2
    assert pytest.importorskip("re").search(expected, err), err


def test_ls_needs_the_reference_columns_and_bad_values_are_located(small_log: Path,
                                                                   tmp_path: Path,
                                                                   capsys) -> None:
    code, _, err = run([small_log, "--method", "ls", "--gauge-columns", "g*"], capsys)
    assert code == 2 and "--wrench-columns fx,fy,fz[,tx,ty,tz]" in err
    lines = small_log.read_text().splitlines()
    cells = lines[3].split(",")
    cells[4] = "n/a"
    (tmp_path / "bad.csv").write_text("\n".join([*lines[:3], ",".join(cells), *lines[4:]]))
    code, _, err = run([tmp_path / "bad.csv", "--method", "sfm", "--gauge-columns", "g*"],
                       capsys)
    assert code == 2 and "bad.csv: column 'g4' (--gauge-columns) holds 'n/a' on sample 3" in err
    (tmp_path / "short.csv").write_text("\n".join([*lines[:3], "1,2", *lines[4:]]))
    code, _, err = run([tmp_path / "short.csv", "--method", "sfm", "--gauge-columns", "g*"],
                       capsys)
    assert code == 2 and "short.csv: line 4 has 2 values but the header names 14" in err
    code, _, err = run([small_log, "sfm/some/dataset-v0", "--method", "sfm"], capsys)
    assert code == 2 and "not both" in err
    code, _, err = run([tmp_path / "missing.csv", "--method", "sfm", "--gauge-columns", "g*"],
                       capsys)
    assert code == 2 and "missing.csv: no such log file" in err
