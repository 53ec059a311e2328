"""Collaborative against single-mass calibration in FingerPress-v0, with the domes' weight
(issue 19, item 6).

Run: ``python benchmarks/finger_collaborative.py [--seeds N] [--steps N]``.

Per case ``k`` (sensor seeds ``(2k+1, 2k+2)``, reference errors seeded by ``k``, pressing
sessions seeded ``k`` for training and ``100+k`` held out), dome coupling, friction 0.5, for each
sensor nonlinearity ``q``: held-out force RMSE (N, per axis) over 0.5-30 N and per magnitude bin
0.5-5 / 5-15 / 15-30 N, against the true force on each sensor (contact plus its dome's weight):

* ``SfM 1 kg``: single-sensor shape from motion, a numerical 1 kg wave fed to the same hidden
  sensors, oriented and scaled by three holds with 1-degree / +0.5 % reference errors
  (``demos.collaborative_fingers.single_sensor_sfm``);
* ``collab.``: ``CollaborativeCalibrator(null_tol=GAP_TOL)`` with the demo's single tare and
  three 10 N known loads per sensor with the same reference errors (``references``), as
  ``benchmarks/finger_press.py --calibrate``;
* ``collab. + tare sweep``: the same on readings with each sensor's own load removed
  (:class:`sfm_toolkit.finger_collaborative.GravityTare` from a 12-pose tare sweep with the
  fingers apart) and the sweep's zero-load reading as the tare;
* ``collab. + dome model``: the weight's reading modelled from the dome mass and a first
  calibration (:func:`~sfm_toolkit.finger_collaborative.dome_weight_readings`), two passes;
* the same three with *exact* references (the simulator's true forces), to separate what the
  weight does from what the three references' errors do; and ``LS, every true force``: least
  squares on the training session with its true forces (the best linear map, the floor).

Then per sensor the 15-30 N difference ``collab. + tare sweep - SfM 1 kg`` per case, its mean and
standard deviation, and how many cases it is negative for both sensors.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import sfm_envs  # noqa: E402, F401
from benchmarks._results import Capture, add_arguments, save_result  # noqa: E402
from calibration import (  # noqa: E402
    CollaborativeCalibrator,
    LeastSquaresCalibrator,
    NonlinearResponseWarning,
    ShapeFromMotionCalibrator,
)
from calibration.metrics import best_similarity  # noqa: E402
from demos.collaborative_fingers import (  # noqa: E402
    GAP_TOL,
    REF_ANGLE,
    REF_SCALE,
    hold,
    references,
    rmse_bins,
    rotation,
)
from sfm_toolkit.finger_collaborative import (  # noqa: E402
    GravityTare,
    dome_weight_readings,
    gravity_directions,
    record,
    tare_sweep,
)

DEPENDS_ON = ["sfm_envs/envs/finger_press.py", "sfm_envs/operators", "sfm_envs/sensors.py",
              "sfm_envs/sim.py", "sfm_envs/robots/finger.py", "calibration",
              "demos/collaborative_fingers.py", "sfm_toolkit/finger_collaborative.py"]
ENV_ID = "sfm_envs/FingerPress-v0"
COLS = ("all", "0.5-5", "5-15", "15-30")
METHODS = ("SfM 1 kg", "collab.", "collab. + tare sweep", "collab. + dome model",
           "SfM 1 kg, exact refs", "collab., exact refs", "collab. + tare sweep, exact refs",
           "LS, every true force")


def single_mass_sfm(sensor, rng: np.random.Generator, exact: bool, n: int = 3000):
    """``demos.collaborative_fingers.single_sensor_sfm``, with the option of exact holds."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    Zw = sensor.measure(np.c_[9.81 * d, np.zeros((n, 3))], rng=rng)
    Fk = 9.81 * np.eye(3)
    true = np.array([rotation(rng.normal(size=3), REF_ANGLE) @ f for f in Fk])
    if exact:
        Fk = true
    Zk = np.array([sensor.measure(np.tile(np.r_[f, 0, 0, 0], (50, 1)), rng=rng).mean(0)
                   for f in true])
    with warnings.catch_warnings():  # at q >= 0.02 it warns of the nonlinearity, as it should
        warnings.simplefilter("ignore", NonlinearResponseWarning)
        return ShapeFromMotionCalibrator().fit(Zw, known_loads=(Zk, Fk if exact else
                                                                Fk * REF_SCALE))


