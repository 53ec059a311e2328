"""The wandering skill from 5 minutes of demonstration against the teacher, naive, BC and PPO.

Over ``--arenas`` new seeded arenas (arena seed k, reset seed k, k = 0..arenas-1: the arenas and
start poses of ``benchmarks/wander_baselines.py``; the demonstration was recorded in other
arenas) of ``--minutes`` simulated minutes each (default 20 x 5 min), every method drives from
the same start pose and is scored by ``sfm_envs.envs.wander.metrics``:

* **teacher**: ``make_operator(env, "wander", seed=k)``, ``deterministic=False`` (as recorded);
* **naive**: ``make_naive_controller`` (never backs up);
* **skill**: ``sfm_toolkit.skills.extract`` on the demonstration datasets with the recipe
  ``--obs-keys`` / ``--lags`` / ``--use-labels`` (what ``sfm-skills extract`` runs; timed here),
  saved to ``--skills`` and acting through ``PrimitiveLibrary.load(...).policy(env)``, from the
  observations alone;
* **bc**: behaviour cloning, ``benchmarks/skill_baselines.fit_bc`` (an SB3 ``ActorCriticPolicy``
  by maximum likelihood) on the same demonstration with the same delay-embedded features;
* **ppo**: the checkpoint of ``benchmarks/wander_ppo.py`` (``--ppo-model``), with the
  environment steps and training wall clock of its learning curve (``--ppo-curve``).

Stuck time is given by the metrics module's definition (jam onset: a stall, or 3 s within
0.15 m) and by the issue's (10 s within 0.15 m). Escape time is from the jam's onset, so a jam
found by the 3-s window cannot be escaped in under 3 s + the time to get 0.5 m away; the
median of the escapes that began with a stall is printed too.

The skill and BC are also run on the PPO learning curve's own evaluation protocol (its held-out
arenas and episode length), and the first curve point at the skill's level (coverage at least
the skill's and stuck fraction at most the skill's) gives PPO's steps and wall clock to reach it.

Results (per-episode rows and summaries) are merged per method into ``--out`` (JSON), so the
slow PPO evaluation can run separately: ``--methods ppo``.

Usage: ``python benchmarks/wander_skill.py --datasets ID [ID ...] [--methods teacher,naive,skill,
bc,ppo] [--arenas 20] [--minutes 5] [--lags 0,10,20] [--obs-keys ranges,bump,stalled]``;
``--methods ""`` prints the tables of the saved results again (with the PPO curve as it is now).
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

# the script's folder holds benchmarks/primordial.py, which would shadow the package
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import primordial  # noqa: E402, F401 - the package, before benchmarks/ joins the path
import sfm_envs  # noqa: E402, F401
from sfm_envs.envs.wander.metrics import episode_metrics, summarize  # noqa: E402
from sfm_envs.operators import make_naive_controller, make_operator  # noqa: E402
from sfm_toolkit.wander_skills import (  # noqa: E402
    WANDER_EXTRACTOR,
    WANDER_LAGS,
    WANDER_OBS_KEYS,
    WANDER_USE_LABELS,
    FeaturePolicy,
    LibraryFeatures,
    demonstration_features,
    evaluate,
    run_arena,
    steps_for_minutes,
)

sys.path.append(str(_HERE))  # for skill_baselines
sys.path.insert(0, str(_HERE.parent))
from benchmarks._results import add_arguments, provenance, results_dir  # noqa: E402

DEPENDS_ON = ["sfm_toolkit/wander_skills.py", "sfm_toolkit/skills.py", "primordial",
              "sfm_envs/envs/wander", "sfm_envs/operators", "sfm_envs/sim.py",
              "benchmarks/skill_baselines.py"]

DT = 0.05
STUCK_10S = 10.0


def _finite(v: Any) -> Any:
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


def score(make: Any, arenas: list[int], steps: int, deterministic: bool, name: str,
          quiet: bool) -> dict[str, Any]:
    """Run ``make`` in every arena; summary (both stuck definitions) and per-episode rows."""
    eps, eps10, rows, wall = [], [], [], 0.0
    stall_escapes: list[float] = []
    for k in arenas:
        m, extra = run_arena(make, k, steps, deterministic=deterministic, keep_trajectory=True)
        m10 = episode_metrics(extra["xy"], extra["stalled"], DT, collisions=m.collisions,
                              coverage=m.coverage, stuck_time=STUCK_10S)
        stall_escapes += _stall_started_escapes(extra["xy"], extra["stalled"])
        eps.append(m)
        eps10.append(m10)
        wall += extra["wall_s"]
        med = float(np.median(m.escape_times)) if len(m.escape_times) else float("nan")
        row = {"arena": k, "coverage": m.coverage, "collisions_per_minute":
               m.collisions_per_minute, "stalled_fraction": m.stalled_fraction,
               "stuck_fraction": m.stuck_fraction, "stuck_fraction_10s": m10.stuck_fraction,
               "jams": m.n_jams, "unescaped": m.n_unescaped, "escape_median": _finite(med),
               "longest_stuck": m.longest_stuck}
        rows.append(row)
        if not quiet:
            print(f"{k:>5} {name:<12} {m.coverage:>6.3f} {m.collisions_per_minute:>8.2f} "
                  f"{m.stalled_fraction:>7.3f} {m.stuck_fraction:>6.3f} {m10.stuck_fraction:>7.3f}"
                  f" {m.n_jams:>4d} {m.n_unescaped:>5d} {med:>9.1f} {m.longest_stuck:>9.1f}",
                  flush=True)
    s = {k: _finite(v) for k, v in summarize(eps).items()}
    s["stuck_fraction_10s"] = float(np.mean([e.stuck_fraction for e in eps10]))
    s["escape_median_stall_started"] = _finite(float(np.median(stall_escapes))
                                               if stall_escapes else float("nan"))
    s["stall_started_escapes"] = len(stall_escapes)
    s["eval_wall_s"] = wall
    return {"summary": s, "episodes": rows}


def _stall_started_escapes(xy: np.ndarray, stalled: np.ndarray, dist: float = 0.5
                           ) -> list[float]:
    """Durations (s) of the jams that began with the stall flag (the metrics module's rule: over
    when 0.5 m from the onset and not stalled), escaped before the episode's end."""
    out, i, n = [], 0, len(xy)
    while i < n:
        if stalled[i]:
            j = i + 1
            while j < n and (stalled[j] or np.hypot(*(xy[j] - xy[i])) <= dist):
                j += 1
            if j < n:
                out.append((j - i) * DT)
            i = j + 1
        else:
            i += 1
    return out


