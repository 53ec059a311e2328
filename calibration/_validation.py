"""Input checks shared by the estimators: clear errors that name the value and the remedy.

``before`` names the call that validates (``"fitting"``, ``"predicting"``, ``"aligning"``...) so
that the remedy fits it; ``rows`` names what one row is (``"samples"``, ``"known loads"``).
"""

from __future__ import annotations

import numpy as np

from calibration.exceptions import CalibrationError, NotFittedError

#: dtype kinds accepted as real numbers: signed/unsigned integers and floats.
REAL_KINDS = "iuf"

_REMEDIES = {
    "c": "complex numbers: pass the real part (a.real) only if the imaginary part is zero by "
         "construction; raw counts and loads are real",
    "b": "booleans: raw counts and loads are real numbers; convert with a.astype(float) only if "
         "0/1 are meant as values",
    "U": "strings: parse them into numbers first (np.asarray(a, dtype=float) after checking "
         "them)",
    "S": "bytes: parse them into numbers first",
    "O": "Python objects (mixed types, None, or rows of different lengths?): give a float array",
}


def as_real(name: str, a: object) -> np.ndarray:
    """Return ``a`` as a float64 array of any shape; reject non-real data with a clear error.

    Complex, boolean, string and object input is refused (``np.asarray(a, float)`` would drop
    an imaginary part with only a warning, or silently parse strings)."""
    try:
        arr = np.asarray(a)
    except (TypeError, ValueError) as exc:  # ragged nested sequences
        raise CalibrationError(
            f"{name} must be a numeric array, got {type(a).__name__} that numpy cannot make an "
            f"array of ({exc}); give equal-length rows of numbers."
        ) from exc
    if arr.dtype.kind not in REAL_KINDS:
        remedy = _REMEDIES.get(arr.dtype.kind, "give an array of real numbers")
        raise CalibrationError(
            f"{name} must be a real numeric array (float or int); got dtype {arr.dtype} "
            f"({type(a).__name__}) of {remedy}."
        )
    return arr.astype(np.float64, copy=False)


def as_matrix(name: str, a: object, *, cols: int | tuple[int, ...] | None = None,
              min_rows: int = 1, before: str = "fitting", rows: str = "samples") -> np.ndarray:
    """Return ``a`` as a finite real float64 matrix ``(n, cols)``; raise a clear error otherwise.

    ``before``/``rows`` word the NaN remedy: "drop or repair those {rows} before {before}"."""
    m = as_real(name, a)
    if m.ndim != 2:
        raise CalibrationError(
            f"{name} has shape {m.shape}; expected a 2-D array (n {rows}, columns)."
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
        where = np.unique(np.nonzero(bad)[0])
        raise CalibrationError(
            f"{name} contains {int(bad.sum())} NaN/inf entries (first rows: "
            f"{where[:5].tolist()}); drop or repair those {rows} before {before}."
        )
    return m


def check_fitted(estimator: object, attribute: str = "calibration_") -> None:
    if not hasattr(estimator, attribute):
        raise NotFittedError(
            f"This {type(estimator).__name__} is not fitted yet; call fit(...) first."
        )
