"""Accuracy and speed of shape-from-motion calibration against least squares.

Run: ``make bench`` (or ``python benchmarks/calibration_accuracy.py [--seeds N] [--quick]``).

Parts (medians and 90th percentiles over seeded sensors):

1. Frame-free error of SfM divided by that of least squares with *exact* loads on the same
   samples (an oracle no input-free method can beat), for the linear, radial and orthogonal
   (maximum-likelihood) refinements, at two noise levels, for loads covering the whole sphere,
   three quarters of it and a hemisphere.
2. End to end: SfM oriented by 3 known loads (static holds) against least squares from 24 static
   poses; every reference load has a 1° orientation error, and one 0.5 % mass error is shared.
3. The paper's Table 1 at 9.26 N and 25.24 N, beside the paper's own figures, with a documented
   operator-time model.
4. Fit time for n = 1e4, 1e5, 1e6 (p = 8, bias) beside one ``Z.T @ Z`` on the same data.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._results import Capture, add_arguments, save_result  # noqa: E402
from calibration import LeastSquaresCalibrator, ShapeFromMotionCalibrator  # noqa: E402
from calibration.metrics import frame_free_rmse, rmse_per_axis, table1  # noqa: E402
from sfm_envs.sensors import StrainGaugeSensor  # noqa: E402

DEPENDS_ON = ["calibration", "sfm_envs/sensors.py"]
FIT_TIMES: dict[str, dict[str, list[float]]] = {}  # part 4, every repeat (s): the spread

G = 9.81
NOISE_LEVELS = {"low (2 counts)": 2.0, "high (8 counts)": 8.0}
EXTRA_NOISE = {"very high (20 counts)": 20.0}  # part 1 only: where refinement stops paying
REPEATS = 3  # training draws pooled per sensor in part 1
COVERAGES = {"sphere": -1.0, "3/4 sphere": -0.5, "hemisphere": 0.0}  # min cos of polar angle


def directions(rng: np.random.Generator, n: int, min_cos: float = -1.0) -> np.ndarray:
    """Uniform unit vectors ``(n, 3)`` with polar-angle cosine in ``[min_cos, 1]``."""
    z = rng.uniform(min_cos, 1.0, n)
    phi = rng.uniform(0.0, 2 * np.pi, n)
    s = np.sqrt(1.0 - z**2)
    return np.c_[s * np.cos(phi), s * np.sin(phi), z]


def spiral(n: int, turns: float = 12.0) -> np.ndarray:
    """A slow reorientation covering the sphere: a spiral from pole to pole ``(n, 3)``."""
    t = np.linspace(0.0, 1.0, n)
    z = 1.0 - 2.0 * t
    phi = 2 * np.pi * turns * t
    s = np.sqrt(1.0 - z**2)
    return np.c_[s * np.cos(phi), s * np.sin(phi), z]


def tilt(rng: np.random.Generator, u: np.ndarray, deg: float) -> np.ndarray:
    """Each direction of ``u (k, 3)`` rotated by ``deg`` about a random perpendicular axis."""
    out = []
    for v in u:
        a = np.cross(v, rng.normal(size=3))
        a /= np.linalg.norm(a)
        th = np.radians(deg)
        out.append(v * np.cos(th) + np.cross(a, v) * np.sin(th) + a * (a @ v) * (1 - np.cos(th)))
    return np.array(out)


def force_readings(sensor: StrainGaugeSensor, F: np.ndarray,
                   rng: np.random.Generator) -> np.ndarray:
    return sensor.measure(np.c_[F, np.zeros_like(F)], rng=rng)


def pct(values: list[float]) -> str:
    v = np.asarray(values)
    return f"median {np.median(v):6.3f}   p90 {np.percentile(v, 90):6.3f}"


# ------------------------------------------------------------------------------------------
def part1(seeds: int, n: int) -> None:
    print("\n== 1. frame-free error: SfM / least squares with exact loads (same samples) ==")
    print(f"   n = {n} samples of a {G:.2f} N load, {seeds} sensors x {REPEATS} draws (errors "
          "pooled per sensor); test: noise-free readings "
          "of 2000 loads 0.5-1.5x over the whole sphere\n   (so only the calibration's own "
          "error counts); targets: sphere <= 1.6, 3/4 sphere <= 2.0")
    variants = {"linear": "none", "radial": "radial", "orthogonal (ML)": "orthogonal",
                "auto (default)": "auto"}
    for noise_name, noise in {**NOISE_LEVELS, **EXTRA_NOISE}.items():
        for cov_name, min_cos in COVERAGES.items():
            ratios: dict[str, list[float]] = {k: [] for k in variants}
            for seed in range(seeds):
                sensor = StrainGaugeSensor(seed=seed, noise_std=noise)
                sq = {k: 0.0 for k in [*variants, "ls"]}
                for rep in range(REPEATS):  # pool draws: one error ratio per sensor
                    rng = np.random.default_rng([1000 + seed, rep])
                    F = G * directions(rng, n, min_cos)
                    Z = force_readings(sensor, F, rng)
                    Ft = directions(rng, 2000) * rng.uniform(0.5 * G, 1.5 * G, (2000, 1))
                    Zt = sensor.noise_free(np.c_[Ft, np.zeros_like(Ft)])
                    ls = LeastSquaresCalibrator(bias=True).fit(Z, F)
                    sq["ls"] += frame_free_rmse(ls.predict(Zt), Ft) ** 2
                    for name, refine in variants.items():
                        sfm = ShapeFromMotionCalibrator(bias=True, refine=refine).fit(Z)
                        sq[name] += frame_free_rmse(sfm.predict(Zt), Ft) ** 2
                for name in variants:
                    ratios[name].append(float(np.sqrt(sq[name] / sq["ls"])))
            for name in variants:
                print(f"   noise {noise_name:21s} {cov_name:11s} {name:16s} {pct(ratios[name])}")


# ------------------------------------------------------------------------------------------
@dataclass
class EndToEnd:
    acc_sfm: float
    acc_ls: float
    rmse_sfm: float
    rmse_ls: float
    table: dict


HOLD = 50  # samples averaged per static hold
LS_POSES = 24
SAMPLE_RATE = 10.0  # Hz, as in the paper's collaborative experiment
TIME_MODEL = {  # seconds of operator time
    "place_known_load": 60.0,  # set a measured load or pose by hand, SfM and LS alike
    "settle": 10.0,  # let vibrations die out before a static hold
    "hold": HOLD / SAMPLE_RATE,
}


def one_end_to_end(seed: int, noise: float, nonlinearity: float, n_wave: int,
                   validation: tuple[float, ...] = (9.26, 25.24)) -> EndToEnd:
    rng = np.random.default_rng(5000 + seed)
    sensor = StrainGaugeSensor(seed=seed, noise_std=noise, nonlinearity=nonlinearity)
    m_true = 1.0
    m_nominal = m_true * 1.005  # one weighing error, shared by both methods
    # SfM: wave the mass through space, then three static holds with known orientation.
    Z = force_readings(sensor, m_true * G * directions(rng, n_wave), rng)
    axes = np.eye(3)

    def holds(nominal_dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        true_dirs = tilt(rng, nominal_dirs, 1.0)  # 1° error in each pose's orientation
        Zh = np.array([
            force_readings(sensor, np.repeat(m_true * G * d[None], HOLD, 0), rng).mean(0)
            for d in true_dirs
        ])
        return Zh, m_nominal * G * nominal_dirs

    Zk, Fk = holds(axes)
    sfm = ShapeFromMotionCalibrator(bias=True).fit(Z, known_loads=(Zk, Fk))
    Zp, Fp = holds(directions(rng, LS_POSES))
    ls = LeastSquaresCalibrator(bias=True).fit(Zp, Fp)
    table = {}
    for load in validation:
        Fv = load * spiral(3000)
        Zv = force_readings(sensor, Fv, rng)
        table[load] = {"sfm": table1(sfm.predict(Zv), load), "ls": table1(ls.predict(Zv), load)}
    Ft = directions(rng, 2000) * rng.uniform(0.5 * G, 1.5 * G, (2000, 1))
    Zt = sensor.noise_free(np.c_[Ft, np.zeros_like(Ft)])
    first = validation[0]
    return EndToEnd(
        acc_sfm=table[first]["sfm"]["acc"],
        acc_ls=table[first]["ls"]["acc"],
        rmse_sfm=float(np.sqrt(np.mean(rmse_per_axis(sfm.predict(Zt), Ft) ** 2))),
        rmse_ls=float(np.sqrt(np.mean(rmse_per_axis(ls.predict(Zt), Ft) ** 2))),
        table=table,
    )


def part2(seeds: int, n: int) -> None:
    print("\n== 2. end to end: SfM + 3 known holds vs least squares from 24 static poses ==")
    print("   reference errors: 1 deg orientation per pose, one +0.5 % mass error shared; "
          f"holds of {HOLD} samples;\n   held-out RMSE on noise-free readings of 2000 loads; "
          "targets: acc ratio <= 0.5, RMSE ratio <= 1.25")
    for noise_name, noise in NOISE_LEVELS.items():
        runs = [one_end_to_end(s, noise, 0.0, n) for s in range(seeds)]
        acc = [r.acc_sfm / r.acc_ls for r in runs]
        rmse = [r.rmse_sfm / r.rmse_ls for r in runs]
        print(f"   noise {noise_name:16s} acc SfM/LS   {pct(acc)}   "
              f"(SfM {np.median([r.acc_sfm for r in runs]):.4f} N, "
              f"LS {np.median([r.acc_ls for r in runs]):.4f} N)")
        print(f"   noise {noise_name:16s} RMSE SfM/LS  {pct(rmse)}   "
              f"(SfM {np.median([r.rmse_sfm for r in runs]):.4f} N, "
              f"LS {np.median([r.rmse_ls for r in runs]):.4f} N)")


PAPER = {  # Table 1 of the paper: (mean N, error %, acc, time min)
    9.26: {"ls": (9.09, 1.8, 0.084, 69), "sfm": (9.09, 1.8, 0.058, 34)},
    25.24: {"ls": (25.53, 1.7, 0.157, None), "sfm": (25.41, 0.7, 0.062, None)},
}


def part3(seeds: int, n: int) -> None:
    print("\n== 3. Table 1 (3-DOF force; sensor with 0.5 % quadratic nonlinearity, 2 counts "
          "noise) ==")
    t_sfm = n / SAMPLE_RATE + 3 * sum(TIME_MODEL.values())
    t_ls = LS_POSES * sum(TIME_MODEL.values())
    print(f"   time model: waving {n} samples at {SAMPLE_RATE:g} Hz, and per known load or pose "
          f"{TIME_MODEL['place_known_load']:.0f} s placing + {TIME_MODEL['settle']:.0f} s "
          f"settling + {TIME_MODEL['hold']:.0f} s hold; SfM uses 3 holds, LS {LS_POSES} poses")
    runs = [one_end_to_end(s, 2.0, 0.005, n) for s in range(seeds)]
    print("   load (N) | method | mean (N) error (%)  acc   time (min) | paper: mean error acc "
          "time")
    for load in (9.26, 25.24):
        for method, t in (("ls", t_ls), ("sfm", t_sfm)):
            mean = np.median([r.table[load][method]["mean"] for r in runs])
            err = np.median([r.table[load][method]["error_pct"] for r in runs])
            acc = np.median([r.table[load][method]["acc"] for r in runs])
            pm, pe, pa, pt = PAPER[load][method]
            tt = f"{t / 60:5.1f}" if load == 9.26 else "     "
            ptt = f"{pt}" if pt else ""
            print(f"   {load:8.2f} | {method.upper():6s} | {mean:8.3f} {err:8.2f} {acc:7.4f}  "
                  f"{tt}    | {pm:6.2f} {pe:5.1f} {pa:6.3f} {ptt}")
    print(f"   (medians over {seeds} sensors; calibration mass 1.000 kg weighed as 1.005 kg)")


def part4(repeats: int = 3, sizes: tuple[int, ...] = (10_000, 100_000, 1_000_000)) -> None:
    print("\n== 4. fit time (p = 8, bias, default refinement) vs one Z.T @ Z; target <= 10x "
          "at 1e6 ==")
    sensor = StrainGaugeSensor(seed=0, noise_std=2.0)
    for n in sizes:
        rng = np.random.default_rng(n)
        Z = force_readings(sensor, G * directions(rng, n), rng)
        times = FIT_TIMES[str(n)] = {"gram": [_timed(lambda Z=Z: Z.T @ Z)
                                              for _ in range(repeats)]}
        gram = min(times["gram"])
        fits = {}
        for refine in ("none", "radial", "orthogonal"):
            cal = ShapeFromMotionCalibrator(bias=True, refine=refine)
            times[refine] = [_timed(lambda cal=cal, Z=Z: cal.fit(Z)) for _ in range(repeats)]
            fits[refine] = min(times[refine])
        default = ShapeFromMotionCalibrator().fit(Z).diagnostics_["refinement"]
        print(f"   n = {n:>9,d}: Z.T@Z {gram * 1e3:8.2f} ms | fit linear {fits['none'] * 1e3:8.1f}"
              f" ms ({fits['none'] / gram:5.1f}x) | radial {fits['radial'] * 1e3:8.1f} ms "
              f"({fits['radial'] / gram:5.1f}x) | orthogonal {fits['orthogonal'] * 1e3:8.1f} ms "
              f"({fits['orthogonal'] / gram:5.1f}x)  [default 'auto' uses: {default}]")


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--n", type=int, default=2000, help="waving samples per calibration")
    parser.add_argument("--parts", default="1234")
    parser.add_argument("--quick", action="store_true", help="part 3 only, 5 seeds")
    parser.add_argument("--repeats", type=int, default=5,
                        help="part 4: timed repeats per fit (best and spread printed)")
    add_arguments(parser)
    args = parser.parse_args(argv)
    if args.quick:
        args.parts, args.seeds = "3", 5
    if args.smoke:
        args.seeds, args.n, args.repeats = 1, 300, 1
    cap = Capture.start()
    t0 = time.perf_counter()
    if "1" in args.parts:
        part1(args.seeds, args.n)
    if "2" in args.parts:
        part2(args.seeds, args.n)
    if "3" in args.parts:
        part3(args.seeds, args.n)
    if "4" in args.parts:
        part4(args.repeats, (10_000,) if args.smoke else (10_000, 100_000, 1_000_000))
        for n, t in FIT_TIMES.items():
            ratios = sorted(f / g for f, g in zip(t["none"], t["gram"], strict=True))
            print(f"   n = {int(n):>9,d}: linear fit / Z.T@Z per repeat {ratios[0]:.1f}-"
                  f"{ratios[-1]:.1f}x over {len(ratios)} repeats")
    print(f"\n(total {time.perf_counter() - t0:.1f} s)")
    save_result("calibration_accuracy", {"arguments": vars(args), "fit_times": FIT_TIMES,
                                         "stdout": cap.stop()}, DEPENDS_ON, args)


if __name__ == "__main__":
    main()
