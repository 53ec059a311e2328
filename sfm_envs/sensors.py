"""Simulated sensors that emit raw readings, never the physical quantity itself.

:class:`StrainGaugeSensor` maps a true wrench ``w = [f; tau]`` (N, N·m) to raw strain-gauge
counts ``z (p,)`` the way a real multi-axis force/torque sensor does:

    z = ADC( z0 + S^T w + q * (S^T w)^2 / full_scale_counts + noise )

* ``S (6, p)`` is the hidden *shape* (counts per N in its first three rows, counts per N·m in the
  last three), ``z0 (p,)`` the bias (offset) in counts;
* ``q (p,)`` a slight per-gauge quadratic nonlinearity (relative error ``q`` at full scale);
  a square of each gauge's own strain, it cannot produce the cross terms of real flexures;
* ``noise`` is Gaussian with standard deviation ``noise_std`` counts per gauge;
* ``ADC`` rounds to whole counts and saturates at ``±adc_limit``.

Every hidden parameter is drawn once from ``seed`` and fixed for the life of the sensor, as a
physical sensor does not change between episodes. The true calibration is exposed for *evaluation
only* (:attr:`true_shape`, :attr:`true_bias`, :attr:`true_calibration_matrix`).

Cross terms (``cross_terms``, default 0: off, readings bit-identical to a sensor without it):
a 3-D printed flexure bends, so each gauge sees products of load components (measured on a
public 3-D printed 8-gauge sensor: least squares linear in the counts leaves 12-18 % of the load,
with all 45 monomials of degree <= 2 of the counts 1-3 %, with the squares alone 8-12 %; a
commercial strain-gauge sensor stays well under 1 % at full scale). ``cross_terms = κ`` adds

    z_j += κ full_scale_counts ŵᵀ K_j ŵ,     ŵ = w / (force_range, ..., torque_range, ...)

with ``K_j (6, 6)`` symmetric, drawn once from the seed (a stream of its own) and scaled to
spectral norm 1: the error is at most ``κ`` of full scale at a full-scale load, in every
direction, and mixes the load components (and so the gauges' counts).

Drift (``drift``, default off): real strain-gauge sensors drift with temperature, creep and
overload. With a :class:`SensorDrift` the bias and the per-gauge gains change with the sensor's
own clock, which :meth:`StrainGaugeSensor.advance` moves on (an environment calls it once per
step; resets take no time, the sensor is not reset)::

    z0(t) = z0 + v t + b_rw(t)               v (p,): rms |v| = bias_rate full_scale_counts / h
    g_j(t) = 1 + gain_drift a_j (sin(2π t / gain_period + φ) - sin φ)      a_j ∈ [-1, 1]
    S(t) = S diag(g(t))

``b_rw`` is a random walk of rms ``bias_walk full_scale_counts`` per √hour. ``v``, ``a``, ``φ``
and the walk come from the sensor's seed (a stream of their own: the noise stream and the
readings without drift are unchanged); the true calibration properties then give the values at
the sensor's current time.

Pure numpy: the environments and the calibration tests use the same class.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["StrainGaugeSensor", "SensorDrift"]

SECONDS_PER_HOUR = 3600.0


@dataclass(frozen=True)
class SensorDrift:
    """How a :class:`StrainGaugeSensor` drifts (module docstring for the model).

    Parameters
    ----------
    bias_rate: rms over the gauges of the steady bias drift, fraction of ``full_scale_counts``
        per hour (0.05 = 5 % of full scale per hour).
    bias_walk: rms of the bias random walk, fraction of ``full_scale_counts`` per √hour.
    gain_drift: largest relative gain change (0.005 = 0.5 %), temperature-like.
    gain_period: period of the temperature cycle, s.
    """

    bias_rate: float = 0.05
    bias_walk: float = 0.01
    gain_drift: float = 0.005
    gain_period: float = 7200.0

    def __post_init__(self) -> None:
        for name in ("bias_rate", "bias_walk", "gain_drift"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"drift {name}={v!r} must be a finite number >= 0.")
        if not (np.isfinite(self.gain_period) and self.gain_period > 0):
            raise ValueError(f"drift gain_period={self.gain_period!r} must be > 0 seconds.")

    @classmethod
    def coerce(cls, drift: SensorDrift | dict | bool | None) -> SensorDrift | None:
        """``None``/``False``: no drift; ``True``: the defaults; a dict: its settings."""
        if drift is None or drift is False:
            return None
        if drift is True:
            return cls()
        if isinstance(drift, cls):
            return drift
        if isinstance(drift, dict):
            unknown = set(drift) - {"bias_rate", "bias_walk", "gain_drift", "gain_period"}
            if unknown:
                raise ValueError(f"unknown drift settings {sorted(unknown)}; use bias_rate, "
                                 "bias_walk, gain_drift, gain_period.")
            return cls(**{k: float(v) for k, v in drift.items()})
        raise ValueError(f"drift={drift!r}: give None, True, a dict of SensorDrift settings or "
                         "a SensorDrift.")


@dataclass
class StrainGaugeSensor:
    """A seeded force/torque sensor producing raw gauge counts.

    Parameters
    ----------
    seed:
        Draws the hidden shape, bias and nonlinearity (and seeds the default noise stream).
    n_gauges:
        Number of half-bridges ``p`` (8, like the Lord wrist sensor of the paper).
    force_range, torque_range:
        Full-scale load in N and N·m. A full-scale load on one axis gives about
        ``full_scale_counts`` counts on a typical gauge.
    full_scale_counts:
        Typical gauge swing, in counts, at full scale.
    noise_std:
        Gaussian gauge noise, counts (one standard deviation). 0 gives a noise-free sensor.
    nonlinearity:
        Largest relative quadratic error at full scale (e.g. 0.005 = 0.5 %); 0 is linear.
    cross_terms:
        Largest relative error at full scale of a quadratic form of the load per gauge, cross
        terms included (module docstring); 0 (default) is off.
    bias_range:
        Biases are drawn uniformly from ``±bias_range`` counts.
    adc_limit:
        Saturation, counts (a signed 16-bit converter by default).
    quantize:
        Round to whole counts like an ADC. ``False`` gives continuous readings.
    max_condition:
        The shape is redrawn (deterministically) until its condition number is below this, as
        a sensor designer would insist on a well-conditioned gauge layout.
    drift:
        ``None`` (default, a sensor that never changes), ``True`` (the :class:`SensorDrift`
        defaults), a dict of its settings or a :class:`SensorDrift`.
    """

    seed: int = 0
    n_gauges: int = 8
    force_range: float = 100.0
    torque_range: float = 10.0
    full_scale_counts: float = 10000.0
    noise_std: float = 2.0
    nonlinearity: float = 0.0
    cross_terms: float = 0.0
    bias_range: float = 2000.0
    adc_limit: float = 32767.0
    quantize: bool = True
    max_condition: float = 8.0
    drift: SensorDrift | dict | bool | None = None
    _rng: np.random.Generator = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if int(self.n_gauges) < 6:
            raise ValueError(
                f"n_gauges={self.n_gauges}: a 6-axis sensor needs at least 6 gauges; use 8."
            )
        for name in ("force_range", "torque_range", "full_scale_counts", "adc_limit"):
            if not np.isfinite(getattr(self, name)) or getattr(self, name) <= 0:
                raise ValueError(f"{name}={getattr(self, name)!r} must be positive and finite.")
        if self.noise_std < 0 or self.nonlinearity < 0 or self.bias_range < 0:
            raise ValueError("noise_std, nonlinearity and bias_range must be >= 0.")
        if not (np.isfinite(self.cross_terms) and self.cross_terms >= 0):
            raise ValueError(f"cross_terms={self.cross_terms!r} must be a finite number >= 0 "
                             "(a fraction of full scale, e.g. 0.1).")
        p = int(self.n_gauges)
        draw = np.random.default_rng(np.random.SeedSequence([int(self.seed), 0x5F3]))
        # Unit-free layout: each gauge responds to a random mix of the six load axes.
        for _ in range(1000):
            layout = draw.normal(size=(6, p))
            layout /= np.linalg.norm(layout, axis=1, keepdims=True) / np.sqrt(p)
            if np.linalg.cond(layout) < self.max_condition:
                break
        scale = np.array([self.full_scale_counts / self.force_range] * 3
                         + [self.full_scale_counts / self.torque_range] * 3)
        self._shape = layout * scale[:, None] / np.sqrt(3.0)
        self._bias = draw.uniform(-self.bias_range, self.bias_range, size=p)
        self._quadratic = self.nonlinearity * draw.uniform(-1.0, 1.0, size=p)
        self._quadratic_per_count = self._quadratic / self.full_scale_counts
        self._cross = None
        if self.cross_terms > 0:  # a stream of its own: every other draw stays as it was
            cdraw = np.random.default_rng(np.random.SeedSequence([int(self.seed), 0xC2055]))
            A = cdraw.normal(size=(p, 6, 6))
            K = A + A.transpose(0, 2, 1)
            K /= np.abs(np.linalg.eigvalsh(K)).max(axis=1)[:, None, None]
            unit = np.array([self.force_range] * 3 + [self.torque_range] * 3)
            # z_j += κ FS ŵᵀ K_j ŵ with ŵ = w / unit: K_j in counts per (N, N·m)²
            self._cross = (self.cross_terms * self.full_scale_counts * K
                           / np.outer(unit, unit)[None])
        self._rng = np.random.default_rng(np.random.SeedSequence([int(self.seed), 0x0015E]))
        self._drift = SensorDrift.coerce(self.drift)
        self.time = 0.0  # s on the sensor's own clock (advanced only when it drifts)
        if self._drift is not None:
            ddraw = np.random.default_rng(np.random.SeedSequence([int(self.seed), 0xD81F7]))
            v = ddraw.normal(size=p)
            fs_per_s = self.full_scale_counts / SECONDS_PER_HOUR
            self._bias_velocity = self._drift.bias_rate * fs_per_s * v / np.sqrt(np.mean(v * v))
            self._gain_coef = self._drift.gain_drift * ddraw.uniform(-1.0, 1.0, size=p)
            self._gain_phase = float(ddraw.uniform(0.0, 2 * np.pi))
            self._walk_std = self._drift.bias_walk * self.full_scale_counts / np.sqrt(
                SECONDS_PER_HOUR)
            self._walk = np.zeros(p)
            self._drift_rng = ddraw
            self._shape0, self._bias0 = self._shape.copy(), self._bias.copy()
            self._gain = np.ones(p)

    # -- drift -----------------------------------------------------------------------------
    @property
    def drifting(self) -> bool:
        """Whether the sensor has a drift model (then :meth:`advance` moves its clock)."""
        return self._drift is not None

    def advance(self, dt: float) -> None:
        """Move the sensor's clock on by ``dt`` seconds (nothing happens without drift)."""
        if self._drift is None or dt <= 0:
            return
        self.time += float(dt)
        self._walk += self._walk_std * np.sqrt(dt) * self._drift_rng.normal(size=self._walk.size)
        self._bias = self._bias0 + self._bias_velocity * self.time + self._walk
        w = 2 * np.pi / self._drift.gain_period
        temp = np.sin(w * self.time + self._gain_phase) - np.sin(self._gain_phase)
        self._gain = 1.0 + self._gain_coef * temp
        self._shape = self._shape0 * self._gain

    @property
    def true_gain(self) -> np.ndarray:
        """Current per-gauge gain ``g (p,)`` relative to the sensor as made (1 without drift)."""
        return self._gain.copy() if self._drift is not None else np.ones(int(self.n_gauges))

    # -- ground truth, for evaluation only -------------------------------------------------
    @property
    def true_shape(self) -> np.ndarray:
        """Hidden shape ``S (6, p)``: counts per N (rows 0-2) and per N·m (rows 3-5); with drift,
        at the sensor's current time (as are the bias and the calibration matrix)."""
        return self._shape.copy()

    @property
    def true_bias(self) -> np.ndarray:
        """Hidden bias ``z0 (p,)`` in counts."""
        return self._bias.copy()

    @property
    def true_calibration_matrix(self) -> np.ndarray:
        """``C = (S^T)^+ (6, p)``: the linear calibration, ``w = C (z - z0)``."""
        return np.linalg.pinv(self._shape.T)

    @property
    def quadratic_coefficients(self) -> np.ndarray:
        """Per-gauge relative quadratic error at full scale, ``q (p,)``."""
        return self._quadratic.copy()

    @property
    def cross_term_forms(self) -> np.ndarray:
        """``(p, 6, 6)``: gauge ``j`` adds ``wᵀ K_j w`` counts (``w`` in N and N·m); zeros when
        ``cross_terms`` is 0."""
        p = int(self.n_gauges)
        return np.zeros((p, 6, 6)) if self._cross is None else self._cross.copy()

    # -- the sensor ------------------------------------------------------------------------
    def noise_free(self, wrench: np.ndarray) -> np.ndarray:
        """Continuous gauge readings without noise, quantization or saturation.

        ``wrench``: ``(6,)`` or ``(n, 6)`` in N and N·m. Returns ``(p,)`` or ``(n, p)``.
        """
        w = self._check_wrench(wrench)
        strain = w @ self._shape
        # in place: this runs once per environment step
        z = strain * strain
        z *= self._quadratic_per_count
        z += strain
        z += self._bias
        if self._cross is not None:
            z += np.einsum("...i,jik,...k->...j", w, self._cross, w)
        return z

    def measure(self, wrench: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """Raw gauge counts for the true ``wrench`` ``(6,)`` or ``(n, 6)``.

        ``rng`` supplies the noise (an environment passes its ``np_random``); by default the
        sensor's own seeded stream is used.
        """
        z = self.noise_free(wrench)
        if self.noise_std > 0:
            z += (self._rng if rng is None else rng).normal(0.0, self.noise_std, z.shape)
        if self.quantize:
            np.rint(z, out=z)
        np.minimum(z, self.adc_limit, out=z)
        np.maximum(z, -self.adc_limit, out=z)
        return z

    def saturated(self, counts: np.ndarray) -> np.ndarray:
        """Boolean mask of readings at the ADC limit (they carry no load information)."""
        return np.abs(np.asarray(counts)) >= self.adc_limit

    @property
    def observation_bounds(self) -> tuple[float, float]:
        """The finite range of every reading, for a Gymnasium ``Box``."""
        return -float(self.adc_limit), float(self.adc_limit)

    @staticmethod
    def _check_wrench(wrench: np.ndarray) -> np.ndarray:
        w = np.asarray(wrench, dtype=float)
        if w.shape[-1:] != (6,) or w.ndim > 2:
            raise ValueError(
                f"wrench has shape {w.shape}; expected (6,) or (n, 6) = [fx, fy, fz, tx, ty, tz]."
                " Pad a force with zero torque: np.r_[f, 0, 0, 0]."
            )
        total = float(w.sum())  # NaN and inf propagate into the sum: one cheap test
        if total != total or abs(total) == np.inf:
            raise ValueError("wrench contains NaN or inf; check the simulator's joint reactions.")
        return w
