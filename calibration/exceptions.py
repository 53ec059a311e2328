"""Errors and warnings of the calibration toolkit.

Every error is a subclass of :class:`ValueError`, so ``except ValueError`` catches them all; each
message names the quantity, its value and the remedy.
"""

from __future__ import annotations

__all__ = [
    "CalibrationError",
    "InsufficientExcitationError",
    "RankDeficiencyError",
    "AmbiguousOrientationError",
    "DegenerateKnownLoadsError",
    "NotPositiveDefiniteError",
    "NotFittedError",
    "UnidentifiableError",
    "CalibrationFileError",
    "KnownLoadsFileError",
    "TrialSetupError",
    "WeakRankGapWarning",
    "ResponseModelError",
    "NonlinearResponseError",
    "SensorDriftError",
    "NonlinearResponseWarning",
]


class CalibrationError(ValueError):
    """Base class: the input cannot give an honest calibration."""


class InsufficientExcitationError(CalibrationError):
    """The applied loads do not excite the sensing space (confined to a plane or a small cone)."""


class RankDeficiencyError(CalibrationError):
    """The data matrix has lower rank than the model needs (too few samples or gauges)."""


class AmbiguousOrientationError(CalibrationError):
    """The known loads leave the frame's handedness (a mirror image) undetermined."""


class DegenerateKnownLoadsError(CalibrationError):
    """The known loads are too few, collinear or coplanar for what they must determine."""


class NotPositiveDefiniteError(CalibrationError):
    """The metric (ellipsoid) solution is not positive definite beyond what clipping may repair."""


class UnidentifiableError(CalibrationError):
    """The set-up leaves a family of calibrations that fit the data equally well."""


class NotFittedError(CalibrationError, AttributeError):
    """``predict`` or ``align`` was called before ``fit``."""


class CalibrationFileError(CalibrationError):
    """A calibration file is missing, malformed or of an unknown version."""


class KnownLoadsFileError(CalibrationError):
    """A known-loads file (``.npz`` with ``Z``, ``F``, optional ``arm``) is missing or malformed."""


class TrialSetupError(CalibrationError):
    """The recorded trials do not fit the fit asked of them (arms, masses, references, gauges)."""


class ResponseModelError(CalibrationError):
    """The readings hold more than a linear response to the load (the experiment may be fine)."""


class NonlinearResponseError(ResponseModelError):
    """The sensor's response is not linear in the load, beyond what the fit may absorb."""


class SensorDriftError(ResponseModelError):
    """The sensor drifted during the run: its readings move with time, not only with the load."""


class NonlinearResponseWarning(UserWarning):
    """The sensor's response is measurably nonlinear: a linear calibration carries its error."""


class WeakRankGapWarning(UserWarning):
    """The singular-value gap that defines the rank is weak: the rank choice is uncertain."""
