"""Corrections by taking over (issue 18, item 3): item 2's demonstrations, corrected.

For each of item 2's demonstrations (``benchmarks/wander_styles.py``: operator style S, one
stochastic 5-min episode, seed 7000 + S; recorded again here by the same function), the default
extraction gives round 0's library. Each round r = 1, 2 (``--rounds``) then records
``--session-minutes`` (2) of corrections: ``sfm-record sfm_envs/Wander-v0 --policy
skills.json --device scripted --stochastic`` (the library drives, the default-style teacher
takes over by its rules, ``sfm_envs.teleop.takeover.ScriptedTakeover``) in ``--episodes`` (2)
arenas outside every evaluation, validation and demonstration seed (9000 + 100 S + 10 r + k),
then ``sfm_toolkit.skills.extract(DEMO + every correction so far, correction_steps=...)``
(what ``sfm-skills extract DEMO CORRECTIONS...`` runs). Every library is scored in the 20
arenas x 5 min of ``benchmarks/wander_skill.py`` (``score``: ``sfm_toolkit.wander_skills``
``run_arena``/``evaluate`` plus the 10-s stuck rule); a demonstration stops correcting once it
meets every target.

Targets per demonstration (issue 18, item 3; against the default teacher in the same arenas):
coverage >= 0.8 x, stalled <= 2 %, stuck <= the teacher's + 2 points (the 10-s rule, as item 2
scores it; the 3-s rule is printed too), collisions/min <= 1.1 x, escape median <= the
teacher's + 0.5 s.

Anchors: **HG-DAgger with behaviour cloning** (``--methods bc``): BC
(``benchmarks/skill_baselines.fit_bc``) on the round-0 library's features
(``sfm_toolkit.wander_skills.LibraryFeatures``) of the same demonstration; each round the BC
policy drives the same 2-min sessions in the same arenas, the teacher takes over by the same
rules, and BC is refitted on the demonstration plus every operator step so far (Kelly et al.
2019). **PPO**: environment steps to the final library's level on PPO's own evaluation protocol
(``benchmarks/results/wander_ppo.json``'s curve, ``wander_skill.time_to_reach``).

``--compare-steps`` measures which steps of a corrections dataset should count
(``sfm_toolkit.corrections``: ``operator``, ``approved``, ``all``) after one round, on the
validation arenas 100-111, for the given styles.

Usage: ``nice python benchmarks/wander_corrections.py [--styles 0-9] [--workers 2 | --ray [ADDRESS]]
[--methods skill,bc]``; job results are kept in ``--work-dir`` and merged, so a run can be split
(``--methods bc --styles 0-2``); ``--print`` prints the saved table; ``--smoke``: tiny sizes.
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
from benchmarks.wander_skill import score, time_to_reach  # noqa: E402
from benchmarks.wander_styles import DEPENDS_ON as STYLES_DEPENDS_ON  # noqa: E402
from benchmarks.wander_styles import record_demo, teacher_job  # noqa: E402

DEPENDS_ON = [*STYLES_DEPENDS_ON, "benchmarks/wander_styles.py", "sfm_toolkit/corrections.py",
              "sfm_envs/teleop"]
NAME = "wander_corrections"
WANDER = "sfm_envs/Wander-v0"
TARGETS = ("coverage", "stalled", "stuck_10s", "collisions", "escape")
VALIDATION = list(range(100, 112))


def targets(s: dict[str, Any], t: dict[str, Any]) -> dict[str, bool]:
    """Item 3's targets for summary ``s`` against the teacher's ``t``."""
    esc, t_esc = s.get("escape_median"), t.get("escape_median")
    return {"coverage": s["coverage"] >= 0.8 * t["coverage"],
            "stalled": s["stalled_fraction"] <= 0.02,
            "stuck_10s": s["stuck_fraction_10s"] <= t["stuck_fraction_10s"] + 0.02,
            "collisions": s["collisions_per_minute"] <= 1.1 * t["collisions_per_minute"],
            "escape": esc is not None and t_esc is not None and esc <= t_esc + 0.5}


def _ds_stats(ds: str, data_path: Path) -> dict[str, Any]:
    from sfm_toolkit.corrections import correction_stats

    c = correction_stats(ds, data_path)
    return {"dataset": ds, "session_minutes": c.minutes, "operator_minutes": c.operator_minutes,
            "takeovers": c.takeovers, "operator_steps": c.operator_steps}


def record_corrections(ds: str, policy: Any, seed: int, job: dict[str, Any]) -> dict[str, Any]:
    """One correction session: ``policy`` (a library JSON path: through ``sfm-record
    --policy``; else an ``env -> policy`` factory, through ``record``) drives, the teacher takes
    over; the dataset's statistics."""
    from sfm_envs.recording import record
    from sfm_envs.recording.cli import record_main

    data_path, steps = Path(job["data_path"]), job["session_steps"] // job["episodes"]
    if isinstance(policy, str | Path):
        rc = record_main([WANDER, "--policy", str(policy), "--device", "scripted",
                          "--stochastic", "--seed", str(seed), "--episodes",
                          str(job["episodes"]), "--max-episode-steps", str(steps),
                          "--dataset-id", ds, "--data-path", str(data_path), "--overwrite",
                          "--no-progress"])
        if rc != 0:
            raise RuntimeError(f"sfm-record --policy {policy} failed ({rc})")
    else:
        with open(os.devnull, "w") as quiet:
            record(WANDER, ds, device="scripted", policy=policy, stochastic=True, seed=seed,
                   episodes=job["episodes"], max_episode_steps=steps, data_path=data_path,
                   overwrite=True, progress=False, stream=quiet)
    return _ds_stats(ds, data_path)


