"""Where Wander controllers collide and how they escape: collisions by acting primitive, contact
side and speed; each escape's phases.

Item 3 of issue 18 asks corrected skills to collide at most 1.1 x as often as the teacher, and
that is the target they miss most (``docs/recording.md``). A count alone cannot say why, so this
scores each controller (the default-style teacher, stochastic as in the other benchmarks, and
each library file given) in arenas ``FIRST .. FIRST + N - 1`` x ``M`` min and takes apart:

* every collision (a rising edge of the bumper, as ``collisions_per_minute`` counts them): the
  primitive acting (the teacher's mode), where the contact is (the nearest ray just after it:
  ``front`` within +-45 degrees of ahead, ``back`` within +-45 degrees of behind, else ``side``),
  the mean forward speed ``v = (l + r) / 2`` and turn rate ``w = (r - l) / 2`` of the 10 actions
  before, and the nearest range ahead (front +-45 degrees) 10 steps before, m;
* the close approaches: entries into ``front < 0.15 m`` (left again once beyond 0.25 m) per
  minute, and the share of them that end in a collision;
* every escaped jam (``sfm_envs.envs.wander.metrics.jam_spans``: the stuck and escape times
  of the benchmarks) taken apart by what acted: escaped by cruising alone (no back-up, no
  turn) or not; for the others the time from the onset to the first back-up, the back-up and
  turn times, and the drive away (from the last back-up or turn step to the escape) with its
  mean forward speed ``v`` (action units).

Item 3's escape-time target is missed by skills that escape slower than the teacher; this says
whether the time goes to noticing the jam, to backing and turning, or to driving away.
Controllers: ``teacher`` (the default style), ``teacher:S`` (operator style S, the demonstrator
of item 2's style S), library files.

Usage: ``nice python benchmarks/wander_collisions.py --libraries A.json B.json [--workers 2]``
(default arenas 100-105, the validation arenas, so that a diagnosis never looks at the
evaluation arenas); ``--print`` the saved table again; ``--smoke``: the teacher, one short arena.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(_HERE.parent))

import numpy as np  # noqa: E402

from benchmarks._results import (  # noqa: E402
    Capture,
    add_arguments,
    load_result,
    results_dir,
    save_result,
)

NAME = "wander_collisions"
DEPENDS_ON = ["primordial", "sfm_envs/envs/wander", "sfm_envs/operators", "sfm_envs/sim.py",
              "benchmarks/wander_collisions.py"]
TEACHER = "teacher"
BEFORE = 10  # steps (0.5 s) looked back from a collision
CLOSE, CLEAR = 0.15, 0.25  # m: a close approach starts below CLOSE and ends beyond CLEAR
ZONES = ("front", "side", "back")


def _zones(n_rays: int) -> np.ndarray:
    """``(n_rays,)`` str: ``front`` / ``side`` / ``back`` of each ray."""
    from sfm_envs.envs.wander.rays import ray_bearings, sector

    z = np.full(n_rays, "side", dtype=object)
    z[np.abs(ray_bearings(n_rays)) >= 3 * np.pi / 4 - 1e-9] = "back"
    z[sector(n_rays, np.pi / 4)] = "front"
    return z


def _controller(spec: str, env: Any) -> tuple[Any, Any]:
    """The controller and a callable naming what it acted with at the last step."""
    if _is_teacher(spec):
        from sfm_envs.operators import make_operator

        style = int(spec.split(":")[1]) if ":" in spec else None
        t = make_operator(env, "wander", seed=env.unwrapped.fixed_arena_seed, style=style)
        return t, lambda: t.mode
    from primordial import PrimitiveLibrary

    lib = PrimitiveLibrary.load(spec)
    pol = lib.policy(env)
    names = [str(p.name) for p in lib.primitives]
    return pol, lambda: names[int(pol.last_primitive[0])]


def _is_teacher(spec: str) -> bool:
    return spec == TEACHER or spec.startswith(TEACHER + ":")


def escape_phases(xy: np.ndarray, stalled: np.ndarray, acting: list[str], v: np.ndarray,
                  dt: float) -> list[dict[str, Any]]:
    """Each escaped jam's phases (module docstring) from one episode's ``xy (n, 2)``,
    ``stalled (n,)``, the label acting at each step and its forward speed ``v (n,)``."""
    from sfm_envs.envs.wander.metrics import jam_spans

    labels = np.array([a.split("/")[0] for a in acting])
    out = []
    for on, end in jam_spans(xy, stalled, dt):
        if end >= len(xy):
            continue  # not escaped
        lab = labels[on:end]
        esc = np.flatnonzero((lab == "back") | (lab == "turn"))
        back = np.flatnonzero(lab == "back")
        row: dict[str, Any] = {"t": int(on), "T": float(end - on) * dt,
                               "cruise_only": not len(esc)}
        if len(esc):
            d0 = on + int(esc[-1]) + 1
            row.update(to_back=float(back[0]) * dt if len(back) else None,
                       back=len(back) * dt, turn=int(np.sum(lab == "turn")) * dt,
                       drive=float(end - d0) * dt,
                       v_drive=float(v[d0:end].mean()) if end > d0 else None)
        out.append(row)
    return out


def arena_job(job: dict[str, Any]) -> dict[str, Any]:
    """One controller in one arena: its collisions and close approaches (module docstring)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import gymnasium as gym

    import sfm_envs  # noqa: F401
    from sfm_envs.envs.wander.metrics import EpisodeRecorder

    arena, steps = int(job["arena"]), int(job["steps"])
    env = gym.make("sfm_envs/Wander-v0", arena_seed=arena, max_episode_steps=steps)
    base = env.unwrapped
    zones = _zones(base.n_rays)
    front = zones == "front"
    ctrl, acting = _controller(job["controller"], env)
    det = not _is_teacher(job["controller"])
    obs, _ = env.reset(seed=arena)
    f = float(np.min(obs["ranges"][front])) * base.max_range  # nearest range ahead, m
    state, start, bumped = None, np.ones(1, dtype=bool), False
    acts, fronts, events, who_all = [], [], [], []
    rec = EpisodeRecorder(base.dt)
    close_at, close_hit, approaches = None, False, []
    for t in range(steps):
        a, state = ctrl.predict(obs, state=state, episode_start=start, deterministic=det)
        start = np.zeros(1, dtype=bool)
        a = np.asarray(a, dtype=float).reshape(2)
        acts.append(a)
        fronts.append(f)
        who = acting()
        who_all.append(who)
        obs, _, terminated, truncated, info = env.step(a)
        rec.record(info)
        d = np.asarray(obs["ranges"], dtype=float) * base.max_range
        f = float(d[front].min())
        if close_at is None and f < CLOSE:
            close_at, close_hit = t, False
        bump = bool(info["bump"])
        if bump and not bumped:
            past = np.array(acts[-BEFORE:])
            events.append({"t": t, "acting": who, "zone": str(zones[int(np.argmin(d))]),
                           "v": float(past.mean(0).sum() / 2),
                           "w": float((past[:, 1] - past[:, 0]).mean() / 2),
                           "front_before": fronts[max(0, len(fronts) - BEFORE)]})
            close_hit = close_hit or close_at is not None
        bumped = bump
        if close_at is not None and f > CLEAR:
            approaches.append({"t": close_at, "steps": t - close_at, "collided": close_hit})
            close_at = None
        if terminated or truncated:
            break
    env.close()
    v = np.array(acts).sum(axis=1) / 2
    return {"controller": job["controller"], "arena": arena, "steps": t + 1,
            "minutes": (t + 1) * base.dt / 60.0, "collisions": events, "approaches": approaches,
            "escapes": escape_phases(np.array(rec.xy), np.array(rec.stalled), who_all, v,
                                     base.dt)}


