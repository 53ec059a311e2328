"""PUMA primitives: extraction accuracy, replay and transformation figures (issue 11).

Run from the repository root: ``python -m benchmarks.primordial_puma [--out out/bench_primordial]
[--starts 100] [--quick]`` (about 10-20 minutes on one shared core; datasets and calibrations are
cached under ``--out``). Prints every figure against its target:

1. **Extraction** from demonstrations of the scripted damping operators (``stochastic``: white
   noise, plus the OU wander and the 80 ms reaction delay) on sensor A (``sensor_seed=0``). The
   delay is estimated from the data (held-out action RMS per delay). For each amount of
   demonstration (seconds) one primitive per task (TLS, supervised by the recorded label, and
   the unsupervised ``SkillExtractor`` for comparison) is compared with the true raw-count
   controller ``K = D^-1 K_d T C`` (``sfm_toolkit.skills.true_controller``) on held-out
   demonstrations:

   * ``K err (excited)``: ``||(K_hat - K) S_c^T|| / ||K S_c^T||`` over the centred held-out
     readings ``S_c`` (the error of the controller on the sensor directions in proportion to how
     much the demonstrations excite them); ``dim``: directions excited above 10 x the gauge noise;
     ``K err (proj)``: ``||(K_hat - K) P|| / ||K P||`` with ``P`` the projector on them
     (unweighted, every excited direction counts alike);
   * ``pred err``: held-out actions of the primitive against the operator's noise-free action
     (``||a_hat - a_true|| / ||a_true||``); ``vs recorded``: against the recorded actions, whose
     floor ``||a_true - a_rec|| / ||a_rec||`` is the operator's own wander and noise.

   ``per-episode b``: the labelled fit with one offset per episode
   (``sfm_toolkit.episode_offsets``; the operator re-tares, so ``b`` differs per episode).
   Target: within 5 % from <= 60 s of demonstration.
2. **Replay** on ``--starts`` random starts (seeds 1000+, never demonstrated): the extracted
   guarded move (target >= 95 % reach the target force without exceeding the limit) and the
   flat-plate mating by the library's gate (target >= 90 %), beside the scripted operators and
   behaviour cloning (``benchmarks/skill_baselines.py``) trained on the same demonstrations.
3. **Recognition** of held-out matings against the recorded labels, overall and on the steps
   where the two true controllers act differently; with the training label process (default)
   and with the switch penalty alone. Target: agreement at least the EM fit's.
4. **Transformation**: (1) frame: the guarded move learned on the table, against the wall
   (``surface="wall"``), with the 0.1 kg adapter and with a 0.5 kg tool; untransformed against
   re-tared (``TaredPolicy``); (2) sensor: the guarded move learned on sensor A carried to
   sensor B (``sensor_seed=1``) through both sensors' shape-from-motion calibrations
   (``carry_to_sensor``), against the untransformed primitive and B's own operator.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import sfm_envs  # noqa: F401 - registers the environments
from benchmarks._results import add_arguments, require, save_result
from demos.puma_primitives import (
    PUMA,
    calibrate_sensor,
    record_demonstrations,
)
from sfm_envs.operators import make_operator
from sfm_toolkit.episode_offsets import library_with_per_episode_offsets
from sfm_toolkit.skills import (
    MatingOperator,
    TaredPolicy,
    carry_to_sensor,
    estimate_delay,
    library_from_labels,
    load_demonstrations,
    recognize,
    run_policy,
    true_controller,
)

DEPENDS_ON = ["benchmarks/skill_baselines.py", "demos/puma_primitives.py", "primordial",
              "sfm_toolkit/skills.py", "sfm_toolkit/puma_skills.py",
              "sfm_toolkit/episode_offsets.py", "sfm_envs/envs/puma_wrist.py",
              "sfm_envs/operators", "sfm_envs/sensors.py", "sfm_envs/robots", "sfm_envs/sim.py",
              "calibration", "sfm_toolkit/wrist_protocol.py"]
DT = 0.02
NOISE_COUNTS = 2.0  # the gauges' noise (StrainGaugeSensor default), for the excited dimension
TOOL = {"payload_mass": 0.5, "payload_offset": [0.0, 0.0, 0.04]}


def say(text: str = "") -> None:
    print(text, flush=True)


# -- datasets ----------------------------------------------------------------------------------
def datasets(data: Path, n_train: int, n_test: int, n_mating: int,
             n_tool: int = 20) -> dict[str, str]:
    ids = {}
    for kind in ("guarded_move", "accommodate", "mating"):
        n = n_mating if kind == "mating" else n_train
        ids[kind] = record_demonstrations(data, f"sfm/bench-{kind.replace('_', '-')}/train-v0",
                                          kind, n, seed=0)
        ids[kind + "/test"] = record_demonstrations(
            data, f"sfm/bench-{kind.replace('_', '-')}/test-v0", kind, n_test, seed=500)
    ids["tool"] = record_demonstrations(data, "sfm/bench-guarded-move-tool/train-v0",
                                        "guarded_move", n_tool, seed=0, env_kwargs=TOOL)
    return ids


# -- extraction accuracy -----------------------------------------------------------------------
def true_actions(seq: Any, controllers: dict[str, Any]) -> np.ndarray:
    """The operator's noise-free actions for a recorded episode (per-step label)."""
    A = np.empty_like(seq.actions)
    for name, tc in controllers.items():
        m = np.asarray(seq.labels, dtype=str) == name
        A[m] = tc.actions(seq.sensors)[m]
    return A


