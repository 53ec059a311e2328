"""Primordial learning: skills extracted from demonstrations by the same SVD machinery.

Built on :mod:`calibration.factorization`; pure numpy/scipy, no PyBullet.

>>> ext = SkillExtractor().fit(observations, actions)   # doctest: +SKIP
>>> lib = ext.library_; p = lib[0]; p.K_, p.b_           # doctest: +SKIP
"""

from primordial.exceptions import (
    NotFittedError,
    ObservationSpaceError,
    PrimitiveFileError,
    PrimordialError,
)
from primordial.extraction import SkillExtractor
from primordial.features import FeatureMap
from primordial.gate import ObservationGate
from primordial.library import PrimitiveLibrary
from primordial.policy import LibraryPolicy
from primordial.primitive import Primitive
from primordial.recognition import Segmentation

__all__ = [
    "SkillExtractor",
    "FeatureMap",
    "PrimitiveLibrary",
    "Primitive",
    "Segmentation",
    "ObservationGate",
    "LibraryPolicy",
    "PrimordialError",
    "PrimitiveFileError",
    "ObservationSpaceError",
    "NotFittedError",
]
