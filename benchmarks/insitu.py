"""In-situ calibration of a drifting wrist sensor from the robot's everyday motion.

Run: ``nice python benchmarks/insitu.py [--hours 1] [--seed 0] [--bias-walk 0.002] [--out DIR]``
(one simulated hour is 180,000 PumaWrist-v0 steps: a few minutes on a free machine).

The run: ``PumaWrist-v0`` (``task="calibrate"``, its 1 kg payload at 0.1 m standing in for the
tool; tool + adapter weigh 10.8 N) with ``sensor_drift`` on: the bias drifts by ``--bias-rate``
of full scale per hour (default 5 %) plus a random walk, the gains by a 0.5 % temperature-like
cycle. Cycles of ``--free`` s of free-space moves in varied orientations (the scripted
``CalibrateOperator``, tilt sweep ``--sweep`` s, spin 0.5 rad/s) alternate with ``--task`` s
where the robot holds still (the contact tasks; contact itself is not simulated, and the still
samples are streamed too: thin data that the calibrators must not be degraded by).

Estimates, evaluated against the recorded true wrench on each 5 s chunk *before* it is streamed
(prediction into the future, never in-sample):

* ``one-off``: ``ShapeFromMotionCalibrator().fit`` (maximum likelihood) on the first
  ``--warmup`` s of free motion, with the known loads;
* ``stream``: ``partial_fit`` on every chunk, no forgetting;
* ``stream h=..``: ``partial_fit`` with forgetting half-lives ``--half-lives`` (s);
* ``comp h=..``: the same with ``lag_compensation`` (bias ``2 z0(h) - z0(2h)``);
* ``bias h=..`` / ``bias+comp h=..``: the shape on ``--shape-half-life`` (s), the bias on its own
  stream with the half-lives ``--bias-half-lives`` (without / with lag compensation);
* ``noise floor``: the sensor's true (drifted) 3-DOF calibration at the tool's arm applied to the
  same readings: the error of a perfect linear calibration (noise and quantization).

Known loads (orient and scale): the six 5-sample averages of the warm-up readings nearest ±x,
±y, ±z with their true forces (exact references), given to every estimate at the start.

Printed: the error over time (table), the half-life trade-off (effective samples against the
measured lag of the bias estimate and the error), the targets, the calibrator's memory against
samples seen and ``partial_fit`` throughput against ``Z.T @ Z`` on 10^5 x 8 chunks. Saved:
``out/insitu/error_vs_time.png`` and ``results.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._results import Capture, add_arguments, save_result  # noqa: E402
from calibration import ShapeFromMotionCalibrator  # noqa: E402
from calibration.streaming import MomentStatistics  # noqa: E402
from sfm_envs.envs.puma_wrist import PumaWristEnv  # noqa: E402
from sfm_envs.operators.puma import CalibrateOperator  # noqa: E402

DEPENDS_ON = ["calibration", "sfm_envs/envs/puma_wrist.py", "sfm_envs/operators",
              "sfm_envs/sensors.py", "sfm_envs/sim.py", "sfm_envs/robots"]

CHUNK_S = 5.0


def cross(r: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])


def true_force_calibration(env: PumaWristEnv) -> tuple[np.ndarray, np.ndarray]:
    """The drifted truth: ``C3 (3, p)`` for loads at the tool's centre of mass, ``z0 (p,)``."""
    S = env.sensor.true_shape
    X = cross(env.robot.distal_com)
    return np.linalg.pinv((S[:3] + X.T @ S[3:]).T), env.sensor.true_bias