def frame_free(F: np.ndarray, T: np.ndarray) -> np.ndarray:
    """``F`` after the rotation and scale that best match ``T`` over the loaded samples
    (|f| >= 0.5 N): what is left is the calibration's shape error (its linearisation), without
    what the known loads' frame and scale add."""
    sel = np.linalg.norm(T, axis=1) >= 0.5
    s, R = best_similarity(F[sel], T[sel])
    return s * F @ R.T


def tare_gravity(env: gym.Env) -> tuple[np.ndarray, np.ndarray]:
    """Gravity directions of both sensors during ``references``' tare (replayed: same reset
    seed, same action, deterministic physics)."""
    base = env.unwrapped
    env.reset(seed=999)
    hold(env, base.action_for(-0.5, (1.0, 0.0, 0.0)), 60, 49)
    *_, info = env.step(base.action_for(-0.5, (1.0, 0.0, 0.0)))
    return (gravity_directions(info["rotation_a"][None])[0],
            gravity_directions(info["rotation_b"][None])[0])


def case(k: int, q: float, steps: int, test_steps: int, poses: int, settle: int,
         average: int) -> dict:
    env = gym.make(ENV_ID, sensor_seeds=(2 * k + 1, 2 * k + 2),
                   sensor_kwargs={"nonlinearity": q})
    try:
        base = env.unwrapped
        ref = references(env, np.random.default_rng([2024, k]))
        ga_t, gb_t = tare_gravity(env)
        train = record(env, k, steps)
        test = record(env, 100 + k, test_steps)
        sweep = tare_sweep(env, np.random.default_rng([7, k]), poses, settle, average)
        sensors = (base.sensor_a, base.sensor_b)
        mass = base.finger_a.dome_mass
    finally:
        env.close()
    rng = np.random.default_rng([2025, k])
    ta, tb = test["wa"][:, :3], test["wb"][:, :3]
    out: dict[str, list] = {}

    shape: dict[str, list] = {}

    def score(name: str, Fa: np.ndarray, Fb: np.ndarray) -> None:
        out[name] = [rmse_bins(Fa, ta), rmse_bins(Fb, tb)]
        shape[name] = [rmse_bins(frame_free(F, T), T) for F, T in ((Fa, ta), (Fb, tb))]

    def collab(za, zb, tare_a, tare_b, exact: bool) -> CollaborativeCalibrator:
        fa, fb = ("fa_true", "fb_true") if exact else ("fa", "fb")
        return CollaborativeCalibrator(null_tol=GAP_TOL).fit(
            za, zb, known_loads=(ref["za"], ref[fa]), tare=tare_a,
            known_loads_b=(ref["zb"], ref[fb]), tare_b=tare_b)

    for exact in (False, True):
        tag = ", exact refs" if exact else ""
        sfm = [single_mass_sfm(s, rng, exact) for s in sensors]
        score(f"SfM 1 kg{tag}", sfm[0].predict(test["za"]), sfm[1].predict(test["zb"]))
        plain = collab(train["za"], train["zb"], ref["tare_a"], ref["tare_b"], exact)
        score(f"collab.{tag}", *plain.predict(test["za"], test["zb"]))
        tares = (GravityTare.fit(sweep["za"], sweep["ga"]),
                 GravityTare.fit(sweep["zb"], sweep["gb"]))
        swept = collab(tares[0].remove(train["za"], train["ga"]),
                       tares[1].remove(train["zb"], train["gb"]), tares[0].zero, tares[1].zero,
                       exact)
        score(f"collab. + tare sweep{tag}", *swept.predict(test["za"], test["zb"]))
        if not exact:
            model = plain
            for _ in range(2):  # the weight's reading through the previous calibration
                ca, cb = model.calibrations_
                model = collab(train["za"] - dome_weight_readings(ca, train["ga"], mass),
                               train["zb"] - dome_weight_readings(cb, train["gb"], mass),
                               ref["tare_a"] - dome_weight_readings(ca, ga_t, mass)[0],
                               ref["tare_b"] - dome_weight_readings(cb, gb_t, mass)[0], exact)
            score("collab. + dome model", *model.predict(test["za"], test["zb"]))
    ls = [LeastSquaresCalibrator().fit(train[z], train[w][:, :3])
          for z, w in (("za", "wa"), ("zb", "wb"))]
    score("LS, every true force", ls[0].predict(test["za"]), ls[1].predict(test["zb"]))
    # what the weight does to equal magnitudes, and how well the sweep reads it
    mag = {s: np.linalg.norm(train[f"w{s}"][:, :3], axis=1) for s in "ab"}
    loaded = mag["a"] >= 0.5
    dmag = np.abs(mag["a"] - mag["b"])[loaded]
    # the sweep's zero-load reading against the hidden bias, in N through the true linear
    # map, and its model of the whole tare reading (weight and zero) per pose, in counts
    zero_err, pose_err = [], []
    for t, s, n in zip(tares, sensors, "ab", strict=True):
        zero_err.append(float(np.linalg.norm(
            s.true_calibration_matrix[:3] @ (t.zero - s.noise_free(np.zeros(6))))))
        nf = np.array([s.noise_free(w) for w in sweep[f"w{n}"]])
        pose_err.append(float(np.sqrt(np.mean((t.reading(sweep[f"g{n}"]) + t.zero - nf) ** 2))))
    return {"rmse": out, "shape": shape, "dmag_median": float(np.median(dmag)),
            "dmag_p95": float(np.percentile(dmag, 95)),
            "sweep_in_contact": float(sweep["in_contact"].max()),
            "tare_zero_error_N": zero_err, "tare_pose_error_counts": pose_err,
            "tare_residual_counts": [t.residual_rms for t in tares],
            "null_space_dim": [int(plain.diagnostics_["null_space_dim"]),
                               int(swept.diagnostics_["null_space_dim"])],
            "constraint_residual_rms": [float(plain.diagnostics_["constraint_residual_rms"]),
                                        float(swept.diagnostics_["constraint_residual_rms"])]}