def _summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    minutes = sum(r["minutes"] for r in runs)
    ev = [e for r in runs for e in r["collisions"]]
    ap = [a for r in runs for a in r["approaches"]]
    zone = Counter(e["zone"] for e in ev)
    out: dict[str, Any] = {
        "minutes": minutes, "collisions": len(ev),
        "collisions_per_minute": len(ev) / minutes if minutes else 0.0,
        "per_minute_by_zone": {z: zone[z] / minutes for z in ZONES},
        "by_acting": dict(Counter(f"{e['acting'].split('/')[0]}:{e['zone']}" for e in ev)),
        "per_arena": {str(r["arena"]): len(r["collisions"]) for r in runs},
        "approaches_per_minute": len(ap) / minutes if minutes else 0.0,
        "approach_collided_share": float(np.mean([a["collided"] for a in ap])) if ap else 0.0,
    }
    out["escapes"] = escape_summary([e for r in runs for e in r["escapes"]])
    for z in ("front", "side"):
        sel = [e for e in ev if e["zone"] == z]
        out[f"{z}_median_v_before"] = _median(sel, "v")
        out[f"{z}_median_front_before"] = _median(sel, "front_before")
    return out


def _median(rows: list[dict[str, Any]], key: str) -> float | None:
    vals = [r[key] for r in rows if r.get(key) is not None]
    return float(np.median(vals)) if vals else None


