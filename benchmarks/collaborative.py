"""Collaborative calibration against single-sensor SfM and least squares (paper section 5).

Run: ``python benchmarks/collaborative.py [--seeds N] [--n N]``.

Two simulated fingertip sensors (40 N full scale, 0.5 % quadratic nonlinearity, 2 counts noise)
press on each other with magnitudes from 0.5 N to 30 N in directions over the whole sphere. Per
seed, three calibrations of each sensor are compared on held-out, noise-free readings of loads
spread over the same magnitude range, in each sensor's own frame:

(a) collaborative: the pressing session, plus three known loads with a tare on each sensor;
(b) single-sensor SfM: the sensor alone waved with one 1 kg proof mass, oriented by three holds;
(c) least squares: 24 static poses of the same proof mass.

Every known load or pose carries the same realistic reference errors (1° orientation error per
load, one 0.5 % mass error shared by all). Two set-ups: the sensors' relative orientation varying
(the paper's hand-held universal joint) and constant (fingertips in a fixed posture).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from calibration_accuracy import G, directions, tilt  # noqa: E402

from benchmarks._results import Capture, add_arguments, save_result  # noqa: E402
from calibration import (  # noqa: E402
    CollaborativeCalibrator,
    LeastSquaresCalibrator,
    ShapeFromMotionCalibrator,
)
from calibration.metrics import best_similarity  # noqa: E402
from sfm_envs.sensors import StrainGaugeSensor  # noqa: E402

DEPENDS_ON = ["calibration", "sfm_envs/sensors.py", "benchmarks/calibration_accuracy.py"]

RANGE = (0.5, 30.0)
BINS = ((0.5, 5.0), (5.0, 15.0), (15.0, 30.0))
HOLD = 50


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def pad(F: np.ndarray) -> np.ndarray:
    return np.c_[F, np.zeros_like(F)]


def make_sensor(seed: int) -> StrainGaugeSensor:
    return StrainGaugeSensor(seed=seed, force_range=40.0, torque_range=2.0, noise_std=2.0,
                             nonlinearity=0.005)


def holds(sensor: StrainGaugeSensor, rng: np.random.Generator, dirs: np.ndarray,
          magnitude: float) -> tuple[np.ndarray, np.ndarray]:
    """Static holds along nominal ``dirs``: averaged readings and the *believed* loads."""
    true = tilt(rng, dirs, 1.0) * magnitude
    Z = np.array([sensor.measure(pad(np.repeat(f[None], HOLD, 0)), rng=rng).mean(0) for f in true])
    return Z, dirs * magnitude * 1.005


def rmse_bins(pred: np.ndarray, true: np.ndarray, frame_free: bool = False) -> list[float]:
    """RMSE over all loads and per magnitude bin; ``frame_free`` first removes the best
    rotation/reflection and scale (fitted on all test loads), leaving the shape error only."""
    if frame_free:
        s, R = best_similarity(pred, true)
        pred = s * pred @ R.T
    mag = np.linalg.norm(true, axis=1)
    out = [float(np.sqrt(np.mean((pred - true) ** 2)))]
    for lo, hi in BINS:
        sel = (mag >= lo) & (mag < hi)
        out.append(float(np.sqrt(np.mean((pred[sel] - true[sel]) ** 2))))
    return out


def run_seed(seed: int, n: int, varying: bool) -> dict:
    rng = np.random.default_rng([77, seed, int(varying)])
    sensors = (make_sensor(2 * seed), make_sensor(2 * seed + 1))
    mags = rng.uniform(*RANGE, (n, 1))
    Fa = directions(rng, n) * mags
    R0 = random_rotation(rng)
    Fb = np.array([-random_rotation(rng) @ f for f in Fa]) if varying else -Fa @ R0.T
    Za, Zb = sensors[0].measure(pad(Fa), rng=rng), sensors[1].measure(pad(Fb), rng=rng)
    known = [holds(s, rng, np.eye(3), G) for s in sensors]
    tares = [s.measure(np.zeros((HOLD, 6)), rng=rng).mean(0) for s in sensors]
    Ft = directions(rng, 3000) * rng.uniform(*RANGE, (3000, 1))
    Zt = [s.noise_free(pad(Ft)) for s in sensors]
    out: dict = {}
    for method in ("direct", "alternating"):
        t = time.perf_counter()
        cc = CollaborativeCalibrator(method=method).fit(
            Za, Zb, known_loads=known[0], tare=tares[0], known_loads_b=known[1], tare_b=tares[1])
        out[f"time_{method}"] = time.perf_counter() - t
        out[f"iterations_{method}"] = cc.diagnostics_.get("iterations", 0)
        out["null_space_dim"] = cc.diagnostics_["null_space_dim"]
        preds = cc.predict(*Zt)
        out[f"collaborative_{method}"] = [rmse_bins(p, Ft) for p in preds]
        out[f"collaborative_{method}_ff"] = [rmse_bins(p, Ft, True) for p in preds]
    single, ls, single_ff, ls_ff = [], [], [], []
    for s in sensors:
        Zw = s.measure(pad(G * directions(rng, n)), rng=rng)
        Zk, Fk = holds(s, rng, np.eye(3), G)
        sfm = ShapeFromMotionCalibrator().fit(Zw, known_loads=(Zk, Fk))
        k = sensors.index(s)
        single.append(rmse_bins(sfm.predict(Zt[k]), Ft))
        single_ff.append(rmse_bins(sfm.predict(Zt[k]), Ft, True))
        Zp, Fp = holds(s, rng, directions(rng, 24), G)
        ls_pred = LeastSquaresCalibrator().fit(Zp, Fp).predict(Zt[k])
        ls.append(rmse_bins(ls_pred, Ft))
        ls_ff.append(rmse_bins(ls_pred, Ft, True))
    out["single_sfm"], out["least_squares"] = single, ls
    out["single_sfm_ff"], out["least_squares_ff"] = single_ff, ls_ff
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--n", type=int, default=3000, help="samples per session")
    add_arguments(parser)
    args = parser.parse_args(argv)
    if args.smoke:
        args.seeds, args.n = 2, 400
    cap = Capture.start()
    t0 = time.perf_counter()
    header = "all 0.5-30 N | 0.5-5 N | 5-15 N | 15-30 N"
    for varying in (True, False):
        runs = [run_seed(s, args.n, varying) for s in range(args.seeds)]
        setup = "relative orientation varying (universal joint)" if varying else \
            "relative orientation constant (fingertips, fixed posture)"
        print(f"\n== {setup}: null space dim "
              f"{sorted({r['null_space_dim'] for r in runs})}, {args.seeds} seeds, n = {args.n} ==")
        for suffix, what in (("", "held-out RMSE per axis in each sensor's frame (N)"),
                             ("_ff", "frame-free RMSE (shape only: best rotation and scale "
                                     "removed) (N)")):
            print(f"   {what}, medians over seeds; columns: {header}")
            for key, label in (("collaborative_direct", "(a) collaborative, direct"),
                               ("collaborative_alternating", "(a) collaborative, alternating"),
                               ("single_sfm", "(b) SfM, one 1 kg proof mass"),
                               ("least_squares", "(c) least squares, 24 poses")):
                for k, name in enumerate(("a", "b")):
                    vals = np.median(np.array([r[key + suffix][k] for r in runs]), axis=0)
                    cells = "  ".join(f"{v:7.4f}" for v in vals)
                    print(f"   {label:32s} sensor {name}: {cells}")
            for k, name in enumerate(("a", "b")):
                better = np.mean([r["collaborative_direct" + suffix][k][3]
                                  < r["single_sfm" + suffix][k][3] for r in runs])
                print(f"   sensor {name}: collaborative beats single-mass SfM at 15-30 N in "
                      f"{100 * better:.0f} % of seeds")
        for method in ("direct", "alternating"):
            ms = np.median([r[f"time_{method}"] for r in runs]) * 1e3
            its = np.median([r[f"iterations_{method}"] for r in runs])
            print(f"   {method:11s}: median {ms:7.1f} ms per fit, iterations {its:.0f}")
    print(f"\n(total {time.perf_counter() - t0:.1f} s)")
    save_result("collaborative", {"arguments": vars(args), "stdout": cap.stop()}, DEPENDS_ON,
                args)


if __name__ == "__main__":
    main()
