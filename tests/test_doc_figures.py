"""The figures quoted in the README and ``docs/`` against the results that produced them
(issue 21). Fast: reads JSON only.

Each row of ``FIGURES``: (doc file, the quoted text with ``{}`` where the figure stands, result
name in ``benchmarks/results``, path in the result's ``data``, format). The test renders the
saved value with the format, puts it in the text and asserts the doc contains it: a re-run that
changes a figure fails here until the doc is updated, and a doc edit that changes a figure fails
until the benchmark is re-run.

A result is *stale* when a file it depends on (``provenance.depends_on``: the benchmark and the
code it measures, hashed by their code without comments and docstrings) changed since it was
made; ``test_results_are_current`` fails then, naming the benchmark to re-run
(``docs/figures.md``). Results made before provenance was recorded (``LEGACY``) are listed with
the commit that produced them and are not checked for staleness.
"""

from __future__ import annotations

import functools
import json
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from benchmarks._results import stale

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"


def pct(v: float) -> str:
    return f"{100 * v:.1f}"


def pct0(v: float) -> str:
    return f"{100 * v:.0f}"


def f3(v: float) -> str:
    return f"{v:.3f}"


def f2(v: float) -> str:
    return f"{v:.2f}"


def f1(v: float) -> str:
    return f"{v:.1f}"


def f4(v: float) -> str:
    return f"{v:.4f}"


def _thousands(n: int) -> str:
    """``409600`` as the docs write it, ``409 600``."""
    return f"{int(n):,}".replace(",", " ")


def count(v: float) -> str:
    return f"{int(v)}"