def errors(p: Any, tc: Any, test: list[Any], controllers: dict[str, Any]) -> dict[str, float]:
    d = tc.delay_steps
    S = [sq.sensors[np.maximum(np.arange(len(sq.sensors)) - d, 0)] for sq in test]
    Sc = np.concatenate([s - s.mean(0) for s in S])
    dK = p.K_ - tc.K
    weighted = np.linalg.norm(Sc @ dK.T) / np.linalg.norm(Sc @ tc.K.T)
    _, sv, Vt = np.linalg.svd(Sc, full_matrices=False)
    dim = int(np.sum(sv > 10 * NOISE_COUNTS * np.sqrt(len(Sc))))
    P = Vt[:dim].T @ Vt[:dim]
    proj = np.linalg.norm(dK @ P) / np.linalg.norm(tc.K @ P)
    num = den = num_rec = den_rec = floor = 0.0
    for sq in test:
        a_hat = p.predict(sq.sensors)[0]
        a_true = true_actions(sq, controllers)
        num += np.sum((a_hat - a_true) ** 2)
        den += np.sum(a_true ** 2)
        num_rec += np.sum((a_hat - sq.actions) ** 2)
        den_rec += np.sum(sq.actions ** 2)
        floor += np.sum((a_true - sq.actions) ** 2)
    # unweighted error on the k most excited directions, k = 1..dim
    top = [float(np.linalg.norm(dK @ Vt[:k].T) / np.linalg.norm(tc.K @ Vt[:k].T))
           for k in range(1, dim + 1)]
    return {"K_weighted": float(weighted), "K_proj": float(proj), "dim": dim, "K_top": top,
            "excitation": (sv[:dim] / np.sqrt(len(Sc))).tolist(),
            "pred": float(np.sqrt(num / den)), "pred_recorded": float(np.sqrt(num_rec / den_rec)),
            "floor": float(np.sqrt(floor / den_rec))}


class _Linear:
    """``a = K s_(t-d) + b`` from a baseline fit (``K``, ``b``), with ``predict`` on sequences."""

    def __init__(self, K: np.ndarray, b: np.ndarray, delay: int) -> None:
        self.K_, self.b_, self.delay = K, b, delay

    def predict(self, S: np.ndarray) -> tuple[np.ndarray, None]:
        return S[np.maximum(np.arange(len(S)) - self.delay, 0)] @ self.K_.T + self.b_, None


def ols(seqs: list[Any], delay: int) -> _Linear:
    """Least squares on the same delayed features (``benchmarks/skill_baselines.fit_ols``)."""
    from benchmarks.skill_baselines import fit_ols

    fit = fit_ols([sq.sensors[np.maximum(np.arange(len(sq.sensors)) - delay, 0)] for sq in seqs],
                  [sq.actions for sq in seqs])
    return _Linear(fit.K, fit.b, delay)


