"""``demos/wander_skills.py`` end to end at short settings (issue 18, item 5): record, extract
with the defaults, correct by taking over, re-extract from both, replay the three, plot. Its
first run exposed the trace-scale bug (a gate read in units of 1e130 whose covariances
overflowed once the corrections were added); here the corrected library must be usable."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from primordial import PrimitiveLibrary

ROOT = Path(__file__).resolve().parents[1]


def test_the_demo_records_corrects_and_replays(tmp_path) -> None:
    out = tmp_path / "wander"
    run = subprocess.run([sys.executable, "-m", "demos.wander_skills", "--minutes", "0.25",
                          "--correct-minutes", "0.5", "--out", str(out)], cwd=ROOT,
                         capture_output=True, text=True, timeout=600,
                         env={"MPLBACKEND": "Agg", "PATH": "/usr/bin:/bin",
                              "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"})
    assert run.returncode == 0, run.stderr[-2000:]
    assert "corrections: 0.5 min watched, the teacher drove" in run.stdout
    for name in ("teacher", "skill", "corrected skill"):
        assert any(line.startswith(f"{name} ") and "coverage" in line
                   for line in run.stdout.splitlines()), run.stdout
    assert (out / "trajectories.png").stat().st_size > 10_000
    for lib_file in ("skills.json", "corrected.json"):
        gate = PrimitiveLibrary.load(out / lib_file).gate_model
        assert gate is not None
        assert np.all(np.isfinite(gate.means)) and np.all(np.isfinite(gate.covs))
        assert np.abs(gate.means).max() < 1e6  # ordinary units, not 1e130
