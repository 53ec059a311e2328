"""``Calibration``: a linear sensor calibration ``m = C (z - z0)`` and its JSON file format.

File format (JSON, UTF-8)::

    {
      "format": "sfm-toolkit/calibration",
      "version": 1,
      "matrix": [[...], ...],      # C (m, p): loads per count
      "bias": [...],               # z0 (p,): counts
      "axes": ["fx", "fy", "fz"],  # names of the m outputs
      "units": ["N", "N", "N"],    # one unit per output ("unit" = proof-mass magnitude)
      "frame": "sensor",           # or "arbitrary" before orientation by known loads
      "metadata": {...}            # free-form, JSON-serialisable (method, diagnostics, ...)
    }
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calibration._validation import as_matrix, as_real
from calibration.exceptions import CalibrationError, CalibrationFileError

__all__ = ["Calibration", "FORMAT", "VERSION", "default_axes", "jsonable"]

FORMAT = "sfm-toolkit/calibration"
VERSION = 1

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


def default_units(axes: tuple[str, ...], force_unit: str = "N") -> tuple[str, ...]:
    torque = "unit" if force_unit == "unit" else f"{force_unit}·m"
    return tuple(torque if a.startswith("t") else force_unit for a in axes)


@dataclass
class Calibration:
    """``m = C (z - z0)``.

    Attributes
    ----------
    matrix_: ``C (m, p)``, loads per count (``m`` = 2, 3 or 6 outputs, ``p`` gauges).
    bias_: ``z0 (p,)``, counts with no load applied.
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
        m = self.matrix_.shape[0]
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

    def apply(self, Z: np.ndarray) -> np.ndarray:
        """Loads ``(n, m)`` from raw counts ``Z (n, p)`` (a single ``(p,)`` row gives ``(m,)``)."""
        return self._apply(Z, "applying the calibration")

    def _apply(self, Z: np.ndarray, before: str) -> np.ndarray:
        """:meth:`apply`, its NaN remedy worded for the caller (``"predicting"``...)."""
        single = np.ndim(Z) == 1
        Z2 = as_matrix("Z", np.atleast_2d(as_real("Z", Z)), cols=self.n_gauges, before=before)
        out = (Z2 - self.bias_) @ self.matrix_.T
        return out[0] if single else out

    # -- persistence -----------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "format": FORMAT,
            "version": VERSION,
            "matrix": self.matrix_.tolist(),
            "bias": self.bias_.tolist(),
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
        if isinstance(version, bool) or version != VERSION:
            raise CalibrationFileError(
                f"{source}: calibration file version {data.get('version')!r} is not supported "
                f"(this toolkit reads version {VERSION}); re-save it with a matching toolkit."
            )
        missing = [k for k in ("matrix", "bias") if k not in data]
        if missing:
            raise CalibrationFileError(f"{source}: missing field(s) {missing}.")
        try:
            return cls(
                matrix_=np.asarray(data["matrix"], dtype=float),
                bias_=np.asarray(data["bias"], dtype=float),
                axes=tuple(data.get("axes", ())),
                units=tuple(data.get("units", ())),
                frame=str(data.get("frame", "sensor")),
                metadata=dict(data.get("metadata", {})),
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
