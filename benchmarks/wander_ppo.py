"""PPO (Stable-Baselines3) on ``sfm_envs/Wander-v0``'s own reward, with its learning curve as data.

Training: ``make_vec_env`` with ``--n-envs`` (default 2, one per core) ``SubprocVecEnv``
workers, each a ``Wander-v0`` with a new seeded arena at every reset (``arena_seed=None``) and
episodes of ``--train-minutes`` simulated minutes; ``MultiInputPolicy`` on the whole observation
dict (ranges, wheel speeds, bump, stall flag: what the learned skill sees, nothing privileged);
SB3's default PPO hyper-parameters; torch on one thread.

Learning curve: every ``--eval-every`` environment steps (and at 0), ``learn`` stops and the
deterministic policy is run in the same process on the fixed held-out arenas ``--eval-arenas``
(never drawn in training with any practical probability: training arenas are drawn from
``[0, 2^31)``) for ``--eval-minutes`` each, scored with ``sfm_envs.envs.wander.metrics``.
After every evaluation the curve is written to ``--out`` (JSON: one point per evaluation with
the environment steps, the training wall-clock time excluding evaluations, and coverage,
collisions/min, stalled and stuck fractions, escape median) and the model to ``--model``
(``.zip``), so a partial run is usable. ``--resume`` continues from both.

The teacher's level on the same evaluation protocol is stored in the JSON (``reference``), so
the curve can be read against it; ``benchmarks/wander_skill.py`` adds the learned skill's.

Usage: ``nice python benchmarks/wander_ppo.py [--steps 1000000] [--eval-every 100000]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import sfm_envs  # noqa: F401
from sfm_envs.operators import make_operator
from sfm_toolkit.wander_skills import ENV_ID, evaluate, make_training_env, steps_for_minutes

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks._results import add_arguments, provenance, results_dir, save_result  # noqa: E402

DEPENDS_ON = ["sfm_envs/envs/wander", "sfm_envs/operators", "sfm_envs/sim.py",
              "sfm_toolkit/wander_skills.py"]

EVAL_KEYS = ("coverage", "collisions_per_minute", "stalled_fraction", "stuck_fraction",
             "escape_median", "jams_per_episode", "unescaped")


def _point(summary: dict[str, float]) -> dict[str, float]:
    return {k: (None if isinstance(summary[k], float) and not np.isfinite(summary[k])
                else summary[k]) for k in EVAL_KEYS}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1_000_000, help="budget, env steps")
    parser.add_argument("--eval-every", type=int, default=100_000)
    parser.add_argument("--eval-arenas", type=int, nargs="+", default=[900, 901, 902])
    parser.add_argument("--eval-minutes", type=float, default=1.5)
    parser.add_argument("--train-minutes", type=float, default=2.0)
    parser.add_argument("--n-envs", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="benchmarks/results/wander_ppo.json")
    parser.add_argument("--model", default="out/wander_ppo/ppo_wander.zip")
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--throughput", type=int, default=0, metavar="STEPS",
                        help="only measure vec-env steps/s (random actions) at 1 and 2 "
                             "subprocess workers, STEPS per worker, and exit")
    add_arguments(parser)
    args = parser.parse_args()
    if args.smoke:
        folder = results_dir(args) or Path(tempfile.mkdtemp(prefix="wander_ppo_smoke"))
        args.out, args.model = str(folder / "wander_ppo.json"), str(folder / "ppo_wander.zip")
        args.steps, args.eval_every, args.eval_arenas, args.n_envs = 64, 64, [900], 1
        args.eval_minutes = args.train_minutes = 0.05
        args.throughput = args.throughput and 20
    elif args.results_dir:
        args.out = str(Path(args.results_dir) / "wander_ppo.json")
    if args.throughput:
        throughput(args.throughput, args.train_minutes, args, 1 if args.smoke else 3)
        return

    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    out, model_path = Path(args.out), Path(args.model)
    out.parent.mkdir(parents=True, exist_ok=True)
    model_path.parent.mkdir(parents=True, exist_ok=True)
    eval_steps = steps_for_minutes(args.eval_minutes)
    train_steps = steps_for_minutes(args.train_minutes)
    venv = make_training_env(args.n_envs, train_steps, args.seed)

    if args.resume and out.exists() and model_path.exists():
        data = json.loads(out.read_text())
        model = PPO.load(model_path, env=venv, device="cpu")
        train_wall = data["curve"][-1]["train_wall_s"]
        print(f"# resumed at {model.num_timesteps} steps", flush=True)
    else:
        # smoke: one 64-step rollout and one epoch (SB3's defaults collect 2048 steps and
        # train 10 epochs on them whatever total_timesteps says)
        tiny = dict(n_steps=64, batch_size=32, n_epochs=1) if args.smoke else {}
        model = PPO("MultiInputPolicy", venv, seed=args.seed, device="cpu", verbose=0, **tiny)
        train_wall = 0.0
        t0 = time.perf_counter()
        ref, _, _ = evaluate(lambda env: make_operator(env, "wander", seed=0), args.eval_arenas,
                             eval_steps, deterministic=False)
        data = {
            "env_id": ENV_ID, "algo": "PPO (SB3 defaults, MultiInputPolicy)",
            "n_envs": args.n_envs, "vec_env": "SubprocVecEnv", "seed": args.seed,
            "train_episode_steps": train_steps, "eval_arenas": args.eval_arenas,
            "eval_minutes": args.eval_minutes, "eval_every": args.eval_every,
            "budget_steps": args.steps, "host": platform.node(), "cpus": os.cpu_count(),
            "reference": {"teacher": _point(ref)}, "curve": [],
        }
        print(f"# teacher on the eval arenas: {_point(ref)} ({time.perf_counter() - t0:.0f} s)",
              flush=True)

    def record_point() -> None:
        t0 = time.perf_counter()
        s, _, _ = evaluate(lambda env: model, args.eval_arenas, eval_steps, deterministic=True)
        p = {"steps": int(model.num_timesteps), "train_wall_s": round(train_wall, 1),
             "eval_wall_s": round(time.perf_counter() - t0, 1),
             "load_avg_1min": os.getloadavg()[0], **_point(s)}
        data["curve"].append(p)
        data["budget_steps"] = max(data["budget_steps"], args.steps)
        data["provenance"] = provenance(DEPENDS_ON, smoke=args.smoke)
        tmp = out.with_suffix(".tmp")
        tmp.write_text(json.dumps(data, indent=1))
        tmp.replace(out)
        model.save(model_path)
        print(json.dumps(p), flush=True)

    if not data["curve"]:
        record_point()
    while model.num_timesteps < args.steps:
        chunk = min(args.eval_every, args.steps - model.num_timesteps)
        t0 = time.perf_counter()
        model.learn(total_timesteps=chunk, reset_num_timesteps=False)
        train_wall += time.perf_counter() - t0
        record_point()
    venv.close()
    print(f"# done: {model.num_timesteps} steps, {train_wall:.0f} s training wall clock")


def throughput(steps: int, train_minutes: float, args: argparse.Namespace,
               repeats: int = 3) -> None:
    """Env steps/s of ``SubprocVecEnv`` with 1 and 2 workers (and one plain env), random
    actions, resets included as they come; best of ``repeats``; with the load average."""
    import gymnasium as gym

    out = {"load_avg_before": os.getloadavg(), "steps_per_worker": steps, "results": {}}
    episode = steps_for_minutes(train_minutes)
    rng = np.random.default_rng(0)
    env = gym.make(ENV_ID, max_episode_steps=episode)
    env.reset(seed=0)
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            _, _, te, tr, _ = env.step(rng.uniform(-1, 1, 2))
            if te or tr:
                env.reset()
        rates.append(steps / (time.perf_counter() - t0))
    env.close()
    out["results"]["single env, same process"] = max(rates)
    out["runs"] = {"single env, same process": rates}
    for n in (1, 2):
        venv = make_training_env(n, episode, seed=0)
        venv.reset()
        rates = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _ in range(steps):
                venv.step(rng.uniform(-1, 1, (n, 2)).astype(np.float32))
            rates.append(n * steps / (time.perf_counter() - t0))
        venv.close()
        out["results"][f"SubprocVecEnv x{n}"] = max(rates)
        out["runs"][f"SubprocVecEnv x{n}"] = rates
    out["load_avg_after"] = os.getloadavg()
    for k, v in out["results"].items():
        r = out["runs"][k]
        print(f"{k:<28} {v:8.0f} env steps/s (best of {len(r)}; range {min(r):.0f}-{max(r):.0f})")
    print(f"load average (1, 5, 15 min) before {tuple(round(x, 1) for x in out['load_avg_before'])}"
          f", after {tuple(round(x, 1) for x in out['load_avg_after'])} on {os.cpu_count()} CPUs")
    save_result("wander_vec_throughput", out, DEPENDS_ON, args)


if __name__ == "__main__":
    main()
