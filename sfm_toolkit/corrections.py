"""Learning from corrections: recordings in which an operator took over from a policy.

``sfm-record ENV --policy skills.json --device keyboard|gamepad|scripted`` records who acted at
every step (``info["actor"]``: ``"policy"`` or ``"operator"``) and the policy's proposal
(``info["policy_action"]``); see :mod:`sfm_envs.teleop.takeover`. ``sfm-skills extract DEMO
CORRECTIONS... -o skills.json`` learns from both: a dataset with actor flags is a corrections
dataset, and only the steps of :data:`STEP_RULES` that it keeps count (the others are left
unlabelled, so the supervised extraction skips them while the features, traces included, still
run over the whole episode).

Which steps count (``correction_steps``):

``"operator"`` (the default)
    the operator's steps only: what HG-DAgger (Kelly et al. 2019) aggregates. The policy's
    own steps add nothing the library does not already do, and the steps that led to a
    takeover are exactly what it should not learn.
``"approved"``
    the operator's steps and the policy's steps the operator let pass, except the
    ``window`` steps before each takeover (the lead-up to the trouble): implicit approval, as
    intervention-weighted regression (Mandlekar et al. 2020) uses it.
``"all"``
    every step, as recorded (plain imitation of the mixed driving).

The choice is measured in ``benchmarks/wander_corrections.py --compare-steps`` (on arenas
outside the evaluation set; ``docs/recording.md``).

Also here, as the toolkit's side of ``sfm-record --policy``: :func:`load_policy` (a
``primordial`` library file -> its gate policy on the recording's environment), the loader
``sfm_envs`` is told about by name and never imports.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

__all__ = ["STEP_RULES", "DEFAULT_STEPS", "DEFAULT_WINDOW", "load_policy", "actor_flags",
           "kept_steps", "apply_corrections", "CorrectionStats", "correction_stats"]

ACTOR_KEY = "actor"  # sfm_envs.teleop.takeover.ACTOR_KEY (not imported: no env code needed)
OPERATOR = "operator"
POLICY = "policy"
STEP_RULES = ("operator", "approved", "all")
DEFAULT_STEPS = "operator"
DEFAULT_WINDOW = 20  # steps (1 s at 20 Hz) before a takeover that "approved" leaves out


def load_policy(path: str | os.PathLike, env: Any) -> Any:
    """``sfm-record --policy skills.json``'s loader: the library's gate policy on ``env``
    (``PrimitiveLibrary.load(path).policy(env)``)."""
    from primordial import PrimitiveLibrary

    return PrimitiveLibrary.load(path).policy(env)


def actor_flags(dataset_id: str, data_path: str | os.PathLike | None = None
                ) -> list[np.ndarray] | None:
    """Per episode, ``(n,)`` str: who produced each action (``None``: the dataset has no actor
    flags, i.e. it is not a corrections recording)."""
    from sfm_envs.recording import load_dataset

    ds = load_dataset(dataset_id, data_path=data_path)
    out = []
    for ep in ds.iterate_episodes():
        infos = ep.infos or {}
        if ACTOR_KEY not in infos:
            return None
        out.append(np.array([v.decode() if isinstance(v, bytes) else str(v)
                             for v in infos[ACTOR_KEY][1:]]))
    return out


def kept_steps(actors: np.ndarray, steps: str = DEFAULT_STEPS,
               window: int = DEFAULT_WINDOW) -> np.ndarray:
    """``(n,)`` bool: the steps of one corrections episode that count (module docstring)."""
    if steps not in STEP_RULES:
        raise ValueError(f"correction steps {steps!r}: use one of {STEP_RULES}.")
    actors = np.asarray(actors, dtype=str)
    op = actors == OPERATOR
    if steps == "operator":
        return op
    if steps == "all":
        return np.ones(len(actors), dtype=bool)
    keep = np.ones(len(actors), dtype=bool)
    starts = np.flatnonzero(op & ~np.r_[False, op[:-1]])
    for t in starts:
        keep[max(0, t - int(window)):t] = False
    return keep | op


def apply_corrections(seqs: Sequence[Any], data_path: str | os.PathLike | None = None,
                      steps: str = DEFAULT_STEPS, window: int = DEFAULT_WINDOW,
                      use_labels: bool = True) -> tuple[list[Any], list[str]]:
    """The episodes with, in those of corrections datasets, the labels of the steps that do
    not count blanked (``""``: left out by the supervised fit), and the corrections datasets'
    ids. Demonstrations (no actor flags) are unchanged. Corrections need ``use_labels`` (the
    unsupervised fit has no way to leave steps out)."""
    flags: dict[str, list[np.ndarray] | None] = {}
    out = []
    for sq in seqs:
        if sq.dataset_id not in flags:
            flags[sq.dataset_id] = actor_flags(sq.dataset_id, data_path)
        actors = flags[sq.dataset_id]
        if actors is None:
            out.append(sq)
            continue
        if not use_labels:
            from sfm_toolkit.skills import SkillsError

            raise SkillsError(f"{sq.dataset_id} is a corrections recording (actor flags): "
                              "extract with --use-labels, so that only its counted steps "
                              "are learnt from.")
        keep = kept_steps(actors[sq.episode], steps, window)
        out.append(replace(sq, labels=np.where(keep, np.asarray(sq.labels, dtype=str), "")))
    return out, [ds for ds, f in flags.items() if f is not None]


@dataclass
class CorrectionStats:
    """Of a corrections dataset: steps, operator steps, takeovers, the control period (s)."""

    steps: int
    operator_steps: int
    takeovers: int
    dt: float = 0.05

    @property
    def operator_minutes(self) -> float:
        return self.operator_steps * self.dt / 60.0

    @property
    def minutes(self) -> float:
        return self.steps * self.dt / 60.0


def correction_stats(dataset_id: str, data_path: str | os.PathLike | None = None,
                     dt: float = 0.05) -> CorrectionStats:
    """Steps, operator steps and takeovers (policy -> operator handovers) of a dataset."""
    actors = actor_flags(dataset_id, data_path)
    if actors is None:
        raise ValueError(f"{dataset_id} has no actor flags: not a corrections recording.")
    n = op = k = 0
    for a in actors:
        is_op = a == OPERATOR
        n += len(a)
        op += int(is_op.sum())
        k += int(np.sum(is_op & ~np.r_[False, is_op[:-1]]))
    return CorrectionStats(n, op, k, dt)
