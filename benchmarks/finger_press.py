"""FingerPress-v0: the press operator's coverage and what friction does to the two sensors.

Run: ``python benchmarks/finger_press.py [--steps N] [--calibrate]``.

Coverage (both couplings, friction 0.5): magnitude histogram of sensor a's true force, the
eigenvalues of the covariance of the unit force directions in each sensor frame (the smallest
one says how well the third direction is excited), and the spread of the relative orientation.

Friction (dome coupling, default operator), per friction coefficient ``mu``, over samples with
``|f_a| >= 0.5 N``, per magnitude bin:

* ``t/(R|f|)``: the torque about sensor a's origin over ``R |f|`` (R = dome radius): the part of
  the load that friction moved off the line of centres (the dome weight adds ~0.04 at 0.5 N);
* ``|f_t|/N``: PyBullet's friction force over its normal force at the contact;
* ``dmag``: ``| |f_a| - |f_b| |`` (N) as the sensors read them, and ``dmag-w`` with each dome's
  own weight removed (Newton's third law for the contact alone).

Both for the default operator and for one whose press direction trembles
(``direction_jitter=0.005`` rad, 0.1 mm at the 2 cm lever), which static friction resists.
``--calibrate`` also fits :class:`calibration.CollaborativeCalibrator` per ``mu`` (tare and three
near-orthogonal known loads with 1-degree / 0.5 % reference errors, as in
``demos/collaborative_fingers.py``) and prints the held-out RMSE per axis over 0.5-30 N.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import sfm_envs  # noqa: E402, F401
from benchmarks._results import Capture, add_arguments, save_result  # noqa: E402
from sfm_envs.operators import make_operator  # noqa: E402

DEPENDS_ON = ["sfm_envs/envs/finger_press.py", "sfm_envs/operators", "sfm_envs/sensors.py",
              "sfm_envs/sim.py", "calibration"]

ENV_ID = "sfm_envs/FingerPress-v0"
BINS = ((0.5, 5.0), (5.0, 15.0), (15.0, 31.0))
G = np.array([0.0, 0.0, -9.81])


def session(env: gym.Env, steps: int, seed: int = 0, **op_kwargs) -> dict[str, np.ndarray]:
    op = make_operator(env, "press", seed=seed, **op_kwargs)
    obs, _ = env.reset(seed=seed)
    keys = ("wrench_a", "wrench_b", "rotation_a", "rotation_b", "contact_normal_force",
            "contact_friction_force")
    out: dict[str, list] = {k: [] for k in keys}
    for _ in range(steps):
        obs, *_, info = env.step(op.predict(obs)[0])
        for k in keys:
            out[k].append(info[k])
    return {k: np.array(v, dtype=float) for k, v in out.items()}


def coverage(coupling: str, steps: int) -> None:
    env = gym.make(ENV_ID, coupling=coupling)
    try:
        s = session(env, steps)
    finally:
        env.close()
    fa = s["wrench_a"][:, :3]
    mag = np.linalg.norm(fa, axis=1)
    hist, edges = np.histogram(mag, bins=[0, 0.5, 1, 2, 5, 10, 20, 31])
    print(f"\n== coverage, coupling={coupling}, {steps} steps ({steps / 100:.0f} s) ==")
    print("   |f_a| histogram (N): " + ", ".join(
        f"{edges[i]:g}-{edges[i + 1]:g}: {hist[i]}" for i in range(len(hist))))
    loaded = mag >= 0.5
    for name in "ab":
        f = s[f"wrench_{name}"][loaded, :3]
        d = f / np.linalg.norm(f, axis=1, keepdims=True)
        eig = np.linalg.eigvalsh(np.cov(d.T))
        second = np.linalg.eigvalsh(d.T @ d / len(d))
        print(f"   sensor {name}: direction covariance eigenvalues "
              + " ".join(f"{v:.4f}" for v in eig)
              + "; second moment " + " ".join(f"{v:.4f}" for v in second))
    rel = np.einsum("nji,njk->nik", s["rotation_a"][100:], s["rotation_b"][100:])
    cos = (np.einsum("ij,nij->n", rel[0], rel) - 1.0) / 2.0
    ang = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    print(f"   relative orientation R_a^T R_b: angle from its first value median "
          f"{np.median(ang):.1f} deg, max {ang.max():.1f} deg")


def friction_row(mu: float, steps: int, **op_kwargs) -> tuple[dict, gym.Env]:
    env = gym.make(ENV_ID, friction=mu)
    s = session(env, steps, **op_kwargs)
    base = env.unwrapped
    fa, fb = s["wrench_a"][:, :3], s["wrench_b"][:, :3]
    ma, mb = np.linalg.norm(fa, axis=1), np.linalg.norm(fb, axis=1)
    wa = np.einsum("nji,j->ni", s["rotation_a"], base.finger_a.dome_mass * G)
    wb = np.einsum("nji,j->ni", s["rotation_b"], base.finger_b.dome_mass * G)
    dw = np.abs(np.linalg.norm(fa - wa, axis=1) - np.linalg.norm(fb - wb, axis=1))
    tq = np.linalg.norm(s["wrench_a"][:, 3:], axis=1) / (base.dome_radius * np.maximum(ma, 1e-9))
    fr = np.linalg.norm(s["contact_friction_force"], axis=1) / np.maximum(
        s["contact_normal_force"], 1e-9)
    cells = []
    for lo, hi in BINS:
        m = (ma >= lo) & (ma < hi)
        cells.append(
            f"{lo:g}-{hi:g} N: t/(R|f|) {np.median(tq[m]):.3f}/{np.percentile(tq[m], 95):.3f}"
            f"  |f_t|/N {np.median(fr[m]):.3f}/{np.percentile(fr[m], 95):.3f}")
    m = ma >= 0.5
    d = np.abs(ma - mb)[m]
    return {"cells": cells, "dmag": (np.median(d), np.percentile(d, 95), d.max()),
            "dmag_w": (np.median(dw[m]), np.percentile(dw[m], 95), dw[m].max())}, env


def calibrate(env: gym.Env, steps: int, **op_kwargs) -> None:
    """Collaborative calibration on a ``2 steps`` session, held out on ``steps`` more."""
    from calibration import CollaborativeCalibrator
    from demos.collaborative_fingers import GAP_TOL, record, references, rmse_bins

    rng = np.random.default_rng([2024, 0])
    ref = references(env, rng)
    train = record(env, 0, 2 * steps, **op_kwargs)
    test = record(env, 1, steps, **op_kwargs)
    cc = CollaborativeCalibrator(null_tol=GAP_TOL).fit(
        train["za"], train["zb"], known_loads=(ref["za"], ref["fa"]), tare=ref["tare_a"],
        known_loads_b=(ref["zb"], ref["fb"]), tare_b=ref["tare_b"])
    Fa, Fb = cc.predict(test["za"], test["zb"])
    ra, rb = rmse_bins(Fa, test["wa"][:, :3]), rmse_bins(Fb, test["wb"][:, :3])
    print(f"             collaborative held-out RMSE (N) all/0.5-5/5-15/15-30: "
          f"a {' '.join(f'{v:.4f}' for v in ra)}; b {' '.join(f'{v:.4f}' for v in rb)}; "
          f"null dim {cc.diagnostics_['null_space_dim']}, residual "
          f"{cc.diagnostics_['constraint_residual_rms']:.2e}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--calibrate", action="store_true")
    add_arguments(parser)
    args = parser.parse_args(argv)
    if args.smoke:
        args.steps = 300
    cap = Capture.start()
    t0 = time.perf_counter()
    for coupling in ("dome", "ujoint"):
        coverage(coupling, args.steps)
    for jitter in (0.0, 0.005):
        print(f"\n== friction, dome coupling, operator direction_jitter={jitter} rad, "
              f"{args.steps} steps per row; medians/p95 ==")
        for mu in (0.0, 0.25, 0.5, 1.0):
            row, env = friction_row(mu, args.steps, direction_jitter=jitter)
            try:
                print(f"   mu={mu:4.2f}: " + " | ".join(row["cells"]))
                print(f"             dmag median/p95/max {row['dmag'][0]:.3f}/"
                      f"{row['dmag'][1]:.3f}/{row['dmag'][2]:.3f} N; dmag-w "
                      f"{row['dmag_w'][0]:.1e}/{row['dmag_w'][1]:.1e}/{row['dmag_w'][2]:.1e} N")
                if args.calibrate:
                    calibrate(env, args.steps, direction_jitter=jitter)
            finally:
                env.close()
    print(f"\n(total {time.perf_counter() - t0:.1f} s)")
    save_result("finger_press", {"arguments": vars(args), "stdout": cap.stop()}, DEPENDS_ON,
                args)


if __name__ == "__main__":
    main()
