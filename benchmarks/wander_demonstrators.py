"""Each demonstrator of ``benchmarks/wander_styles.py`` scored on its own (issue 18, item 2).

Item 2's targets compare every skill with the default-style teacher. A skill cannot be expected
to beat its own demonstrator, so this scores each operator style S (``WanderStyle.draw(S)``,
stochastic, seeded by the arena as ``wander_styles.py`` scores the teacher) in the same 20
arenas x 5 min, and prints, next to the skills saved by ``wander_styles.py``, how each skill
compares with the demonstrator it was extracted from: a miss the demonstrator shares is the
demonstrator's, not the extraction's.

Usage: ``nice python benchmarks/wander_demonstrators.py [--workers 2]`` (1.2 M environment
steps); ``--print`` the saved table again; ``--smoke``: one style, one short arena.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from functools import partial
from pathlib import Path
from typing import Any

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

NAME = "wander_demonstrators"
DEPENDS_ON = [*SKILL_DEPENDS_ON, "benchmarks/wander_skill.py",
              "benchmarks/wander_demonstrators.py"]


def _styled_teacher(style: int, env: Any) -> Any:
    from sfm_envs.operators import make_operator

    return make_operator(env, "wander", seed=env.unwrapped.fixed_arena_seed, style=style)


def style_job(job: dict[str, Any]) -> dict[str, Any]:
    """Score operator style ``job["style"]`` in ``job["arenas"]``."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    s = job["style"]
    out = score(partial(_styled_teacher, s), job["arenas"], job["steps"], False, f"style {s}",
                True)
    return {"style": s, **out}


def report(data: dict[str, Any], skills: dict[str, Any] | None) -> None:
    """The demonstrators' table and, with ``wander_styles``'s saved result, each skill beside
    its demonstrator."""
    by_style = {d["style"]: d for d in (skills or {}).get("demos", [])}
    print(f"{len(data['arenas'])} arenas x {data['minutes']:g} min; each style's own teacher "
          "(stochastic) and, from benchmarks/results/wander_styles.json, its skill")
    print(f"{'style':>5} {'demonstrator: cover':>19} {'coll/min':>8} {'stall%':>6} "
          f"{'stuck10%':>8} | {'skill: cover':>12} {'coll/min':>8} {'stall%':>6} {'stuck10%':>8}"
          f" | {'cover ratio':>11} {'coll ratio':>10}")
    for r in data["styles"]:
        t = r["summary"]
        line = (f"{r['style']:>5} {t['coverage']:>19.3f} {t['collisions_per_minute']:>8.2f} "
                f"{100 * t['stalled_fraction']:>6.2f} {100 * t['stuck_fraction_10s']:>8.2f}")
        k = by_style.get(r["style"])
        if k is not None:
            s = k["summary"]
            coll = (s["collisions_per_minute"] / t["collisions_per_minute"]
                    if t["collisions_per_minute"] > 0 else float("inf"))
            line += (f" | {s['coverage']:>12.3f} {s['collisions_per_minute']:>8.2f} "
                     f"{100 * s['stalled_fraction']:>6.2f} {100 * s['stuck_fraction_10s']:>8.2f}"
                     f" | {s['coverage'] / t['coverage']:>11.2f} {coll:>10.2f}")
        print(line)
    print(f"wall time {data['wall_s']:.0f} s ({data['workers']} worker(s), load average "
          f"{data['load_before']:.1f} -> {data['load_after']:.1f} on {os.cpu_count()} CPUs)")


def main() -> None:
    from sfm_envs.parallel import run_tasks

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--styles", default="0-9", help="style seeds, e.g. 0-9 or 3,5")
    p.add_argument("--arenas", type=int, default=20)
    p.add_argument("--minutes", type=float, default=5.0)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--print", action="store_true", help="print the saved result again")
    add_arguments(p)
    a = p.parse_args()
    folder = results_dir(a) or Path("benchmarks/results")
    try:
        skills = load_result("wander_styles", folder)["data"]
    except (FileNotFoundError, KeyError, ValueError):
        skills = None
    if a.print:
        report(load_result(NAME, folder)["data"], skills)
        return
    if a.smoke:
        a.styles, a.arenas, a.minutes = "0", 1, 0.1
    styles: list[int] = []
    for part in a.styles.split(","):
        lo, _, hi = part.partition("-")
        styles += list(range(int(lo), int(hi or lo) + 1))
    arenas = list(range(a.arenas))
    steps = int(round(a.minutes * 60 / 0.05))
    cap = Capture.start()
    load0, t0 = os.getloadavg()[0], time.perf_counter()
    rows = run_tasks(style_job, [{"style": s, "arenas": arenas, "steps": steps}
                                 for s in styles], workers=a.workers)
    data = {"arenas": arenas, "minutes": a.minutes, "styles": rows,
            "wall_s": time.perf_counter() - t0, "workers": a.workers, "load_before": load0,
            "load_after": os.getloadavg()[0], "env_steps": len(styles) * len(arenas) * steps}
    report(data, None if a.smoke else skills)
    data["stdout"] = cap.stop()
    save_result(NAME, data, DEPENDS_ON, a)


if __name__ == "__main__":
    main()
