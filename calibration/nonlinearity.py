"""What the readings outside the load subspace say: noise, a nonlinear response, or a drift.

A ``d``-DOF load on a linear sensor moves the ``p`` gauges within a ``d``-dimensional affine
subspace; the ``p - d`` discarded directions then hold noise only. When they hold more, the
cause is one of

* thin excitation (loads in a plane, or too small): the discarded directions are noise, and the
  ``d``-th one is too (the singular-value gap test of :class:`~calibration.subspace.LoadSubspace`
  catches it);
* a response that is not linear in the load: the discarded coordinates are a (mostly quadratic)
  function of the load coordinates;
* a sensor that drifted during the run: they are a slow function of time.

:func:`diagnose_excess` tells them apart with the noise measured on the data itself, as the
smaller of two estimates that both bound it from above: from the median absolute difference of
consecutive samples (exact for still holds, whatever the jumps between them, and for slow
motion) and the residual of a quadratic regression of the discarded coordinates on the load
coordinates (exact for a quadratic sensor, whatever the order of the samples). Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from calibration.factorization import gram_moments
from calibration.model import quadratic_monomials

__all__ = ["ExcessDiagnosis", "diagnose_excess", "EXCESS_MIN", "EXPLAINED_MIN",
           "NONLINEAR_WARN", "DESIGN_SECTION"]

#: The first discarded direction is structure (not noise) when its rms exceeds the measured
#: noise by this factor (noise alone: 1 to within a few per cent for n > 100 samples).
EXCESS_MIN = 3.0
#: A cause (quadratic function of the load, or of time) must explain at least this fraction
#: of the excess variance of the discarded directions to be named.
EXPLAINED_MIN = 0.5
#: Shape from motion warns when the nonlinear share (rms of the readings outside the load
#: subspace, above the noise, relative to the rms load signal) exceeds this: 0.2 %. The
#: simulated wrist sensor's share is about 0.18 times its ``nonlinearity`` under 1-3 kg at
#: 30 N full scale (0.5 % gives 0.09 %, 2 % gives 0.36 %, 10 % gives 1.8 %;
#: ``benchmarks/nonlinear_sensor.py``), FingerPress-v0's fingertips (0.5 %, 40 N) 0.05 %.
NONLINEAR_WARN = 2e-3
#: Where the analysis of nonlinear sensors is documented.
DESIGN_SECTION = "docs/design.md, 'Nonlinear sensors'"

#: Regressions run on at most this many evenly spaced samples (they only diagnose).
_SAMPLES = 20_000

#: Median of |x| for a standard normal x.
_MEDIAN_ABS = 0.6744897501960817

Cause = Literal["noise", "nonlinear", "drift", "unexplained"]


@dataclass(frozen=True)
class ExcessDiagnosis:
    """What :func:`diagnose_excess` found in the ``p - d`` discarded directions.

    Attributes
    ----------
    cause: ``"noise"`` (they hold noise only: the excitation is thin or too small),
        ``"nonlinear"``, ``"drift"`` or ``"unexplained"``.
    tail_rms: ``σ_k / √n (p - d,)``, counts per sample of each discarded direction.
    noise_counts: the gauge noise measured on the data, counts (one standard deviation).
    noise_source: ``"consecutive differences"`` or ``"quadratic residual"``: which estimate
        was the smaller.
    excess: ``tail_rms[0] / noise_counts``.
    explained_by_load: fraction of the excess variance (above the noise) of the discarded
        directions that a quadratic function of the ``d`` load coordinates explains.
    explained_by_time: the fraction of that excess which goes when a cubic function of time
        (the sample index) is taken out of every gauge.
    nonlinear_share: ``ρ``, rms of the discarded readings above the noise relative to the rms
        load signal ``√(Σ_(k<=d) σ_k² / n)``; a lower bound on the relative load error of a
        linear calibration (the nonlinearity inside the load subspace is not seen).
    plane_like: ``R²`` of the weakest load coordinate as a quadratic function of the others
        (near 1 when the loads stayed on a curved plane of a nonlinear sensor).
    """

    cause: Cause
    tail_rms: np.ndarray
    noise_counts: float
    noise_source: str
    excess: float
    explained_by_load: float
    explained_by_time: float
    nonlinear_share: float
    plane_like: float

    def as_dict(self) -> dict:
        return {"cause": self.cause, "tail_rms": self.tail_rms.tolist(),
                "noise_counts": self.noise_counts, "noise_source": self.noise_source,
                "excess": self.excess, "explained_by_load": self.explained_by_load,
                "explained_by_time": self.explained_by_time,
                "nonlinear_share": self.nonlinear_share, "plane_like": self.plane_like}

    def figures(self) -> str:
        """The figures, in words: what the discarded directions hold and against what noise."""
        return (
            f"the discarded directions carry {_fmt(self.tail_rms)} counts per sample against "
            f"{self.noise_counts:.3g} counts of noise measured on the data itself (from "
            f"{self.noise_source}), {self.excess:.3g} times the noise; a quadratic function of "
            f"the load explains {self.explained_by_load:.0%} of the excess, a slow drift in "
            f"time {self.explained_by_time:.0%}"
        )


def _fmt(values: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:.3g}" for v in values) + "]"


def _explained(y: np.ndarray, A: np.ndarray) -> tuple[float, np.ndarray]:
    """``1 - ‖residual‖² / ‖y‖²`` of the least-squares fit of ``y (n, k)`` by ``A (n, j)``, and
    the residual rms per column ``(k,)``."""
    Qa, _ = np.linalg.qr(A)  # the columns are scaled monomials: well enough conditioned
    r = y - Qa @ (Qa.T @ y)
    total = float(np.sum(y * y))
    return (1.0 - float(np.sum(r * r)) / total if total > 0 else 0.0,
            np.sqrt(np.mean(r * r, axis=0)))


def diagnose_excess(Z: np.ndarray, d: int, *, channel_scale: np.ndarray | None = None,
                    magnitudes: np.ndarray | None = None) -> ExcessDiagnosis:
    """Tell noise, a nonlinear response and a drift apart in readings ``Z (n, p)`` (in time
    order) of a ``d``-DOF load (module docstring).

    ``channel_scale (p,)``: per-gauge noise scale (the analysis runs on ``Z / scale``, the
    counts reported are in those units). ``magnitudes (n,)`` is accepted for symmetry with the
    fit and not needed: a varying magnitude keeps the readings in the load subspace.
    """
    del magnitudes
    Z = np.asarray(Z, dtype=np.float64)
    n, p = Z.shape
    if p <= d:  # no discarded direction: nothing but the load to see
        return ExcessDiagnosis("noise", np.zeros(0), 0.0, "none", 0.0, 0.0, 0.0, 0.0, 0.0)
    if channel_scale is not None:
        Z = Z / np.asarray(channel_scale, dtype=float)
    gram, mean = gram_moments(Z, center=True)
    evals, evecs = np.linalg.eigh(gram)
    order = np.argsort(evals)[::-1]
    sv = np.sqrt(np.clip(evals[order], 0.0, None))
    V = evecs[:, order]
    # on at most _SAMPLES evenly spaced samples and their successors (one pass for the Gram)
    stride = max(1, n // _SAMPLES)
    idx = np.arange(0, n - 1, stride)
    Zs = Z[idx] - mean
    coords = Zs @ V  # load coordinates first, then the discarded ones
    ys, ts = coords[:, :d], coords[:, d:]
    tail_rms = sv[d:] / np.sqrt(n)
    signal_rms = float(np.sqrt(np.sum(sv[:d] ** 2) / n))
    # noise, estimate 1: consecutive differences (signal adds to them: an upper bound), by
    # their median, so that the jumps between still holds do not count: |Δ| of Gaussian noise
    # of std σ has median 0.6745 √2 σ
    step = (Z[idx + 1] - Z[idx]) @ V[:, d:]
    noise_diff = np.median(np.abs(step), axis=0) / (_MEDIAN_ABS * np.sqrt(2))
    ys = ys / np.maximum(ys.std(axis=0), 1e-300)
    A_load = np.hstack([np.ones((ys.shape[0], 1)), ys, quadratic_monomials(ys)])
    # noise, estimate 2: what a quadratic function of the load leaves (an upper bound too)
    r2_load, noise_quad = _explained(ts, A_load)
    per_dir = np.minimum(noise_diff, noise_quad)
    floor = np.sqrt(np.finfo(float).eps) * signal_rms  # round-off of the Gram route
    noise = max(float(np.median(per_dir)), floor)
    source = ("consecutive differences" if np.median(noise_diff) <= np.median(noise_quad)
              else "quadratic residual")
    excess_var = float(np.sum(tail_rms**2) - (p - d) * noise**2)
    share = float(np.sqrt(max(excess_var, 0.0)) / signal_rms) if signal_rms > 0 else 0.0
    total_var = float(np.sum(tail_rms**2))
    # the fractions of the *excess* variance: the noise part is not explainable
    scale = total_var / excess_var if excess_var > 0 else 0.0
    r2_load_x = float(np.clip(r2_load * scale, 0.0, 1.0))
    # drift: take a cubic in time out of every gauge first (a drift larger than a load
    # direction swaps places with it, so the discarded coordinates alone do not show it) and
    # see how much of the excess beyond d dimensions is left
    T = np.polynomial.legendre.legvander(2.0 * idx / max(n - 1, 1) - 1.0, 3)
    Qt, _ = np.linalg.qr(T)
    detrended = Zs - Qt @ (Qt.T @ Zs)
    sv_t = np.linalg.svd(detrended, compute_uv=False) / np.sqrt(Zs.shape[0])
    excess_var_t = max(float(np.sum(sv_t[d:] ** 2) - (p - d) * noise**2), 0.0)
    r2_time_x = float(np.clip(1.0 - excess_var_t / excess_var, 0.0, 1.0)) if excess_var > 0 \
        else 0.0
    plane = 0.0
    if d >= 2:
        yl = ys[:, -1:]
        others = ys[:, :-1]
        A_o = np.hstack([np.ones((ys.shape[0], 1)), others, quadratic_monomials(others)])
        plane = max(_explained(yl - yl.mean(), A_o)[0], 0.0)
    excess = float(tail_rms[0] / noise) if tail_rms.size else 0.0
    cause: Cause
    if excess < EXCESS_MIN:
        cause = "noise"
    elif r2_load_x >= max(EXPLAINED_MIN, r2_time_x):
        cause = "nonlinear"
    elif r2_time_x >= EXPLAINED_MIN:
        cause = "drift"
    else:
        cause = "unexplained"
    return ExcessDiagnosis(cause=cause, tail_rms=tail_rms, noise_counts=noise,
                           noise_source=source, excess=excess, explained_by_load=r2_load_x,
                           explained_by_time=r2_time_x, nonlinear_share=share,
                           plane_like=float(plane))


def excess_message(diag: ExcessDiagnosis, d: int, what: str) -> str:
    """The diagnosis of a structured excess (``cause`` not ``"noise"``) in words, with the
    remedy; ``what`` says what was found first (the failed gap, or the fitted sensor)."""
    figures = diag.figures()
    if diag.cause == "nonlinear":
        plane = ""
        if diag.plane_like > 0.9:
            plane = (f" (the weakest load direction is itself {diag.plane_like:.0%} a "
                     "quadratic function of the others: if the loads also stayed in a plane, "
                     "apply them in all directions as well)")
        return (
            f"{what}, but the readings are not thin: {figures}. The sensor's response is not "
            f"linear in the load (nonlinear share {diag.nonlinear_share:.2%} of the load "
            f"signal, a lower bound on a linear calibration's relative error){plane}. The "
            "experiment is fine; a linear model is not: calibrate with reference loads and "
            "LeastSquaresCalibrator(degree=2), or (below this gap limit) with 8 or more known "
            "loads and ShapeFromMotionCalibrator(degree=2); see "
            f"{DESIGN_SECTION} for what shape from motion can recover."
        )
    if diag.cause == "drift":
        return (
            f"{what}, but the readings are not thin: {figures}. The sensor drifted during the "
            f"run (by {diag.nonlinear_share:.2%} of the load signal): record a shorter run, "
            "let the sensor warm up first, or track the bias (partial_fit with "
            "bias_half_life, docs/insitu.md)."
        )
    return (
        f"{what}, and the readings hold more than the load: {figures}. Neither a nonlinear "
        "response nor a slow drift explains it: look for a second load acting during the run "
        "(a cable, contact), a loose mounting or a faulty gauge."
    )
