"""Splitting a label whose runs act in separate ways into one primitive per way.

A demonstrator's label can name a manoeuvre done in distinct ways, each chosen once per run and
then held: "turn" to the left in one escape and to the right in the next (the side is chosen when
the turn starts and kept until it is done). No memoryless map of the observations holds a choice
made earlier, and one linear primitive fitted over both ways predicts their average (hardly any
turn) with gains that flip its sign as the view changes. One primitive per way holds the choice in
the gate's state instead: the filter stays with the way it entered, as the demonstrated
transitions (counted per way) say.

The rule (:func:`split_modes`), for each label, over its runs (maximal stretches of it) of at
least ``min_steps`` steps: the runs' mean actions ``ā_r (d_a,)`` are projected on their first
principal axis ``u`` (weighted by the run lengths ``n_r``), and the best cut of the sorted
projections into two groups (weighted two-means, exact in one dimension) is kept when the
groups' mean actions are more than ``separation`` within-run standard deviations apart along
``u``::

    |m_1 - m_2| > separation · s_w,    s_w² = Σ_r Σ_(t ∈ r) (u · (a_t - ā_r))² / Σ_r (n_r - 1)

and each group is then split again by the same rule. A shorter run is no evidence of a way (a
step of cruise between the end of a turn and the next escape: five such 1-step runs, split off
as a way, made a primitive whose demonstrated longest run was 1 step, and the skill cycled
through it); it joins the way whose mean action is nearest its own. A way shown once is a way
(a demonstrator who turned right once among left turns).
Actions that vary within a run as much as between runs (a cruise steering as it goes) stay one
primitive; noise-free actions have ``s_w = 0``, so any two distinct run means split.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from primordial.recognition import runs as _runs

__all__ = ["MIN_STEPS", "label_runs", "split_modes"]

#: The fewest steps of a run that counts as evidence of a way.
MIN_STEPS = 3


def label_runs(z: np.ndarray) -> list[tuple[int, int, int]]:
    """``[(label, start, stop)]`` of the maximal stretches of one label ``>= 0`` in ``z (T,)``."""
    return [(k, a, b) for a, b, k in _runs(np.asarray(z, dtype=int)) if k >= 0]


def _cut(runs: list[np.ndarray], separation: float) -> np.ndarray | None:
    """The two-group split of ``runs`` (their actions ``A_r (n_r, d_a)``): ``group (R,) bool``,
    or ``None`` when the rule keeps them together."""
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
    gap = abs(cpw[i] / cw[i] - rest_pw[i] / rest_w[i])
    dof = float(np.sum(n - 1))
    within = sum(float(np.sum(((A - A.mean(0)) @ u) ** 2)) for A in runs)
    s_w = np.sqrt(within / dof) if dof > 0 else 0.0
    score = np.inf if s_w == 0 else gap / s_w
    if gap == 0 or score <= separation:
        return None
    group = np.zeros(len(runs), dtype=bool)
    group[order[i + 1:]] = True
    return group


def _ways(runs: list[np.ndarray], separation: float) -> list[np.ndarray]:
    """Index arrays into ``runs``, one per way (recursive two-group splits)."""
    idx = np.arange(len(runs))
    if len(runs) < 2:
        return [idx]
    group = _cut(runs, separation)
    if group is None:
        return [idx]
    out = []
    for part in (idx[~group], idx[group]):
        out += [part[j] for j in _ways([runs[k] for k in part], separation)]
    return out


def _with_short_runs(acts: list[np.ndarray], separation: float, min_steps: int
                     ) -> list[np.ndarray]:
    """The ways of the runs ``acts`` of ``min_steps`` or more, each run shorter joining the way
    whose mean action is nearest (index arrays into ``acts``)."""
    long_ = np.array([j for j, a in enumerate(acts) if len(a) >= min_steps], dtype=int)
    if long_.size < 2:
        return [np.arange(len(acts))]
    ways = [long_[w] for w in _ways([acts[j] for j in long_], separation)]
    if len(ways) == 1:
        return [np.arange(len(acts))]
    centres = np.stack([np.concatenate([acts[j] for j in w]).mean(0) for w in ways])
    short = [j for j in range(len(acts)) if len(acts[j]) < min_steps]
    near = [int(np.argmin(np.linalg.norm(centres - acts[j].mean(0), axis=1))) for j in short]
    return [np.sort(np.r_[w, [j for j, k in zip(short, near, strict=True) if k == m]]).astype(int)
            for m, w in enumerate(ways)]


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
        ways = _with_short_runs(acts, sep, int(min_steps))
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
