"""Splitting a label whose runs act in separate ways into one primitive per way.

A demonstrator's label can name a manoeuvre done in distinct ways, each chosen once per run and
then held: "turn" to the left in one escape and to the right in the next (the side is chosen when
the turn starts and kept until it is done). No memoryless map of the observations holds a choice
made earlier, and one linear primitive fitted over both ways predicts their average (hardly any
turn) with gains that flip its sign as the view changes. One primitive per way holds the choice in
the gate's state instead: the filter stays with the way it entered, as the demonstrated
transitions (counted per way) say.

The rule (:func:`split_modes`), for each label with at least ``2 MIN_RUNS`` runs (maximal stretches
of it):
the runs' mean actions ``ā_r (d_a,)`` are projected on their first principal axis ``u`` (weighted
by the run lengths ``n_r``), and the best cut of the sorted projections into two groups (weighted
two-means, exact in one dimension) is kept when the groups' mean actions are more than
``separation`` within-run standard deviations apart along ``u``::

    |m_1 - m_2| > separation · s_w,    s_w² = Σ_r Σ_(t ∈ r) (u · (a_t - ā_r))² / Σ_r (n_r - 1)

and each group holds at least ``MIN_RUNS`` runs and ``min_steps`` steps (one run is a one-off,
not a way the demonstrator acts: a 5-step cruise at an episode's start, split off, became a
primitive of its own); each group is then split again by the same rule.
Actions that vary within a run as much as between runs (a cruise steering as it goes) stay one
primitive; noise-free actions have ``s_w = 0``, so any two distinct run means split.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["MIN_RUNS", "MIN_STEPS", "label_runs", "split_modes"]

#: The fewest steps a way must hold to become a primitive of its own.
MIN_STEPS = 3
#: The fewest runs a way must hold: a way is a way the demonstrator acts more than once.
MIN_RUNS = 2


def label_runs(z: np.ndarray) -> list[tuple[int, int, int]]:
    """``[(label, start, stop)]`` of the maximal stretches of one label ``>= 0`` in ``z (T,)``."""
    z = np.asarray(z, dtype=int)
    if z.size == 0:
        return []
    edges = np.flatnonzero(np.diff(z)) + 1
    starts, stops = np.r_[0, edges], np.r_[edges, z.size]
    return [(int(z[a]), int(a), int(b)) for a, b in zip(starts, stops, strict=True) if z[a] >= 0]


def _cut(runs: list[np.ndarray], separation: float, min_steps: int
         ) -> tuple[np.ndarray, float] | None:
    """The two-group split of ``runs`` (their actions ``A_r (n_r, d_a)``): ``(group (R,) bool,
    the separation in s_w)``, or ``None`` when the rule keeps them together."""
    n = np.array([len(A) for A in runs], dtype=np.float64)
    means = np.stack([A.mean(0) for A in runs])
    centre = n @ means / n.sum()
    _, _, Vt = np.linalg.svd(np.sqrt(n)[:, None] * (means - centre), full_matrices=False)
    u = Vt[0]
    p = (means - centre) @ u
    order = np.argsort(p, kind="stable")
    w, pw = n[order], (n * p)[order]
    cw, cpw = np.cumsum(w)[:-1], np.cumsum(pw)[:-1]
    rest_w, rest_pw = w.sum() - cw, pw.sum() - cpw
    # between-group sum of squares of each cut after position i (the total is fixed)
    between = cpw ** 2 / cw + rest_pw ** 2 / rest_w
    i = int(np.argmax(between))
    # a forced other cut would mix the ways
    if min(cw[i], rest_w[i]) < min_steps or min(i + 1, len(runs) - i - 1) < MIN_RUNS:
        return None
    gap = abs(cpw[i] / cw[i] - rest_pw[i] / rest_w[i])
    dof = float(np.sum(n - 1))
    within = sum(float(np.sum(((A - A.mean(0)) @ u) ** 2)) for A in runs)
    s_w = np.sqrt(within / dof) if dof > 0 else 0.0
    score = np.inf if s_w == 0 else gap / s_w
    if gap == 0 or score <= separation:
        return None
    group = np.zeros(len(runs), dtype=bool)
    group[order[i + 1:]] = True
    return group, float(score)


def _ways(runs: list[np.ndarray], separation: float, min_steps: int) -> list[np.ndarray]:
    """Index arrays into ``runs``, one per way (recursive two-group splits)."""
    idx = np.arange(len(runs))
    if len(runs) < 2 * MIN_RUNS:
        return [idx]
    cut = _cut(runs, separation, min_steps)
    if cut is None:
        return [idx]
    group, _ = cut
    out = []
    for part in (idx[~group], idx[group]):
        out += [part[j] for j in _ways([runs[k] for k in part], separation, min_steps)]
    return out


def split_modes(labels: Sequence[np.ndarray], actions: Sequence[np.ndarray],
                names: Sequence[str | None], separation: float,
                min_steps: int = MIN_STEPS) -> tuple[list[np.ndarray], list[str | None],
                                                     list[int]]:
    """Labels ``[z_i (T_i,)]`` (ints, ``-1`` unlabelled) with each label whose runs act in
    separate ways split, one new label per way (module docstring), given the actions
    ``[A_i (T_i, d_a)]`` and the labels' ``names``.

    Returns the new labels, their names (``NAME/1``, ``NAME/2``, ... for a split label, ordered
    along the first principal axis of its runs' mean actions; ``None`` stays ``None``) and the
    original label of each new one. Unsplit labels keep their names; labels are renumbered in the
    order of the original ones."""
    sep = float(separation)
    if not np.isfinite(sep) or sep <= 0:
        raise ValueError(f"separation={separation!r}: a positive number of within-run standard "
                         "deviations (e.g. 8), or None to keep every label whole.")
    runs: dict[int, list[tuple[int, int, int]]] = {c: [] for c in range(len(names))}
    for i, z in enumerate(labels):
        for c, a, b in label_runs(z):
            runs[c].append((i, a, b))
    new = [np.full(len(z), -1, dtype=int) for z in labels]
    out_names: list[str | None] = []
    parents: list[int] = []
    for c, name in enumerate(names):
        acts = [np.asarray(actions[i][a:b], dtype=np.float64) for i, a, b in runs[c]]
        ways = _ways(acts, sep, int(min_steps)) if acts else [np.arange(0)]
        if len(ways) > 1:  # order the ways along the label's own first axis
            centre = np.concatenate(acts).mean(0)
            u = np.linalg.svd(np.stack([a.mean(0) for a in acts]) - centre)[2][0]
            u = u * np.sign(u[np.argmax(np.abs(u))])  # the SVD's sign is arbitrary
            ways.sort(key=lambda w: float(np.concatenate([acts[j] for j in w]).mean(0) @ u))
        for j, way in enumerate(ways):
            k = len(out_names)
            out_names.append(name if len(ways) == 1 or name is None else f"{name}/{j + 1}")
            parents.append(c)
            for r in way:
                i, a, b = runs[c][int(r)]
                new[i][a:b] = k
    return new, out_names, parents
