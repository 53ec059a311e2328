"""``LoadSubspace``: a sensor's raw readings reduced to whitened coordinates of its load space.

A ``d``-DOF load moves the ``p`` gauges within a ``d``-dimensional (affine, with bias) subspace.
:func:`~calibration.factorization.factorize` finds it; the whitened coordinates

    x = (z - z̄) V_d diag(√n / σ)   (n, d),  so that  mean xxᵀ = I,

are where the metric constraints are solved (well conditioned whatever the sensor's
sensitivities), and :meth:`LoadSubspace.calibration` maps a solution ``f = L (x - c)`` back to a
calibration matrix ``C (d, p)`` and a bias ``z0 (p,)`` in counts. Both the single-sensor and the
collaborative calibrators build on it.
"""

from __future__ import annotations

import warnings

import numpy as np

from calibration.exceptions import (
    InsufficientExcitationError,
    NonlinearResponseError,
    RankDeficiencyError,
    ResponseModelError,
    SensorDriftError,
)
from calibration.factorization import Factorization, factorize
from calibration.nonlinearity import diagnose_excess, excess_message

__all__ = ["LoadSubspace"]


class LoadSubspace:
    """The load subspace of readings ``Z (n, p)`` under a ``d``-DOF load.

    Parameters
    ----------
    Z: raw readings, already validated (finite float64).
    d: load dimension (2 or 3).
    bias: an affine subspace (centred factorization) whose centre is fitted later.
    channel_scale: ``(p,)`` per-gauge noise scale, or ``None``.
    min_gap: raise :class:`InsufficientExcitationError` when ``σ_d / σ_(d+1)`` is below this.
    who: how error messages name the sensor (e.g. ``"sensor a: "``).
    """

    def __init__(self, Z: np.ndarray, d: int, *, bias: bool,
                 channel_scale: np.ndarray | None = None, min_gap: float = 0.0,
                 who: str = "") -> None:
        n, p = Z.shape
        self.d, self.bias, self.n_gauges, self.n_samples = d, bias, p, n
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                self.fac: Factorization = factorize(Z, d, center=bias, channel_scale=channel_scale,
                                                    warn_gap=0.0, check_finite=False)
        except RankDeficiencyError as exc:
            raise InsufficientExcitationError(
                f"{who}the readings do not span {d} load directions ({exc}). The load stayed in "
                f"{'a line' if d == 2 else 'a plane or a line'}; apply it in all directions."
            ) from exc
        sv = self.fac.singular_values
        if self.fac.gap < min_gap:
            self._refuse_gap(Z, d, channel_scale, min_gap, who)
        self.sigma = sv[:d]
        self.to_x = np.sqrt(n) / self.sigma
        # motion = U √σ, computed as a transposed (d, n) array: x keeps its columns contiguous
        self.x = (self.fac.motion.T * np.sqrt(n / self.sigma)[:, None]).T
        self.noise_std = float(self.fac.diagnostics["noise_std"]) if p > d else 0.0
        self.noise_var_x = (self.noise_std * self.to_x) ** 2
        self.relative_noise = self.noise_std / float(np.sqrt(np.sum(self.sigma**2) / n))
        self._scale = self.fac.channel_scale
        self._mean = self.fac.mean if bias else np.zeros(p)  # in scaled channel units

    def _refuse_gap(self, Z: np.ndarray, d: int, channel_scale: np.ndarray | None,
                    min_gap: float, who: str) -> None:
        """The gap failed: thin excitation when the discarded directions hold noise only (the
        noise measured on the data, :func:`~calibration.nonlinearity.diagnose_excess`), else a
        nonlinear response, a drift or an unexplained signal, each with its figures."""
        sv = self.fac.singular_values
        diag = diagnose_excess(Z, d, channel_scale=channel_scale) if sv.size > d else None
        if diag is None or diag.cause == "noise":
            raise InsufficientExcitationError(
                f"{who}singular value {d} ({sv[d - 1]:.4g}) is not separated from the noise "
                f"({sv[d] if sv.size > d else 0:.4g}; gap {self.fac.gap:.3g} < min_gap="
                f"{min_gap}): the loads are confined to {'a line' if d == 2 else 'a plane'} or "
                "are too small for the noise. Apply them in all directions."
            )
        what = (f"{who}singular value {d} ({sv[d - 1]:.4g}) is not separated from singular "
                f"value {d + 1} ({sv[d]:.4g}; gap {self.fac.gap:.3g} < min_gap={min_gap})")
        error = {"nonlinear": NonlinearResponseError, "drift": SensorDriftError}.get(
            diag.cause, ResponseModelError)
        raise error(excess_message(diag, d, what))

    def coords(self, Z: np.ndarray) -> np.ndarray:
        """Whitened coordinates ``x (k, d)`` of readings ``Z (k, p)``."""
        return ((Z / self._scale - self._mean) @ self.fac.basis) * self.to_x

    def readings(self, x: np.ndarray) -> np.ndarray:
        """The readings ``(k, p)`` at coordinates ``x (k, d)`` (on the subspace)."""
        return (self._mean + (x / self.to_x) @ self.fac.basis.T) * self._scale

    def calibration(self, L: np.ndarray, center: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``C (d, p)`` and ``z0 (p,)`` (counts) such that ``C (z - z0) = L (x - c)``."""
        C = (L @ (self.fac.basis * self.to_x).T) / self._scale
        z0 = self.readings(center[None, :])[0] if self.bias else np.zeros(self.n_gauges)
        return C, z0
