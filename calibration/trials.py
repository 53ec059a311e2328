"""Calibration trials grouped by the moment arm of their load, and the measures on them.

A trial is one recording ``Z (n, p)`` of raw counts under a constant proof mass ``m`` (kg) at the
moment arm ``r (3,)`` (m, sensor frame), optionally with the true wrench ``W (n, 6)``. Trials at
the same arm (within :data:`ARM_TOLERANCE`) and mass form one :class:`TrialGroup`; three groups
whose arm end points are not collinear give the 6-DOF fit of ``fit_trials`` (paper eq. 11-12),
one group the 3-DOF force fit. The sensor carries the tool side too (adapter, plate: mass ``m_t``
at ``c_t``), so the torque of a group is ``r_L × f`` with ``r_L`` the centre of mass of both
(:func:`load_centre_of_mass`).

Pure numpy; no datasets are read here (``sfm_toolkit`` joins recorded datasets to this).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from calibration._validation import as_real
from calibration.exceptions import CalibrationError, InsufficientExcitationError, TrialSetupError

__all__ = ["ARM_TOLERANCE", "MIN_TORQUE_EXCITATION", "TrialGroup", "group_trials",
           "drop_saturated", "load_centre_of_mass", "set_tool_side", "distinct_arms",
           "arms_span_plane", "choose_sfm_dof", "torque_excitation", "direction_coverage",
           "rotate", "perturb_reference", "format_vector"]

#: Two moment arms closer than this (m) are the same arm (trial grouping, known-load matching).
ARM_TOLERANCE = 1e-3

#: Least squares fits torques (6-DOF) when the torque not explained linearly by the force has at
#: least this rms (N·m) in its weakest direction: a single arm gives ``τ = r × f`` exactly
#: (measured 1e-6..4e-5 N·m, inertial torques only), three arms 6 cm apart give 0.145 N·m.
MIN_TORQUE_EXCITATION = 0.01


def format_vector(v: np.ndarray | None, spec: str = "g") -> str:
    """``(x, y, z)`` with each entry formatted by ``spec``; ``unknown`` for ``None``."""
    return "unknown" if v is None else "(" + ", ".join(format(float(x), spec) for x in v) + ")"


@dataclass
class TrialGroup:
    """The trials recorded with one proof mass at one moment arm, stacked.

    ``arm (3,)``/``mass``: the proof mass's position (m, sensor frame) and mass (kg) as
    recorded (``None`` when unknown). ``Z (n, p)`` counts, ``wrench (n, 6)`` the true wrench or
    ``None``. ``load_arm (3,)``/``load_mass``: the whole load the sensor carries, proof mass plus
    the tool side: its centre of mass and mass; ``load_arm`` is the moment arm of the 6-DOF fit.
    """

    arm: np.ndarray | None
    mass: float | None
    Z: np.ndarray
    wrench: np.ndarray | None
    sources: list[str] = field(default_factory=list)
    load_arm: np.ndarray | None = None
    load_mass: float | None = None

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.Z.shape[0])

    def describe(self) -> str:
        """``arm (x, y, z) m, mass m kg`` (proof mass) for a report."""
        mass = "unknown" if self.mass is None else f"{self.mass:g} kg"
        return f"arm {format_vector(self.arm)} m, mass {mass}"

    def describe_load(self) -> str:
        """The whole load's centre of mass and mass, for a report."""
        mass = "unknown" if self.load_mass is None else f"{self.load_mass:.4g} kg"
        return f"load centre of mass {format_vector(self.load_arm, '.4g')} m, {mass}"


