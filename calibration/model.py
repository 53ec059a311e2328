"""``Calibration``: a sensor calibration ``m = C (z - z0)`` (optionally with the quadratic
terms ``+ c + Q φ₂(z - z0)``) and its JSON file format.

File format (JSON, UTF-8)::

    {
      "format": "sfm-toolkit/calibration",
      "version": 2,
      "matrix": [[...], ...],      # C (m, p): loads per count
      "bias": [...],               # z0 (p,): counts
      "degree": 1,                 # 1, or 2 with the two fields below
      "quadratic": [[...], ...],   # degree 2: Q (m, p (p + 1) / 2), loads per count²
      "offset": [...],             # degree 2: c (m,), loads at z = z0
      "axes": ["fx", "fy", "fz"],  # names of the m outputs
      "units": ["N", "N", "N"],    # one unit per output ("unit" = proof-mass magnitude)
      "frame": "sensor",           # or "arbitrary" before orientation by known loads
      "metadata": {...}            # free-form, JSON-serialisable (method, diagnostics, ...)
    }

``φ₂(u)`` are the monomials ``u_i u_j`` (``i <= j``) of the bias-free counts ``u = z - z0`` in
the order of scikit-learn's ``PolynomialFeatures(2)``: ``u_0², u_0 u_1, ..., u_0 u_(p-1),
u_1², ...`` (:func:`quadratic_monomials`). Version 1 (linear only, no ``degree``) still loads.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calibration._validation import as_matrix, as_real
from calibration.exceptions import CalibrationError, CalibrationFileError

__all__ = ["Calibration", "FORMAT", "VERSION", "default_axes", "jsonable",
           "quadratic_monomials"]

FORMAT = "sfm-toolkit/calibration"
VERSION = 2
#: File versions :meth:`Calibration.from_dict` reads (1: linear only, before ``degree``).
READABLE_VERSIONS = (1, 2)

_AXES = {
    2: ("fx", "fy"),
    3: ("fx", "fy", "fz"),
    6: ("fx", "fy", "fz", "tx", "ty", "tz"),
}
_PLANAR_AXES = ("fx", "fy", "tz")


def default_axes(m: int, planar: bool = False) -> tuple[str, ...]:
    if planar and m == 3:
        return _PLANAR_AXES
    return _AXES.get(m, tuple(f"m{k}" for k in range(m)))


def quadratic_monomials(U: np.ndarray) -> np.ndarray:
    """``φ₂(U) (n, p (p + 1) / 2)``: ``u_i u_j`` for ``i <= j`` of every row of ``U (n, p)``,
    in scikit-learn's ``PolynomialFeatures`` order (``u_0², u_0 u_1, ..., u_1², ...``)."""
    U = np.asarray(U, dtype=np.float64)
    p = U.shape[1]
    return np.hstack([U[:, i:i + 1] * U[:, i:] for i in range(p)]) if p else U[:, :0]


def default_units(axes: tuple[str, ...], force_unit: str = "N") -> tuple[str, ...]:
    torque = "unit" if force_unit == "unit" else f"{force_unit}·m"
    return tuple(torque if a.startswith("t") else force_unit for a in axes)