def escape_summary(esc: list[dict[str, Any]]) -> dict[str, Any]:
    """Medians (s) over the escapes (module docstring), ``None`` where there is none."""
    alone = [e for e in esc if e["cruise_only"]]
    acted = [e for e in esc if not e["cruise_only"]]
    return {"n": len(esc), "median": _median(esc, "T"),
            "cruise_only_share": len(alone) / len(esc) if esc else None,
            "cruise_only_median": _median(alone, "T"), "escaping_median": _median(acted, "T"),
            **{f"{k}_median": _median(acted, k)
               for k in ("to_back", "back", "turn", "drive", "v_drive")}}


def _f(v: float | None, w: int, p: int) -> str:
    """``v`` in ``w`` characters with ``p`` decimals (``-``: none)."""
    return f"{'-':>{w}}" if v is None else f"{v:>{w}.{p}f}"


def _report_escapes(data: dict[str, Any]) -> None:
    print("escapes (median s): all; share and median of those escaped by cruising alone; of the "
          "others: all, onset to back-up, back-up, turn, drive away and its forward speed v")
    print(f"{'controller':>28} {'n':>4} {'median':>6} {'cruise':>6} {'median':>6} {'others':>6} "
          f"{'to back':>7} {'back':>5} {'turn':>5} {'drive':>5} {'v':>5}")

    for c in data["controllers"]:
        e = c["summary"]["escapes"]
        print(f"{c['label']:>28} {e['n']:>4} {_f(e['median'], 6, 2)} "
              f"{_f(e['cruise_only_share'], 6, 2)} {_f(e['cruise_only_median'], 6, 2)} "
              f"{_f(e['escaping_median'], 6, 2)} {_f(e['to_back_median'], 7, 2)} "
              f"{_f(e['back_median'], 5, 2)} {_f(e['turn_median'], 5, 2)} "
              f"{_f(e['drive_median'], 5, 2)} {_f(e['v_drive_median'], 5, 2)}")