def extract_skill(datasets: list[str], obs_keys: list[str], lags: list[int], use_labels: bool,
                  options: dict[str, Any], path: Path, data_path: str | None
                  ) -> tuple[Any, float, float]:
    """``sfm_toolkit.skills.extract`` (what ``sfm-skills extract`` runs) with the extractor
    ``options``, timed, and saved; returns the result, the fit's wall seconds and the
    demonstration's simulated seconds."""
    from sfm_toolkit.skills import extract

    t0 = time.perf_counter()
    res = extract(datasets, obs_keys=obs_keys, lags=lags, use_labels=use_labels,
                  data_path=data_path, **options)
    wall = time.perf_counter() - t0
    res.library.save(path)
    print(res.summary(), flush=True)
    demo_s = sum(len(sq.actions) for sq in res.sequences) * DT
    return res, wall, demo_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="*", default=[],
                        help="demonstration dataset ids (for skill and bc)")
    parser.add_argument("--data-path", default=None)
    parser.add_argument("--obs-keys", default=",".join(WANDER_OBS_KEYS))
    parser.add_argument("--lags", default=",".join(str(v) for v in WANDER_LAGS))
    parser.add_argument("--labels", choices=("yes", "no"),
                        default="yes" if WANDER_USE_LABELS else "no",
                        help="one primitive per recorded label (yes) or unsupervised (no)")
    parser.add_argument("--extractor", default=json.dumps(WANDER_EXTRACTOR),
                        help="SkillExtractor options as JSON (default: the recipe, "
                             "sfm_toolkit.wander_skills.WANDER_EXTRACTOR), e.g. "
                             '\'{"fit": "tls"}\' for the TLS fit on raw observations')
    parser.add_argument("--skills", type=Path, default=Path("out/wander_skills/skills.json"))
    parser.add_argument("--methods", default="teacher,naive,skill,bc,ppo")
    parser.add_argument("--arenas", type=int, default=20)
    parser.add_argument("--first-arena", type=int, default=0,
                        help="arenas first..first+arenas-1 (100: the validation arenas)")
    parser.add_argument("--minutes", type=float, default=5.0)
    parser.add_argument("--ppo-model", type=Path, default=Path("out/wander_ppo/ppo_wander.zip"))
    parser.add_argument("--ppo-curve", type=Path,
                        default=Path("benchmarks/results/wander_ppo.json"))
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/wander_skill.json"))
    parser.add_argument("--tag", default="",
                        help="suffix of the skill/bc rows (several recipes in one results file)")
    parser.add_argument("--quiet", action="store_true")
    add_arguments(parser)
    args = parser.parse_args()
    if args.smoke:  # the scripted rows on one short arena, into --results-dir or a temp dir
        args.methods, args.arenas, args.minutes = "teacher,naive", 1, 0.1
        args.out = Path(results_dir(args) or tempfile.mkdtemp(prefix="wander_skill")) / (
            "wander_skill.json")
    elif args.results_dir:
        args.out = Path(args.results_dir) / "wander_skill.json"
    keys = [k for k in args.obs_keys.split(",") if k]
    lags = [int(v) for v in args.lags.split(",")]
    methods = [m for m in args.methods.split(",") if m]
    arenas = list(range(args.first_arena, args.first_arena + args.arenas))
    use_labels = args.labels == "yes"
    options = json.loads(args.extractor)
    steps = steps_for_minutes(args.minutes)
    result: dict[str, Any] = json.loads(args.out.read_text()) if args.out.exists() else {}
    result.setdefault("methods", {})
    result.update({"arenas": arenas, "minutes": args.minutes, "host_cpus": os.cpu_count()})
    curve = json.loads(args.ppo_curve.read_text()) if args.ppo_curve.exists() else None
    print(f"# Wander-v0: {len(arenas)} arenas x {args.minutes:g} min ({steps} steps); load "
          f"average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs", flush=True)

    makers: dict[str, tuple[Any, bool, dict[str, Any]]] = {}
    if "teacher" in methods:
        makers["teacher"] = (lambda env: make_operator(env, "wander", seed=env.unwrapped
                                                       .fixed_arena_seed), False,
                             {"needs": "scripted (hand-written)", "train_wall_s": 0.0})
    if "naive" in methods:
        makers["naive"] = (make_naive_controller, True,
                           {"needs": "scripted (hand-written)", "train_wall_s": 0.0})
    res = None
    if ("skill" in methods or "bc" in methods) and not args.datasets:
        parser.error("skill and bc need --datasets (the recorded demonstration)")
    if "skill" in methods or "bc" in methods:
        res, fit_wall, demo_s = extract_skill(args.datasets, keys, lags, use_labels, options,
                                              args.skills, args.data_path)
        result.setdefault("recipes", {})[f"skill{args.tag}"] = {
            "datasets": args.datasets, "obs_keys": keys, "lags": lags,
            "use_labels": use_labels, "extractor": options, "demo_seconds": demo_s,
            "n_primitives": len(res.library),
            "primitive_labels": res.library.metadata.get("primitive_labels")}
    if "skill" in methods:
        from primordial import PrimitiveLibrary

        lib = PrimitiveLibrary.load(args.skills)
        result["recipes"][f"skill{args.tag}"].update(
            n_primitives=len(lib), primitive_labels=lib.metadata.get("primitive_labels"))
        makers[f"skill{args.tag}"] = (lambda env: lib.policy(env), True, {
                            "needs": f"{demo_s / 60:.1f} min demonstration",
                            "demo_seconds": demo_s, "train_wall_s": fit_wall})
    if "bc" in methods:
        import torch
        from skill_baselines import fit_bc

        torch.set_num_threads(1)  # as the corrections benchmark: BC's figures depend on it
        F, A = demonstration_features(res.sequences, res.library)
        t0 = time.perf_counter()
        bc = fit_bc(F, A)
        bc_wall = time.perf_counter() - t0
        makers[f"bc{args.tag}"] = (lambda env: FeaturePolicy(bc, LibraryFeatures(res.library)),
                                   True, {
                        "needs": f"{demo_s / 60:.1f} min demonstration",
                         "demo_seconds": demo_s, "train_wall_s": bc_wall,
                         "final_nll": bc.final_nll})
    if "ppo" in methods:
        import torch
        from stable_baselines3 import PPO

        torch.set_num_threads(1)
        model = PPO.load(args.ppo_model, device="cpu")
        last = curve["curve"][-1] if curve else {}
        makers["ppo"] = (lambda env: model, True,
                         {"needs": f"{model.num_timesteps} env steps",
                          "env_steps": int(model.num_timesteps),
                          "train_wall_s": last.get("train_wall_s")})

    if not args.quiet:
        print(f"{'arena':>5} {'method':<12} {'cover':>6} {'coll/min':>8} {'stalled':>7} "
              f"{'stuck':>6} {'stuck10':>7} {'jams':>4} {'unesc':>5} {'esc med s':>9} "
              f"{'longest s':>9}")
    for name, (make, det, info) in makers.items():
        out = score(make, arenas, steps, det, name, args.quiet)
        if curve is not None and name.startswith(("skill", "bc")):
            s, _, _ = evaluate(make, curve["eval_arenas"],
                               steps_for_minutes(curve["eval_minutes"]), deterministic=det)
            out["on_ppo_eval_protocol"] = {k: _finite(v) for k, v in s.items()}
        result["methods"][name] = {**info, **out}
        result["provenance"] = provenance(DEPENDS_ON, smoke=args.smoke)  # of the last row
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1))
    report(result, curve)


