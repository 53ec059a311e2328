"""``ActionEnvelope``: keep a primitive's actions within the range its demonstration spanned.

A linear primitive ``a = K φ + b`` extrapolates: in states beyond its demonstration (a corner
seen by more range rays than any demonstrated wall) it can command actions the operator never
gave, e.g. a forward speed of zero where the operator always kept creeping on. The envelope is
the box, along the principal axes of the primitive's demonstrated actions, between two
quantiles of their projections:

``ā (d_a,)`` the mean of the training actions ``A (n, d_a)``, ``V (d_a, d_a)`` the rows of
their principal axes (right singular vectors of ``A - ā``), ``p = V (a - ā)`` the coordinates of
an action along them, and ``[l, h] (d_a,)`` the ``q`` and ``1 - q`` quantiles of the training
coordinates ``(A - ā) Vᵀ``. Acting, ``a ↦ ā + Vᵀ clip(V (a - ā), l, h)``. For a differential
drive the principal axes are close to the forward speed and the turn rate, so the envelope
bounds each of them separately. It applies when acting (``Primitive.act_features``, the
library's policy), never to the residuals that recognition scores.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from primordial.exceptions import PrimordialError

__all__ = ["ActionEnvelope", "check_quantile"]


def check_quantile(q: Any) -> float | None:
    """``None`` (no envelope) or a quantile ``q`` in ``[0, 0.5)``; anything else is an error."""
    if q is None:
        return None
    try:
        value = float(q)
    except (TypeError, ValueError):
        value = float("nan")
    if not (0.0 <= value < 0.5):
        raise PrimordialError(
            f"action_envelope={q!r}: give the quantile q in [0, 0.5) of the demonstrated "
            "actions that bounds each principal axis (e.g. 0.01; 0: their min and max), or None "
            "for no envelope."
        )
    return value


class ActionEnvelope:
    """The box ``[l, h]`` along the principal axes ``V`` of demonstrated actions about ``ā``.

    Attributes: ``mean`` ``ā (d_a,)``, ``axes`` ``V (d_a, d_a)`` (orthonormal rows), ``low``
    ``l (d_a,)`` and ``high`` ``h (d_a,)`` (coordinates along the rows of ``V``), ``quantile``
    ``q``.
    """

    def __init__(self, mean: Any, axes: Any, low: Any, high: Any, quantile: float) -> None:
        self.mean = np.asarray(mean, dtype=np.float64).reshape(-1)
        d_a = self.mean.size
        self.axes = np.asarray(axes, dtype=np.float64).reshape(d_a, d_a)
        self.low = np.asarray(low, dtype=np.float64).reshape(d_a)
        self.high = np.asarray(high, dtype=np.float64).reshape(d_a)
        self.quantile = float(quantile)
        if np.any(self.low > self.high) or not np.allclose(self.axes @ self.axes.T, np.eye(d_a),
                                                           atol=1e-8):
            raise PrimordialError("an action envelope needs orthonormal axes and low <= high; "
                                  "refit it (ActionEnvelope.fit).")

    @classmethod
    def fit(cls, A: np.ndarray, quantile: float) -> ActionEnvelope:
        """The envelope of training actions ``A (n, d_a)`` at quantile ``q`` (``0``: min/max)."""
        q = check_quantile(quantile)
        A = np.asarray(A, dtype=np.float64)
        if q is None or A.ndim != 2 or A.shape[0] < 2:
            raise PrimordialError(f"an action envelope needs a quantile and at least 2 actions "
                                  f"(n, d_a); got quantile={quantile!r}, shape {A.shape}.")
        mean = A.mean(axis=0)
        _, _, Vt = np.linalg.svd(A - mean, full_matrices=True)
        P = (A - mean) @ Vt.T
        return cls(mean, Vt, np.quantile(P, q, axis=0), np.quantile(P, 1.0 - q, axis=0), q)

    @property
    def d_a(self) -> int:
        return self.mean.size

    def clip(self, A: np.ndarray) -> np.ndarray:
        """Actions ``(T, d_a)`` (or ``(d_a,)``) moved into the envelope along its axes."""
        A = np.asarray(A, dtype=np.float64)
        P = np.clip((A - self.mean) @ self.axes.T, self.low, self.high)
        return self.mean + P @ self.axes

    def to_dict(self) -> dict[str, Any]:
        return {"mean": self.mean.tolist(), "axes": self.axes.tolist(), "low": self.low.tolist(),
                "high": self.high.tolist(), "quantile": self.quantile}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ActionEnvelope:
        return cls(d["mean"], d["axes"], d["low"], d["high"], d["quantile"])
