"""Shape from motion on a nonlinear sensor: measured, bounded, said (issue 19, item 3).

Run: ``python benchmarks/nonlinear_sensor.py [--seeds N] [--n N]``.

The simulated wrist sensor (``StrainGaugeSensor(nonlinearity=q)``, 30 N full scale, 2 counts of
gauge noise) under 1, 2 and 3 kg waved over the sphere (relative magnitudes known), and known
loads taken as still holds (50 samples averaged, a random direction and one of the three
masses). Errors are held-out force RMSE (N, over the three axes) on fresh noisy readings of the
same loads; medians over seeds.

1. The linear fit and what it says: shape from motion with 4 known holds against least squares
   with every reference (linear and quadratic), the 4th singular value over the noise, the
   nonlinear share the fit measures (``calibration.nonlinearity``), and its warning.
2. With the same k = 4, 8, 16 and 32 known loads: shape from motion linear and
   ``ShapeFromMotionCalibrator(degree=2)`` against least squares on those k loads alone
   (``degree=2`` needs at least 45 of them; shape from motion's ``degree=2`` takes 8 or more).
3. What the extra information does (``docs/design.md``, "Nonlinear sensors"): one mass against
   three with the quadratic map at 16 known loads.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._results import Capture, add_arguments, save_result  # noqa: E402
from calibration import (  # noqa: E402
    CalibrationError,
    LeastSquaresCalibrator,
    NonlinearResponseError,
    NonlinearResponseWarning,
    ShapeFromMotionCalibrator,
)
from calibration.factorization import factorize  # noqa: E402
from calibration.polynomial_sfm import MIN_KNOWN_LOADS  # noqa: E402
from sfm_envs.sensors import StrainGaugeSensor  # noqa: E402

DEPENDS_ON = ["calibration", "sfm_envs/sensors.py"]
G = 9.81
MASSES = (1.0, 2.0, 3.0)
NOISE = 2.0
HOLD = 50  # samples averaged per known load


def sphere(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def rmse(P: np.ndarray, F: np.ndarray) -> float:
    return float(np.sqrt(np.mean((P - F) ** 2)))


class Case:
    """One seeded sensor and its data: waved samples, a held-out set, a pool of known holds."""

    def __init__(self, q: float, seed: int, n: int, masses: tuple[float, ...] = MASSES,
                 n_known: int = 32) -> None:
        self.sensor = StrainGaugeSensor(seed=seed, nonlinearity=q, force_range=30.0,
                                        noise_std=NOISE)
        rng = np.random.default_rng(1000 + seed)
        self.m = np.repeat(masses, n // len(masses))
        self.F = G * self.m[:, None] * sphere(rng, self.m.size)
        self.Z = self.read(self.F, rng)
        mt = rng.choice(MASSES, 2000)
        self.Ft = G * mt[:, None] * sphere(rng, mt.size)
        self.Zt = self.read(self.Ft, rng)
        mk = rng.choice(MASSES, n_known)
        self.Fk = G * mk[:, None] * sphere(rng, n_known)
        self.Zk = self.read(np.repeat(self.Fk, HOLD, axis=0), rng).reshape(
            n_known, HOLD, -1).mean(axis=1)
        self.rel = self.m / max(masses)

    def read(self, F: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return self.sensor.measure(np.c_[F, np.zeros_like(F)], rng=rng)

    def sfm(self, k: int, degree: int = 1, **kw) -> tuple[ShapeFromMotionCalibrator, list]:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            est = ShapeFromMotionCalibrator(degree=degree, **kw).fit(
                self.Z, magnitudes=self.rel, known_loads=(self.Zk[:k], self.Fk[:k]))
        return est, [w for w in caught if issubclass(w.category, NonlinearResponseWarning)]

    def err(self, est: object) -> float:
        return rmse(est.predict(self.Zt), self.Ft)


def part1(qs: list[float], seeds: int, n: int) -> dict:
    print("1. The linear fit and what it says (4 known holds; LS: every waved sample as a "
          "reference)")
    print(f"   {'nonlinearity':>12s} {'SfM (linear)':>13s} {'LS linear':>10s} "
          f"{'LS degree 2':>11s} {'σ4/noise':>9s} {'share':>7s} {'err/(share·|f|)':>15s}  "
          "warning")
    rows = {}
    for q in qs:
        r: dict[str, list] = {"sfm": [], "ls1": [], "ls2": [], "sv4": [], "share": [],
                              "ratio": [], "warning": []}
        for seed in range(seeds):
            c = Case(q, seed, n)
            try:
                est, caught = c.sfm(4)
                e = c.err(est)
                share = est.diagnostics_["nonlinear_share"]
                r["warning"].append("warns" if caught else "none")
            except NonlinearResponseError:
                est, caught = c.sfm(4, max_nonlinearity=None)
                e = c.err(est)
                share = est.diagnostics_["nonlinear_share"]
                r["warning"].append("refuses")
            r["sfm"].append(e)
            r["ls1"].append(c.err(LeastSquaresCalibrator().fit(c.Z, c.F)))
            r["ls2"].append(c.err(LeastSquaresCalibrator(degree=2).fit(c.Z, c.F)))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sv = factorize(c.Z, 3, center=True, warn_gap=0).singular_values
            r["sv4"].append(sv[3] / np.sqrt(c.Z.shape[0]) / NOISE)
            r["share"].append(share)
            f_rms = float(np.sqrt(np.mean(np.sum(c.F**2, axis=1)) / 3))  # per axis
            r["ratio"].append(e / (share * f_rms) if share > 0 else float("nan"))
        med = {k: float(np.median(v)) for k, v in r.items() if k != "warning"}
        warn = "/".join(sorted(set(r["warning"])))
        rows[str(q)] = {**med, "warning": warn}
        print(f"   {q:12.3f} {med['sfm']:11.4f} N {med['ls1']:8.4f} N {med['ls2']:9.4f} N "
              f"{med['sv4']:9.1f} {med['share']:7.2%} {med['ratio']:15.2f}  {warn}")
    return rows


def part2(qs: list[float], seeds: int, n: int, ks: tuple[int, ...]) -> dict:
    print("\n2. The same k known loads (holds) for every method; held-out RMSE (N)")
    print(f"   {'nonlinearity':>12s} {'k':>3s} {'SfM linear':>11s} {'SfM degree 2':>13s} "
          f"{'LS linear (k)':>14s} {'LS degree 2 (k)':>16s}  best")
    rows = {}
    for q in qs:
        cases = [Case(q, seed, n, n_known=max(ks)) for seed in range(seeds)]
        for k in ks:
            r: dict[str, list] = {"sfm1": [], "sfm2": [], "ls1": [], "ls2": []}
            for c in cases:
                r["sfm1"].append(c.err(c.sfm(k, max_nonlinearity=None)[0]))
                if k >= MIN_KNOWN_LOADS[3]:
                    r["sfm2"].append(c.err(c.sfm(k, degree=2)[0]))
                else:  # refused: measured worse than the linear map (MIN_KNOWN_LOADS)
                    r["sfm2"].append(float("nan"))
                r["ls1"].append(c.err(LeastSquaresCalibrator().fit(c.Zk[:k], c.Fk[:k])))
                try:
                    r["ls2"].append(c.err(LeastSquaresCalibrator(degree=2).fit(
                        c.Zk[:k], c.Fk[:k])))
                except CalibrationError:
                    r["ls2"].append(float("nan"))  # 45 coefficients per axis: underdetermined
            med = {key: float(np.median(v)) for key, v in r.items()}
            best = min(("sfm1", "sfm2", "ls1", "ls2"),
                       key=lambda key: med[key] if np.isfinite(med[key]) else np.inf)
            rows[f"{q}/{k}"] = {**med, "best": best}
            ls2 = f"{med['ls2']:14.4f} N" if np.isfinite(med["ls2"]) else \
                f"{'underdetermined':>16s}"
            sfm2 = f"{med['sfm2']:11.4f} N" if np.isfinite(med["sfm2"]) else \
                f"{'needs ' + str(MIN_KNOWN_LOADS[3]):>13s}"
            print(f"   {q:12.3f} {k:3d} {med['sfm1']:9.4f} N {sfm2} "
                  f"{med['ls1']:12.4f} N {ls2}  {best}")
    return rows


def part3(q: float, seeds: int, n: int, k: int) -> dict:
    print(f"\n3. What more information does (nonlinearity {q}, {k} known loads, degree 2)")
    rows = {}
    for label, masses in (("one mass (2 kg)", (2.0,)), ("three masses (1, 2, 3 kg)", MASSES)):
        cases = [Case(q, seed, n, masses=masses, n_known=k) for seed in range(seeds)]
        e = float(np.median([c.err(c.sfm(k, degree=2)[0]) for c in cases]))
        rows[label] = e
        print(f"   {label:28s} {e:.4f} N")
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--n", type=int, default=3000, help="waved samples per fit")
    add_arguments(parser)
    args = parser.parse_args(argv)
    qs = [0.0, 0.005, 0.02, 0.1]
    ks: tuple[int, ...] = (4, 8, 16, 32)
    if args.smoke:
        args.seeds, args.n, qs = 1, 600, [0.0, 0.1]
    cap = Capture.start()
    t0 = time.perf_counter()
    print(f"{args.seeds} seeds, n = {args.n} waved samples (1, 2, 3 kg), 30 N full scale, "
          f"{NOISE} counts noise\n")
    data = {"part1": part1(qs, args.seeds, args.n),
            "part2": part2([q for q in qs if q in (0.0, 0.02, 0.1)], args.seeds, args.n, ks),
            "part3": part3(0.1, args.seeds, args.n, 16)}
    print(f"\n(total {time.perf_counter() - t0:.1f} s)")
    save_result("nonlinear_sensor", {"arguments": vars(args), "results": data,
                                     "stdout": cap.stop()}, DEPENDS_ON, args)


if __name__ == "__main__":
    main()