def group_trials(Z: Sequence[np.ndarray], arms: Sequence[np.ndarray | None],
                 masses: Sequence[float | None],
                 wrenches: Sequence[np.ndarray | None] | None = None,
                 sources: Sequence[str] | None = None) -> list[TrialGroup]:
    """Group trials ``Z[k] (n_k, p)`` by (arm, mass); the samples of a group are stacked.

    ``arms[k] (3,)`` m or ``None``, ``masses[k]`` kg or ``None``, ``wrenches[k] (n_k, 6)`` or
    ``None``; ``sources[k]`` names the trial in errors (default ``trial k``). Arms within
    :data:`ARM_TOLERANCE` are one arm. Groups come in the order of their first trial."""
    K = len(Z)
    wrenches = [None] * K if wrenches is None else list(wrenches)
    sources = [f"trial {k}" for k in range(K)] if sources is None else list(sources)
    if not (len(arms) == len(masses) == len(wrenches) == len(sources) == K):
        raise TrialSetupError(f"{K} trials but {len(arms)} arms, {len(masses)} masses, "
                              f"{len(wrenches)} wrenches and {len(sources)} names; one each.")
    if K == 0:
        raise TrialSetupError("no trials given; record at least one.")
    groups: dict[tuple, TrialGroup] = {}
    p = None
    for Zk, arm, mass, W, where in zip(Z, arms, masses, wrenches, sources, strict=True):
        Zk = as_real(f"{where}: gauges", Zk)
        if Zk.ndim != 2 or Zk.shape[0] == 0:
            raise TrialSetupError(f"{where}: gauges have shape {Zk.shape}; expected (n, p), "
                                  "n > 0.")
        if p is None:
            p = Zk.shape[1]
        elif Zk.shape[1] != p:
            raise TrialSetupError(f"{where} has {Zk.shape[1]} gauges, earlier trials {p}; one "
                                  "sensor at a time.")
        W = None if W is None else as_real(f"{where}: wrench", W)
        if W is not None and W.shape != (Zk.shape[0], 6):
            raise TrialSetupError(f"{where}: wrench has shape {W.shape}; expected "
                                  f"({Zk.shape[0]}, 6) matching the gauges.")
        bad = ~np.isfinite(Zk).all(axis=1)
        if W is not None:
            bad |= ~np.isfinite(W).all(axis=1)
        if bad.any():
            raise CalibrationError(f"{where}: {int(bad.sum())} sample(s) contain NaN/inf (first "
                                   f"rows {np.flatnonzero(bad)[:5].tolist()}); repair or drop "
                                   "them.")
        arm = None if arm is None else as_real(f"{where}: arm", arm).reshape(3)
        mass = None if mass is None else float(mass)
        key = (None if arm is None else tuple(np.round(arm / ARM_TOLERANCE).astype(int)),
               None if mass is None else round(mass, 9))
        g = groups.get(key)
        if g is None:
            groups[key] = TrialGroup(arm, mass, Zk, W, [where])
        else:
            g.Z = np.vstack([g.Z, Zk])
            g.wrench = None if (g.wrench is None or W is None) else np.vstack([g.wrench, W])
            g.sources.append(where)
    return list(groups.values())


def drop_saturated(Z: np.ndarray, W: np.ndarray | None, adc_limit: float | None
                   ) -> tuple[np.ndarray, np.ndarray | None, int]:
    """Drop the samples with a gauge at the ADC limit: ``Z (n', p)``, ``W (n', 6)``, count.

    Input of another shape, and non-finite rows, pass through for :func:`group_trials` to
    report (an inf is a broken sample, not a saturated one)."""
    Z = np.asarray(Z)
    if (adc_limit is None or Z.ndim != 2 or Z.dtype.kind not in "iuf"
            or (W is not None and np.shape(W)[:1] != Z.shape[:1])):
        return Z, W, 0
    sat = np.isfinite(Z).all(axis=1) & (np.abs(Z) >= adc_limit).any(axis=1)
    if not sat.any():
        return Z, W, 0
    return Z[~sat], (None if W is None else np.asarray(W)[~sat]), int(sat.sum())


def load_centre_of_mass(mass: float, arm: np.ndarray, tool_mass: float, tool_com: np.ndarray
                        ) -> tuple[float, np.ndarray]:
    """Mass ``m + m_t`` (kg) and centre of mass ``r_L = (m r + m_t c_t) / (m + m_t)`` (3,) m of a
    proof mass ``m`` at ``arm`` plus the tool side ``m_t`` at ``tool_com``."""
    arm, tool_com = np.asarray(arm, dtype=float), np.asarray(tool_com, dtype=float)
    total = float(mass) + float(tool_mass)
    if total <= 0:
        return total, arm
    return total, (mass * arm + tool_mass * tool_com) / total


def set_tool_side(groups: Sequence[TrialGroup], tool_mass: float,
                  tool_com: np.ndarray) -> None:
    """Set every group's ``load_mass``/``load_arm`` from the tool side ``tool_mass`` (kg) at
    ``tool_com (3,)`` m; groups with an unknown arm or mass keep the proof mass's values."""
    for g in groups:
        if g.arm is None or g.mass is None:
            g.load_arm, g.load_mass = g.arm, g.mass
        else:
            g.load_mass, g.load_arm = load_centre_of_mass(g.mass, g.arm, tool_mass, tool_com)


