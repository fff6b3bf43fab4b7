"""Exceptions raised by :mod:`roads`.

Every error is a :class:`RoadError`, which is a :class:`prevlane.errors.ConfigurationError` and so a
``ValueError``. Messages name the field or parameter, the value received and what is allowed.
"""

from __future__ import annotations

from prevlane.errors import ConfigurationError, UnknownKeyError

__all__ = [
    "ProfileError",
    "RoadError",
    "RoadFileError",
    "RoadParameterError",
    "UnknownGeneratorError",
    "UnknownParameterError",
]


class RoadError(ConfigurationError):
    """Base class of the errors raised by :mod:`roads` for invalid input.

    ``field`` names the offending field or parameter (for example ``"kappa"``,
    ``"start.heading"`` or ``"radius"``), or is ``None`` when the problem is not tied to one.
    """


class ProfileError(RoadError):
    """A curvature profile (knots ``s``, curvatures ``kappa``) is malformed."""


class RoadParameterError(RoadError):
    """A parameter of a road or of a road generator has a value that is not allowed."""


class UnknownGeneratorError(RoadError):
    """:func:`roads.make_road` was given a generator name that is not registered."""


class UnknownParameterError(RoadError, UnknownKeyError):
    """A road generator was given parameters it does not have."""


class RoadFileError(RoadError):
    """A road file or road mapping is malformed (``field`` is ``None`` when it is not JSON)."""
