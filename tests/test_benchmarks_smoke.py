"""Every benchmark runs (issue 21): each in a subprocess with ``--smoke`` (tiny sizes) and a
temporary results folder, so a benchmark that stops running fails the suite the day it breaks,
and no smoke run overwrites ``benchmarks/results/``. Each must save a result with provenance."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# module, extra arguments, what it needs (skip without it)
BENCHMARKS = [
    ("calibration_accuracy", [], None),
    ("collaborative", [], None),
    ("env_throughput", [], None),
    ("finger_press", [], None),
    ("finger_collaborative", [], None),
    ("finger_skill", [], None),
    ("insitu", ["--out", "{tmp}/insitu"], None),
    ("nonlinear_sensor", [], None),
    ("primordial", [], None),  # --smoke skips the EM anchor: test_bench_extra_imports
    ("primordial_puma", ["--out", "{tmp}/puma"], None),
    ("wander_baselines", ["--quiet"], None),
    ("wander_ppo", [], "stable_baselines3"),
    ("wander_ppo", ["--throughput", "20"], "stable_baselines3"),
    ("wander_skill", ["--quiet"], None),
    ("wander_styles", ["--workers", "2"], None),  # the run_tasks path, as the full run
    ("wander_demonstrators", [], None),
    ("wander_corrections", ["--workers", "2"], None),
    ("wander_collisions", ["--workers", "2"], None),
    ("scale_out", [], None),  # --smoke: local processes only (the Ray engine: test_parallel_ray)
    ("gui_frame_rate", [], "Xvfb"),
]


def _missing(need: str | None) -> bool:
    if need is None:
        return False
    if need == "Xvfb":
        return shutil.which("Xvfb") is None
    return importlib.util.find_spec(need) is None


@pytest.mark.parametrize(("name", "extra", "need"), BENCHMARKS,
                         ids=[f"{b[0]}{'-' + b[1][0].strip('-') if b[1] else ''}"
                              for b in BENCHMARKS])
def test_benchmark_smoke(name: str, extra: list[str], need: str | None, tmp_path: Path) -> None:
    if _missing(need):
        pytest.skip(f"benchmarks/{name}.py needs {need}")
    res = tmp_path / "results"
    cmd = [sys.executable, "-m", f"benchmarks.{name}", "--smoke", "--results-dir", str(res),
           *[a.format(tmp=tmp_path) for a in extra]]
    env = {**os.environ, "MPLBACKEND": "Agg", "MINARI_DATASETS_PATH": str(tmp_path / "minari")}
    env.pop("SFM_RESULTS_DIR", None)
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"{' '.join(cmd)} failed:\n{proc.stdout[-2000:]}\n" \
                                 f"{proc.stderr[-4000:]}"
    saved = sorted(res.glob("*.json"))
    assert saved, f"{name} --smoke saved no result in {res}:\n{proc.stdout[-2000:]}"
    for path in saved:
        doc = json.loads(path.read_text())
        prov = doc["provenance"]
        assert prov["smoke"] is True
        assert prov["commit"] and prov["machine"]["cpu_model"] is not None
        assert any(f.startswith("benchmarks/") for f in prov["depends_on"]), prov["depends_on"]


def test_smoke_without_a_folder_saves_nothing(tmp_path: Path) -> None:
    """A smoke run told no folder must not touch ``benchmarks/results``."""
    before = {p: p.stat().st_mtime for p in (ROOT / "benchmarks/results").glob("*.json")}
    env = {k: v for k, v in os.environ.items() if k != "SFM_RESULTS_DIR"}
    proc = subprocess.run([sys.executable, "-m", "benchmarks.calibration_accuracy", "--smoke",
                           "--parts", "4"], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "not saved" in proc.stdout
    after = {p: p.stat().st_mtime for p in (ROOT / "benchmarks/results").glob("*.json")}
    assert after == before


def test_bench_extra_imports() -> None:
    """The EM anchor's path (``benchmarks/skill_baselines.fit_em``: dynamax, jax) imports, which
    the smoke runs skip (its JAX compilation takes minutes); the full runs fit it."""
    if _missing("dynamax"):
        pytest.skip("the bench extra (dynamax) is not installed")
    code = ("import benchmarks.skill_baselines as b, inspect; "
            "from dynamax.hidden_markov_model import LinearRegressionHMM; "
            "import jax.numpy, jax.random; "
            "assert 'LinearRegressionHMM' in inspect.getsource(b.fit_em)")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
