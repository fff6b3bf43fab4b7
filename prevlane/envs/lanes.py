"""highway-env lanes built from a :class:`roads.Road`.

Frames
------
:mod:`roads` uses the usual mathematical frame: ``x`` right, ``y`` up, headings counter-clockwise,
lateral offsets positive to the *left* of the direction of travel. pygame (and so highway-env's
drawing) has its ``y`` axis pointing *down*. To make a left curve look like a left curve on
screen, the highway-env world of :mod:`prevlane.envs` is the mirror image ``(X, Y) = (x, -y)``
of the road frame, with headings ``H = -heading``. In that frame highway-env's own conventions
hold: a lane's lateral coordinate is positive to the right of the direction of travel (as in
:class:`highway_env.road.lane.StraightLane`) and lane ids increase from left to right, so
``LANE_RIGHT`` (id + 1) moves right. :func:`to_world` and :func:`from_world` convert points.

Lanes
-----
Road lane ``i`` (:meth:`roads.Road.lane_offset`, 0 = the reference line, further lanes to the
left) is the highway-env lane ``(START, END, n_lanes - 1 - i)`` of :func:`road_network`; its
centre is the reference line offset by ``i * lane_width``. :class:`RoadLane` continues straight
past both ends of the road (as :class:`roads.Road` does), so vehicles never run off a lane.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from highway_env.road.lane import AbstractLane, LineType
from highway_env.road.road import RoadNetwork
from highway_env.utils import get_class_path

from prevlane.errors import ConfigurationError
from prevlane.roads import Road, road_from_dict, road_to_dict

__all__ = [
    "END",
    "START",
    "ProjectionCache",
    "RoadLane",
    "from_world",
    "highway_lane_id",
    "road_lane_index",
    "road_network",
    "to_world",
]

#: Node names of the single edge of :func:`road_network`.
START, END = "road_start", "road_end"


def to_world(x: Any, y: Any) -> tuple[Any, Any]:
    """Road-frame point(s) ``(x, y)`` (m) to the highway-env world ``(X, Y) = (x, -y)``."""
    return x, _negate(y)


def from_world(X: Any, Y: Any) -> tuple[Any, Any]:
    """highway-env world point(s) ``(X, Y)`` (m) to the road frame ``(x, y) = (X, -Y)``."""
    return X, _negate(Y)


def _negate(value: Any) -> Any:
    return -value if isinstance(value, float | int) else -np.asarray(value, dtype=float)


def highway_lane_id(road: Road, lane: int) -> int:
    """highway-env lane id of road lane ``lane`` (ids increase to the right)."""
    road.lane_offset(lane)  # validates
    return road.n_lanes - 1 - lane


def road_lane_index(road: Road, lane_id: int) -> int:
    """Road lane index (0 = reference line) of highway-env lane id ``lane_id``."""
    return road.n_lanes - 1 - int(lane_id)


class ProjectionCache:
    """Foot points of :meth:`roads.Road.project`, shared by the lanes of one road.

    highway-env asks every lane for the local coordinates of the same vehicle many times per
    step (closest lane, neighbours, steering), always passing that vehicle's ``position`` array
    (updated in place). All lanes of a road project onto the same reference line, so the cache
    keeps the last result per array (``key = id(position)``): the same point again is answered
    from the cache, and a point that moved less than ``max_jump`` (m) is projected by a local
    Newton iteration from the last arc length (the foot point reached along the road, which is
    right on roads that come back near themselves). Other points use the global search.
    """

    def __init__(self, road: Road, max_jump: float = 10.0, max_entries: int = 1024) -> None:
        self.road = road
        self.max_jump2 = float(max_jump) ** 2
        self.max_entries = int(max_entries)
        self._entries: dict[int, tuple[float, float, float, float]] = {}

    def project(self, x: float, y: float, key: int | None = None) -> tuple[float, float]:
        """``(s, lateral)`` (m) of road-frame point ``(x, y)``; ``key`` names the caller's point."""
        hint = None
        if key is not None:
            entry = self._entries.get(key)
            if entry is not None:
                if entry[0] == x and entry[1] == y:
                    return entry[2], entry[3]
                if (x - entry[0]) ** 2 + (y - entry[1]) ** 2 <= self.max_jump2:
                    hint = entry[2]
        s, lateral = self.road.project(x, y, hint)
        s, lateral = float(s), float(lateral)
        if key is not None:
            if len(self._entries) >= self.max_entries:
                self._entries.clear()
            self._entries[key] = (x, y, s, lateral)
        return s, lateral

    def clear(self) -> None:
        self._entries.clear()