def _session_seed(style: int, rnd: int) -> int:
    return 9000 + 100 * style + 10 * rnd


def skill_job(job: dict[str, Any]) -> dict[str, Any]:
    """Round 0 (the demonstration alone) and up to ``rounds`` rounds of corrections."""
    from primordial import PrimitiveLibrary
    from sfm_toolkit.skills import extract

    s, data_path = job["style"], Path(job["data_path"])
    demo = record_demo(s, job["demo_seed"], job["demo_steps"], data_path)
    used: list[str] = []
    rounds: list[dict[str, Any]] = []
    path = data_path / f"style{s}_round0.json"  # the last round's library (the driver)
    for r in range(job["rounds"] + 1):
        if r > 0:
            ds = f"sfm/wander-corrections/style{s}-round{r}-v0"
            rounds[-1]["next_session"] = record_corrections(ds, path, _session_seed(s, r), job)
            used.append(ds)
        t0 = time.perf_counter()
        res = extract([demo, *used], data_path=str(data_path),
                      correction_steps=job["correction_steps"])
        fit_s = time.perf_counter() - t0
        path = data_path / f"style{s}_round{r}.json"
        res.library.save(path)
        lib = PrimitiveLibrary.load(path)
        out = score(lambda env, lib=lib: lib.policy(env), job["arenas"], job["steps"], True,
                    f"style {s} r{r}", True)
        rounds.append({"round": r, "fit_wall_s": fit_s, "corrections": list(used),
                       "primitives": [[p.name, p.n_samples_] for p in lib], **out})
        print(f"style {s} skill round {r}: {_line(out['summary'], job['teacher'])}", flush=True)
        if all(targets(out["summary"], job["teacher"]).values()):
            break
    final = PrimitiveLibrary.load(path)
    return {"kind": "skill", "style": s, "demo": demo, "rounds": _sessions(rounds),
            "on_ppo_eval_protocol": _ppo_protocol(lambda env: final.policy(env), job)}