def time_to_reach(curve: dict[str, Any], level: dict[str, Any]) -> dict[str, Any] | None:
    """First point of PPO's curve with coverage >= the level's and stuck <= the level's."""
    for p in curve["curve"]:
        if p["coverage"] >= level["coverage"] and p["stuck_fraction"] <= level["stuck_fraction"]:
            return p
    return None


def report(result: dict[str, Any], curve: dict[str, Any] | None) -> None:
    """Print the table, the targets and PPO's time to the skill's level."""
    ms = result["methods"]
    cols = [("coverage", "{:.3f}"), ("collisions_per_minute", "{:.2f}"),
            ("stalled_fraction", "{:.3f}"), ("stuck_fraction", "{:.3f}"),
            ("stuck_fraction_10s", "{:.3f}"), ("escape_median", "{:.1f}"),
            ("escape_median_stall_started", "{:.1f}"), ("unescaped", "{:d}")]
    print()
    print(f"summary over {len(result['arenas'])} arenas x {result['minutes']:g} min "
          "(means over episodes; escape medians pooled)")
    head = f"{'method':<12} {'needs':<26} {'train s':>8} " + " ".join(
        f"{c[:12]:>12}" for c, _ in cols)
    print(head)
    for name, m in ms.items():
        s = m["summary"]
        cells = []
        for c, fmt in cols:
            v = s.get(c)
            cells.append(f"{'nan' if v is None else fmt.format(v):>12}")
        tw = m.get("train_wall_s")
        print(f"{name:<12} {m['needs']:<26} {'-' if tw is None else f'{tw:.0f}':>8} "
              + " ".join(cells))
    print("columns: coverage, collisions/min, stalled, stuck (3-s rule), stuck (10-s rule), "
          "escape median s, escape median of stall-started jams s, jams never escaped")
    if "teacher" in ms:
        t = ms["teacher"]["summary"]
        for name in ms:
            if name in ("teacher", "naive"):
                continue
            s = ms[name]["summary"]
            print(f"\ntargets for {name} (vs the teacher in the same arenas):")
            checks = [
                ("coverage >= 0.8 x teacher", s["coverage"] >= 0.8 * t["coverage"],
                 f"{s['coverage']:.3f} vs {0.8 * t['coverage']:.3f}"),
                ("collisions/min <= 1.1 x teacher",
                 s["collisions_per_minute"] <= 1.1 * t["collisions_per_minute"],
                 f"{s['collisions_per_minute']:.2f} vs {1.1 * t['collisions_per_minute']:.2f}"),
                ("stalled <= 2 %", s["stalled_fraction"] <= 0.02,
                 f"{s['stalled_fraction']:.3f}"),
                ("stuck (3-s rule) <= teacher + 2 points",
                 s["stuck_fraction"] <= t["stuck_fraction"] + 0.02,
                 f"{s['stuck_fraction']:.3f} vs {t['stuck_fraction'] + 0.02:.3f}"),
                ("stuck (10-s rule) <= teacher + 2 points",
                 s["stuck_fraction_10s"] <= t["stuck_fraction_10s"] + 0.02,
                 f"{s['stuck_fraction_10s']:.3f} vs {t['stuck_fraction_10s'] + 0.02:.3f}"),
                ("escape median <= 3 s", s["escape_median"] is not None
                 and s["escape_median"] <= 3.0, f"{s['escape_median']} s (teacher "
                 f"{t['escape_median']} s)"),
            ]
            for label, ok, fig in checks:
                print(f"  {label:<42} {'met' if ok else 'NOT met':<8} {fig}")
    if curve is not None and curve["curve"]:
        last = curve["curve"][-1]
        print(f"\nPPO learning curve ({curve['eval_arenas']} x {curve['eval_minutes']:g} min, "
              f"deterministic): {len(curve['curve'])} points up to {last['steps']} steps, "
              f"{last['train_wall_s']:.0f} s training wall clock (budget "
              f"{curve['budget_steps']} steps)")
        for name in ms:
            lvl = ms[name].get("on_ppo_eval_protocol")
            if not lvl:
                continue
            hit = time_to_reach(curve, lvl)
            where = (f"reached at {hit['steps']} steps, {hit['train_wall_s']:.0f} s" if hit
                     else f"NOT reached within {last['steps']} steps")
            print(f"  {name} level on that protocol: coverage {lvl['coverage']:.3f}, stuck "
                  f"{lvl['stuck_fraction']:.3f} -> PPO {where}")


if __name__ == "__main__":
    main()
