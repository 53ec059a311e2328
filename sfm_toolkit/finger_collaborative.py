"""The fingertips' own weight in collaborative calibration (issue 19, item 6).

Pressing two fingertips together, the *contact* forces on the two sensors have equal magnitudes
(Newton's third law, whatever the friction). Each sensor, however, also carries what lies beyond
it, the dome (and in a real hand the part of the finger past the sensor): its weight ``m_d g``
in the sensor's frame, ``R_sᵀ m_d g``, changes with the sensor's orientation, so the magnitudes
the sensors read differ by up to ``2 m_d g`` (0.098 N with ``FingerPress-v0``'s 5 g domes).
:class:`calibration.CollaborativeCalibrator` assumes exact equal magnitudes.

Two corrections, both applied to the *readings* before the fit, so nothing in ``calibration/``
changes:

* :class:`GravityTare` (measured, the default): a **tare sweep**, still stretches with the
  fingers apart in several wrist poses (:func:`tare_sweep`), fitted per sensor as
  ``z = A g_s + z_0`` with ``g_s = R_sᵀ (0, 0, -1)`` the gravity direction in the sensor frame
  (known from the kinematics). ``A g_s`` is the reading of everything the sensor carries, in
  that pose (its weight and the weight's moment, through the sensor's unknown response), and
  ``z_0`` the reading of zero load. Neither the mass nor the sensor's response is needed.
  Subtracting ``A g_s`` from the pressing session leaves readings of the contact force alone
  (equal magnitudes hold again), and ``z_0`` is the tare the calibrator needs (a single tare in
  one pose reads the weight as zero load, a bias of ``m_d g``).
* :func:`dome_weight_readings` (modelled): with the dome mass known, the weight's reading
  through a first calibration, ``C⁺ R_sᵀ m_d g`` (then calibrate again on the corrected
  readings). It needs the mass and ignores the weight's moment.

The calibration found either way maps the sensor's raw readings to the whole force on the
sensor (contact plus weight), like any calibration: apply it to raw readings.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from sfm_envs.operators import make_operator

__all__ = ["GravityTare", "dome_weight_readings", "gravity_directions", "record", "tare_sweep"]

DOWN = np.array([0.0, 0.0, -1.0])
G = 9.81
#: N, the press command of a tare sweep (< 0: finger b retracted, as in the demo's tare).
LIFT = -0.5


def gravity_directions(rotations: np.ndarray) -> np.ndarray:
    """Unit gravity directions ``(n, 3)`` in the sensor frames ``R (n, 3, 3)`` (world <-
    sensor): ``Rᵀ (0, 0, -1)``."""
    return np.einsum("nji,j->ni", np.asarray(rotations, dtype=float), DOWN)


def record(env: gym.Env, seed: int, steps: int, **op_kwargs) -> dict[str, np.ndarray]:
    """A pressing session of the scripted ``press`` operator (seeded ``seed``, ``op_kwargs`` to
    it): gauges ``za, zb (n, p)``, true wrenches ``wa, wb (n, 6)`` and each sensor's gravity
    direction ``ga, gb (n, 3)`` (from ``info["rotation_a"]``, ``["rotation_b"]``: the fingers'
    kinematics). ``demos/collaborative_fingers.py`` records with it too."""
    op = make_operator(env, "press", seed=seed, **op_kwargs)
    obs, _ = env.reset(seed=seed)
    out: dict[str, list] = {k: [] for k in ("za", "zb", "wa", "wb", "ra", "rb")}
    for _ in range(steps):
        obs, *_, info = env.step(op.predict(obs)[0])
        out["za"].append(obs["gauges_a"])
        out["zb"].append(obs["gauges_b"])
        out["wa"].append(info["wrench_a"])
        out["wb"].append(info["wrench_b"])
        out["ra"].append(info["rotation_a"])
        out["rb"].append(info["rotation_b"])
    s = {k: np.array(v, dtype=float) for k, v in out.items()}
    s["ga"], s["gb"] = gravity_directions(s.pop("ra")), gravity_directions(s.pop("rb"))
    return s


def tare_sweep(env: gym.Env, rng: np.random.Generator, poses: int = 12, settle: int = 60,
               average: int = 100, reset_seed: int = 998) -> dict[str, np.ndarray]:
    """Still stretches with the fingers apart (finger b retracted, 1 mm gap) in ``poses`` random
    wrist poses (uniform over ``±wrist_range``): per pose, the gauges of both sensors averaged
    over ``average`` steps after ``settle``, their gravity directions ``ga, gb`` and the true
    wrenches ``wa, wb`` (for checks), and ``in_contact`` (the fraction of steps in contact: 0
    unless the sweep failed to separate the fingers)."""
    base = env.unwrapped
    if getattr(base, "coupling", None) != "dome":
        raise ValueError("a tare sweep needs the fingers apart: FingerPress-v0 with "
                         "coupling='dome' (the ujoint coupling cannot separate them).")
    env.reset(seed=reset_seed)
    p = base.sensor_a.n_gauges
    rows = []
    for _ in range(poses):
        wrists = rng.uniform(-1.0, 1.0, size=4) * base.wrist_range
        action = base.action_for(LIFT, (1.0, 0.0, 0.0), wrists)
        acc = []
        for k in range(settle + average):
            obs, *_, info = env.step(action)
            if k >= settle:
                acc.append(np.r_[obs["gauges_a"], obs["gauges_b"],
                                 gravity_directions(info["rotation_a"][None])[0],
                                 gravity_directions(info["rotation_b"][None])[0],
                                 info["wrench_a"], info["wrench_b"], float(info["in_contact"])])
        rows.append(np.mean(acc, axis=0))
    m = np.array(rows)
    cut = np.cumsum([p, p, 3, 3, 6, 6])
    za, zb, ga, gb, wa, wb, contact = np.split(m, cut, axis=1)
    return {"za": za, "zb": zb, "ga": ga, "gb": gb, "wa": wa, "wb": wb,
            "in_contact": contact[:, 0]}


@dataclass
class GravityTare:
    """A sensor's reading of its own load against orientation: ``z = A g_s + z_0``.

    ``A (3, p)``: the reading per unit gravity direction (the carried weight through the
    sensor's response), ``zero (p,)``: the reading of zero load, ``residual_rms``: the fit's
    RMS residual (counts; the averaged gauge noise if the model holds), ``rank``: how many
    dimensions the tare poses' gravity directions spanned.
    """

    A: np.ndarray
    zero: np.ndarray
    residual_rms: float
    rank: int = 3

    @classmethod
    def fit(cls, Z: np.ndarray, g: np.ndarray) -> GravityTare:
        """Least squares on tare readings ``Z (k, p)`` at gravity directions ``g (k, 3)``.

        The directions a wrist can give a sensor may span fewer than three dimensions (with
        ``FingerPress-v0``'s yaw-then-pitch wrists, gravity stays in each sensor's x-z plane:
        ``rank`` 2); ``A`` is then fitted on their span and reads zero across it, which is right
        for any pose of the same wrist. At least ``rank + 3`` poses, spread out.
        """
        Z, g = np.asarray(Z, dtype=float), np.asarray(g, dtype=float)
        if Z.ndim != 2 or g.shape != (len(Z), 3):
            raise ValueError(f"Z {Z.shape} and g {g.shape}: give (k, p) readings and (k, 3) "
                             "gravity directions, one row per tare pose.")
        _, sv, vt = np.linalg.svd(g - g.mean(axis=0), full_matrices=False)
        rank = int(np.sum(sv > 0.05 * max(sv[0], 1e-300))) if len(g) > 1 else 0
        if rank == 0 or len(g) < rank + 3:
            raise ValueError(f"{len(g)} tare poses whose gravity directions span {rank} "
                             "dimension(s): record five or more poses with the wrists turned "
                             "as far as they go, in different directions.")
        U = vt[:rank].T  # (3, rank)
        X = np.c_[g @ U, np.ones(len(g))]
        sol, *_ = np.linalg.lstsq(X, Z, rcond=None)
        resid = Z - X @ sol
        dof = max(len(g) - rank - 1, 1)
        return cls(U @ sol[:rank], sol[rank],
                   float(np.sqrt(np.sum(resid**2) / (dof * Z.shape[1]))), rank)

    def reading(self, g: np.ndarray) -> np.ndarray:
        """The reading ``(n, p)`` of the carried load at gravity directions ``g (n, 3)``,
        without the zero-load reading."""
        return np.atleast_2d(np.asarray(g, dtype=float)) @ self.A

    def remove(self, Z: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Readings ``Z (n, p)`` with the carried load's reading removed: the readings of the
        external (contact) force alone, with :attr:`zero` as their zero."""
        return np.asarray(Z, dtype=float) - self.reading(g)


def dome_weight_readings(calibration, g: np.ndarray, mass: float) -> np.ndarray:
    """The modelled reading ``(n, p)`` of a carried mass ``mass`` kg at gravity directions
    ``g (n, 3)`` through a fitted force :class:`calibration.Calibration` ``f = C (z - z_0)``:
    ``C⁺ m g g_s`` (the weight's moment left out)."""
    C = np.asarray(calibration.matrix_, dtype=float)
    return (mass * G * np.atleast_2d(np.asarray(g, dtype=float))) @ np.linalg.pinv(C).T
