"""Known loads of a calibration session: the ``.npz`` file, its checks, and which trial group
each load belongs to.

A known-loads set is ``Z (k, p)`` raw counts of k static loads (e.g. each averaged over a hold),
``F (k, 3)`` their forces (N, sensor frame) and optionally ``arm (k, 3)``: the moment arm (m,
sensor frame) at which each acts, either the proof mass's position or the load's centre of mass.
Pure numpy.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from calibration.exceptions import DegenerateKnownLoadsError, KnownLoadsFileError
from calibration.trials import ARM_TOLERANCE, TrialGroup

__all__ = ["KnownLoads", "save_known_loads", "load_known_loads", "check_known_loads",
           "at_arm", "assign_known_loads", "known_loads_at_arm"]

#: ``(Z (k, p), F (k, 3), arm (k, 3) or None)``
KnownLoads = tuple[np.ndarray, np.ndarray, "np.ndarray | None"]


def save_known_loads(path: str | Path, Z: np.ndarray, F: np.ndarray,
                     arm: np.ndarray | None = None) -> Path:
    """Write a known-loads file: ``Z (k, p)`` counts, ``F (k, 3)`` N, ``arm (k, 3)`` m."""
    arrays = {"Z": np.asarray(Z, dtype=float), "F": np.asarray(F, dtype=float)}
    if arm is not None:
        arrays["arm"] = np.asarray(arm, dtype=float)
    path = Path(path)
    np.savez(path, **arrays)
    return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")


def load_known_loads(path: str | Path, n_gauges: int) -> KnownLoads:
    """Read and check a known-loads file; returns ``Z (k, p)``, ``F (k, 3)``, ``arm`` or None."""
    path = Path(path)
    if not path.is_file():
        raise KnownLoadsFileError(f"known-loads file {path} does not exist.")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: np.asarray(data[k]) for k in data.files}
    except (OSError, ValueError, EOFError) as exc:
        raise KnownLoadsFileError(f"known-loads file {path} is not a readable .npz ({exc}); "
                                  "write it with np.savez(path, Z=..., F=..., arm=...).") from exc
    missing = [k for k in ("Z", "F") if k not in arrays]
    if missing:
        raise KnownLoadsFileError(f"known-loads file {path} lacks array(s) {missing} (it has "
                                  f"{sorted(arrays)}); it needs Z (k, p) counts and F (k, 3) "
                                  "newtons.")
    return check_known_loads(arrays["Z"], arrays["F"], arrays.get("arm"), n_gauges,
                             source=f"known-loads file {path}")


def check_known_loads(Z: object, F: object, arm: object | None, n_gauges: int,
                      source: str = "known loads") -> KnownLoads:
    """``Z``, ``F``, ``arm`` as finite real arrays of shapes ``(k, n_gauges)``, ``(k, 3)``,
    ``(k, 3)``; a :class:`KnownLoadsFileError` naming ``source`` otherwise."""
    out = []
    for name, a in (("Z", Z), ("F", F), ("arm", arm)):
        if a is None:
            out.append(None)
            continue
        a = np.asarray(a)
        if a.dtype.kind not in "iuf":
            raise KnownLoadsFileError(f"{source}: {name} has dtype {a.dtype}; arrays must be "
                                      "real numbers (float or int).")
        out.append(a.astype(float))
    Zk, Fk, ak = out
    if Zk.ndim != 2 or Zk.shape[1] != n_gauges:
        raise KnownLoadsFileError(f"{source}: Z has shape {Zk.shape}; expected (k, {n_gauges}) "
                                  "raw counts, one row per known load.")
    k = Zk.shape[0]
    if Fk.shape != (k, 3):
        raise KnownLoadsFileError(f"{source}: F has shape {Fk.shape}; expected ({k}, 3) forces "
                                  "in newtons, sensor frame, one row per row of Z.")
    if ak is not None and ak.shape != (k, 3):
        raise KnownLoadsFileError(f"{source}: arm has shape {ak.shape}; expected ({k}, 3) "
                                  "moment arms in metres, one per load.")
    for name, a in (("Z", Zk), ("F", Fk), ("arm", ak)):
        if a is not None and not np.all(np.isfinite(a)):
            raise KnownLoadsFileError(f"{source}: {name} contains NaN/inf.")
    return Zk, Fk, ak


def at_arm(arm: np.ndarray, group: TrialGroup) -> np.ndarray:
    """``(k,)`` bool: which loads at ``arm (k, 3)`` act at the group's arm, i.e. its proof-mass
    position or its load centre (within :data:`ARM_TOLERANCE`)."""
    hit = np.linalg.norm(arm - group.arm, axis=1) < ARM_TOLERANCE
    if group.load_arm is not None:
        hit |= np.linalg.norm(arm - group.load_arm, axis=1) < ARM_TOLERANCE
    return hit


def assign_known_loads(groups: Sequence[TrialGroup], known: KnownLoads
                       ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per group the ``(Z_k, F_k)`` of the known loads at its arm (6-DOF ``fit_trials``); every
    load must match a group and every load needs its arm."""
    Zk, Fk, arm = known
    if arm is None:
        raise DegenerateKnownLoadsError(
            "6-DOF calibration needs the moment arm of every known load: add an 'arm' (k, 3) "
            "array (m, sensor frame) to the known loads.")
    out = []
    used = np.zeros(len(Fk), dtype=bool)
    for g in groups:
        if g.arm is None:
            raise DegenerateKnownLoadsError(f"trial group {g.describe()} has no recorded arm; "
                                            "known loads cannot be assigned to it.")
        mine = at_arm(arm, g)
        used |= mine
        out.append((Zk[mine], Fk[mine]))
    if not used.all():
        bad = np.flatnonzero(~used)
        raise DegenerateKnownLoadsError(
            f"known load(s) {bad[:5].tolist()} act at arm(s) {np.round(arm[bad[:3]], 4).tolist()}"
            f" m, which match no trial's arm "
            f"{[np.round(g.arm, 4).tolist() for g in groups if g.arm is not None]}.")
    return out


def known_loads_at_arm(group: TrialGroup, known: KnownLoads) -> tuple[np.ndarray, np.ndarray]:
    """``(Z_k, F_k)`` for a 3-DOF fit of one group: when the loads' arms are known they must all
    act at the group's arm (a 3-DOF calibration holds only there)."""
    Zk, Fk, arm = known
    if arm is not None and group.arm is not None:
        off = ~at_arm(arm, group)
        if off.any():
            raise DegenerateKnownLoadsError(
                f"known load(s) {np.flatnonzero(off)[:5].tolist()} act at arm(s) "
                f"{np.round(arm[off][:3], 4).tolist()} m but the trials' arm is "
                f"{np.round(group.arm, 4).tolist()} m: a 3-DOF calibration holds only at its "
                "own arm; use known loads taken at that arm.")
    return Zk, Fk