@dataclass
class Calibration:
    """``m = C u`` with ``u = z - z0`` (degree 1), or ``m = c + C u + Q φ₂(u)`` (degree 2).

    Attributes
    ----------
    matrix_: ``C (m, p)``, loads per count (``m`` = 2, 3 or 6 outputs, ``p`` gauges).
    bias_: ``z0 (p,)``, counts with no load applied (degree 2: the reference of ``u``).
    quadratic_: ``Q (m, p (p + 1) / 2)`` on the monomials ``φ₂(u)`` of
        :func:`quadratic_monomials`, loads per count², or ``None`` (degree 1).
    offset_: ``c (m,)``, the load at ``z = z0`` (degree 2; ``None`` for degree 1, where it is
        zero by construction).
    axes: names of the outputs, e.g. ``("fx", "fy", "fz")``.
    units: unit of each output; ``"unit"`` means "in proof-mass magnitudes" (not yet scaled).
    frame: ``"sensor"`` once oriented by known loads, ``"arbitrary"`` before.
    """

    matrix_: np.ndarray
    bias_: np.ndarray
    axes: tuple[str, ...] = ()
    units: tuple[str, ...] = ()
    frame: str = "sensor"
    metadata: dict = field(default_factory=dict)
    quadratic_: np.ndarray | None = None
    offset_: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.matrix_ = np.array(self.matrix_, dtype=np.float64)
        self.bias_ = np.array(self.bias_, dtype=np.float64).reshape(-1)
        if self.matrix_.ndim != 2 or self.bias_.shape != (self.matrix_.shape[1],):
            raise CalibrationError(
                f"matrix_ {self.matrix_.shape} and bias_ {self.bias_.shape} do not match: "
                "expected C (m, p) and z0 (p,)."
            )
        if not (np.all(np.isfinite(self.matrix_)) and np.all(np.isfinite(self.bias_))):
            raise CalibrationError("calibration matrix or bias contains NaN/inf.")
        m, p = self.matrix_.shape
        if self.quadratic_ is not None:
            self.quadratic_ = np.array(self.quadratic_, dtype=np.float64)
            q = p * (p + 1) // 2
            if self.quadratic_.shape != (m, q):
                raise CalibrationError(
                    f"quadratic_ has shape {self.quadratic_.shape}; with C ({m}, {p}) the "
                    f"quadratic terms are Q ({m}, {q}), one column per monomial u_i u_j, i <= j."
                )
            self.offset_ = (np.zeros(m) if self.offset_ is None
                            else np.array(self.offset_, dtype=np.float64).reshape(-1))
            if self.offset_.shape != (m,):
                raise CalibrationError(
                    f"offset_ has shape {self.offset_.shape}; expected c ({m},), one per output."
                )
            if not (np.all(np.isfinite(self.quadratic_)) and np.all(np.isfinite(self.offset_))):
                raise CalibrationError("calibration quadratic terms or offset contain NaN/inf.")
        elif self.offset_ is not None:
            raise CalibrationError(
                "offset_ is given without quadratic_: a linear calibration has no offset (it is "
                "absorbed into bias_); give quadratic_ for degree 2, or drop offset_."
            )
        self.axes = tuple(self.axes) or default_axes(m)
        self.units = tuple(self.units) or default_units(self.axes)
        if len(self.axes) != m or len(self.units) != m:
            raise CalibrationError(
                f"{m} outputs but axes={self.axes} and units={self.units}; give one per output."
            )

    @property
    def n_gauges(self) -> int:
        return int(self.matrix_.shape[1])

    @property
    def n_outputs(self) -> int:
        return int(self.matrix_.shape[0])

    @property
    def degree(self) -> int:
        """1 (linear) or 2 (with the quadratic terms ``Q φ₂(u)`` and the offset ``c``)."""
        return 1 if self.quadratic_ is None else 2

    def apply(self, Z: np.ndarray) -> np.ndarray:
        """Loads ``(n, m)`` from raw counts ``Z (n, p)`` (a single ``(p,)`` row gives ``(m,)``)."""
        return self._apply(Z, "applying the calibration")

    def _apply(self, Z: np.ndarray, before: str) -> np.ndarray:
        """:meth:`apply`, its NaN remedy worded for the caller (``"predicting"``...)."""
        single = np.ndim(Z) == 1
        Z2 = as_matrix("Z", np.atleast_2d(as_real("Z", Z)), cols=self.n_gauges, before=before)
        U = Z2 - self.bias_
        out = U @ self.matrix_.T
        if self.quadratic_ is not None:
            out += quadratic_monomials(U) @ self.quadratic_.T
            out += self.offset_
        return out[0] if single else out

    # -- persistence -----------------------------------------------------------------------
    def to_dict(self) -> dict:
        poly = {} if self.quadratic_ is None else {
            "quadratic": self.quadratic_.tolist(), "offset": self.offset_.tolist()}
        return {
            "format": FORMAT,
            "version": VERSION,
            "matrix": self.matrix_.tolist(),
            "bias": self.bias_.tolist(),
            "degree": self.degree,
            **poly,
            "axes": list(self.axes),
            "units": list(self.units),
            "frame": self.frame,
            "metadata": jsonable(self.metadata),
        }

    def save(self, path: str | Path) -> Path:
        """Write the calibration as JSON (see the module docstring); returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")
        tmp.replace(path)
        return path

    @classmethod
    def from_dict(cls, data: dict, source: str = "<dict>") -> Calibration:
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise CalibrationFileError(
                f"{source}: not an sfm-toolkit calibration (expected \"format\": \"{FORMAT}\")."
            )
        version = data.get("version")
        if isinstance(version, bool) or not isinstance(version, int) or (
                version not in READABLE_VERSIONS):
            raise CalibrationFileError(
                f"{source}: calibration file version {data.get('version')!r} is not supported "
                f"(this toolkit reads versions {', '.join(map(str, READABLE_VERSIONS))}); "
                "re-save it with a matching toolkit."
            )
        missing = [k for k in ("matrix", "bias") if k not in data]
        degree = data.get("degree", 1) if version >= 2 else 1
        if isinstance(degree, bool) or degree not in (1, 2):
            raise CalibrationFileError(
                f"{source}: \"degree\": {degree!r} is not 1 or 2; the file is damaged or from "
                "a newer toolkit."
            )
        if degree == 2:
            missing += [k for k in ("quadratic", "offset") if k not in data]
        if missing:
            raise CalibrationFileError(f"{source}: missing field(s) {missing}.")
        try:
            poly = {} if degree == 1 else {
                "quadratic_": np.asarray(data["quadratic"], dtype=float),
                "offset_": np.asarray(data["offset"], dtype=float)}
            return cls(
                matrix_=np.asarray(data["matrix"], dtype=float),
                bias_=np.asarray(data["bias"], dtype=float),
                axes=tuple(data.get("axes", ())),
                units=tuple(data.get("units", ())),
                frame=str(data.get("frame", "sensor")),
                metadata=dict(data.get("metadata", {})),
                **poly,
            )
        except (CalibrationError, TypeError, ValueError) as exc:
            raise CalibrationFileError(f"{source}: malformed calibration: {exc}") from exc

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        """Read a file written by :meth:`save`; a missing or malformed file is a clear error."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError as exc:
            raise CalibrationFileError(f"{path}: no such calibration file.") from exc
        except UnicodeDecodeError as exc:
            raise CalibrationFileError(f"{path}: not a UTF-8 text file ({exc}).") from exc
        except OSError as exc:  # a directory, no permission, ...
            raise CalibrationFileError(
                f"{path}: cannot read the calibration file ({exc})."
            ) from exc
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CalibrationFileError(f"{path}: not valid JSON ({exc}).") from exc
        return cls.from_dict(data, source=str(path))


def jsonable(obj: object) -> object:
    """``obj`` with numpy arrays and scalars turned into lists and Python numbers (recursively
    through dicts, lists and tuples) and non-finite floats into strings, for ``json.dumps``."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return jsonable(obj.item())
    if isinstance(obj, float) and not np.isfinite(obj):
        return str(obj)
    return obj
