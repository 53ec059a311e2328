"""Robust to the demonstrator (issue 18, item 2): the default Wander extraction from 10 styles.

Ten demonstrations, one per seeded operator style (``sfm-record ... --device scripted
--stochastic --operator-style S``, style seeds ``--styles`` 0..9; episode seed ``--demo-seed``
+ S, default 7000 + S: arenas far from every evaluation arena), each one episode of
``--demo-steps`` 6000 steps (5 simulated minutes). Each is extracted with the **default**
extraction (``sfm_toolkit.skills.extract(dataset)`` with no option: the Wander-v0 defaults of
``sfm_toolkit.wander_skills``; ``--extractor JSON`` overrides some of them, to try options) and
its library replayed in ``--arenas`` 20 unseen arenas (arena seed = reset seed = k, k = 0..19,
the arenas of ``benchmarks/wander_skill.py``; never the demonstrations' seeds nor the
validation arenas 100-111 unless ``--first-arena`` says so) x ``--minutes`` 5; the teacher in
its default style (seed k, with its noise, as ``benchmarks/wander_skill.py`` scores it) in the
same arenas. The metrics are ``benchmarks/wander_skill.score``'s (``sfm_envs.envs.wander
.metrics``, and the issue's 10-s stuck rule).

Targets per demonstration (against the teacher in the same arenas): coverage >= 0.8 x the
teacher's, stalled <= 2 %, stuck (10-s rule) <= the teacher's + 2 points, collisions/min <=
2 x the teacher's, all on at least 9 of the 10; stalled <= 5 % on every one.

Usage: ``nice python benchmarks/wander_styles.py [--workers 2 | --ray [ADDRESS]]`` (about 1.3 M
environment steps; the jobs run on `sfm_envs.parallel.run_tasks`);
``--print`` prints the saved table again; ``--smoke``: two short demonstrations, one short arena.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(_HERE.parent))

from benchmarks._results import (  # noqa: E402
    Capture,
    add_arguments,
    load_result,
    results_dir,
    save_result,
)
from benchmarks.wander_skill import DEPENDS_ON as SKILL_DEPENDS_ON  # noqa: E402
from benchmarks.wander_skill import score  # noqa: E402

DEPENDS_ON = [*SKILL_DEPENDS_ON, "benchmarks/wander_skill.py", "sfm_envs/recording"]
NAME = "wander_styles"
TARGETS = ("coverage", "stalled", "stuck_10s", "collisions")


def record_demo(style: int, seed: int, steps: int, data_path: Path) -> str:
    """One stochastic teacher episode in operator style ``style`` (reset seed ``seed``),
    recorded through ``sfm-record``; returns the dataset id."""
    from sfm_envs.recording.cli import record_main

    ds = f"sfm/wander-styles/style{style}-seed{seed}-v0"
    rc = record_main(["sfm_envs/Wander-v0", "--task", "wander", "--device", "scripted",
                      "--stochastic", "--operator-style", str(style), "--seed", str(seed),
                      "--episodes", "1", "--max-episode-steps", str(steps), "--dataset-id", ds,
                      "--data-path", str(data_path), "--overwrite", "--no-progress"])
    if rc != 0:
        raise RuntimeError(f"sfm-record of style {style} failed ({rc})")
    return ds


def escapes(ds: str, data_path: Path) -> dict[str, int]:
    """The demonstration's escapes (cruise -> back) and how many a bump or a stall started (a
    flag up within the 9 steps before: the longest reaction delay is 8)."""
    from sfm_envs.recording.loaders import skill_sequences

    n = by_contact = 0
    for sq in skill_sequences(ds, ("bump", "stalled"), data_path=str(data_path)):
        flags = sq.sensors.max(axis=1) > 0.5
        lab = np.asarray(sq.labels).astype(str)
        for t in np.flatnonzero((lab[1:] == "back") & (lab[:-1] != "back")) + 1:
            n += 1
            by_contact += bool(flags[max(0, t - 9):t + 1].any())
    return {"escapes": n, "by_contact": by_contact, "by_jam_rule": n - by_contact}


def demo_job(job: dict[str, Any]) -> dict[str, Any]:
    """Record, extract with the defaults (+ ``extractor`` overrides) and score one style."""
    from primordial import PrimitiveLibrary
    from sfm_envs.operators import WanderStyle
    from sfm_toolkit.skills import extract

    s, data_path = job["style"], Path(job["data_path"])
    t0 = time.perf_counter()
    ds = record_demo(s, job["seed"], job["demo_steps"], data_path)
    rec_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = extract([ds], data_path=str(data_path), **job["extractor"])
    fit_s = time.perf_counter() - t0
    path = data_path / f"style{s}_skills.json"
    res.library.save(path)
    lib = PrimitiveLibrary.load(path)
    out = score(lambda env: lib.policy(env), job["arenas"], job["steps"], True, f"style {s}",
                True)
    return {"style": s, "style_fields": WanderStyle.draw(s).as_dict(), "demo_seed": job["seed"],
            "dataset": ds, **escapes(ds, data_path), "record_wall_s": rec_s, "fit_wall_s": fit_s,
            "primitives": list(lib.metadata.get("primitive_labels") or []),
            "extraction_summary": res.summary(), **out}


def teacher_job(job: dict[str, Any]) -> dict[str, Any]:
    from sfm_envs.operators import make_operator

    return score(lambda env: make_operator(env, "wander", seed=env.unwrapped.fixed_arena_seed),
                 job["arenas"], job["steps"], False, "teacher", True)


def _run(job: dict[str, Any]) -> dict[str, Any]:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    return teacher_job(job) if job["kind"] == "teacher" else demo_job(job)


def targets(s: dict[str, Any], t: dict[str, Any]) -> dict[str, bool]:
    """The item's four per-demonstration targets against the teacher's summary ``t``."""
    return {"coverage": s["coverage"] >= 0.8 * t["coverage"],
            "stalled": s["stalled_fraction"] <= 0.02,
            "stuck_10s": s["stuck_fraction_10s"] <= t["stuck_fraction_10s"] + 0.02,
            "collisions": s["collisions_per_minute"] <= 2.0 * t["collisions_per_minute"]}


def _engine(data: dict[str, Any]) -> str:
    return f"Ray ({data['ray']})" if data.get("ray") else f"{data['workers']} worker(s)"


def _fmt(v: float | None) -> str:
    return "nan" if v is None else f"{v:.1f}"


def report(data: dict[str, Any]) -> None:
    """The per-demonstration table and the X-of-N count per target (and first, that of an
    earlier run kept with ``--earlier``)."""
    if data.get("earlier"):
        e = data["earlier"]
        print(f"== earlier run (commit {e['provenance'].get('commit', '?')[:7]}, "
              f"{e['provenance'].get('date')}) ==")
        report(e["data"])
        print("\n== this run ==")
    t = data["teacher"]["summary"]
    print(f"\n{len(data['arenas'])} arenas ({data['arenas'][0]}..{data['arenas'][-1]}) x "
          f"{data['minutes']:g} min; extraction: {data['extraction']}")
    print(f"teacher (default style): coverage {t['coverage']:.3f}, collisions/min "
          f"{t['collisions_per_minute']:.2f}, stalled {100 * t['stalled_fraction']:.2f} %, "
          f"stuck (10 s) {100 * t['stuck_fraction_10s']:.2f} %, escape median "
          f"{_fmt(t['escape_median'])} s")
    print(f"{'style':>5} {'cruise':>6} {'delay':>5} {'turn':>5} {'jam s':>5} {'esc':>3} "
          f"{'jam':>3} {'cover':>6} {'coll/min':>8} {'stalled%':>8} {'stuck10%':>8} "
          f"{'esc med':>7}  targets (cov stall stuck coll)")
    counts = dict.fromkeys(TARGETS, 0)
    every_stall5 = True
    for d in data["demos"]:
        s, f = d["summary"], d["style_fields"]
        ok = targets(s, t)
        for k in TARGETS:
            counts[k] += ok[k]
        every_stall5 &= s["stalled_fraction"] <= 0.05
        marks = " ".join(f"{'met' if ok[k] else 'NOT':>4}" for k in TARGETS)
        print(f"{d['style']:>5} {f['cruise']:>6.2f} {f['delay_steps']:>5d} "
              f"{f['turn_preference']:>5} {f['jam_time']:>5.1f} {d['escapes']:>3d} "
              f"{d['by_jam_rule']:>3d} {s['coverage']:>6.3f} {s['collisions_per_minute']:>8.2f} "
              f"{100 * s['stalled_fraction']:>8.2f} {100 * s['stuck_fraction_10s']:>8.2f} "
              f"{_fmt(s['escape_median']):>7}  {marks}")
    n = len(data["demos"])
    print("(esc: escapes in the demonstration, jam: of them started by the jam rule, no flag)")
    lim = {"coverage": f">= {0.8 * t['coverage']:.3f}", "stalled": "<= 2 %",
           "stuck_10s": f"<= {100 * (t['stuck_fraction_10s'] + 0.02):.2f} %",
           "collisions": f"<= {2 * t['collisions_per_minute']:.2f}/min"}
    for k in TARGETS:
        need = n - 1 if n >= 10 else n
        print(f"  {k:<11} {lim[k]:<14} met on {counts[k]} of {n} "
              f"({'target met' if counts[k] >= need else 'target NOT met'}: at least {need})")
    print(f"  stalled <= 5 % on every one: {'met' if every_stall5 else 'NOT met'}")
    all4 = sum(all(targets(d["summary"], t).values()) for d in data["demos"])
    print(f"  all four on {all4} of {n}; wall time {data['wall_s']:.0f} s "
          f"({_engine(data)}, load average {data['load_before']:.1f} -> "
          f"{data['load_after']:.1f} on {os.cpu_count()} CPUs), {data['env_steps']} env steps")


def main() -> None:
    from sfm_envs.parallel import add_engine_arguments, run_tasks

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--styles", default="0-9", help="style seeds, e.g. 0-9 or 3,5")
    p.add_argument("--demo-seed", type=int, default=7000,
                   help="episode (arena) seed of style S's demonstration: this + S")
    p.add_argument("--demo-steps", type=int, default=6000)
    p.add_argument("--arenas", type=int, default=20)
    p.add_argument("--first-arena", type=int, default=0)
    p.add_argument("--minutes", type=float, default=5.0)
    p.add_argument("--extractor", default="{}",
                   help="JSON of extract() options over the defaults (empty: the defaults)")
    p.add_argument("--data-path", type=Path, default=None,
                   help="where the demonstrations go (default: a temporary folder)")
    add_engine_arguments(p, "demonstrations' jobs (record, extract, score)")
    p.add_argument("--name", default=NAME, help="result name (another for trial runs)")
    p.add_argument("--print", action="store_true", help="print the saved result again")
    p.add_argument("--earlier", type=Path, default=None,
                   help="a result JSON of an earlier run (e.g. the previous defaults) to keep "
                        "in this one, data and provenance, and print first")
    add_arguments(p)
    a = p.parse_args()
    if a.print:
        report(load_result(a.name, results_dir(a) or Path("benchmarks/results"))["data"])
        return
    if a.smoke:
        a.styles, a.demo_steps, a.arenas, a.minutes = "0,1", 400, 1, 0.1
    styles: list[int] = []
    for part in a.styles.split(","):
        lo, _, hi = part.partition("-")
        styles += list(range(int(lo), int(hi or lo) + 1))
    arenas = list(range(a.first_arena, a.first_arena + a.arenas))
    seeds = [a.demo_seed + s for s in styles]
    if set(seeds) & set(arenas) or set(seeds) & set(range(100, 112)):
        p.error(f"demonstration seeds {seeds} overlap the evaluation or validation arenas")
    steps = int(round(a.minutes * 60 / 0.05))
    data_path = a.data_path or Path(tempfile.mkdtemp(prefix="wander_styles"))
    extractor = json.loads(a.extractor)
    cap = Capture.start()
    base = {"arenas": arenas, "steps": steps, "data_path": str(data_path),
            "demo_steps": a.demo_steps, "extractor": extractor}
    jobs = [{**base, "kind": "teacher"}] + [{**base, "kind": "demo", "style": s, "seed": d}
                                             for s, d in zip(styles, seeds, strict=True)]
    load0 = os.getloadavg()[0]
    print(f"# {len(styles)} demonstrations x {a.demo_steps} steps, {len(arenas)} arenas x "
          f"{a.minutes:g} min, {_engine(vars(a))}; load average {load0:.1f}", flush=True)
    t0 = time.perf_counter()
    out = run_tasks(_run, jobs, workers=a.workers, ray=a.ray)
    wall = time.perf_counter() - t0
    from sfm_toolkit.wander_skills import WANDER_DEFAULTS

    data = {"arenas": arenas, "minutes": a.minutes, "demo_steps": a.demo_steps,
            "extraction": (WANDER_DEFAULTS.describe()
                           + (f", overridden by {extractor}" if extractor else "")),
            "extractor_overrides": extractor, "teacher": out[0], "demos": out[1:],
            "wall_s": wall, "workers": a.workers, "ray": a.ray, "load_before": load0,
            "load_after": os.getloadavg()[0],
            "env_steps": len(jobs) * len(arenas) * steps + len(styles) * a.demo_steps}
    if a.earlier is not None:
        old = json.loads(a.earlier.read_text())
        old["data"].pop("stdout", None)
        old["data"].pop("earlier", None)
        data["earlier"] = {"data": old["data"], "provenance": old["provenance"]}
    report(data)
    data["stdout"] = cap.stop()
    save_result(a.name, data, DEPENDS_ON, a)


if __name__ == "__main__":
    main()
