"""Default roads and run length of the lane-keeping experiment and scene (shared by
``experiments`` and ``prevlane.envs``)."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

#: The default road generator.
DEFAULT_ROAD = "s-curve"
#: Generator parameters used when ``road_params`` is not given (chosen so that the default LQR
#: leaves the lane at 20 m/s; ``random`` is designed for 14 m/s, so its curves are sharp for 20).
ROAD_DEFAULTS: Mapping[str, Mapping[str, Any]] = MappingProxyType(
    {
        "s-curve": MappingProxyType(
            {
                "radius": 80.0,
                "angle": 1.0,
                "transition_length": 40.0,
                "lead_in": 40.0,
                "lead_out": 100.0,
            }
        ),
        "arc": MappingProxyType(
            {
                "radius": 80.0,
                "angle": 1.5,
                "transition_length": 40.0,
                "lead_in": 40.0,
                "lead_out": 100.0,
            }
        ),
        "random": MappingProxyType({"length": 600.0, "design_speed": 14.0}),
        "straight": MappingProxyType({"length": 200.0}),
    }
)

#: Upper limit (s) of the default duration of a lane-keeping run (:func:`drive_time`).
MAX_DURATION = 120.0


def drive_time(length: float, v0: float) -> float:
    """The default duration (s) of a lane-keeping run: the time to drive a road of ``length``
    (m) at ``v0`` (m/s), at most :data:`MAX_DURATION`."""
    return min(length / v0, MAX_DURATION)