def table(q: float, cases: list[dict]) -> dict:
    """Print mean ± std over cases per method, sensor and bin; return the summary."""
    n = len(cases)
    print(f"\n== nonlinearity {q:g}: held-out RMSE per axis (N), mean ± std over {n} cases ==")
    print(f"   {'':34s} " + "  ".join(f"{'a ' + c:>15s}" for c in COLS) + "  "
          + "  ".join(f"{'b ' + c:>15s}" for c in COLS))
    summary: dict = {}
    for m in METHODS:
        v = np.array([c["rmse"][m] for c in cases])  # (cases, 2, 4)
        mean, std = v.mean(axis=0), v.std(axis=0, ddof=1) if n > 1 else np.zeros(v.shape[1:])
        summary[m] = {"mean": mean.tolist(), "std": std.tolist()}
        cells = [f"{mean[s, j]:7.4f}±{std[s, j]:.4f}" for s in range(2) for j in range(4)]
        print(f"   {m:34s} " + "  ".join(cells))
    print("   shape error (best rotation and scale removed, fitted on the held-out loads):")
    for m in METHODS:
        v = np.array([c["shape"][m] for c in cases])
        mean, std = v.mean(axis=0), v.std(axis=0, ddof=1) if n > 1 else np.zeros(v.shape[1:])
        summary[m]["shape_mean"], summary[m]["shape_std"] = mean.tolist(), std.tolist()
        cells = [f"{mean[s, j]:7.4f}±{std[s, j]:.4f}" for s in range(2) for j in range(4)]
        print(f"   {m:34s} " + "  ".join(cells))
    for label, m in (("collab.", "collab."), ("collab. + tare sweep", "collab. + tare sweep"),
                     ("collab. + tare sweep, exact refs", "collab. + tare sweep, exact refs")):
        ref = "SfM 1 kg, exact refs" if "exact" in m else "SfM 1 kg"
        d = np.array([[c["rmse"][m][s][3] - c["rmse"][ref][s][3] for s in range(2)]
                      for c in cases])
        both = int(np.sum(np.all(d < 0, axis=1)))
        sd = d.std(axis=0, ddof=1) if n > 1 else np.zeros(2)
        summary[f"15-30 {m} - {ref}"] = {"per_case": d.tolist(), "mean": d.mean(0).tolist(),
                                         "std": sd.tolist(), "both_better": both}
        print(f"   15-30 N, {label} - {ref}: a {d[:, 0].mean():+.4f}±{sd[0]:.4f}, "
              f"b {d[:, 1].mean():+.4f}±{sd[1]:.4f} N; both sensors better in {both}/{n} "
              "cases; per case (a, b) " + " ".join(f"({x:+.3f}, {y:+.3f})" for x, y in d))
    dm = np.array([[c["dmag_median"], c["dmag_p95"]] for c in cases])
    ze = np.array([c["tare_zero_error_N"] for c in cases])
    pe = np.array([c["tare_pose_error_counts"] for c in cases])
    print(f"   | |f_a|-|f_b| | over |f| >= 0.5 N (true forces): median {dm[:, 0].mean():.4f} N, "
          f"p95 {dm[:, 1].mean():.4f} N (dome weight {9.81 * 0.005:.4f} N); tare sweep: zero-load "
          f"reading off by {ze.mean():.4f} N (max {ze.max():.4f}), model of the tare readings "
          f"within {pe.mean():.2f} counts, fingers in contact "
          f"{max(c['sweep_in_contact'] for c in cases):.0%} of sweep steps; null dims "
          + " ".join(f"{c['null_space_dim']}" for c in cases)
          + "; equal-magnitude residual plain/swept "
          + " ".join(f"{c['constraint_residual_rms'][0]:.1e}/{c['constraint_residual_rms'][1]:.1e}"
                     for c in cases))
    summary["dmag"] = dm.mean(axis=0).tolist()
    summary["tare_zero_error_N"] = ze.tolist()
    summary["tare_pose_error_counts"] = pe.tolist()
    return summary


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5, help="cases (sensor pairs)")
    parser.add_argument("--steps", type=int, default=6000, help="training session (100 Hz)")
    parser.add_argument("--test-steps", type=int, default=3000, help="held-out session")
    parser.add_argument("--poses", type=int, default=12, help="tare-sweep poses")
    parser.add_argument("--nonlinearity", type=float, nargs="+", default=[0.005, 0.02, 0.05])
    add_arguments(parser)
    args = parser.parse_args(argv)
    settle, average = 60, 100
    if args.smoke:
        args.seeds, args.steps, args.test_steps, args.poses = 1, 1200, 600, 6
        args.nonlinearity, settle, average = [0.005], 20, 10
    cap = Capture.start()
    t0 = time.perf_counter()
    print(f"{ENV_ID} (dome coupling, friction 0.5): {args.seeds} cases, {args.steps} training "
          f"and {args.test_steps} held-out steps, {args.poses}-pose tare sweep")
    results = {}
    for q in args.nonlinearity:
        cases = [case(k, q, args.steps, args.test_steps, args.poses, settle, average)
                 for k in range(args.seeds)]
        results[f"{q:g}"] = {"cases": cases, "summary": table(q, cases)}
    print(f"\n(total {time.perf_counter() - t0:.1f} s)")
    save_result("finger_collaborative", {"arguments": vars(args), "results": results,
                                         "stdout": cap.stop()}, DEPENDS_ON, args)


if __name__ == "__main__":
    main()
