"""Errors of primordial learning; all subclass :class:`ValueError` and name the remedy."""

from __future__ import annotations

__all__ = ["PrimordialError", "PrimitiveFileError", "NotFittedError", "ObservationSpaceError"]


class PrimordialError(ValueError):
    """The demonstrations or arguments cannot give an honest fit (shape, NaN, ragged, ...)."""


class PrimitiveFileError(PrimordialError):
    """A primitives file is missing, malformed, of another format/version or inconsistent."""


class ObservationSpaceError(PrimordialError):
    """An environment's observation/action space does not match the library's."""


class NotFittedError(PrimordialError, AttributeError):
    """A fitted attribute was used before ``fit``."""
