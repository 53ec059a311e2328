"""Primordial learning on synthetic switching data with a known truth, beside the baselines.

Per seed: 4 random primitives ``a = K_j s + b_j`` (8 sensor channels, 6 actions) with their own
sensor contexts; 6,000 training steps switching among the first 3 (dwell 100-400 steps), a
3,000-step held-out set of the same 3, and a 3,000-step set that also visits the unseen 4th.
Channels come in mixed units (sensors x 1-3000, actions x 0.01-0.03). Noise on every channel at
the given SNR (``eiv``: sensors and actions, as with a gauge sensor and an operator) or on the
actions only (``clean-sensors``: the case least squares is made for).

Methods: ``SkillExtractor`` (not told the number of primitives); EM for a switching linear
regression (dynamax ``LinearRegressionHMM``, told 3 states, best of 3 restarts x 50 iterations;
its time excludes JIT compilation, reported once); one least-squares primitive (OLS); behaviour
cloning (SB3 ``ActorCriticPolicy``, maximum likelihood). Metrics:

* ``K err``: ``‖(K̂ - K) Eᵀ‖ / ‖K Eᵀ‖`` per primitive in the generator's units (matched to the
  truth on the training labels), median over the 3;
* ``held-out acc``: held-out labels equal to the truth under that matching (ours: the DP among
  the primitives, before the novelty test, as EM has no "none"); ``acc w/ novelty``: ours with
  the novelty test on (a -1 on a known step counts as wrong);
* ``novel hit`` / ``false alarm``: unseen-primitive steps labelled -1 / known steps labelled -1
  (on the held-out and the novelty sets);
* ``act rmse``: held-out actions predicted from observations alone, over the action noise rms;
* ``fit s``: wall clock of the fit (2 shared cores, BLAS/XLA single-threaded: noisy).

Usage: ``nice python benchmarks/primordial.py [--seeds 20] [--snr 20 40] [--bc-epochs 50]``
(dynamax from the ``bench`` extra). ``--smoke``: one seed of 1,200 steps, without the EM anchor
(no JAX compilation: seconds; the test suite checks separately that the bench extra imports).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false "
                                   "intra_op_parallelism_threads=1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy.optimize import linear_sum_assignment  # noqa: E402

# This file is named like the package: drop its folder from the path before importing it.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
from primordial import SkillExtractor  # noqa: E402
from primordial.synthetic import make_primitives, simulate  # noqa: E402

sys.path.append(str(_HERE))
from skill_baselines import fit_bc, fit_em, fit_ols  # noqa: E402

sys.path.insert(0, str(_HERE.parent))
from benchmarks._results import Capture, add_arguments, require, save_result  # noqa: E402

DEPENDS_ON = ["primordial", "benchmarks/skill_baselines.py"]

D_S, D_A, K_TRUE = 8, 6, 3


def _match(found: np.ndarray, true: np.ndarray) -> dict[int, int]:
    kf = int(found.max()) + 1
    C = np.array([[np.sum((found == i) & (true == j)) for j in range(K_TRUE)] for i in range(kf)])
    r, c = linear_sum_assignment(-C)
    return {int(a): int(b) for a, b in zip(r, c, strict=True)}


def _acc(labels: np.ndarray, true: np.ndarray, mapping: dict[int, int]) -> float:
    return float(np.mean(np.array([mapping.get(int(v), -9) for v in labels]) == true))


def _k_err(K_hat: np.ndarray, K: np.ndarray, E: np.ndarray, u_s: np.ndarray,
           u_a: np.ndarray) -> float:
    """Relative error on the excited directions, in the generator's (unit-free) channels."""
    K_u = K_hat * u_s[None, :] / u_a[:, None]
    return float(np.linalg.norm((K_u - K) @ E) / np.linalg.norm(K @ E))