def distinct_arms(groups: Sequence[TrialGroup]) -> list[np.ndarray]:
    """The distinct moment arms (within :data:`ARM_TOLERANCE`) of the groups that have one."""
    arms: list[np.ndarray] = []
    for g in groups:
        if g.arm is not None and not any(np.linalg.norm(g.arm - a) < ARM_TOLERANCE
                                         for a in arms):
            arms.append(g.arm)
    return arms


def arms_span_plane(arms: Sequence[np.ndarray]) -> bool:
    """Whether the arms' end points are not collinear (at least 3 arms, differences of rank 2)."""
    if len(arms) < 3:
        return False
    D = np.array([a - arms[0] for a in arms[1:]])
    sv = np.linalg.svd(D, compute_uv=False)
    return bool(sv.size >= 2 and sv[1] > ARM_TOLERANCE)


def choose_sfm_dof(groups: Sequence[TrialGroup], dof: str | int = "auto") -> int:
    """Shape from motion's degrees of freedom for these groups: 6 with at least three arms whose
    end points are not collinear (``dof`` ``"auto"`` or 6), 3 with one arm; else an error."""
    dof = str(dof)
    if dof not in ("auto", "3", "6"):
        raise CalibrationError(f"dof={dof!r}; use 'auto', 3 or 6.")
    arms = distinct_arms(groups)
    shown = [np.round(a, 4).tolist() for a in arms]
    six = arms_span_plane(arms) and all(g.arm is not None for g in groups)
    if dof == "6" and not six:
        raise InsufficientExcitationError(
            f"6-DOF asked: too few trials: {len(arms)} distinct moment arm(s) {shown}; 6-DOF "
            "needs at least 3 whose end points are not collinear (record one dataset per arm).")
    out = 6 if (six and dof != "3") else 3
    if out == 3 and len(arms) > 1:
        raise InsufficientExcitationError(
            f"{len(arms)} distinct moment arms {shown}{' are collinear' if len(arms) > 2 else ''}"
            ": a 3-DOF fit needs one arm (the gauge data of different arms do not share one 3-D "
            "load subspace) and 6-DOF needs 3 non-collinear arms; calibrate one arm's datasets, "
            "or add arms.")
    return out


def torque_excitation(W: np.ndarray) -> float:
    """The rms (N·m) of the torque not explained by an affine function of the force, in its
    weakest direction, of wrenches ``W (n, 6)``: ~0 for one moment arm (``τ = r × f``), large
    when arms vary."""
    f, t = W[:, :3], W[:, 3:]
    A = np.c_[f, np.ones(len(f))]
    coef, *_ = np.linalg.lstsq(A, t, rcond=None)
    R = t - A @ coef
    return float(np.linalg.svd(R, compute_uv=False)[-1] / np.sqrt(len(R)))


def direction_coverage(F: np.ndarray) -> float:
    """Smallest eigenvalue of the covariance of the unit directions of ``F (n, 3)`` (whole
    sphere: 1/3, hemisphere: 1/12, a plane or a line: 0)."""
    norm = np.linalg.norm(F, axis=1)
    keep = norm > 1e-9 * max(float(norm.max(initial=0.0)), 1e-300)
    if keep.sum() < 3:
        return 0.0
    u = F[keep] / norm[keep, None]
    return float(np.linalg.eigvalsh(np.cov(u.T))[0])


def rotate(v: np.ndarray, axes: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: rotate each row of ``v (n, 3)`` by ``angle`` rad about the unit row of
    ``axes (n, 3)``."""
    c, s = np.cos(angle), np.sin(angle)
    dot = np.sum(axes * v, axis=1, keepdims=True)
    return v * c + np.cross(axes, v) * s + axes * dot * (1.0 - c)


def perturb_reference(W: np.ndarray, arms: np.ndarray | None, error_deg: float,
                      mass_error: float, rng: np.random.Generator) -> np.ndarray:
    """A realistic known-load reference ``(n, 6)`` from the true wrench ``W (n, 6)``.

    Each sample's force is rotated by ``error_deg`` degrees about its own uniformly random axis
    (an orientation error of the reference), and everything is scaled by ``1 + mass_error`` (a
    mass error). The torque stays consistent with the perturbed force at the sample's arm
    ``arms (n, 3)``: ``τ' = (1 + e)(τ + r × (R f - f))``; with no arm known, ``τ' = (1 + e) R τ``.
    """
    f, t = W[:, :3], W[:, 3:]
    axes = rng.normal(size=f.shape)
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angle = np.deg2rad(error_deg)
    f_rot = rotate(f, axes, angle)
    t_new = t + np.cross(arms, f_rot - f) if arms is not None else rotate(t, axes, angle)
    return (1.0 + mass_error) * np.c_[f_rot, t_new]