def extraction_curve(ids: dict[str, str], data: Path, controllers: dict[str, Any],
                     counts: list[int]) -> dict[str, Any]:
    from primordial import SkillExtractor

    out: dict[str, Any] = {}
    for task in ("guarded_move", "accommodate"):
        train = load_demonstrations(ids[task], data_path=data)
        test = load_demonstrations(ids[task + "/test"], data_path=data)
        delay, table = estimate_delay(train[:20])
        say(f"\n{task}: reaction delay estimated {delay} steps (operator: "
            f"{controllers[task].delay_steps}); held-out action RMS per delay: "
            + ", ".join(f"{d}: {v:.4f}" for d, v in table.items()))
        say(f"{'episodes':>8} {'seconds':>8} | {'K err (excited)':>15} {'dim':>3} "
            f"{'K err (proj)':>12} {'pred err':>8} {'vs recorded':>11} {'floor':>6} | "
            f"unsupervised: {'n prim':>6} {'K err':>6} {'pred':>6} | OLS: {'K err':>6} {'pred':>6}"
            f" | per-episode b: {'K err':>6} {'pred':>6}")
        rows = []
        for n in counts:
            seqs = train[:n]
            seconds = sum(len(sq.actions) for sq in seqs) * DT
            p = library_from_labels(seqs, [delay])[0]
            e = errors(p, controllers[task], test, controllers)
            try:
                ext = SkillExtractor(lags=[delay]).fit(seqs)
                big = max(ext.library_, key=lambda q: q.n_samples_)
                eu = errors(big, controllers[task], test, controllers)
                n_prim = len(ext.library_)
            except ValueError as exc:  # too few steps for the unsupervised segmentation
                eu, n_prim = {"K_weighted": float("nan"), "pred": float("nan")}, f"- ({exc})"[:6]
            eo = errors(ols(seqs, delay), controllers[task], test, controllers)
            ef = errors(library_with_per_episode_offsets(seqs, [delay])[0],
                        controllers[task], test, controllers)
            rows.append({"episodes": n, "seconds": seconds, **e,
                         "unsupervised": {"n_primitives": n_prim, **eu}, "ols": eo,
                         "per_episode_offsets": ef})
            say(f"{n:>8} {seconds:>8.1f} | {100 * e['K_weighted']:>14.1f}% {e['dim']:>3} "
                f"{100 * e['K_proj']:>11.1f}% {100 * e['pred']:>7.1f}% "
                f"{100 * e['pred_recorded']:>10.1f}% {100 * e['floor']:>5.1f}% | "
                f"{n_prim!s:>19} {100 * eu['K_weighted']:>5.1f}% {100 * eu['pred']:>5.1f}% | "
                f"{100 * eo['K_weighted']:>10.1f}% {100 * eo['pred']:>5.1f}% | "
                f"{100 * ef['K_weighted']:>21.1f}% {100 * ef['pred']:>5.1f}%")
        # the spread at about 60 s: disjoint sets of demonstrations of that length
        k60 = max(1, len(first_n_seconds(train, 60.0)))
        sets = [train[i:i + k60] for i in range(0, len(train) - k60 + 1, k60)]
        spread = [errors(library_from_labels(q, [delay])[0], controllers[task], test,
                         controllers) for q in sets]
        spread_fe = [errors(library_with_per_episode_offsets(q, [delay])[0],
                            controllers[task], test, controllers) for q in sets]
        e60 = errors(library_from_labels(train[:k60], [delay])[0], controllers[task], test,
                     controllers)
        say("at about 60 s, per excited direction (rms reading along it, counts; unweighted "
            "K err on the k most excited): " + ", ".join(
                f"{x:.0f}: {100 * y:.1f} %" for x, y in zip(e60["excitation"], e60["K_top"],
                                                           strict=True)))
        say(f"disjoint sets of {k60} demonstrations (about 60 s): K err (excited) "
            + ", ".join(f"{100 * e['K_weighted']:.1f}" for e in spread) + " %; pred err "
            + ", ".join(f"{100 * e['pred']:.1f}" for e in spread) + " %; with per-episode "
            "offsets K err " + ", ".join(f"{100 * e['K_weighted']:.1f}" for e in spread_fe)
            + " %, pred err " + ", ".join(f"{100 * e['pred']:.1f}" for e in spread_fe) + " %")
        for label, get in (("", lambda r: r), (" (per-episode offsets)",
                                               lambda r: r["per_episode_offsets"])):
            hit = [r["seconds"] for r in rows
                   if get(r)["K_weighted"] <= 0.05 and get(r)["pred"] <= 0.05]
            say(f"target{label} (K err and pred err within 5 % from <= 60 s): "
                + (f"first met at {hit[0]:.0f} s" if hit else "not met in the range measured")
                + (" -> MET" if hit and hit[0] <= 60 else " -> NOT MET"))
        out[task] = {"delay": delay, "delay_table": table, "rows": rows, "spread_60s": spread,
                     "spread_60s_per_episode_offsets": spread_fe}
    return out


