"""The demonstrator's reaction time: pairing what was seen with the action it caused.

A person (or a scripted operator with a reaction delay) acts at step ``t`` on what it saw ``d``
steps before: ``a_t = π(φ_(t-d))``. Fitted as recorded, ``a_t ≈ K φ_t + b`` regresses the
action on an observation the operator had not yet reacted to; near an obstacle that is coming
closer the fitted primitive acts as if it were still farther away. Pairing each ``φ_t`` with
``a_(t+d)`` (and its label ``z_(t+d)``) fits ``π`` itself, so the skill acts at once on what it
sees: the demonstrator's policy without its reaction time.

:func:`estimate_reaction_delay` picks ``d`` in ``0 .. max_delay`` as the shift whose per-label
ridge least-squares fit (:mod:`primordial.least_squares`, the extraction's units) predicts
held-out actions best: each sequence is cut into ``folds`` contiguous blocks, and each block is
predicted from the fit on the others. On ten Wander operator styles (reaction delays 2-8
steps, 5-min demonstrations, a primitive per way of a label) it found each operator's delay;
with one turn primitive fitted over turns both ways, one of the ten was missed (the turn's
held-out error, ten times the cruise's, decided). :func:`shift_pairs` applies it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from primordial.exceptions import PrimordialError
from primordial.least_squares import fit_least_squares

__all__ = ["MAX_DELAY", "check_reaction_delay", "estimate_reaction_delay", "shift_pairs"]

#: Largest shift ``"auto"`` considers, steps (0.5 s at 20 Hz; human reaction times are 0.15-0.4 s).
MAX_DELAY = 10
#: Contiguous held-out blocks per sequence.
FOLDS = 5
#: Fewest labelled steps of a sequence group for an estimate.
MIN_STEPS = 200


def check_reaction_delay(value: object) -> int | str | None:
    """``None``, an int ``d >= 0`` or ``"auto"``, or an error that says what to pass."""
    if value is None or value == "auto":
        return value  # type: ignore[return-value]
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise PrimordialError(f"reaction_delay={value!r}: give the demonstrator's reaction "
                              "delay in steps (an int >= 0), 'auto' to estimate it, or None.")
    return int(value)


def shift_pairs(F: np.ndarray, A: np.ndarray, z: np.ndarray, d: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(φ_t, a_(t+d), z_(t+d))`` for ``t < T - d``: ``F (T - d, d_f)``, ``A (T - d, d_a)``,
    ``z (T - d,)``."""
    if d == 0:
        return F, A, z
    return F[:-d], A[d:], z[d:]


def estimate_reaction_delay(F_list: Sequence[np.ndarray], A_list: Sequence[np.ndarray],
                            z_list: Sequence[np.ndarray], ridge_scale: np.ndarray,
                            ridge: float, columns: Sequence[int] | None = None,
                            max_delay: int = MAX_DELAY, folds: int = FOLDS
                            ) -> tuple[int, dict[int, float]]:
    """``(d, {shift: held-out RMS})`` over sequences ``F_i (T_i, d_f)``, ``A_i (T_i, d_a)`` with
    labels ``z_i (T_i,)`` (ints, ``-1`` left out); ``columns`` the features the primitives
    use, ``ridge_scale (d_f,)`` and ``ridge`` the least-squares units and ``λ``."""
    cols = slice(None) if columns is None else list(columns)
    n_lab = sum(int(np.sum(z >= 0)) for z in z_list)
    if n_lab < MIN_STEPS:
        raise PrimordialError(f"{n_lab} labelled steps are too few to estimate a reaction delay "
                              f"(at least {MIN_STEPS}); give reaction_delay as a number of steps.")
    scale = np.asarray(ridge_scale, dtype=np.float64)[cols]
    table: dict[int, float] = {}
    for d in range(int(max_delay) + 1):
        sq, n = 0.0, 0
        pieces = [shift_pairs(F[:, cols], A, z, d) for F, A, z in
                  zip(F_list, A_list, z_list, strict=True) if len(z) > d + folds]
        fold = [np.arange(len(z)) * folds // len(z) for _, _, z in pieces]
        for f in range(folds):
            train = [(Fs[k != f], As[k != f], zs[k != f]) for (Fs, As, zs), k in
                     zip(pieces, fold, strict=True)]
            Ft, At, zt = (np.concatenate(x) for x in zip(*train, strict=True))
            for c in np.unique(zt[zt >= 0]):
                m = zt == c
                if m.sum() < 3:
                    continue
                fit = fit_least_squares(Ft[m], At[m], scale, np.ones(At.shape[1]), ridge)
                for (Fs, As, zs), k in zip(pieces, fold, strict=True):
                    h = (k == f) & (zs == c)
                    r = As[h] - Fs[h] @ fit["K"].T - fit["b"]
                    sq += float(np.sum(r ** 2))
                    n += int(h.sum())
        table[d] = float(np.sqrt(sq / n)) if n else float("inf")
    return min(table, key=table.__getitem__), table