REC = "recognition"
GM, MATE = "replay.guarded_move", "replay.mating"
WS = "methods.skill.summary"
FC = "results.0\\.005.summary"  # finger_collaborative at the environment's 0.5 % nonlinearity
FS = "summary_mean_std_over_demos"
FIGURES: list[tuple[str, str, str, str, Callable[[Any], str]]] = [
    # PUMA primitives (benchmarks/primordial_puma.py)
    ("README.md", "agrees with the operator's label on {} % of", "primordial_puma",
     f"{REC}.agreement", pct),
    ("docs/skills.md", "held-out matings (labelled library from 60 s of matings): {} % of the",
     "primordial_puma", f"{REC}.agreement", pct),
    ("docs/skills.md", "`benchmarks/skill_baselines.py` (dynamax, told 2 states) {} %",
     "primordial_puma", f"{REC}.em.agreement", pct),
    ("docs/skills.md", "only) agrees on {} %", "primordial_puma", f"{REC}.gate_agreement", pct),
    ("docs/skills.md", "recognition gives {} %", "primordial_puma",
     f"{REC}.switch_penalty_only", pct),
    ("docs/skills.md", "| guarded move: 10 N reached, 30 N never exceeded | {} %",
     "primordial_puma", f"{GM}.0.success_rate", pct0),
    ("docs/skills.md", "| 100 % | 100 % | {} % |", "primordial_puma", f"{GM}.2.success_rate",
     pct0),
    ("docs/skills.md", "| flat-plate mating (gate over guarded move / accommodation) | {} %",
     "primordial_puma", f"{MATE}.0.success_rate", pct0),
    ("docs/skills.md", "0.1 kg adapter untransformed {} %", "primordial_puma",
     "frame.0\\.1 kg adapter.3.success_rate", pct0),
    ("docs/skills.md", "re-tared 100 % ({} N); with a 0.5 kg tool", "primordial_puma",
     "frame.0\\.1 kg adapter.4.final_force_mean", f2),
    ("docs/skills.md", "with a 0.5 kg tool untransformed {} %", "primordial_puma",
     "frame.0\\.5 kg tool.3.success_rate", pct0),
    ("docs/skills.md", "`||K - K_B|| / ||K_B||`\n{} transformed", "primordial_puma",
     "sensor.K_error_on_B.transformed", f3),
    ("docs/skills.md", "{} untransformed; replay", "primordial_puma",
     "sensor.K_error_on_B.untransformed", f3),
    ("docs/skills.md", "transformed ({} with the true calibrations", "primordial_puma",
     "sensor.K_error_on_B.true calibrations", f3),
    ("docs/skills.md", "replay {} % transformed", "primordial_puma", "sensor.rows.1.success_rate",
     pct0),
    ("docs/skills.md", "transformed, {} % untransformed (every episode over", "primordial_puma",
     "sensor.rows.0.success_rate", pct0),
    ("docs/skills.md", "B's own operator {} %", "primordial_puma", "sensor.rows.3.success_rate",
     pct0),
    ("docs/skills.md", "(mean final force {} N, the adapter's weight", "primordial_puma",
     "frame.0\\.1 kg adapter.3.final_force_mean", f2),
    ("docs/skills.md", "(it stops at {} N)", "primordial_puma",
     "frame.0\\.5 kg tool.3.final_force_mean", f1),
    ("docs/skills.md", "100 % of the {} % where the two true controllers", "primordial_puma",
     f"{REC}.distinguishable_fraction", pct0),
    ("docs/skills.md", "| 59 s | {} % (disjoint sets", "primordial_puma",
     "extraction.guarded_move.rows.7.K_weighted", pct),
    ("docs/skills.md", "| 174 s | {} % |", "primordial_puma",
     "extraction.guarded_move.rows.10.K_weighted", pct),
    ("docs/skills.md", "K err 4.5 % at 20 s, {} % at 60 s", "primordial_puma",
     "extraction.accommodate.rows.6.K_weighted", pct),
    ("README.md", "flat-plate mating succeed in {} of\n100 unseen starts", "primordial_puma",
     f"{MATE}.0.success_rate", pct0),
    # the Wander skill (benchmarks/wander_skill.py)
    ("docs/wander_skill.md", "the skill covers {} of\nthe arenas", "wander_skill",
     f"{WS}.coverage", f3),
    ("docs/wander_skill.md", "stalls on {} of its", "wander_skill",
     f"{WS}.stalled_steps", count),
    ("docs/wander_skill.md", "| **skill** (recipe, demo seed 500) | 5 min demo | {}",
     "wander_skill", "methods.skill.table_head", str),
    ("docs/wander_skill.md", "it collides more often than the teacher ({} against",
     "wander_skill", f"{WS}.collisions_per_minute", f2),
    ("README.md", "stuck {} % of the time", "wander_skill", f"{WS}.stuck_fraction_10s", pct),
    ("docs/wander_skill.md", "features comes close (coverage {} by the 10-s rule)",
     "wander_skill", "methods.bc.close", str),
    ("docs/wander_skill.md", "| BC (the skill's features φ) | 5 min demo | {} |",
     "wander_skill", "methods.bc.table_head", str),
    # the default extraction from ten demonstrators (benchmarks/wander_styles.py)
    *[("docs/wander_skill.md", "{}", "wander_styles", f"table_rows.{i}", str) for i in range(10)],
    *[("docs/wander_skill.md", "{}", "wander_demonstrators", f"table_rows.{i}", str)
      for i in range(10)],
    # corrections by teleoperation (benchmarks/wander_corrections.py)
    ("docs/recording.md", "round 0 -> after the last round: {}.", "wander_corrections",
     "skill_medians", str),
    ("docs/recording.md", "does worse: {}; none meets", "wander_corrections", "bc_final", str),
    # PPO's learning curve (benchmarks/wander_ppo.py) and its time to the skill's level
    *[("docs/wander_skill.md", "{}", "wander_ppo", f"curve_rows.{i}", str) for i in range(11)],
    *[("docs/recording.md", "{}", "wander_collisions", f"table_rows.{i}", str) for i in range(27)],
    *[("docs/recording.md", "{}", "wander_collisions", f"escape_rows.{i}", str) for i in range(27)],
    ("docs/wander_skill.md", "PPO needs **{} environment steps", "wander_ppo",
     "to_skill_level.steps", str),
    ("README.md", "PPO needs {} k environment steps", "wander_ppo", "to_skill_level.steps_k",
     str),
    ("docs/wander_skill.md", "PPO's final point (1 M steps: {} /", "wander_ppo",
     "last.coverage", f3),
    ("docs/wander_skill.md", "* **the skill's ({} on this protocol)", "wander_ppo",
     "to_skill_level.level", str),
    ("docs/wander_skill.md", "on this protocol): {} steps", "wander_ppo", "to_skill_level.steps",
     str),
    ("docs/wander_skill.md", "steps, {} s of\n  training**", "wander_ppo",
     "to_skill_level.train_wall_s", str),
    ("docs/wander_skill.md", "Budget **1 M environment steps** ({} with", "wander_ppo",
     "last.steps", _thousands),
    ("docs/wander_skill.md", "rollouts): **{} s", "wander_ppo", "last.train_wall_s",
     lambda v: f"{v:.0f}"),
    ("docs/wander_skill.md", "| PPO, 1 M steps | {} env steps |", "wander_skill",
     "methods.ppo.env_steps", _thousands),
    # the FingerPress pressing primitive (benchmarks/finger_skill.py; the operator's ± is over
    # its 5 starts, not saved in the summary)
    ("docs/skills.md", "| peak normal force | {} ±", "finger_skill", f"{FS}.skill_peak_N.0", f2),
    ("docs/skills.md", "| mean normal force in contact | {} ±", "finger_skill",
     f"{FS}.skill_mean_in_contact_N.0", f2),
    ("docs/skills.md", "| share of steps in contact | {} |", "finger_skill",
     f"{FS}.skill_contact_share.0", f2),
    ("docs/skills.md", "N | {} ± 1.14 N |", "finger_skill", f"{FS}.operator_peak_N.0", f2),
    ("docs/skills.md", "N | {} ± 1.60 N |", "finger_skill", f"{FS}.operator_mean_in_contact_N.0",
     f2),
    ("docs/skills.md", "The skill touched in {} of", "finger_skill", "skill_contact_replays.0",
     count),
    # the GUI frame rate (benchmarks/gui_frame_rate.py)
    *[("README.md", text, "gui_frame_rate", f"summary.sfm_envs/{env}-v0.{setting}.fps.median", f1)
      for text, env, setting in (("draws {} / 61.5", "PumaWrist", "old"),
                                 ("/ {} / 79.4 frames per second", "Wander", "old"),
                                 ("draws 78.9 / 61.5 / {} frames", "FingerPress", "old"),
                                 ("and {} / 246.3 / 236.5 with the new", "PumaWrist", "new"),
                                 ("and 244.3 / {} / 236.5", "Wander", "new"),
                                 ("/ 246.3 / {} with the new", "FingerPress", "new"))],
    # the fingertips' collaborative claim (benchmarks/finger_collaborative.py)
    ("docs/design.md", "| SfM, 1 kg | {}±", "finger_collaborative",
     f"{FC}.SfM 1 kg.mean.0.3", f4),
    ("docs/design.md", "| collaborative | {}±", "finger_collaborative",
     f"{FC}.collab\\..mean.0.3", f4),
    ("docs/design.md", "| collaborative + tare sweep | {}±", "finger_collaborative",
     f"{FC}.collab\\. + tare sweep.mean.0.3", f4),
    ("docs/design.md", "single-mass SfM at 15-30 N is +{}±", "finger_collaborative",
     f"{FC}.15-30 collab\\. + tare sweep - SfM 1 kg.mean.0", f4),
    ("docs/design.md", "sensors are better in {} of 5 pairs", "finger_collaborative",
     f"{FC}.15-30 collab\\. + tare sweep - SfM 1 kg.both_better", count),
    # the wrist calibration (demos/calibrate_wrist.py's report.json, copied by make figures)
    *[("README.md", "{}", "calibrate_wrist", f"table1_rows.{load.replace('.', chr(92) + '.')}"
       f"/{method}", str)
      for load in ("9.26", "25.24") for method in ("ls", "sfm", "sfm_comp")],
    ("README.md", "at a 7 cm arm the frame-free error is {} N", "calibrate_wrist",
     "dynamics.0.frame_free_plain", lambda v: f"{v:.4f}"),
    ("README.md", "there, {} N at 1 rad/s", "calibrate_wrist", "dynamics.1.frame_free_plain", f3),
    ("README.md", "compensated, 2 rad/s reaches {} N", "calibrate_wrist",
     "dynamics.2.frame_free_compensated", f3),
    # in situ (benchmarks/insitu.py)
    ("docs/insitu.md", "the statistics are {} B", "insitu", "statistics_bytes",
     lambda v: f"{v:,d}"),
    ("docs/insitu.md", "`bias+comp h=10s` median {}x", "insitu", "tracked.median_ratio", f2),
    ("docs/insitu.md", "{} % of chunks within 2x", "insitu", "tracked.within_2x", pct),
    ("docs/insitu.md", "worst chunk {}x", "insitu", "tracked.max_ratio", f2),
    ("docs/insitu.md", "met: {} N in the first 10 minutes", "insitu", "one_off_first_10min", f2),
    ("docs/insitu.md", "{} N in the last 10", "insitu", "one_off_last_10min", f2),
    ("docs/insitu.md", "{} s wall in the saved\nresult", "insitu", "wall_s", lambda v: f"{v:.0f}"),
    ("docs/insitu.md", "the pickled calibrator {} kB", "insitu", "memory",
     lambda rows: f"{min(min(r[1].values()) for r in rows) / 1000:.1f}-"
                  f"{max(max(r[1].values()) for r in rows) / 1000:.1f}"),
    ("docs/insitu.md", "has {}x over 3\nruns", "insitu", "throughput_runs",
     lambda runs: f"{min(r['ratio'] for r in runs):.1f}-{max(r['ratio'] for r in runs):.1f}"),
]

