"""Shape-from-motion calibration of force/torque sensors, and the least-squares baseline.

Pure numpy/scipy; no PyBullet. See ``DESIGN.md`` for the maths and the paper's equations.
"""

from calibration.collaborative import CollaborativeCalibrator
from calibration.exceptions import (
    AmbiguousOrientationError,
    CalibrationError,
    CalibrationFileError,
    DegenerateKnownLoadsError,
    InsufficientExcitationError,
    KnownLoadsFileError,
    NonlinearResponseError,
    NonlinearResponseWarning,
    NotFittedError,
    NotPositiveDefiniteError,
    RankDeficiencyError,
    ResponseModelError,
    SensorDriftError,
    TrialSetupError,
    UnidentifiableError,
    WeakRankGapWarning,
)
from calibration.factorization import Factorization, factorize
from calibration.least_squares import LeastSquaresCalibrator
from calibration.model import Calibration
from calibration.shape_from_motion import ShapeFromMotionCalibrator

__all__ = [
    "AmbiguousOrientationError",
    "Calibration",
    "CalibrationError",
    "CalibrationFileError",
    "CollaborativeCalibrator",
    "DegenerateKnownLoadsError",
    "Factorization",
    "InsufficientExcitationError",
    "KnownLoadsFileError",
    "LeastSquaresCalibrator",
    "NotFittedError",
    "NonlinearResponseError",
    "NonlinearResponseWarning",
    "NotPositiveDefiniteError",
    "RankDeficiencyError",
    "ResponseModelError",
    "SensorDriftError",
    "ShapeFromMotionCalibrator",
    "TrialSetupError",
    "UnidentifiableError",
    "WeakRankGapWarning",
    "factorize",
]