def run_seed(seed: int, snr: float, sensor_noise: bool, bc_epochs: int, em: bool = True,
             steps: int = 6000) -> dict[str, float]:
    """One seed's figures; ``em=False`` skips the EM anchor (the smoke run: no JAX compile),
    ``steps``: training steps (held-out and novelty runs are half as long)."""
    rng = np.random.default_rng(seed)
    truth = make_primitives(rng, K_TRUE + 1, D_S, D_A)
    u_s = 10 ** rng.uniform(0, 3.5, D_S)
    u_a = 10 ** rng.uniform(-2, -1.5, D_A)
    kw = dict(snr_db=snr, obs_units=u_s, act_units=u_a, sensor_noise=sensor_noise)
    S, A, z = simulate(rng, truth, steps, primitives=[0, 1, 2], **kw)
    S_ho, A_ho, z_ho = simulate(rng, truth, steps // 2, primitives=[0, 1, 2], **kw)
    S_nv, A_nv, z_nv = simulate(rng, truth, steps // 2, primitives=[0, 1, 2, 3], **kw)
    noise_rms = float(np.sqrt(np.mean((truth.signal_std()[1] * 10 ** (-snr / 20) * u_a) ** 2)))
    out: dict[str, float] = {}

    ext = SkillExtractor().fit(S, A)
    lib = ext.library_
    out["ours n"] = len(lib)
    out["ours fit s"] = ext.diagnostics_["fit_seconds"]
    m = _match(ext.labels_[0], z[0])
    out["ours K err"] = float(np.median([
        _k_err(lib[i].K_, truth.K[j], truth.E[j], u_s, u_a) for i, j in m.items()]))
    seg_ho = lib.recognize(S_ho[0], A_ho[0])
    # EM can only choose among its states: compare on the same task (novelty off), and report
    # the labels with novelty on (a -1 counts as wrong) beside it
    out["ours held-out acc"] = _acc(seg_ho.best, z_ho[0], m)
    out["ours acc w/ novelty"] = _acc(seg_ho.labels, z_ho[0], m)
    seg_nv = lib.recognize(S_nv[0], A_nv[0])
    unseen = z_nv[0] == K_TRUE
    out["ours novel hit"] = float(np.mean(seg_nv.labels[unseen] == -1))
    known = np.r_[seg_ho.labels, seg_nv.labels[~unseen]]
    out["ours false alarm"] = float(np.mean(known == -1))
    out["ours act rmse"] = float(np.sqrt(np.mean((lib.act(S_ho[0]) - A_ho[0]) ** 2))) / noise_rms
    out["ours gate acc"] = _acc(lib.gate(S_ho[0]), z_ho[0], m)

    if em:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fit = fit_em(S, A, K_TRUE, seed=seed)
        out["EM fit s"] = fit.seconds
        m_em = _match(fit.states(S[0], A[0]), z[0])
        out["EM K err"] = float(np.median([
            _k_err(fit.K[i], truth.K[j], truth.E[j], u_s, u_a) for i, j in m_em.items()]))
        out["EM held-out acc"] = _acc(fit.states(S_ho[0], A_ho[0]), z_ho[0], m_em)

    ols = fit_ols(S, A)
    out["OLS fit s"] = ols.seconds
    out["OLS K err"] = float(np.median([
        _k_err(ols.K, truth.K[j], truth.E[j], u_s, u_a) for j in range(K_TRUE)]))
    out["OLS act rmse"] = float(np.sqrt(np.mean((ols.predict(S_ho[0])[0] - A_ho[0]) ** 2))
                                ) / noise_rms
    if bc_epochs > 0:
        bc = fit_bc(S, A, epochs=bc_epochs, seed=seed)
        out["BC fit s"] = bc.seconds
        out["BC act rmse"] = float(np.sqrt(np.mean((bc.predict(S_ho[0])[0] - A_ho[0]) ** 2))
                                   ) / noise_rms
    return out


#: Metrics where higher is better: their worse tail is the 10th percentile.
_HIGHER_BETTER = ("acc", "hit")


def _stat(rows: list[dict], key: str) -> str:
    """``median [worse tail]``: p10 for accuracies and hit rates, p90 for errors and times."""
    vals = np.array([r[key] for r in rows if key in r], dtype=float)
    if vals.size == 0:
        return "n/a"
    q = 0.1 if any(h in key for h in _HIGHER_BETTER) else 0.9
    return f"{np.median(vals):.4g} [{np.quantile(vals, q):.4g}]"


def report(rows: list[dict], title: str) -> list[tuple[str, bool, str]]:
    print(f"\n== {title}: {len(rows)} seeds, median [p10 of acc/hit, p90 of the rest] ==")
    metrics = ["n", "K err", "held-out acc", "acc w/ novelty", "novel hit", "false alarm",
               "gate acc",
               "act rmse", "fit s"]
    methods = ["ours", "EM", "OLS", "BC"]
    print(f"{'metric':<14}" + "".join(f"{m:>24}" for m in methods))
    for met in metrics:
        print(f"{met:<14}" + "".join(f"{_stat(rows, f'{m} {met}'):>24}" for m in methods))
    med = {k: float(np.median([r[k] for r in rows if k in r])) for k in rows[0]}
    n_right = sum(r["ours n"] == K_TRUE for r in rows)
    targets = [
        ("right number of primitives (untold)", n_right == len(rows),
         f"{n_right}/{len(rows)} seeds found {K_TRUE}"),
        ("unseen primitive flagged >= 90 %", med["ours novel hit"] >= 0.9,
         f"{med['ours novel hit']:.4f}"),
        ("false alarms <= 5 %", med["ours false alarm"] <= 0.05,
         f"{med['ours false alarm']:.4f}"),
    ]
    if "EM fit s" in med:  # the targets against the EM anchor (skipped by --smoke)
        ratio_t = float(np.median([r["EM fit s"] / r["ours fit s"] for r in rows]))
        ratio_k = med["ours K err"] / med["EM K err"]
        targets[1:1] = [
            ("K err <= 1.2x EM's (told k)", ratio_k <= 1.2, f"{ratio_k:.2f}x"),
            ("held-out acc >= EM's", med["ours held-out acc"] >= med["EM held-out acc"],
             f"{med['ours held-out acc']:.4f} vs {med['EM held-out acc']:.4f}")]
        targets.append(("fit >= 10x faster than EM", ratio_t >= 10, f"{ratio_t:.0f}x"))
    for name, ok, fig in targets:
        print(f"  target {name:<38} {'met' if ok else 'NOT met':>8}   ({fig})")
    return targets


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--snr", type=float, nargs="+", default=[20.0, 40.0])
    ap.add_argument("--bc-epochs", type=int, default=50, help="0 skips behaviour cloning")
    ap.add_argument("--no-clean-sensors", action="store_true",
                    help="skip the action-noise-only scenario (at the first SNR)")
    add_arguments(ap)
    args = ap.parse_args()
    em = not args.smoke
    steps = 6000
    if args.smoke:
        # seconds, not minutes: no EM anchor (its JAX compilation alone takes minutes on a
        # loaded machine; tests/test_benchmarks_smoke.py checks that the bench extra imports)
        args.seeds, args.snr, args.bc_epochs, args.no_clean_sensors = 1, [20.0], 1, True
        steps = 1200
    else:
        require("dynamax", "bench", "benchmarks/primordial.py (its EM baseline)")
    cap = Capture.start()
    t0 = time.perf_counter()
    if em:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rng = np.random.default_rng(12345)
            tr = make_primitives(rng, 3, D_S, D_A)
            S, A, _ = simulate(rng, tr, 6000, snr_db=30)
            tc = time.perf_counter()
            fit_em(S, A, K_TRUE, restarts=1, n_iters=2)
            for T in (3000,):
                S2, A2, _ = simulate(rng, tr, T, snr_db=30)
                fit_em(S2, A2, K_TRUE, restarts=1, n_iters=1)
        print(f"EM JIT compilation (not in the EM fit times): {time.perf_counter() - tc:.1f} s")
    else:
        print("smoke run: EM anchor skipped (no JAX compilation); its figures and targets "
              "are left out")
    scenarios = [(snr, True) for snr in args.snr]
    if not args.no_clean_sensors:
        scenarios.append((args.snr[0], False))
    all_targets = []
    for snr, eiv in scenarios:
        rows = []
        for seed in range(args.seeds):
            rows.append(run_seed(seed, snr, eiv, args.bc_epochs, em=em, steps=steps))
            print(f"  snr {snr:g} {'eiv' if eiv else 'clean-sensors'} seed {seed}: "
                  + ", ".join(f"{k}={v:.4g}" for k, v in rows[-1].items()), flush=True)
        name = f"{snr:g} dB, noise on {'sensors and actions' if eiv else 'actions only'}"
        all_targets.append((name, report(rows, name)))
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")
    for name, targets in all_targets:
        missed = [t[0] for t in targets if not t[1]]
        print(f"{name}: {len(targets) - len(missed)}/{len(targets)} targets met"
              + (f" (NOT met: {', '.join(missed)})" if missed else ""))
    save_result("primordial", {"arguments": vars(args), "stdout": cap.stop()}, DEPENDS_ON, args)


if __name__ == "__main__":
    main()