def report(data: dict[str, Any]) -> None:
    arenas = data["arenas"]
    print(f"arenas {arenas[0]}-{arenas[-1]} x {data['minutes']:g} min; collisions per minute by "
          "contact side; close approaches (front < 0.15 m) per minute and the share that collide;"
          " median speed and nearest range ahead 0.5 s before front / side collisions")
    print(f"{'controller':>28} {'coll/min':>8} {'front':>6} {'side':>6} {'back':>6} "
          f"{'appr/min':>8} {'hit':>5} {'v front':>7} {'v side':>6} {'f front':>7} "
          f"{'f side':>6}")

    for c in data["controllers"]:
        s = c["summary"]
        z = s["per_minute_by_zone"]
        print(f"{c['label']:>28} {s['collisions_per_minute']:>8.2f} {z['front']:>6.2f} "
              f"{z['side']:>6.2f} {z['back']:>6.2f} {s['approaches_per_minute']:>8.2f} "
              f"{s['approach_collided_share']:>5.2f} {_f(s['front_median_v_before'], 7, 2)} "
              f"{_f(s['side_median_v_before'], 6, 2)} {_f(s['front_median_front_before'], 7, 2)}"
              f" {_f(s['side_median_front_before'], 6, 2)}")
    for c in data["controllers"]:
        by = sorted(c["summary"]["by_acting"].items(), key=lambda kv: -kv[1])
        print(f"{c['label']:>28} by acting primitive:contact: "
              + ", ".join(f"{k} {v}" for k, v in by))
    if all("escapes" in c["summary"] for c in data["controllers"]):
        _report_escapes(data)
    print(f"wall time {data['wall_s']:.0f} s ({data['workers']} worker(s), load average "
          f"{data['load_before']:.1f} -> {data['load_after']:.1f} on {os.cpu_count()} CPUs)")


def _sha(path: str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def main() -> None:
    from sfm_envs.parallel import run_tasks

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--libraries", nargs="*", default=[],
                   help="skill library files (e.g. the final rounds wander_corrections.py wrote)")
    p.add_argument("--no-teacher", action="store_true", help="leave the teacher out")
    p.add_argument("--styles", default="",
                   help="demonstrator styles to score as well (teacher:S), e.g. 0,1,4")
    p.add_argument("--first-arena", type=int, default=100)
    p.add_argument("--arenas", type=int, default=6)
    p.add_argument("--minutes", type=float, default=5.0)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--name", default=NAME, help="result name (default wander_collisions)")
    p.add_argument("--print", action="store_true", help="print the saved result again")
    add_arguments(p)
    a = p.parse_args()
    folder = results_dir(a) or Path("benchmarks/results")
    if a.print:
        report(load_result(a.name, folder)["data"])
        return
    if a.smoke:
        a.arenas, a.minutes = 1, 0.1
    missing = [f for f in a.libraries if not Path(f).is_file()]
    if missing:
        p.error(f"no library file {missing}: give files sfm-skills extract or "
                "benchmarks/wander_corrections.py wrote")
    if len(set(a.libraries)) != len(a.libraries):
        p.error(f"a library file repeats in {a.libraries}: give each once")
    styles = [int(x) for x in a.styles.split(",") if x.strip()]
    specs = (([] if a.no_teacher else [TEACHER]) + [f"{TEACHER}:{k}" for k in styles]
             + [str(f) for f in a.libraries])
    if not specs:
        p.error("nothing to score: give --libraries, or drop --no-teacher")
    arenas = list(range(a.first_arena, a.first_arena + a.arenas))
    steps = int(round(a.minutes * 60 / 0.05))
    cap = Capture.start()
    load0, t0 = os.getloadavg()[0], time.perf_counter()
    runs = run_tasks(arena_job, [{"controller": s, "arena": k, "steps": steps}
                                 for s in specs for k in arenas], workers=a.workers)
    controllers = []
    for s in specs:
        mine = [r for r in runs if r["controller"] == s]
        teacher = _is_teacher(s)
        controllers.append({"controller": s, "label": s if teacher else Path(s).stem,
                            "sha256": None if teacher else _sha(s),
                            "summary": _summary(mine), "runs": mine})
    data = {"arenas": arenas, "minutes": a.minutes, "controllers": controllers,
            "wall_s": time.perf_counter() - t0, "workers": a.workers, "load_before": load0,
            "load_after": os.getloadavg()[0]}
    report(data)
    data["stdout"] = cap.stop()
    save_result(a.name, data, DEPENDS_ON, a)


if __name__ == "__main__":
    main()
