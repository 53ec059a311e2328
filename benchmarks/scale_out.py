"""Scale-out (issue 20): recording and evaluation on 1 and 2 workers, local processes and Ray.

Records ``--episodes`` scripted Wander-v0 episodes of ``--steps`` steps (``record(workers=)``,
what ``sfm-record --workers N`` / ``--ray`` runs) and scores a skill (a library extracted from
one demonstration of as many steps) over ``--arenas`` arenas (``wander_skills.evaluate(workers=)``),
each with 1 and ``--workers`` workers on local processes and on a local Ray started here with
that many CPUs; checks that every run gives the serial results (the datasets equal observation
for observation, the same evaluation figures) and prints the speed-ups, which are ratios within
this one run. Ray's costs: the start-up of a local Ray (``ray.init``) and the cost of a task
(empty tasks, one after another and all at once). The load average before and after is kept
with the result: on a shared machine the ratios measure the other jobs too.

Usage: ``nice python -m benchmarks.scale_out`` (about 200 k environment steps; minutes),
``--smoke`` (tiny, no Ray), ``--no-ray``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

# run as a script, this folder is first on sys.path and its primordial.py would shadow the package
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(_HERE.parent))

from benchmarks._results import add_arguments, save_result  # noqa: E402

NAME = "scale_out"
# the evaluation scores a library extracted here: its figures follow the extraction and the env
DEPENDS_ON = ["sfm_envs/parallel.py", "sfm_envs/recording/record.py", "sfm_envs/envs/wander",
              "sfm_envs/operators", "sfm_envs/sim.py", "primordial", "sfm_toolkit/skills.py",
              "sfm_toolkit/wander_skills.py"]
ENV = "sfm_envs/Wander-v0"


def record_run(root: Path, name: str, episodes: int, steps: int, workers: int,
               ray: str | None) -> tuple[str, float]:
    """One recording; its dataset id and wall-clock seconds."""
    from sfm_envs.recording.record import record

    ds = f"bench/scale-out/{name}-v0"
    t0 = time.perf_counter()
    record(ENV, ds, episodes=episodes, seed=0, data_path=root, max_episode_steps=steps,
           progress=False, workers=workers, ray=ray, stream=open(os.devnull, "w"))  # noqa: SIM115
    return ds, time.perf_counter() - t0


def demo_skill(root: Path, steps: int) -> Any:
    """The skill: a library extracted (Wander recipe) from one demonstration of ``steps``
    steps with the demonstration seed of ``docs/wander_skill.md``."""
    from sfm_envs.recording.record import record
    from sfm_toolkit.skills import extract
    from sfm_toolkit.wander_skills import DEMO_SEED

    record(ENV, "bench/scale-out/demo-v0", seed=DEMO_SEED, data_path=root,
           max_episode_steps=steps, progress=False, stream=open(os.devnull, "w"))  # noqa: SIM115
    return extract(["bench/scale-out/demo-v0"], data_path=root).library


def same_datasets(root: Path, a: str, b: str) -> bool:
    """Whether two datasets hold the same episodes, observation for observation."""
    import minari

    from sfm_envs.recording.common import minari_path

    with minari_path(root):
        da, db = minari.load_dataset(a), minari.load_dataset(b)
        if da.total_episodes != db.total_episodes:
            return False
        for ea, eb in zip(da.iterate_episodes(), db.iterate_episodes(), strict=True):
            if not (np.array_equal(ea.actions, eb.actions) and all(
                    np.array_equal(ea.observations[k], eb.observations[k])
                    for k in ea.observations)):
                return False
    return True


def same_figures(a: dict[str, float], b: dict[str, float]) -> bool:
    """Whether two evaluation summaries are equal (NaN equal to NaN: no escapes)."""
    return a.keys() == b.keys() and all(
        np.array_equal(a[k], b[k], equal_nan=True) for k in a)


def evaluate_run(library: Any, arenas: int, steps: int, workers: int,
                 ray: str | None) -> tuple[dict[str, float], float]:
    """The skill scored over ``arenas`` arenas; the summary and wall-clock seconds."""
    from sfm_toolkit.wander_skills import evaluate

    t0 = time.perf_counter()
    summary, _, _ = evaluate(library.policy, list(range(arenas)), steps, workers=workers,
                             ray=ray)
    return summary, time.perf_counter() - t0


def _nothing(x: int) -> int:
    return x


def ray_costs(n_cpus: int, n_tasks: int = 40) -> dict[str, float]:
    """``ray.init`` of a local Ray with ``n_cpus`` CPUs, and empty tasks' cost (ms each)."""
    import ray

    from sfm_envs.parallel import run_tasks

    t0 = time.perf_counter()
    ray.init(num_cpus=n_cpus, log_to_driver=False, configure_logging=False)
    start = time.perf_counter() - t0
    t0 = time.perf_counter()
    run_tasks(_nothing, [0], ray="local")
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    for i in range(n_tasks // 4):
        run_tasks(_nothing, [i], ray="local")
    one = (time.perf_counter() - t0) / (n_tasks // 4)
    t0 = time.perf_counter()
    run_tasks(_nothing, list(range(n_tasks)), ray="local")
    batch = (time.perf_counter() - t0) / n_tasks
    return {"init_s": start, "first_task_s": first, "task_alone_ms": 1e3 * one,
            "task_in_batch_ms": 1e3 * batch}


def run_engine(engine: str, workers: int, a: argparse.Namespace, root: Path,
               library: Any) -> dict[str, Any]:
    """Record and evaluate with ``workers`` workers on ``engine`` (``local`` or ``ray``)."""
    out: dict[str, Any] = {}
    if engine == "ray":
        import ray

        out["ray_costs"] = ray_costs(workers)
    address = "local" if engine == "ray" else None
    n = 1 if engine == "ray" else workers
    ds, out["record_s"] = record_run(root, f"{engine}{workers}", a.episodes, a.steps, n, address)
    out["dataset"] = ds
    out["eval"], out["eval_s"] = evaluate_run(library, a.arenas, a.steps, n, address)
    if engine == "ray":
        ray.shutdown()
    print(f"{time.strftime('%H:%M:%S')} {engine:5s} {workers} worker(s): record "
          f"{out['record_s']:7.1f} s, evaluate {out['eval_s']:7.1f} s", flush=True)
    return out


def main() -> None:
    p = add_arguments(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    p.add_argument("--episodes", type=int, default=8)
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--arenas", type=int, default=8)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--no-ray", action="store_true", help="local processes only")
    a = p.parse_args()
    if a.smoke:
        a.episodes, a.steps, a.arenas, a.no_ray = 2, 60, 2, True
    engines = ["local"] + ([] if a.no_ray else ["ray"])
    load0 = os.getloadavg()[0]
    print(f"{a.episodes} Wander episodes of {a.steps} steps, {a.arenas} arenas; "
          f"load average {load0:.1f}, {os.cpu_count()} CPUs", flush=True)
    with tempfile.TemporaryDirectory(prefix="scale-out-") as tmp:
        root = Path(tmp)
        runs: dict[str, dict[str, Any]] = {}
        ds1, t1 = record_run(root, "serial", a.episodes, a.steps, 1, None)
        library = demo_skill(root, a.steps)
        ev1, e1 = evaluate_run(library, a.arenas, a.steps, 1, None)
        print(f"{time.strftime('%H:%M:%S')} serial 1 worker : record {t1:7.1f} s, evaluate "
              f"{e1:7.1f} s", flush=True)
        for engine in engines:
            for w in ([1, a.workers] if engine == "ray" else [a.workers]):
                r = run_engine(engine, w, a, root, library)
                r["same_dataset"] = same_datasets(root, ds1, r.pop("dataset"))
                r["same_eval"] = same_figures(r.pop("eval"), ev1)
                r["record_speedup"], r["eval_speedup"] = t1 / r["record_s"], e1 / r["eval_s"]
                runs[f"{engine}{w}"] = r
    load1 = os.getloadavg()[0]
    if "ray1" in runs:  # Ray's own ratio: 2 CPUs against 1 CPU of the same engine
        for key in ("record", "eval"):
            runs[f"ray{a.workers}"][f"{key}_speedup_vs_ray1"] = (
                runs["ray1"][f"{key}_s"] / runs[f"ray{a.workers}"][f"{key}_s"])
    report(runs, a, load0, load1)
    bad = [k for k, r in runs.items() if not (r["same_dataset"] and r["same_eval"])]
    data = {"episodes": a.episodes, "steps": a.steps, "arenas": a.arenas,
            "workers": a.workers, "serial": {"record_s": t1, "eval_s": e1, "eval": ev1},
            "runs": runs, "load_before": load0, "load_after": load1, "cpus": os.cpu_count()}
    save_result(NAME, data, DEPENDS_ON, a)
    if bad:
        raise SystemExit(f"results differ from the serial ones on: {bad}")


def report(runs: dict[str, dict[str, Any]], a: argparse.Namespace, load0: float,
           load1: float) -> None:
    """The speed-ups of 2 workers over 1 on each engine, the checks, and Ray's costs."""
    print(f"\n{a.workers} workers against 1 (load average {load0:.1f} -> {load1:.1f}):")
    for k, r in runs.items():
        if "record_speedup_vs_ray1" in r:
            ratio = (f"record {r['record_speedup_vs_ray1']:.2f}x, evaluate "
                     f"{r['eval_speedup_vs_ray1']:.2f}x (Ray {a.workers} CPUs vs Ray 1 CPU); "
                     f"over serial {r['record_speedup']:.2f}x, {r['eval_speedup']:.2f}x")
        elif k.startswith("ray"):
            ratio = (f"Ray on 1 CPU over serial: record {r['record_speedup']:.2f}x, evaluate "
                     f"{r['eval_speedup']:.2f}x")
        else:
            ratio = (f"record {r['record_speedup']:.2f}x, evaluate {r['eval_speedup']:.2f}x "
                     "(over serial)")
        print(f"  {k:7s} {ratio}; same dataset {r['same_dataset']}, same figures "
              f"{r['same_eval']}")
        if "ray_costs" in r:
            c = r["ray_costs"]
            print(f"          Ray start-up {c['init_s']:.1f} s, first task {c['first_task_s']:.2f}"
                  f" s, a task alone {c['task_alone_ms']:.1f} ms, in a batch "
                  f"{c['task_in_batch_ms']:.1f} ms")


if __name__ == "__main__":
    main()