def first_n_seconds(seqs: list[Any], seconds: float) -> list[Any]:
    out, total = [], 0.0
    for sq in seqs:
        if total >= seconds:
            break
        out.append(sq)
        total += len(sq.actions) * DT
    return out


# -- replay ------------------------------------------------------------------------------------
class DelayedPolicy:
    """An array policy (``predict(s) -> (a, None)``) fed ``s_(t-d)`` of ``obs[key]``, the same
    features as the primitives (the history filled with the first observation at a reset)."""

    def __init__(self, fit: Any, delay: int, key: str = "gauges") -> None:
        self.fit, self.delay, self.key = fit, int(delay), key
        self._hist: list[np.ndarray] = []

    def predict(self, obs: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        s = np.asarray(obs[self.key], dtype=np.float64)
        if not self._hist or (episode_start is not None and bool(np.any(episode_start))):
            self._hist = [s] * (self.delay + 1)
        else:
            self._hist = [s] + self._hist[:-1]
        a, _ = self.fit.predict(self._hist[-1], deterministic=deterministic)
        return np.clip(a, -1.0, 1.0), None


def bc_policy(seqs: list[Any], delay: int) -> Any:
    """Behaviour cloning (``benchmarks/skill_baselines.fit_bc``: an SB3 ``ActorCriticPolicy``
    by maximum likelihood) on the same demonstrations and features ``s_(t-d)``."""
    from benchmarks.skill_baselines import fit_bc

    S = [sq.sensors[np.maximum(np.arange(len(sq.sensors)) - delay, 0)] for sq in seqs]
    fit = fit_bc(S, [sq.actions for sq in seqs])
    say(f"  behaviour cloning: {fit.seconds:.0f} s of training, final NLL {fit.final_nll:.2f}")
    return DelayedPolicy(fit, delay)


def table_row(summary: Any) -> dict[str, Any]:
    return {"policy": summary.policy, "success_rate": summary.success_rate,
            "exceeded": summary.exceeded,
            "median_steps": float(np.median([e.steps for e in summary.episodes])),
            "final_force_mean": float(np.mean([e.final_force for e in summary.episodes]))}


def replay_section(ids: dict[str, str], data: Path, starts: list[int], seconds: float,
                   delay: int, bc: bool = True) -> dict[str, Any]:
    """``bc=False`` (the smoke run) leaves out behaviour cloning (torch's import and training
    are most of a smoke run's time; ``benchmarks/primordial.py --smoke`` trains it)."""
    res: dict[str, Any] = {}
    for kind, target in (("guarded_move", 0.95), ("mating", 0.90)):
        seqs = first_n_seconds(load_demonstrations(ids[kind], data_path=data), seconds)
        lib = library_from_labels(seqs, [delay])
        env = gym.make(PUMA, task="accommodate" if kind == "mating" else "guarded_move")
        policies: list[tuple[str, Any, bool]] = [("primitives (labelled)", lib.policy(env), True)]
        if kind == "mating":
            from primordial import SkillExtractor

            ext = SkillExtractor(lags=[delay]).fit(seqs)
            policies.append((f"primitives (unsupervised, {len(ext.library_)})",
                             ext.library_.policy(env), True))
            policies.append(("scripted mating operator", MatingOperator(env, seed=7), False))
            policies.append(("scripted accommodate operator",
                             make_operator(env, "accommodate", seed=7), False))
        else:
            policies.append(("scripted operator", make_operator(env, seed=7), False))
        try:
            if bc:
                policies.append(("behaviour cloning", bc_policy(seqs, delay), True))
            else:
                say("  (behaviour cloning skipped: --smoke)")
        except ImportError as exc:
            say(f"  (behaviour cloning unavailable: {exc})")
        say(f"\nreplay: {kind} on {len(starts)} random starts (learned from "
            f"{sum(len(s.actions) for s in seqs) * DT:.0f} s, {len(seqs)} demonstrations); "
            f"target >= {100 * target:.0f} %")
        rows = []
        for name, pol, det in policies:
            s = run_policy(env, pol, starts, deterministic=det, name=name)
            rows.append(table_row(s))
            say(f"  {s.describe()}")
        env.close()
        ok = rows[0]["success_rate"] >= target
        say(f"  target: {100 * rows[0]['success_rate']:.0f} % -> {'MET' if ok else 'NOT MET'}")
        res[kind] = rows
    return res


def recognition_section(ids: dict[str, str], data: Path, seconds: float, delay: int,
                        controllers: dict[str, Any], em: bool = True) -> dict[str, Any]:
    seqs = first_n_seconds(load_demonstrations(ids["mating"], data_path=data), seconds)
    lib = library_from_labels(seqs, [delay])
    lib.metadata["primitive_labels"] = ["guarded_move", "accommodate"]
    rec = recognize(ids["mating/test"], lib, data_path=data)
    test = load_demonstrations(ids["mating/test"], data_path=data)
    # steps where the two true controllers act differently (beyond 3x the action noise)
    g, a = controllers["guarded_move"], controllers["accommodate"]
    differ = np.concatenate([np.linalg.norm(g.actions(sq.sensors) - a.actions(sq.sensors), axis=1)
                             > 3 * 0.003 * np.sqrt(6) for sq in test])
    t, p = np.concatenate(rec.truth), np.concatenate(rec.predicted)
    names = np.array(["guarded_move", "accommodate", "novel"])

    def named(seqs_: list[Any], **kw: Any) -> np.ndarray:
        return np.concatenate([names[lib.recognize({"gauges": sq.sensors}, sq.actions,
                                                   **kw).labels] for sq in seqs_])

    def agree(q: np.ndarray) -> tuple[float, float]:
        return float(np.mean(t == q)), float(np.mean((t == q)[differ]))

    gate = np.concatenate([names[lib.gate({"gauges": sq.sensors})] for sq in test])
    if not em:
        say("  (EM anchor skipped: --no-em or --smoke)")
    em = em_agreement(seqs, test, delay, t, differ) if em else None
    # a set-up the library never saw: guarded moves with the 0.5 kg tool (another tare, so
    # another offset for the untared primitives) should be novel
    novel_tool = float(np.mean(named(load_demonstrations(ids["tool"], data_path=data))
                               == "novel"))
    out = {"em": em, "distinguishable_fraction": float(np.mean(differ)),
           "gate_agreement": float(np.mean(t == gate)), "novel": float(np.mean(p == "novel")),
           "novel_tool": novel_tool}
    # the default; without the novelty test; the switch penalty alone (no label process)
    for key, q in (("agreement", p), ("agreement_no_novelty", named(test, novelty=False)),
                   ("switch_penalty_only", named(test, temporal=False)),
                   ("switch_penalty_only_no_novelty", named(test, novelty=False,
                                                            temporal=False))):
        out[key], out[key + "_distinguishable"] = agree(q)
    say("\nrecognition of held-out matings (labelled library):")
    say(rec.summary())
    say(f"  agreement {100 * out['agreement']:.1f} % of all steps, "
        f"{100 * out['agreement_distinguishable']:.1f} % of the "
        f"{100 * out['distinguishable_fraction']:.0f} % "
        f"where the two true controllers differ; without the novelty test "
        f"{100 * out['agreement_no_novelty']:.1f} % / "
        f"{100 * out['agreement_no_novelty_distinguishable']:.1f} %; the gate (observations "
        f"only) {100 * out['gate_agreement']:.1f} %")
    say(f"  novel: {100 * out['novel']:.1f} % of the held-out matings' steps, "
        f"{100 * novel_tool:.1f} % of the guarded moves with the 0.5 kg tool (never seen)")
    say(f"  without the training label process (switch penalty only): "
        f"{100 * out['switch_penalty_only']:.1f} % / "
        f"{100 * out['switch_penalty_only_distinguishable']:.1f} %, without novelty "
        f"{100 * out['switch_penalty_only_no_novelty']:.1f} % / "
        f"{100 * out['switch_penalty_only_no_novelty_distinguishable']:.1f} %")
    if em:
        say(f"  EM switching regression (dynamax, told 2 states, best label assignment): "
            f"{100 * em['agreement']:.1f} % of all steps, {100 * em['distinguishable']:.1f} % "
            f"where the controllers differ ({em['seconds']:.0f} s to fit)")
        better = out["agreement"] >= em["agreement"]
        say(f"  target (held-out agreement >= the EM fit's): {100 * out['agreement']:.1f} % "
            f"against {100 * em['agreement']:.1f} % -> {'MET' if better else 'NOT MET'}")
    return out


def em_agreement(train: list[Any], test: list[Any], delay: int, truth: np.ndarray,
                 differ: np.ndarray) -> dict[str, float] | None:
    """The EM baseline (``benchmarks/skill_baselines.fit_em``) on the same delayed features."""
    try:
        from benchmarks.skill_baselines import fit_em
    except ImportError as exc:  # dynamax is the bench extra
        say(f"  (EM baseline unavailable: {exc})")
        return None

    def feats(sq: Any) -> np.ndarray:
        return sq.sensors[np.maximum(np.arange(len(sq.sensors)) - delay, 0)]

    fit = fit_em([feats(sq) for sq in train], [sq.actions for sq in train], n_states=2)
    z = np.concatenate([fit.states(feats(sq), sq.actions) for sq in test])
    names = np.array(["guarded_move", "accommodate"])
    best = max((names[z], names[1 - z]), key=lambda p: np.mean(p == truth))
    return {"agreement": float(np.mean(best == truth)),
            "distinguishable": float(np.mean((best == truth)[differ])), "seconds": fit.seconds}


# -- transformations ---------------------------------------------------------------------------
def frame_section(ids: dict[str, str], data: Path, starts: list[int], seconds: float,
                  delay: int) -> dict[str, Any]:
    res: dict[str, Any] = {}
    say("\ntransformation (1): a guarded move learned on the table, against the wall")
    for label, ds, kw in (("0.1 kg adapter", ids["guarded_move"], {}),
                          ("0.5 kg tool", ids["tool"], TOOL)):
        lib = library_from_labels(first_n_seconds(load_demonstrations(ds, data_path=data),
                                                  seconds), [delay])
        from sfm_toolkit.skills import _provenance

        seqs = first_n_seconds(load_demonstrations(ds, data_path=data), seconds)
        lib.metadata.update(_provenance(seqs, data, list(seqs[0].sensor_keys)))
        rows = []
        for surface in ("table", "wall"):
            env = gym.make(PUMA, task="guarded_move", surface=surface, **kw)
            for name, pol, det in (("untransformed", lib.policy(env), True),
                                   ("re-tared", TaredPolicy(lib, env), True),
                                   ("scripted operator", make_operator(env, seed=7), False)):
                s = run_policy(env, pol, starts, deterministic=det, name=f"{name} ({surface})")
                rows.append({"surface": surface, **table_row(s)})
                say(f"  [{label}] {s.describe()}; mean final force "
                    f"{rows[-1]['final_force_mean']:.2f} N")
            env.close()
        res[label] = rows
    return res


def sensor_section(ids: dict[str, str], data: Path, out: Path, starts: list[int],
                   seconds: float, delay: int, sweep_time: float) -> dict[str, Any]:
    from calibration.model import Calibration

    cals = {}
    for seed in (0, 1):
        path = out / f"calibration_sensor{seed}.json"
        if path.is_file():
            cals[seed] = Calibration.load(path)
            continue
        t0 = time.perf_counter()
        c = calibrate_sensor(seed, data, sweep_time=sweep_time)
        c.calibration.save(path)
        cals[seed] = c.calibration
        say(f"  sensor {seed}: SfM calibration from {c.wave_seconds:.0f} s of waving, force "
            f"RMSE {c.force_rmse:.3f} N, torque {c.torque_rmse:.4f} N·m "
            f"({time.perf_counter() - t0:.0f} s)")
    lib = library_from_labels(first_n_seconds(load_demonstrations(ids["guarded_move"],
                                                                  data_path=data), seconds),
                              [delay])
    env_b = gym.make(PUMA, task="guarded_move", sensor_seed=1)
    env_a = gym.make(PUMA, task="guarded_move", sensor_seed=0)

    class _TrueCal:
        def __init__(self, env: gym.Env) -> None:
            s = env.unwrapped.sensor
            self.matrix_, self.bias_ = s.true_calibration_matrix, s.true_bias

    lib_b = carry_to_sensor(lib, cals[0], cals[1])
    lib_oracle = carry_to_sensor(lib, _TrueCal(env_a), _TrueCal(env_b))
    K_b_true = true_controller(env_b).K
    K_a, K_b, K_o = lib[0].K_, lib_b[0].K_, lib_oracle[0].K_
    say("\ntransformation (2): the guarded move learned on sensor A (seed 0) run on sensor B "
        "(seed 1), no new demonstration")
    rel = {name: float(np.linalg.norm(K - K_b_true) / np.linalg.norm(K_b_true))
           for name, K in (("transformed", K_b), ("true calibrations", K_o),
                           ("untransformed", K_a))}
    say("  K on B against B's true controller (||K - K_B|| / ||K_B||): "
        + ", ".join(f"{k} {v:.3f}" for k, v in rel.items()))
    rows = []
    for name, pol, det in (("untransformed (A's counts on B)", lib.policy(env_b), True),
                           ("transformed via SfM calibrations", lib_b.policy(env_b), True),
                           ("transformed via the true calibrations", lib_oracle.policy(env_b),
                            True),
                           ("B's scripted operator", make_operator(env_b, seed=7), False)):
        s = run_policy(env_b, pol, starts, deterministic=det, name=name)
        rows.append(table_row(s))
        say(f"  {s.describe()}")
    env_a.close()
    env_b.close()
    return {"rows": rows, "K_error_on_B": rel}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/bench_primordial"))
    parser.add_argument("--starts", type=int, default=100, help="random starts per policy")
    parser.add_argument("--seconds", type=float, default=60.0,
                        help="demonstration seconds for replay, recognition and transforms")
    parser.add_argument("--quick", action="store_true",
                        help="20 starts, fewer curve points, 60 s calibration waves")
    parser.add_argument("--only", default="all",
                        help="comma list of: curve, replay, recognition, frame, sensor")
    parser.add_argument("--no-em", action="store_true",
                        help="recognition without the EM anchor (needs the bench extra)")
    add_arguments(parser)
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    only = set(args.only.split(",")) if args.only != "all" else {
        "curve", "replay", "recognition", "frame", "sensor"}
    if "recognition" in only and not args.no_em and not args.smoke:
        # before the minute of recording: the EM anchor of the recognition figures
        require("dynamax", "bench", "the recognition section's EM anchor (--no-em skips it)")
    if args.smoke:  # tiny sizes, its own folder (datasets are cached by id under --out)
        if args.out == parser.get_default("out"):
            args.out = Path("out/bench_primordial_smoke")
        args.starts, args.seconds = 1, 4.0
    args.out.mkdir(parents=True, exist_ok=True)
    data = args.out / "datasets"
    starts = list(range(1000, 1000 + (20 if args.quick else args.starts)))
    sizes = dict(n_train=2, n_test=1, n_mating=2, n_tool=1) if args.smoke else dict(
        n_train=60, n_test=20, n_mating=40)
    ids = datasets(data, **sizes)
    say(f"datasets ready in {data} ({time.perf_counter() - t0:.0f} s)")
    env = gym.make(PUMA, task="guarded_move")
    controllers = {t: true_controller(env, t) for t in ("guarded_move", "accommodate")}
    env.close()
    report: dict[str, Any] = {}
    counts = [1, 2, 5, 10, 20, 40, 60] if args.quick else [1, 2, 3, 5, 8, 12, 16, 20, 30, 45, 60]
    if args.smoke:
        counts = [1, 2]
    delay = 4
    if "curve" in only:
        report["extraction"] = extraction_curve(ids, data, controllers, counts)
        delay = report["extraction"]["guarded_move"]["delay"]
    if "replay" in only:
        report["replay"] = replay_section(ids, data, starts, args.seconds, delay,
                                          bc=not args.smoke)
    if "recognition" in only:
        report["recognition"] = recognition_section(ids, data, args.seconds, delay, controllers,
                                                    em=not (args.no_em or args.smoke))
    if "frame" in only:
        report["frame"] = frame_section(ids, data, starts, args.seconds, delay)
    if "sensor" in only:
        report["sensor"] = sensor_section(ids, data, args.out, starts, args.seconds, delay,
                                          5.0 if args.smoke else 60.0 if args.quick else 180.0)
    (args.out / "report.json").write_text(json.dumps(report, indent=1, default=str))
    report["arguments"] = {k: str(v) for k, v in vars(args).items()}
    report["seconds"] = time.perf_counter() - t0
    if args.only == "all" and not args.quick:
        save_result("primordial_puma", report, DEPENDS_ON, args)
    say(f"\ntotal {time.perf_counter() - t0:.0f} s (shared machine: timings are noisy); "
        f"report in {args.out / 'report.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