def known_loads(Z: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Six 5-sample averages nearest ±x, ±y, ±z, with their true forces."""
    u = F / np.linalg.norm(F, axis=1, keepdims=True)
    Zk, Fk = [], []
    for axis in np.vstack([np.eye(3), -np.eye(3)]):
        idx = np.argsort(-(u @ axis))[:5]
        Zk.append(Z[idx].mean(axis=0))
        Fk.append(F[idx].mean(axis=0))
    return np.array(Zk), np.array(Fk)


def rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(e * e)))


def simulate(args: argparse.Namespace) -> dict:
    dt = 0.02
    drift = {"bias_rate": args.bias_rate, "bias_walk": args.bias_walk, "gain_drift": 0.005,
             "gain_period": 7200.0}
    env = PumaWristEnv(task="calibrate", sensor_seed=args.seed, sensor_drift=drift)
    op = CalibrateOperator(env, seed=args.seed, sweep_time=args.sweep)
    obs, _ = env.reset(seed=args.seed)
    n_steps = int(round(args.hours * 3600 / dt))
    chunk = int(round(CHUNK_S / dt))
    cycle = args.free + args.task
    streams = {"stream": ShapeFromMotionCalibrator(refine="none")}
    for h in args.half_lives:
        streams[f"stream h={h:g}s"] = ShapeFromMotionCalibrator(
            refine="none", half_life=h, sample_period=dt)
    for h in args.compensated:
        streams[f"comp h={h:g}s"] = ShapeFromMotionCalibrator(
            refine="none", half_life=h, sample_period=dt, lag_compensation=True)
    for h in args.bias_half_lives:
        for comp in (False, True):
            streams[f"{'bias+comp' if comp else 'bias'} h={h:g}s"] = ShapeFromMotionCalibrator(
                refine="none", half_life=args.shape_half_life, bias_half_life=h,
                sample_period=dt, lag_compensation=comp)
    names = list(streams)
    Z_all = np.empty((n_steps, env.sensor.n_gauges))
    F_all = np.empty((n_steps, 3))
    bias_all = np.empty((n_steps, env.sensor.n_gauges))
    floor_err = np.empty((n_steps, 3))
    moving = np.empty(n_steps, dtype=bool)
    rows: list[dict] = []
    one_off = None
    kl = None
    memory: list[tuple[int, dict]] = []
    held = {k: 0 for k in names}
    bias_err = {k: [] for k in names}
    t0 = time.perf_counter()
    zero = np.zeros(6, dtype=np.float32)
    warm = int(round(args.warmup / dt))
    for start in range(0, n_steps, chunk):
        stop = min(start + chunk, n_steps)
        for i in range(start, stop):
            t = i * dt
            free = (t % cycle) < args.free or t < args.warmup
            action = op.predict(obs, deterministic=True)[0] if free else zero
            obs, _, _, _, info = env.step(action)
            Z_all[i] = obs["gauges"]
            F_all[i] = info["wrench"][:3]
            bias_all[i] = info["sensor_bias"]
            moving[i] = free
        Z, F = Z_all[start:stop], F_all[start:stop]
        C3, _ = true_force_calibration(env)
        floor_err[start:stop] = (Z - bias_all[start:stop]) @ C3.T - F
        if stop <= warm:
            continue
        if one_off is None:  # the warm-up is over: the one-off calibration and the known loads
            kl = known_loads(Z_all[:warm], F_all[:warm])
            one_off = ShapeFromMotionCalibrator().fit(Z_all[:warm], known_loads=kl)
            for k in names:  # every stream starts from the warm-up data as well
                streams[k].partial_fit(Z_all[:warm], known_loads=kl)
        row = {"t": stop * dt, "moving": float(moving[start:stop].mean()),
               "floor": rms(floor_err[start:stop]), "one-off": rms(one_off.predict(Z) - F)}
        for k in names:
            est = streams[k]
            row[k] = rms(est.predict(Z) - F)
            e = est.calibration_.bias_ - bias_all[start]
            bias_err[k].append((start * dt, e))
            est.partial_fit(Z)
            held[k] += bool(est.diagnostics_["held"] or est.diagnostics_.get("bias_held"))
        rows.append(row)
        if stop in (warm + chunk * 2, 10**4, 5 * 10**4, 10**5) or stop == n_steps:
            memory.append((stop, {k: len(pickle.dumps(streams[k])) for k in names[:2]}))
        if args.verbose and len(rows) % 60 == 0:
            print(f"  t={row['t']:6.0f}s  {time.perf_counter() - t0:6.0f}s wall  floor "
                  f"{row['floor']:.4f}  one-off {row['one-off']:.4f}  "
                  + "  ".join(f"{k} {row[k]:.4f}" for k in names), flush=True)
    wall = time.perf_counter() - t0
    env.close()
    v = (bias_all[-1] - bias_all[0]) / (n_steps * dt)  # the drift's mean velocity (truth)
    return {"rows": rows, "names": names, "streams": streams, "held": held, "memory": memory,
            "Z": Z_all, "wall_s": wall, "steps": n_steps, "bias_err": bias_err,
            "bias_velocity": v, "bias_drift_counts": bias_all[-1] - bias_all[0],
            "full_scale_counts": env.sensor.full_scale_counts, "dt": dt}


def tradeoff(res: dict, args: argparse.Namespace) -> list[dict]:
    """Per estimate: effective samples, lag of the bias estimate behind the truth (s), errors."""
    v = res["bias_velocity"]
    vv = float(v @ v)
    rows = res["rows"]
    after = [r for r in rows if r["t"] >= args.warmup + args.settle]
    out = []
    for k in res["names"]:
        est = res["streams"][k]
        errs = [(t, e) for t, e in res["bias_err"][k] if t >= args.warmup + args.settle]
        E = np.array([e for _, e in errs])
        lag = float(-(E @ v).mean() / vv) if vv > 0 else float("nan")
        resid = E + lag * v
        ratio = np.array([r[k] / r["floor"] for r in after])
        fast = getattr(est, "stats_bias_", None) or est.stats_
        out.append({"estimate": k, "half_life_s": est.bias_half_life or est.half_life,
                    "effective_samples": float(fast.effective_samples),
                    "lag_s": lag, "bias_noise_counts": rms(resid),
                    "force_rms": rms(np.array([r[k] for r in after])),
                    "median_ratio": float(np.median(ratio)), "max_ratio": float(ratio.max()),
                    "within_2x": float(np.mean(ratio <= 2.0)), "held_updates": res["held"][k]})
    return out


def throughput(Z: np.ndarray, repeats: int = 5) -> dict:
    """``partial_fit`` on 10^5 x 8 chunks of the run's readings against ``Z.T @ Z``."""
    n = 100_000
    starts = [0, max(0, Z.shape[0] - n)] if Z.shape[0] >= n else [0]
    chunks = [np.ascontiguousarray(Z[s:s + n]) for s in starts]
    tg, tp, ts = [], [], []
    for _ in range(repeats):
        est = ShapeFromMotionCalibrator(refine="none")
        for c in chunks:
            a = time.perf_counter()
            _ = c.T @ c
            b = time.perf_counter()
            est.partial_fit(c)
            e = time.perf_counter()
            st = MomentStatistics(c.shape[1])
            st.update(c)
            f = time.perf_counter()
            tg.append(b - a)
            tp.append(e - b)
            ts.append(f - e)
    g, p, s = np.median(tg), np.median(tp), np.median(ts)
    return {"rows": chunks[0].shape[0], "gram_ms": g * 1e3, "partial_fit_ms": p * 1e3,
            "stats_update_ms": s * 1e3, "ratio": p / g, "stats_ratio": s / g,
            "samples_per_s": chunks[0].shape[0] / p,
            "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS", "default")}


