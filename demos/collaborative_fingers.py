"""Collaborative calibration of two fingertip sensors pressing on each other (paper section 5).

Run: ``python -m demos.collaborative_fingers [--out out/collaborative] [--coupling dome|ujoint]``
(headless, well under two minutes).

1. **Record** a pressing session in ``sfm_envs/FingerPress-v0`` with the scripted operator
   (``make_operator(env, "press")``: 0.5-30 N, wrists moving between presses, so the relative
   orientation of the two sensor frames varies), in memory: raw gauges of both sensors.
2. **Reference information** (the minimum :class:`calibration.CollaborativeCalibrator` needs for
   an absolute calibration): a *tare* of each sensor with nothing touching (finger b lifted
   1 mm off; in ujoint mode, which cannot separate, at zero commanded force), 50 readings
   averaged; and *three known loads* on each sensor: static 10 N presses in three poses
   (:data:`KNOWN_POSES`) that make them near-orthogonal in both sensor frames, gauges averaged
   over 30 steps, the reference force taken from the simulator's true force
   (``info["wrench_a"][:3]``) and then perturbed the way a real reference is wrong: each
   direction rotated by a random 1-degree error and all magnitudes scaled by one shared +0.5 %
   error (the benchmark's reference errors).
3. **Calibrate** both sensors at once (``method="direct"``), and, for comparison, the same
   session with the alternation; report the null-space dimension measured on the data, and the
   same for a short session with the wrists held still (constant relative orientation).
4. **Evaluate** on a held-out session (another operator seed): RMSE per force axis against the
   true forces, over all loaded samples and per magnitude bin, in each sensor's own frame.
   Beside it, single-sensor SfM with one 1 kg proof mass waved through all orientations: that
   wave is *not* simulated in PyBullet (the fingers carry no proof mass) but fed to the same
   hidden sensors numerically (their noise and nonlinearity), oriented by three holds with the
   same reference errors. The tare and the known loads are not part of the held-out data.
5. **Figures 1 and 2** of the paper: the recovered motion of the force vector around sensor a's
   origin and around sensor b's (3-D trajectory and its directions on the unit sphere). Forces
   are equal and opposite, ``f_b = -R f_a``; ``-R`` has determinant -1, so the second figure is
   a mirror image of the first (exactly so when ``R`` is constant).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import gymnasium as gym
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import sfm_envs  # noqa: E402, F401  (registers the environments)
from calibration import CollaborativeCalibrator, ShapeFromMotionCalibrator  # noqa: E402
from sfm_toolkit.finger_collaborative import record  # noqa: E402  (gauges, true wrenches)

ENV_ID = "sfm_envs/FingerPress-v0"
BINS = ((0.5, 5.0), (5.0, 15.0), (15.0, 30.5))
G = 9.81
#: Reference errors of a known load: direction (rad, one random axis per load), shared scale.
REF_ANGLE = np.deg2rad(1.0)
REF_SCALE = 1.005
#: Poses of the three known-load presses, normalised action units (az, el, yaw_a, pitch_a,
#: yaw_b, pitch_b): chosen (by a search over the action box, contact within 75 degrees of each
#: dome's axis) so that the three loads are near-orthogonal in *both* sensor frames (|det| of
#: their unit directions 0.87 in each); three loads within one narrow cone would let the
#: 1-degree reference errors tilt the fitted frame by much more.
KNOWN_POSES = np.array([[1.0, 0.35, -0.42, 0.46, -1.0, -1.0],
                        [1.0, 0.29, 0.67, -0.82, 1.0, -1.0],
                        [0.39, 0.17, 1.0, 1.0, 1.0, 1.0]])
KNOWN_FORCE = 10.0  # N
#: A null-space tolerance in the singular-value gap of the recorded data (the calibrator's
#: default, 50x the relative gauge noise, sits above three weakly excited directions).
GAP_TOL = 0.005


def rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix (3, 3) about unit ``axis`` by ``angle`` rad (Rodrigues)."""
    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def perturb(F: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Believed reference forces: each rotated by ``REF_ANGLE`` about a random axis, all scaled
    by ``REF_SCALE``."""
    return np.array([REF_SCALE * rotation(rng.normal(size=3), REF_ANGLE) @ f for f in F])


def hold(env: gym.Env, action: np.ndarray, settle: int, average: int) -> tuple[np.ndarray, ...]:
    """Hold ``action``; mean gauges and true forces of both sensors over the last steps."""
    rows = []
    for k in range(settle + average):
        obs, *_, info = env.step(action)
        if k >= settle:
            rows.append(np.r_[obs["gauges_a"], obs["gauges_b"], info["wrench_a"][:3],
                              info["wrench_b"][:3]])
    m = np.mean(rows, axis=0)
    p = env.unwrapped.sensor_a.n_gauges
    return m[:p], m[p:2 * p], m[2 * p:2 * p + 3], m[2 * p + 3:]


def references(env: gym.Env, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Tare readings and three perturbed known loads on each sensor (module docstring)."""
    base = env.unwrapped
    env.reset(seed=999)
    lift = -0.5 if base.coupling == "dome" else 0.0
    za0, zb0, _, _ = hold(env, base.action_for(lift, (1.0, 0.0, 0.0)), 60, 50)
    rows = []
    for pose in KNOWN_POSES:
        hold(env, np.r_[lift / base.max_force, pose].astype(np.float32), 60, 1)  # lifted, move
        for k in range(30):  # ramp up
            env.step(np.r_[KNOWN_FORCE * (k + 1) / 30 / base.max_force, pose].astype(np.float32))
        rows.append(hold(env, np.r_[KNOWN_FORCE / base.max_force, pose].astype(np.float32),
                         30, 30))
    za, zb, fa, fb = (np.array(x) for x in zip(*rows, strict=True))
    return {"tare_a": za0, "tare_b": zb0, "za": za, "zb": zb, "fa_true": fa, "fb_true": fb,
            "fa": perturb(fa, rng), "fb": perturb(fb, rng)}


def rmse_bins(pred: np.ndarray, true: np.ndarray) -> list[float]:
    """RMSE per axis (N) over all samples with |f| >= 0.5 N and per magnitude bin."""
    mag = np.linalg.norm(true, axis=1)
    sel = mag >= BINS[0][0]
    out = [float(np.sqrt(np.mean((pred[sel] - true[sel]) ** 2)))]
    for lo, hi in BINS:
        s = (mag >= lo) & (mag < hi)
        out.append(float(np.sqrt(np.mean((pred[s] - true[s]) ** 2))) if s.any() else np.nan)
    return out


def single_sensor_sfm(sensor, rng: np.random.Generator, n: int = 3000):
    """SfM of one sensor from a numerical 1 kg wave plus three holds (module docstring)."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pad = np.zeros((n, 3))
    Zw = sensor.measure(np.c_[G * d, pad], rng=rng)
    Fk = G * np.eye(3)  # believed: the nominal holds (x 1.005 below); true: tilted by 1 degree
    true = np.array([rotation(rng.normal(size=3), REF_ANGLE) @ f for f in Fk])
    Zk = np.array([sensor.measure(np.tile(np.r_[f, 0, 0, 0], (50, 1)), rng=rng).mean(0)
                   for f in true])
    return ShapeFromMotionCalibrator().fit(Zw, known_loads=(Zk, Fk * REF_SCALE))


def figure(F: np.ndarray, name: str, path: Path, note: str) -> None:
    """The recovered force vector's motion around a sensor origin: 3-D trajectory and its
    directions on the unit sphere, coloured by magnitude."""
    mag = np.linalg.norm(F, axis=1)
    keep = mag > 0.5
    fig = plt.figure(figsize=(11, 5.2))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot(F[:, 0], F[:, 1], F[:, 2], lw=0.3, color="0.7")
    sc = ax.scatter(F[keep, 0], F[keep, 1], F[keep, 2], c=mag[keep], s=3, cmap="viridis")
    ax.scatter([0], [0], [0], color="k", s=20)
    ax.set_xlabel("fx (N)")
    ax.set_ylabel("fy (N)")
    ax.set_zlabel("fz (N)")
    ax.set_title(f"recovered force around sensor {name}'s origin")
    fig.colorbar(sc, ax=ax, shrink=0.6, label="|f| (N)")
    ax2 = fig.add_subplot(1, 2, 2, projection="3d")
    u, v = np.mgrid[0:2 * np.pi:30j, 0:np.pi:15j]
    ax2.plot_wireframe(np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v), color="0.85",
                       lw=0.4)
    D = F[keep] / mag[keep, None]
    ax2.plot(D[:, 0], D[:, 1], D[:, 2], lw=0.4, color="0.5")
    ax2.scatter(D[:, 0], D[:, 1], D[:, 2], c=mag[keep], s=3, cmap="viridis")
    ax2.set_title("its directions on the unit sphere")
    for a in (ax, ax2):
        a.set_box_aspect((1, 1, 1))
    lim = float(np.abs(F).max()) * 1.05
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_zlim(-lim, lim)
    fig.suptitle(note, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/collaborative"))
    parser.add_argument("--coupling", choices=("dome", "ujoint"), default="dome")
    parser.add_argument("--friction", type=float, default=0.5)
    parser.add_argument("--steps", type=int, default=6000, help="session length (100 Hz)")
    parser.add_argument("--test-steps", type=int, default=3000, help="held-out session")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    rng = np.random.default_rng([2024, args.seed])
    env = gym.make(ENV_ID, coupling=args.coupling, friction=args.friction)
    try:
        base = env.unwrapped
        ref = references(env, rng)
        train = record(env, args.seed, args.steps)
        test = record(env, args.seed + 1, args.test_steps)
        fixed = record(env, args.seed + 2, 3000, vary_wrists=False)
        record_s = time.perf_counter() - t0
        refs = {"known_loads": (ref["za"], ref["fa"]), "tare": ref["tare_a"],
                "known_loads_b": (ref["zb"], ref["fb"]), "tare_b": ref["tare_b"]}
        fits = {}
        for key, kw in (("default", {}), ("direct", {"null_tol": GAP_TOL}),
                        ("alternating", {"null_tol": GAP_TOL, "method": "alternating"})):
            t = time.perf_counter()
            fits[key] = (CollaborativeCalibrator(bias=True, **kw).fit(
                train["za"], train["zb"], **refs), time.perf_counter() - t)
        cc = fits["default"][0]
        cc_fixed = CollaborativeCalibrator(bias=True).fit(fixed["za"], fixed["zb"], **refs)
        ta, tb = test["wa"][:, :3], test["wb"][:, :3]
        rows = {}
        for key, label in (("default", "collab., default null_tol"),
                           ("direct", f"collab., null_tol={GAP_TOL:g}"),
                           ("alternating", "collab., alternating")):
            Fa, Fb = fits[key][0].predict(test["za"], test["zb"])
            rows[label] = [rmse_bins(Fa, ta), rmse_bins(Fb, tb)]
        Fa3, Fb3 = cc_fixed.predict(test["za"], test["zb"])
        rows["collab., wrists still"] = [rmse_bins(Fa3, ta), rmse_bins(Fb3, tb)]
        single = [single_sensor_sfm(s, rng) for s in (base.sensor_a, base.sensor_b)]
        rows["SfM, 1 kg mass (numeric)"] = [rmse_bins(single[0].predict(test["za"]), ta),
                                           rmse_bins(single[1].predict(test["zb"]), tb)]
        # session statistics
        fa_n = np.linalg.norm(train["wa"][:, :3], axis=1)
        fb_n = np.linalg.norm(train["wb"][:, :3], axis=1)
        loaded = fa_n >= 0.5
        torque_frac = np.linalg.norm(train["wa"][loaded, 3:], axis=1) / (
            base.dome_radius * fa_n[loaded])
        args.out.mkdir(parents=True, exist_ok=True)
        window = slice(0, len(train["za"]))
        p1, p2 = args.out / "figure1_sensor_a.png", args.out / "figure2_sensor_b.png"
        Ftr_a, Ftr_b = cc.predict(train["za"], train["zb"])
        figure(Ftr_a[window], "a", p1, "Figure 1: sensor a, recovered by collaborative "
               f"calibration ({args.coupling} coupling), the whole session ({window.stop} samples)")
        figure(Ftr_b[window], "b", p2, "Figure 2: sensor b, the same instants: f_b = -R f_a, "
               "a mirror image of Figure 1 (det(-R) = -1)")
    finally:
        env.close()
    d = cc.diagnostics_
    hist, edges = np.histogram(fa_n, bins=[0, 0.5, 1, 2, 5, 10, 20, 31])
    lines = [
        f"collaborative calibration of two fingertip sensors ({ENV_ID}, coupling="
        f"{args.coupling}, friction={args.friction})",
        f"session: {args.steps} steps ({args.steps / 100:.0f} s), held-out {args.test_steps}; "
        f"|f_a| max {fa_n.max():.1f} N; samples per |f| bin (N) "
        + ", ".join(f"{edges[i]:g}-{edges[i + 1]:g}: {hist[i]}" for i in range(len(hist))),
        f"equal magnitudes (|f|>=0.5 N): | |f_a|-|f_b| | median "
        f"{np.median(np.abs(fa_n - fb_n)[loaded]):.3f} N, p95 "
        f"{np.percentile(np.abs(fa_n - fb_n)[loaded], 95):.3f} N (dome weights 2 x 0.049 N); "
        f"torque/(R|f|) median {np.median(torque_frac):.3f}, p95 "
        f"{np.percentile(torque_frac, 95):.3f}",
        f"null-space dim {d['null_space_dim']} of {d['n_unknowns']} unknowns at the default "
        f"null_tol {d['null_tol']:.3f} (wrists moving), "
        f"{fits['direct'][0].diagnostics_['null_space_dim']} at null_tol={GAP_TOL:g}; "
        f"{cc_fixed.diagnostics_['null_space_dim']} with the wrists still",
        "  smallest relative singular values, wrists moving: "
        + " ".join(f"{v:.1e}" for v in np.sort(d["constraint_singular_values"])[:6])
        + "; wrists still: "
        + " ".join(f"{v:.1e}" for v in
                   np.sort(cc_fixed.diagnostics_["constraint_singular_values"])[:10]),
        f"relative rotation {'constant' if cc.relative_rotation_ is not None else 'varying'} "
        f"(rms {d['relative_rotation_rms']:.3f}); equal-magnitude residual "
        f"{d['constraint_residual_rms']:.2e}; frames "
        f"{cc.calibrations_[0].frame}/{cc.calibrations_[1].frame}",
        f"fit time: default {fits['default'][1] * 1e3:.0f} ms, direct {fits['direct'][1] * 1e3:.0f}"
        f" ms, alternating {fits['alternating'][1] * 1e3:.0f} ms "
        f"({fits['alternating'][0].diagnostics_.get('iterations', 0)} iterations)",
        "held-out RMSE per axis (N), true forces in each sensor frame:",
        f"  {'':28s} {'sensor':6s} {'all':>7s} {'0.5-5':>7s} {'5-15':>7s} {'15-30':>7s}",
    ]
    for label, (ra, rb) in rows.items():
        for name, r in (("a", ra), ("b", rb)):
            lines.append(f"  {label:28s} {name:6s} " + " ".join(f"{v:7.4f}" for v in r))
    lines += [f"figures: {p1}  {p2}",
              f"(recording {record_s:.1f} s, total {time.perf_counter() - t0:.1f} s)"]
    print("\n".join(lines))
    return {"rows": rows, "null_space_dim": d["null_space_dim"],
            "null_space_dim_gap": fits["direct"][0].diagnostics_["null_space_dim"],
            "null_space_dim_fixed": cc_fixed.diagnostics_["null_space_dim"]}


if __name__ == "__main__":
    main()