# results made before provenance was kept: name -> where they came from (not checked for age)
# (none since wander_ppo was re-run with provenance on 2026-12-23; its curve was identical)
LEGACY: dict[str, str] = {}


def _derived(name: str, data: dict[str, Any]) -> dict[str, Any]:
    """Figures the docs quote that are counts of saved per-episode values."""
    if name == "calibrate_wrist":  # the README's Table 1 rows, as demos/wrist_report prints them
        labels = {"ls": "LS", "sfm": "SFM", "sfm_comp": "SFM+comp"}
        loads = list(data["table1"])
        data["table1_rows"] = {}
        for load in loads:
            for method, label in labels.items():
                r = data["table1"][load][method]
                t = data["time_s"]["ls" if method == "ls" else "sfm"] / 60
                minutes = f" {t:.1f}" if load == loads[0] else ""
                data["table1_rows"][f"{load}/{method}"] = (
                    f"{float(load):.2f} | {label} | {r['mean']:.3f} {r['error_pct']:.2f} "
                    f"{r['acc']:.4f}{minutes} |")
    if name == "wander_ppo":  # docs/wander_skill.md section 4: the curve's table, row by row
        data["curve_rows"] = [
            f"| {_thousands(p['steps'])} | {p['train_wall_s']:.0f} | {p['coverage']:.3f} | "
            f"{p['collisions_per_minute']:.2f} | {p['stalled_fraction']:.3f} | "
            f"{p['stuck_fraction']:.3f} | "
            f"{'-' if p['escape_median'] is None else format(p['escape_median'], '.1f')} |"
            for p in data["curve"]]
        level = _load("wander_skill")["methods"]["skill"]["on_ppo_eval_protocol"]
        # the rule of benchmarks/wander_skill.time_to_reach (importing it loads the simulator)
        hit = next(p for p in data["curve"] if p["coverage"] >= level["coverage"]
                   and p["stuck_fraction"] <= level["stuck_fraction"])
        data["to_skill_level"] = {"steps": _thousands(hit["steps"]),
                                  "steps_k": f"{hit['steps'] / 1000:.0f}",
                                  "train_wall_s": round(hit["train_wall_s"]),
                                  "level": f"coverage {level['coverage']:.3f}, stuck "
                                           f"{level['stuck_fraction']:.3f}"}
        data["last"] = data["curve"][-1]
    if name == "wander_collisions":  # docs/recording.md: where the corrected skills collide
        data["table_rows"] = [_collision_row(c) for c in data["controllers"]]
        data["escape_rows"] = [_escape_row(c) for c in data["controllers"]]
    if name == "wander_styles":  # docs/wander_skill.md section 5: the item-2 table, row by row
        data["table_rows"] = [_style_row(d) for d in data["demos"]]
    if name == "wander_demonstrators":  # each demonstrator beside its skill (wander_styles)
        skills = {d["style"]: d["summary"] for d in _load("wander_styles")["demos"]}
        data["table_rows"] = [
            f"| {e['style']} | {m['coverage']:.3f} | {m['collisions_per_minute']:.2f} | "
            f"{100 * m['stalled_fraction']:.2f} % | {100 * m['stuck_fraction_10s']:.2f} % | "
            f"{skills[e['style']]['coverage'] / m['coverage']:.2f} | "
            f"{skills[e['style']]['collisions_per_minute'] / m['collisions_per_minute']:.2f} |"
            for e in data["styles"] for m in [e["summary"]]]
    if name == "wander_corrections":  # docs/recording.md: over the ten demonstrations, as the
        # benchmark prints them ("final KEY: median ..., range ...")
        def per_demo(kind: str, r: int) -> dict[str, np.ndarray]:
            return {k: np.array([j["rounds"][r]["summary"][k] for j in data["jobs"]
                                 if j["kind"] == kind])
                    for k in ("coverage", "collisions_per_minute", "stuck_fraction_10s",
                              "stalled_fraction")}

        first, last, bc = per_demo("skill", 0), per_demo("skill", -1), per_demo("bc", -1)
        m0 = {k: np.median(v) for k, v in first.items()}
        m1 = {k: np.median(v) for k, v in last.items()}
        data["skill_medians"] = (
            f"coverage {m0['coverage']:.3f} -> {m1['coverage']:.3f}, collisions "
            f"{m0['collisions_per_minute']:.2f} -> {m1['collisions_per_minute']:.2f} per minute, "
            f"stuck (10 s) {100 * m0['stuck_fraction_10s']:.1f} % -> "
            f"{100 * m1['stuck_fraction_10s']:.1f} %, stalled "
            f"{100 * m0['stalled_fraction']:.1f} % -> {100 * m1['stalled_fraction']:.1f} %")
        cov, stuck, coll = bc["coverage"], bc["stuck_fraction_10s"], bc["collisions_per_minute"]
        data["bc_final"] = (
            f"final coverage {cov.min():.3f}-{cov.max():.3f}, stuck (10 s) "
            f"{100 * stuck.min():.1f}-{100 * stuck.max():.1f} %, collisions "
            f"{coll.min():.2f}-{coll.max():.2f} per minute")
    if name == "wander_skill":
        s = data["methods"]["skill"]
        steps = round(data["minutes"] * 60 / 0.05)
        s["summary"]["stalled_steps"] = round(sum(e["stalled_fraction"] * steps
                                                  for e in s["episodes"]))
        b = data["methods"]["bc"]["summary"]
        data["methods"]["bc"]["close"] = (
            f"{b['coverage']:.3f}, {b['collisions_per_minute']:.2f} collisions per minute, "
            f"stuck {100 * b['stuck_fraction_10s']:.1f} %")
        for m, bold in (("skill", "**"), ("bc", "")):  # the methods table: wall s, coverage
            r = data["methods"][m]
            r["table_head"] = (f"{r['train_wall_s']:.0f} | {bold}{r['summary']['coverage']:.3f}"
                               f"{bold}")
    return data


