"""Primitives with one offset per episode (fixed effects), for operators that re-tare.

A PUMA damping operator acts on its wrench estimate from readings tared on the episode's first
reading (:mod:`sfm_toolkit.puma_skills`): ``a_t = K z_(t-d) + b_i`` with
``b_i = offset - K z_tare,i``, so the offset differs from episode to episode (the tare's noise and
the start pose), and one pooled offset across episodes misfits ``K`` wherever the episodes' mean
readings differ. The within (fixed-effects) estimator fits ``K`` by TLS on each episode's centred
features ``φ_t - φ̄_i`` and actions ``a_t - ā_i`` (per label, ``K`` shared by the episodes),
which removes every ``b_i``; the primitive then keeps the pooled offset ``b = ā - K φ̄`` (all
that an unseen episode, whose offset is unknown until it is tared, can use) and the residual
covariance ``Σ`` about it.

:func:`with_per_episode_offsets` replaces each primitive of a supervised library
(:func:`sfm_toolkit.skills.library_from_labels`) by its within fit; the gate (observations only)
and the novelty thresholds are the library's own.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["within_fit", "with_per_episode_offsets", "library_with_per_episode_offsets"]


def within_fit(
    F: Sequence[np.ndarray],
    A: Sequence[np.ndarray],
    feature_scale: np.ndarray,
    action_scale: np.ndarray,
) -> dict[str, Any]:
    """Fixed-effects TLS over episodes ``F[i] (n_i, d_f)``, ``A[i] (n_i, d_a)`` (input units):
    ``K (d_a, d_f)`` from the episode-centred data, the pooled ``b (d_a,)``, ``Σ (d_a, d_a)``
    about it, and the fitted ``primitive`` of the centred data (rank, excited directions).
    ``feature_scale (d_f,)``, ``action_scale (d_a,)``: the channel divisors ``σ`` of the fit."""
    from primordial.primitive import COV_FLOOR, fit_primitive

    keep = [i for i in range(len(F)) if len(F[i])]
    if not keep:
        raise ValueError("no steps to fit: every episode is empty for this label.")
    Fw = np.concatenate([F[i] - F[i].mean(0) for i in keep])
    Aw = np.concatenate([A[i] - A[i].mean(0) for i in keep])
    # the library's channel scales, as for the pooled fit (the rank is chosen on them): scales
    # of the centred data would weigh a channel by its contact excursion instead (PUMA guarded
    # move: rank 3 of 6 excited directions, K err 24 % at 62 s instead of 5 %)
    p = fit_primitive(Fw, Aw, np.asarray(feature_scale), np.asarray(action_scale))
    Fa, Aa = np.concatenate([F[i] for i in keep]), np.concatenate([A[i] for i in keep])
    b = Aa.mean(0) - p.K_ @ Fa.mean(0)
    R = Aa - Fa @ p.K_.T - b
    cov = R.T @ R / len(R) + COV_FLOOR * np.diag(np.asarray(action_scale) ** 2)
    return {"K": p.K_, "b": b, "cov": cov, "primitive": p}


def with_per_episode_offsets(library: Any, seqs: Sequence[Any]) -> Any:
    """A copy of a supervised ``library`` (primitive ``k`` for the recorded label
    ``metadata["primitive_labels"][k]``) whose primitives are refitted by :func:`within_fit` on
    the recorded episodes ``seqs`` (``SkillSequence``), each episode's steps of that label
    centred on their own means."""
    names = list(library.metadata.get("primitive_labels") or [])
    if len(names) != len(library):
        raise ValueError("the library names no recorded label per primitive "
                         "(metadata['primitive_labels']); fit it with library_from_labels.")
    if library.obs_keys is None:
        raise ValueError("the library was fitted on flat arrays; per-episode offsets need the "
                         "recorded episodes' observation keys.")
    F = [library.features({k: sq.sensors[:, sq.sensor_slices[k]] for k in library.obs_keys})
         for sq in seqs]
    labels = [np.asarray(sq.labels, dtype=str) for sq in seqs]
    prims = []
    for name, old in zip(names, library, strict=True):
        fit = within_fit([f[z == name] for f, z in zip(F, labels, strict=True)],
                         [sq.actions[z == name] for sq, z in zip(seqs, labels, strict=True)],
                         library.feature_scale, library.action_scale)
        q = fit["primitive"].to_dict()
        d = {**old.to_dict(), "K": fit["K"].tolist(), "b": fit["b"].tolist(),
             "residual_cov": fit["cov"].tolist(),
             **{k: q[k] for k in ("excited_directions", "rank", "singular_values", "gap",
                                  "noise_std")}}
        prims.append(type(old).from_dict(d))
    out = copy.copy(library)
    out.primitives = prims
    out.metadata = {**library.metadata, "per_episode_offsets": True}
    return out


def library_with_per_episode_offsets(seqs: Sequence[Any], lags: Sequence[int] = (0,)) -> Any:
    """:func:`sfm_toolkit.skills.library_from_labels` with per-episode offsets."""
    from sfm_toolkit.skills import library_from_labels

    return with_per_episode_offsets(library_from_labels(seqs, lags), seqs)
