"""Outcome codes shared by the compiled kernel (``prevlane/_kernel.pyx``) and the pure-Python
reference (:meth:`prevlane.prediction.BrakingPlan._predict_python`,
:meth:`prevlane.sampled.SampledPreviewCBF._evaluate_python`).

The kernel mirrors these values in C enums and returns these members in its results;
``tests/core/test_kernel.py`` checks that the two sets of values agree.
"""

from __future__ import annotations

from enum import IntEnum


class PredictionCode(IntEnum):
    """Outcome of one braking prediction (:class:`prevlane.prediction.StopStatus`, plus
    :attr:`NOT_FINITE`)."""

    AT_REST = 0
    """``ydot = 0``: the stopping time is 0 and the braked extreme is ``y`` itself."""
    FOUND = 1
    """The braked ``ydot`` reaches 0 inside the preview."""
    NOT_IN_PREVIEW = 2
    """The braked output does not stop inside the preview."""
    NOT_FINITE = 3
    """The state gives a non-finite ``ydot``; nothing else is computed."""


class ProjectionCode(IntEnum):
    """Outcome of the sampled filter's projection of the nominal input onto the inputs whose
    barriers after one held period meet both targets."""

    FEASIBLE = 0
    """An input meets both targets; it is the nearest such input found from the nominal one."""
    EMPTY = 1
    """No input in ``[-u_max, u_max]`` meets both targets."""
    NO_STOP_AFTER_HOLD = 2
    """After holding the input, the braked output does not stop inside the shifted preview;
    the barriers after the hold are undefined."""
    NOT_FINITE = 3
    """The state after holding the input gives a non-finite ``ydot``."""