def _collision_row(c: dict[str, Any]) -> str:
    """A controller's row of the collisions table (``benchmarks/wander_collisions.py``)."""
    s = c["summary"]
    z = s["per_minute_by_zone"]

    def f(v: float | None) -> str:
        return "-" if v is None else f"{v:.2f}"

    return (f"| {c['label']} | {s['collisions_per_minute']:.2f} | {z['front']:.2f} | "
            f"{z['side']:.2f} | {z['back']:.2f} | {s['approaches_per_minute']:.2f} | "
            f"{s['approach_collided_share']:.2f} | {f(s['front_median_v_before'])} | "
            f"{f(s['side_median_v_before'])} | {f(s['side_median_front_before'])} |")


def _escape_row(c: dict[str, Any]) -> str:
    """A controller's row of the escapes table (``benchmarks/wander_collisions.py``)."""
    e = c["summary"]["escapes"]

    def f(key: str) -> str:
        return "-" if e[key] is None else f"{e[key]:.2f}"

    return (f"| {c['label']} | {e['n']} | {f('median')} | {f('cruise_only_share')} | "
            f"{f('cruise_only_median')} | {f('escaping_median')} | {f('to_back_median')} | "
            f"{f('back_median')} | {f('turn_median')} | {f('drive_median')} | "
            f"{f('v_drive_median')} |")


