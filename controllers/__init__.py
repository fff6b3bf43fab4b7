"""Legacy controllers (LQR with curvature feedforward) and their compositions with filters.

- :mod:`controllers.lqr`: :class:`LqrWeights`, :func:`lane_keeping_lqr` (gain from
  ``control.lqr``), :class:`LaneKeepingLQR` (``u = -K (x - x_ff)``);
- :mod:`controllers.f0_bound`: the standard CBF's ``F0_max`` choices and ``a_max``;
- :mod:`controllers.compositions`: ``none`` / ``standard`` / ``prev`` / ``prev-ct`` behind
  :func:`make_composition`, with the filters of :func:`prevlane.factory.make_filter`.
"""

from prevlane.controllers.compositions import (
    COMPOSITIONS,
    Composition,
    UnknownCompositionError,
    check_composition_name,
    make_composition,
)
from prevlane.controllers.f0_bound import (
    F0_BOUND_CHOICES,
    a_max_from_f0,
    f0_state_bound,
    parse_f0_bound,
    standard_a_max,
)
from prevlane.controllers.lqr import (
    DEFAULT_Q,
    DEFAULT_R,
    LaneKeepingLQR,
    LqrWeights,
    lane_keeping_lqr,
)

__all__ = [
    "COMPOSITIONS",
    "DEFAULT_Q",
    "DEFAULT_R",
    "F0_BOUND_CHOICES",
    "Composition",
    "LaneKeepingLQR",
    "LqrWeights",
    "UnknownCompositionError",
    "a_max_from_f0",
    "check_composition_name",
    "f0_state_bound",
    "lane_keeping_lqr",
    "make_composition",
    "parse_f0_bound",
    "standard_a_max",
]
