"""Input checks shared by the estimators: clear errors that name the value and the remedy."""

from __future__ import annotations

import numpy as np

from calibration.exceptions import CalibrationError, NotFittedError


def as_matrix(name: str, a: object, *, cols: int | tuple[int, ...] | None = None,
              min_rows: int = 1) -> np.ndarray:
    """Return ``a`` as a finite float64 matrix ``(n, cols)``; raise a clear error otherwise."""
    try:
        m = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"{name} must be a numeric array, got {type(a).__name__}.") from exc
    if m.ndim != 2:
        raise CalibrationError(
            f"{name} has shape {m.shape}; expected a 2-D array (n samples, columns)."
            + (" For one sample use a[None, :]." if m.ndim == 1 else "")
        )
    if cols is not None:
        allowed = (cols,) if isinstance(cols, int) else cols
        if m.shape[1] not in allowed:
            want = " or ".join(str(c) for c in allowed)
            raise CalibrationError(f"{name} has {m.shape[1]} columns; expected {want}.")
    if m.shape[0] < min_rows:
        raise CalibrationError(f"{name} has {m.shape[0]} rows; at least {min_rows} are needed.")
    if np.isfinite(np.sum(m)):  # one fast pass; NaN/inf always propagate into the sum
        return m
    bad = ~np.isfinite(m)
    if bad.any():
        rows = np.unique(np.nonzero(bad)[0])
        raise CalibrationError(
            f"{name} contains {int(bad.sum())} NaN/inf entries (first rows: {rows[:5].tolist()});"
            " drop or repair those samples before fitting."
        )
    return m


def check_fitted(estimator: object, attribute: str = "calibration_") -> None:
    if not hasattr(estimator, attribute):
        raise NotFittedError(
            f"This {type(estimator).__name__} is not fitted yet; call fit(...) first."
        )