def _style_row(d: dict[str, Any]) -> str:
    """A demonstration's row of the item-2 table, up to its escape median."""
    f, s = d["style_fields"], d["summary"]
    esc = "nan" if s["escape_median"] is None else f"{s['escape_median']:.1f}"
    return (f"| {d['style']} | {f['cruise']:.2f} | {f['delay_steps']} | {f['turn_preference']} | "
            f"{f['jam_time']:.1f} | {d['escapes']} ({d['by_jam_rule']}) | {s['coverage']:.3f} | "
            f"{s['collisions_per_minute']:.2f} | {100 * s['stalled_fraction']:.2f} % | "
            f"{100 * s['stuck_fraction_10s']:.2f} % | {esc} |")


@functools.cache
def _load(name: str) -> dict[str, Any]:
    """A result's figures with the derived ones, read once per session (122 checks read 15
    files; the parametrised tests only read what this returns)."""
    path = RESULTS / f"{name}.json"
    if not path.is_file():  # not produced yet on this checkout: nothing to compare
        pytest.skip(f"{path.relative_to(ROOT)} missing: run the benchmark (docs/figures.md)")
    doc = json.loads(path.read_text())
    data = doc["data"] if "data" in doc and "provenance" in doc else doc
    return _derived(name, data)


def _get(data: Any, path: str) -> Any:
    keys = [k.replace("\0", ".") for k in path.replace("\\.", "\0").split(".")]
    for k in keys:
        data = data[int(k)] if isinstance(data, list) else data[k]
    return data


