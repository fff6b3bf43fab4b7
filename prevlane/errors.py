"""Exception hierarchy of prevlane.

Every error raised for bad user input is a :class:`ConfigurationError` (a ``ValueError``) whose
message names the parameter, the value received and what is allowed. Runtime trouble that a
caller may want to handle separately (a solver that fails in an unexpected way) is a
:class:`PrevlaneRuntimeError` (a ``RuntimeError``). Expected runtime outcomes such as an infeasible
QP or a missing stopping time are *not* exceptions: they are flagged in the results.
"""

from __future__ import annotations


class PrevlaneError(Exception):
    """Base class of every exception raised by prevlane."""


class ConfigurationError(PrevlaneError, ValueError):
    """A parameter has a value that is not allowed.

    ``field`` names the parameter (for example ``"u_max"``, ``"config['dt']"`` or
    ``"start.heading"``), or is ``None`` when the problem is not tied to one.
    """

    def __init__(self, message: str = "", field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


class ShapeError(ConfigurationError):
    """An array has the wrong shape."""


class NonFiniteError(ConfigurationError):
    """An array or number contains NaN or infinity."""


class RelativeDegreeError(ConfigurationError):
    """The output does not have relative degree 2 with respect to the input."""


class PreviewError(ConfigurationError):
    """A preview (sampled disturbance window) is malformed."""


class PreviewTooShortError(PreviewError):
    """A preview does not cover the horizon that was asked for."""


class ClassKError(ConfigurationError):
    """A function given as ``alpha`` is not an extended class-K function."""


class UnknownKeyError(ConfigurationError):
    """A configuration mapping contains keys that are not recognised."""


class PrevlaneRuntimeError(PrevlaneError, RuntimeError):
    """Something failed at run time in a way that is not a flagged, expected outcome."""