def plot(res: dict, args: argparse.Namespace, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = res["rows"]
    t = np.array([r["t"] for r in rows]) / 60.0
    fig, ax = plt.subplots(figsize=(9, 4.8))
    ax.semilogy(t, [r["one-off"] for r in rows], label="one-off calibration at the start")
    ax.semilogy(t, [r["stream"] for r in rows], label="streaming, no forgetting")
    tracked = args.track
    plain = f"stream h={args.plain:g}s"
    ax.semilogy(t, [r[plain] for r in rows],
                label=f"streaming, half-life {args.plain:g} s")
    ax.semilogy(t, [r[tracked] for r in rows], label=f"streaming, {tracked}")
    floor = np.array([r["floor"] for r in rows])
    ax.semilogy(t, floor, "k", lw=0.8, label="noise floor (true calibration)")
    ax.semilogy(t, 2 * floor, "k:", lw=0.8, label="2x noise floor")
    ax.set_xlabel("time (min)")
    ax.set_ylabel("force error, rms per axis (N), per 5 s")
    ax.set_title(f"PumaWrist-v0, bias drift {100 * args.bias_rate:g} % of full scale per hour")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--bias-rate", type=float, default=0.05,
                    help="steady bias drift, fraction of full scale per hour")
    ap.add_argument("--bias-walk", type=float, default=0.002,
                    help="bias random walk, fraction of full scale per sqrt(hour)")
    ap.add_argument("--free", type=float, default=60.0, help="free-space seconds per cycle")
    ap.add_argument("--task", type=float, default=15.0, help="still seconds per cycle")
    ap.add_argument("--sweep", type=float, default=30.0, help="operator tilt sweep time, s")
    ap.add_argument("--warmup", type=float, default=60.0)
    ap.add_argument("--settle", type=float, default=240.0,
                    help="seconds after the warm-up before the targets are scored")
    ap.add_argument("--half-lives", type=float, nargs="+", default=[10, 30, 120, 300])
    ap.add_argument("--compensated", type=float, nargs="*", default=[20, 40],
                    help="half-lives (s) of lag-compensated streams")
    ap.add_argument("--shape-half-life", type=float, default=900.0,
                    help="half-life (s) of the shape for the streams with a bias half-life")
    ap.add_argument("--bias-half-lives", type=float, nargs="*", default=[5, 10],
                    help="bias half-lives (s): the bias on a stream of its own")
    ap.add_argument("--track", default=None,
                    help="the estimate plotted and scored, e.g. 'comp h=10s' (default: the "
                         "best median ratio)")
    ap.add_argument("--out", default="out/insitu")
    ap.add_argument("--verbose", action="store_true")
    ap.add_argument("--throughput-repeats", type=int, default=3,
                    help="throughput measured this many times (each a median of 5): the spread")
    add_arguments(ap)
    args = ap.parse_args(argv)
    if args.smoke:
        args.hours, args.warmup, args.settle, args.free, args.task, args.sweep = (
            0.04, 30.0, 30.0, 20.0, 5.0, 10.0)
        args.throughput_repeats = 1
        if args.out == ap.get_default("out"):
            args.out = "out/insitu_smoke"
    cap = Capture.start()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"simulating {args.hours:g} h ({int(args.hours * 180000)} steps) ...", flush=True)
    res = simulate(args)
    print(f"simulated {res['steps']} steps in {res['wall_s']:.0f} s wall "
          f"({res['steps'] / res['wall_s']:.0f} steps/s incl. streaming; shared machine)")
    drift = res["bias_drift_counts"]
    print(f"bias drift over the run: rms {rms(drift):.0f} counts = "
          f"{100 * rms(drift) / res['full_scale_counts']:.1f} % of full scale")
    trade = tradeoff(res, args)
    if args.track is None:
        best = min((r for r in trade if r["half_life_s"] is not None),
                   key=lambda r: r["median_ratio"])
        args.track = best["estimate"]
    plain = min((r for r in trade if r["estimate"].startswith("stream h=")),
                key=lambda r: r["median_ratio"])
    args.plain = plain["half_life_s"]
    tracked = args.track
    rows = res["rows"]
    print("\nforce error (rms per axis, N) over time, each 5 s chunk predicted before streaming;"
          " mean over 10-minute windows")
    cols = ["floor", "one-off", "stream", f"stream h={args.plain:g}s", tracked]
    print(f"{'t (min)':>9} | " + " | ".join(f"{c:>14}" for c in cols))
    edges = np.arange(0, args.hours * 3600 + 1, 600)
    for a, b in zip(edges[:-1], edges[1:], strict=False):
        sel = [r for r in rows if a < r["t"] <= b]
        if sel:
            print(f"{a / 60:4.0f}-{b / 60:<4.0f} | " + " | ".join(
                f"{rms(np.array([r[c] for r in sel])):14.4f}" for c in cols))
    print(f"\nhalf-life trade-off (after {args.warmup + args.settle:g} s; lag of the bias "
          "estimate behind the truth, measured against the drift velocity)")
    print(f"{'estimate':>16} | {'eff. samples':>12} | {'lag (s)':>8} | {'bias noise':>10} | "
          f"{'force rms':>9} | {'median x floor':>14} | {'max x floor':>11} | {'<=2x':>6} | "
          "held (shape or bias)")
    for r in trade:
        print(f"{r['estimate']:>16} | {r['effective_samples']:12.0f} | {r['lag_s']:8.1f} | "
              f"{r['bias_noise_counts']:10.2f} | {r['force_rms']:9.4f} | "
              f"{r['median_ratio']:14.2f} | {r['max_ratio']:11.2f} | "
              f"{100 * r['within_2x']:5.1f}% | {r['held_updates']}")
    print("  steady-state theory: effective samples 2h/ln2 = 2.885 h samples, lag h/ln2 = 1.443 h")
    late = [r for r in rows if r["t"] >= args.hours * 3600 - 600]
    early = [r for r in rows if r["t"] <= args.warmup + 600]
    tr = next(r for r in trade if r["estimate"] == tracked)
    one_early = rms(np.array([r["one-off"] for r in early]))
    one_late = rms(np.array([r["one-off"] for r in late]))
    floor_all = rms(np.array([r["floor"] for r in rows]))
    print("\ntargets")
    ok = tr["max_ratio"] <= 2.0
    print(f"  tracked ({tracked}) force error within 2x the noise floor after warm-up: "
          f"{'MET' if ok else 'NOT met'}: median {tr['median_ratio']:.2f}x, max "
          f"{tr['max_ratio']:.2f}x, {100 * tr['within_2x']:.1f} % of 5 s chunks within 2x "
          f"(floor {floor_all:.4f} N)")
    print(f"  one-off calibration degrades: {'MET' if one_late > 2 * one_early else 'NOT met'}:"
          f" {one_early:.4f} N in the first 10 min, {one_late:.4f} N in the last 10 min")
    print("\nmemory held by the calibrator (pickled bytes) against samples seen")
    for n, m in res["memory"]:
        print(f"  {n:>8} samples: " + ", ".join(f"{k} {v} B" for k, v in m.items()))
    sizes = [m["stream"] for _, m in res["memory"]]
    nbytes = res["streams"]["stream"].stats_.nbytes
    print(f"  flat: {'MET' if sizes[-1] <= 1.05 * sizes[0] else 'NOT met'} "
          f"({min(sizes)}-{max(sizes)} B: the statistics are {nbytes} B whatever the samples; "
          "the rest is diagnostics, e.g. the text of a hold reason)")
    tps = [throughput(res["Z"]) for _ in range(max(1, args.throughput_repeats))]
    tp = tps[0]
    print(f"\npartial_fit throughput on {tp['rows']} x 8 chunks (median of 5; BLAS threads "
          f"{tp['blas_threads']}; shared machine, noisy)")
    print(f"  Z.T @ Z {tp['gram_ms']:.2f} ms, partial_fit {tp['partial_fit_ms']:.1f} ms "
          f"({tp['samples_per_s']:.3g} samples/s; statistics alone {tp['stats_update_ms']:.1f} ms)"
          f"; ratio {tp['ratio']:.1f}x (statistics {tp['stats_ratio']:.1f}x): "
          f"{'MET' if tp['ratio'] <= 10 else 'NOT met'} (target <= 10x)")
    ratios = sorted(t["ratio"] for t in tps)
    print(f"  ratio over {len(tps)} measurements: {ratios[0]:.1f}-{ratios[-1]:.1f}x (median "
          f"{float(np.median(ratios)):.1f}x)")
    plot(res, args, out / "error_vs_time.png")
    summary = {"args": vars(args), "tradeoff": trade, "throughput": tp,
               "memory": res["memory"], "rows": rows, "wall_s": res["wall_s"],
               "one_off_first_10min": one_early, "one_off_last_10min": one_late}
    (out / "results.json").write_text(json.dumps(summary, indent=1, default=float) + "\n")
    print(f"\nsaved {out / 'error_vs_time.png'} and {out / 'results.json'}")
    kept = {k: v for k, v in summary.items() if k != "rows"}  # rows: out/insitu/results.json
    kept.update(statistics_bytes=int(nbytes), throughput_runs=tps, floor_n=floor_all,
                tracked=tr, stdout=cap.stop())
    save_result("insitu", kept, DEPENDS_ON, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