@pytest.mark.parametrize(("doc", "text", "name", "path", "fmt"), FIGURES,
                         ids=[f"{f[0]}:{f[2]}:{f[3]}" for f in FIGURES])
def test_quoted_figure_matches_its_result(doc: str, text: str, name: str, path: str,
                                          fmt: Callable[[Any], str]) -> None:
    quoted = text.format(fmt(_get(_load(name), path)))
    body = " ".join((ROOT / doc).read_text().split())
    assert " ".join(quoted.split()) in body, (
        f"{doc} should say {quoted!r} (benchmarks/results/{name}.json, {path})")


@pytest.mark.parametrize("path", sorted(RESULTS.glob("*.json")), ids=lambda p: p.stem)
def test_results_are_current(path: Path) -> None:
    doc = json.loads(path.read_text())
    if "provenance" not in doc:
        assert path.stem in LEGACY, (f"{path.name} has no provenance: save it with "
                                     "benchmarks/_results.save_result")
        pytest.skip(f"legacy result: {LEGACY[path.stem]}")
    prov = doc["provenance"]
    assert not prov["smoke"], f"{path.name} is a --smoke result"
    during = prov.get("changed_during_run", [])
    if during:  # a caveat, not a failure: the hashes are those at the end of the run
        warnings.warn(f"{path.name}: {during} changed while it ran (its hashes are those at the "
                      f"end; the run may have used older code): re-run `{prov['command']}` on "
                      "a quiet checkout to clear it", stacklevel=1)
    changed = stale(doc)
    assert not changed, (f"{path.name} is older than the code it measures ({changed} changed "
                         f"since commit {prov['commit'][:10]}): re-run `{prov['command']}`"
                         + (" and copy its report.json here (make figures does both)"
                            if path.stem == "calibrate_wrist" else ""))