class RoadLane(AbstractLane):
    """One lane of a :class:`roads.Road` as a highway-env lane (highway-env world frame).

    ``offset`` (m): lateral offset of the lane centre from the reference line in the road frame
    (positive to the left; lane ``i`` has ``i * road.lane_width``). ``width`` (m, default the
    road's lane width). Longitudinal coordinate = arc length ``s`` of the reference line (m);
    lateral coordinate = distance to the right of the lane centre (m, highway-env convention).
    """

    def __init__(
        self,
        road: Road | dict,
        offset: float = 0.0,
        width: float | None = None,
        line_types: tuple[int, int] | list[int] | None = None,
        forbidden: bool = False,
        speed_limit: float | None = None,
        priority: int = 0,
        projection: ProjectionCache | None = None,
    ) -> None:
        if isinstance(road, dict):
            road = road_from_dict(road)
        if not isinstance(road, Road):
            raise ConfigurationError(f"road must be a roads.Road, got {type(road).__name__}")
        self.road = road
        self.offset = float(offset)
        self.width = float(road.lane_width if width is None else width)
        if not (math.isfinite(self.width) and self.width > 0.0):
            raise ConfigurationError(f"width must be > 0 (m), got {width!r}")
        self.length = float(road.length)
        self.line_types = list(line_types or [LineType.STRIPED, LineType.STRIPED])
        self.forbidden = bool(forbidden)
        self.speed_limit = speed_limit
        self.priority = int(priority)
        self.projection = projection if projection is not None else ProjectionCache(road)

    # -- AbstractLane -----------------------------------------------------------------------------

    def position(self, longitudinal: float, lateral: float) -> np.ndarray:
        """World position (2,) of lane coordinates ``(longitudinal, lateral)`` (m)."""
        x, y = self.road.position(float(longitudinal), self.offset - float(lateral))
        return np.array([x, -y])

    def heading_at(self, longitudinal: float) -> float:
        """World heading (rad) of the lane at ``longitudinal`` (constant past both ends)."""
        return -float(self.road.heading(float(longitudinal)))

    def width_at(self, longitudinal: float) -> float:
        return self.width

    def local_coordinates(
        self, position: np.ndarray, s_hint: float | None = None
    ) -> tuple[float, float]:
        """``(longitudinal, lateral)`` (m) of a world position, via :meth:`roads.Road.project`.

        ``s_hint`` (m) starts the projection from that arc length; without it the lanes' shared
        :class:`ProjectionCache` supplies one for positions it has seen (see there).
        """
        X, Y = float(position[0]), float(position[1])
        if s_hint is not None:
            s, lat = self.road.project(X, -Y, float(s_hint))
            s, lat = float(s), float(lat)
        else:
            s, lat = self.projection.project(X, -Y, id(position))
        return s, self.offset - lat

    def to_config(self) -> dict:
        return {
            "class_path": get_class_path(self.__class__),
            "config": {
                "road": road_to_dict(self.road),
                "offset": self.offset,
                "width": self.width,
                "line_types": list(self.line_types),
                "forbidden": self.forbidden,
                "speed_limit": self.speed_limit,
                "priority": self.priority,
            },
        }

    @classmethod
    def from_config(cls, config: dict) -> RoadLane:
        return cls(**config)

    def __repr__(self) -> str:
        return f"RoadLane(offset={self.offset:g} m, width={self.width:g} m, length={self.length:g})"


def road_network(road: Road, speed_limit: float | None = None) -> RoadNetwork:
    """A highway-env :class:`~highway_env.road.road.RoadNetwork` with one edge ``START -> END``
    holding every lane of ``road`` (ids increase to the right; see the module docstring)."""
    net = RoadNetwork()
    projection = ProjectionCache(road)
    n = road.n_lanes
    for lane_id in range(n):
        i = road_lane_index(road, lane_id)
        left = LineType.CONTINUOUS_LINE if lane_id == 0 else LineType.STRIPED
        right = LineType.CONTINUOUS_LINE if lane_id == n - 1 else LineType.NONE
        net.add_lane(
            START,
            END,
            RoadLane(
                road,
                road.lane_offset(i),
                line_types=(left, right),
                speed_limit=speed_limit,
                projection=projection,
            ),
        )
    return net