def _sessions(rounds: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each round with the session that produced it (``session``; round 0: none)."""
    out, prev = [], None
    for r in rounds:
        r = dict(r)
        nxt = r.pop("next_session", None)
        r["session"] = prev
        out.append(r)
        prev = nxt
    return out


def _ppo_protocol(make: Any, job: dict[str, Any]) -> dict[str, Any] | None:
    from sfm_toolkit.wander_skills import evaluate, steps_for_minutes

    curve = job.get("ppo_curve")
    if not curve:
        return None
    s, _, _ = evaluate(make, curve["eval_arenas"], steps_for_minutes(curve["eval_minutes"]))
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v)
            for k, v in s.items()}


def bc_job(job: dict[str, Any]) -> dict[str, Any]:
    """HG-DAgger with BC on the round-0 library's features, same sessions and arenas."""
    import torch

    from benchmarks.skill_baselines import fit_bc
    from sfm_envs.recording import skill_sequences
    from sfm_toolkit.corrections import actor_flags
    from sfm_toolkit.skills import extract
    from sfm_toolkit.wander_skills import FeaturePolicy, LibraryFeatures, demonstration_features

    torch.set_num_threads(1)
    s, data_path = job["style"], Path(job["data_path"])
    demo = record_demo(s, job["demo_seed"], job["demo_steps"], data_path)
    lib = extract([demo], data_path=str(data_path)).library
    keys = list(lib.input_keys)
    F, A = demonstration_features(skill_sequences(demo, keys, data_path), lib)
    rounds: list[dict[str, Any]] = []
    session, bc = None, None
    for r in range(job["rounds"] + 1):
        if r > 0:
            ds = f"sfm/wander-corrections/bc-style{s}-round{r}-v0"
            session = record_corrections(
                ds, lambda env, bc=bc: FeaturePolicy(bc, LibraryFeatures(lib)),
                _session_seed(s, r), job)
            Fc, Ac = demonstration_features(skill_sequences(ds, keys, data_path), lib)
            for f, a, who in zip(Fc, Ac, actor_flags(ds, data_path), strict=True):
                op = who == "operator"  # HG-DAgger: the operator's labels only
                F.append(f[op])
                A.append(a[op])
        bc = fit_bc(F, A)
        out = score(lambda env, bc=bc: FeaturePolicy(bc, LibraryFeatures(lib)), job["arenas"],
                    job["steps"], True, f"bc style {s} r{r}", True)
        rounds.append({"round": r, "session": session, "train_rows": int(sum(map(len, F))),
                       "final_nll": bc.final_nll, **out})
        print(f"style {s} HG-DAgger+BC round {r}: {_line(out['summary'], job['teacher'])}",
              flush=True)
        if all(targets(out["summary"], job["teacher"]).values()):
            break
    return {"kind": "bc", "style": s, "demo": demo, "rounds": rounds}


def compare_job(job: dict[str, Any]) -> dict[str, Any]:
    """One round of corrections for style ``style``, re-extracted with each step rule, scored
    on the validation arenas (and round 0 for reference)."""
    from primordial import PrimitiveLibrary
    from sfm_toolkit.corrections import STEP_RULES
    from sfm_toolkit.skills import extract

    s, data_path = job["style"], Path(job["data_path"])
    demo = record_demo(s, job["demo_seed"], job["demo_steps"], data_path)
    path = data_path / f"style{s}_round0_cmp.json"
    extract([demo], data_path=str(data_path)).library.save(path)
    ds = f"sfm/wander-corrections/cmp-style{s}-round1-v0"
    session = record_corrections(ds, path, _session_seed(s, 1), job)
    rows = {}
    for rule in ("none", *STEP_RULES):
        lib = PrimitiveLibrary.load(path) if rule == "none" else extract(
            [demo, ds], data_path=str(data_path), correction_steps=rule).library
        out = score(lambda env, lib=lib: lib.policy(env), job["arenas"], job["steps"], True,
                    f"style {s} {rule}", True)
        rows[rule] = out["summary"]
        print(f"style {s} steps={rule}: {_line(out['summary'], job['teacher'])}", flush=True)
    return {"kind": "compare", "style": s, "session": session, "rules": rows}


def _line(s: dict[str, Any], t: dict[str, Any]) -> str:
    ok = targets(s, t)
    esc = s.get("escape_median")
    return (f"cover {s['coverage']:.3f} coll/min {s['collisions_per_minute']:.2f} stalled "
            f"{100 * s['stalled_fraction']:.2f} % stuck10 {100 * s['stuck_fraction_10s']:.2f} %"
            f" stuck3 {100 * s['stuck_fraction']:.2f} % esc {esc if esc is None else round(esc, 2)}"
            f" s; met {sum(ok.values())}/{len(ok)}")


def _run(job: dict[str, Any]) -> dict[str, Any]:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    fn = {"skill": skill_job, "bc": bc_job, "compare": compare_job}[job["kind"]]
    t0 = time.perf_counter()
    out = {**fn(job), "wall_s": time.perf_counter() - t0}
    work = Path(job["work_dir"])
    work.mkdir(parents=True, exist_ok=True)
    (work / f"{job['kind']}-style{job['style']}.json").write_text(json.dumps(out, indent=1))
    return out


def report(data: dict[str, Any]) -> None:
    for j in (j for j in data["jobs"] if j["kind"] == "compare"):
        tv = data["teacher_validation"]["summary"]
        where = [e["arena"] for e in data["teacher_validation"]["episodes"]]
        print(f"\nwhich steps count, style {j['style']} (one session: "
              f"{j['session']['operator_minutes']:.2f} operator min, "
              f"{j['session']['takeovers']} takeovers), validation arenas {where[0]}-{where[-1]}"
              f" (teacher: {_line(tv, tv)}):")
        for rule, s in j["rules"].items():
            print(f"  {rule:<9} {_line(s, tv)}")
    if "teacher" not in data:
        return
    t = data["teacher"]["summary"]
    print(f"\n{len(data['arenas'])} arenas x {data['minutes']:g} min; teacher: coverage "
          f"{t['coverage']:.3f}, collisions/min {t['collisions_per_minute']:.2f}, stalled "
          f"{100 * t['stalled_fraction']:.2f} %, stuck (10 s) {100 * t['stuck_fraction_10s']:.2f}"
          f" % (3 s: {100 * t['stuck_fraction']:.2f} %), escape median {t['escape_median']} s")
    lim = (f"targets: coverage >= {0.8 * t['coverage']:.3f}, stalled <= 2 %, stuck10 <= "
           f"{100 * (t['stuck_fraction_10s'] + 0.02):.2f} %, collisions <= "
           f"{1.1 * t['collisions_per_minute']:.2f}/min, escape median <= "
           + ("(no teacher escape)" if t["escape_median"] is None
              else f"{t['escape_median'] + 0.5:.2f} s"))
    print(lim)
    for kind, title in (("skill", "skill, corrected (sfm-skills extract DEMO CORRECTIONS)"),
                        ("bc", "HG-DAgger + BC on the same features, same sessions")):
        jobs = sorted((j for j in data["jobs"] if j["kind"] == kind), key=lambda j: j["style"])
        if not jobs:
            continue
        print(f"\n{title}")
        print(f"{'style':>5} {'rnd':>3} {'op min':>6} {'takeov':>6} {'cover':>6} {'coll/min':>8}"
              f" {'stall%':>6} {'stuck10%':>8} {'stuck3%':>7} {'esc med':>7}  "
              "cov stall stuck coll esc")
        finals = []
        for j in jobs:
            for r in j["rounds"]:
                s, ses = r["summary"], r.get("session")
                ok = targets(s, t)
                esc = s.get("escape_median")
                marks = " ".join(f"{'ok' if ok[k] else 'NO':>4}" for k in TARGETS)
                print(f"{j['style']:>5} {r['round']:>3} "
                      f"{'-' if not ses else format(ses['operator_minutes'], '.2f'):>6} "
                      f"{'-' if not ses else ses['takeovers']:>6} {s['coverage']:>6.3f} "
                      f"{s['collisions_per_minute']:>8.2f} {100 * s['stalled_fraction']:>6.2f} "
                      f"{100 * s['stuck_fraction_10s']:>8.2f} {100 * s['stuck_fraction']:>7.2f} "
                      f"{'nan' if esc is None else f'{esc:.2f}':>7}  {marks}")
            finals.append(j["rounds"][-1]["summary"])
        met = [all(targets(s, t).values()) for s in finals]
        print(f"  every target met after the last round on {sum(met)} of {len(jobs)} "
              "demonstration(s)")
        for k in ("coverage", "collisions_per_minute", "stuck_fraction_10s", "stalled_fraction"):
            v = np.array([s[k] for s in finals])
            print(f"  final {k}: median {np.median(v):.3f}, range {v.min():.3f}..{v.max():.3f}")
    curve = data.get("ppo_curve")
    if curve:
        print(f"\nPPO (learning curve of benchmarks/results/wander_ppo.json, "
              f"{len(curve['eval_arenas'])} arenas x {curve['eval_minutes']:g} min): steps to "
              "each final corrected library's level")
        for j in sorted((j for j in data["jobs"] if j["kind"] == "skill"),
                        key=lambda j: j["style"]):
            lvl = j.get("on_ppo_eval_protocol")
            if not lvl:
                continue
            hit = time_to_reach(curve, lvl)
            print(f"  style {j['style']}: coverage {lvl['coverage']:.3f}, stuck "
                  f"{lvl['stuck_fraction']:.3f} -> PPO "
                  + (f"{hit['steps']} steps" if hit else
                     f"not reached in {curve['curve'][-1]['steps']} steps"))


def _saved_teacher(path: Path, arenas: list[int], minutes: float) -> dict[str, Any]:
    """The teacher's scores in a saved ``benchmarks/wander_skill.py`` result, checked to be
    of the same arenas and episode length."""
    saved = json.loads(path.read_text())
    saved = saved.get("data", saved)
    if saved.get("arenas") != arenas or saved.get("minutes") != minutes:
        raise SystemExit(f"{path}: the teacher was scored on arenas {saved.get('arenas')} x "
                         f"{saved.get('minutes')} min, not {arenas} x {minutes}")
    return {**saved["methods"]["teacher"], "from": str(path)}


def main() -> None:
    from sfm_envs.parallel import add_engine_arguments, run_tasks

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--styles", default="0-9", help="style seeds, e.g. 0-9 or 3,5")
    p.add_argument("--demo-seed", type=int, default=7000)
    p.add_argument("--demo-steps", type=int, default=6000)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--session-minutes", type=float, default=2.0)
    p.add_argument("--episodes", type=int, default=2, help="arenas per correction session")
    p.add_argument("--correction-steps", default="operator",
                   choices=("operator", "approved", "all"))
    p.add_argument("--methods", default="skill,bc")
    p.add_argument("--compare-steps", action="store_true",
                   help="measure which correction steps count (validation arenas) instead")
    p.add_argument("--arenas", type=int, default=20)
    p.add_argument("--first-arena", type=int, default=0,
                   help="score in arenas FIRST..FIRST+ARENAS-1 (another set for trials)")
    p.add_argument("--minutes", type=float, default=5.0)
    add_engine_arguments(p, "demonstrations' jobs")
    p.add_argument("--work-dir", type=Path, default=Path("out/wander_corrections"))
    p.add_argument("--data-path", type=Path, default=None)
    p.add_argument("--ppo-curve", type=Path, default=Path("benchmarks/results/wander_ppo.json"))
    p.add_argument("--teacher-result", type=Path, default=None,
                   help="take the teacher's scores from this benchmarks/wander_skill.py result "
                        "(same arenas and minutes) instead of running it again")
    p.add_argument("--print", action="store_true", help="print the saved result again")
    add_arguments(p)
    a = p.parse_args()
    if a.print:
        report(load_result(NAME, results_dir(a) or Path("benchmarks/results"))["data"])
        return
    if a.smoke:
        a.styles, a.demo_steps, a.arenas, a.minutes = "0", 1200, 1, 0.1
        a.session_minutes, a.rounds, a.episodes = 0.2, 1, 1
        a.work_dir = Path(tempfile.mkdtemp(prefix="wander_corrections"))
    styles: list[int] = []
    for part in a.styles.split(","):
        lo, _, hi = part.partition("-")
        styles += list(range(int(lo), int(hi or lo) + 1))
    scored = list(range(a.first_arena, a.first_arena + a.arenas))
    arenas = VALIDATION[:a.arenas] if a.compare_steps else scored
    steps = int(round(a.minutes * 60 / 0.05))
    data_path = a.data_path or Path(tempfile.mkdtemp(prefix="wander_corrections"))
    curve = None
    if a.ppo_curve.exists():
        curve = json.loads(a.ppo_curve.read_text())
        curve = curve.get("data", curve)
    cap = Capture.start()
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    teacher = _saved_teacher(a.teacher_result, arenas, a.minutes) if a.teacher_result \
        else teacher_job({"arenas": arenas, "steps": steps})
    base = {"arenas": arenas, "steps": steps, "data_path": str(data_path),
            "demo_steps": a.demo_steps, "rounds": a.rounds, "episodes": a.episodes,
            "session_steps": int(round(a.session_minutes * 60 / 0.05)),
            "correction_steps": a.correction_steps, "teacher": teacher["summary"],
            "work_dir": str(a.work_dir), "ppo_curve": None if a.smoke else curve}
    kinds = ["compare"] if a.compare_steps else [m for m in a.methods.split(",") if m]
    jobs = [{**base, "kind": k, "style": s, "demo_seed": a.demo_seed + s}
            for s in styles for k in kinds]
    print(f"# {len(styles)} demonstration(s), {kinds}, {len(arenas)} arenas x {a.minutes:g} "
          f"min, sessions {a.session_minutes:g} min, "
          f"{f'Ray ({a.ray})' if a.ray else f'{a.workers} worker(s)'}; load average "
          f"{load0:.1f}", flush=True)
    run_tasks(_run, jobs, workers=a.workers, ray=a.ray)
    # every job result in the work dir (earlier runs' too): one table
    done = [json.loads(f.read_text()) for f in sorted(a.work_dir.glob("*-style*.json"))]
    key = "teacher_validation" if a.compare_steps else "teacher"
    previous: dict[str, Any] = {}
    if not a.smoke and results_dir(a) is not None:
        try:
            previous = load_result(NAME, results_dir(a))["data"]
        except (FileNotFoundError, KeyError, ValueError):
            previous = {}
    data = {**previous, "arenas": scored, "minutes": a.minutes,
            "session_minutes": a.session_minutes, "episodes_per_session": a.episodes,
            "correction_steps": a.correction_steps, key: teacher, "jobs": done,
            "ppo_curve": None if a.smoke else curve}
    data.setdefault("runs", []).append({
        "kinds": kinds, "styles": styles, "wall_s": time.perf_counter() - t0,
        "workers": a.workers, "ray": a.ray, "load_before": load0,
        "load_after": os.getloadavg()[0]})
    report(data)
    data["stdout"] = cap.stop()
    save_result(NAME, data, DEPENDS_ON, a)


if __name__ == "__main__":
    main()
