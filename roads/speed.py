"""Slowing for curves: the speed a driver holds along a road, from its curvature.

:func:`curve_speed_profile` gives the reference speed ``v(s)`` (m/s) over the station ``s``
(m) of a road by the forward-backward rule of speed planning, a driver who keeps within a
lateral-acceleration limit in curves and brakes and speeds up gently:

1. **curves**: ``v(s) <= sqrt(a_lat / |kappa(s)|)``: a curve of curvature ``kappa`` (1/m) is
   taken at a lateral acceleration ``v^2 |kappa|`` of at most ``a_lat`` (m/s^2), and never
   faster than the cruise speed ``v_max``;
2. **braking** (backward pass): ``v(s)^2 <= v(s + ds)^2 + 2 a_dec ds``: the car slows down
   for a curve ahead with a deceleration of at most ``a_dec`` (m/s^2), reaching the curve's
   speed at its start;
3. **speeding up** (forward pass): ``v(s)^2 <= v(s - ds)^2 + 2 a_acc ds``: after the curve it
   returns to ``v_max`` with an acceleration of at most ``a_acc`` (m/s^2).

The rule is evaluated on stations ``s_i = i ds`` from 0 to the road's length; between two of
them ``v^2`` is linear in ``s`` (a constant acceleration ``a_i = (v_{i+1}^2 - v_i^2) / (2 ds)``,
which is exactly what the passes give where they bind), so station, speed and time are
consistent to rounding: :meth:`SpeedProfile.speed` (over the station),
:meth:`SpeedProfile.station_at` and :meth:`SpeedProfile.speed_at` (over the time from
``s = 0``). Past the road's end the speed stays at its last value. The defaults
(:data:`DEFAULT_LATERAL_ACCELERATION`, :data:`DEFAULT_DECELERATION`,
:data:`DEFAULT_ACCELERATION`) are prevlane's choice for a comfortable driver, well inside what
a dry road carries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from prevlane.roads._checks import positive_float

__all__ = [
    "DEFAULT_ACCELERATION",
    "DEFAULT_DECELERATION",
    "DEFAULT_LATERAL_ACCELERATION",
    "DEFAULT_STATION_STEP",
    "SpeedProfile",
    "curve_speed_profile",
]

#: Lateral-acceleration limit ``a_lat`` (m/s^2) of the curves rule.
DEFAULT_LATERAL_ACCELERATION = 3.0
#: Largest deceleration ``a_dec`` (m/s^2) when slowing for a curve.
DEFAULT_DECELERATION = 2.0
#: Largest acceleration ``a_acc`` (m/s^2) when returning to the cruise speed.
DEFAULT_ACCELERATION = 1.0
#: Station step ``ds`` (m) on which the rule is evaluated.
DEFAULT_STATION_STEP = 0.5


class _Road(Protocol):
    @property
    def length(self) -> float: ...

    def curvature(self, s: Any) -> Any: ...


@dataclass(frozen=True, eq=False)
class SpeedProfile:
    """A reference speed over the station, ``v^2`` linear between the stations.

    ``stations`` (N+1,) m, ``s_0 = 0``, increasing; ``speeds`` (N+1,) m/s, > 0; ``times``
    (N+1,) s, the time at which the profile reaches each station from ``s = 0``;
    ``lateral_limit``, ``deceleration_limit``, ``acceleration_limit`` (m/s^2): the rule's
    ``a_lat``, ``a_dec``, ``a_acc`` (:func:`curve_speed_profile`), which builds it.
    """

    stations: np.ndarray
    speeds: np.ndarray
    times: np.ndarray
    lateral_limit: float
    deceleration_limit: float
    acceleration_limit: float

    @property
    def cruise_speed(self) -> float:
        """The largest speed of the profile (m/s)."""
        return float(self.speeds.max())

    @property
    def min_speed(self) -> float:
        """The smallest speed of the profile (m/s)."""
        return float(self.speeds.min())

    @property
    def duration(self) -> float:
        """Time (s) to drive from the first station to the last."""
        return float(self.times[-1])

    def _segment(self, s: np.ndarray) -> np.ndarray:
        """Index ``i`` of the segment ``[s_i, s_{i+1})`` of each station, clipped to the road."""
        index = np.searchsorted(self.stations, s, side="right") - 1
        return np.clip(index, 0, self.stations.size - 2)

    def _segment_acceleration(self, i: np.ndarray) -> np.ndarray:
        v2 = self.speeds**2
        ds = self.stations[i + 1] - self.stations[i]
        return (v2[i + 1] - v2[i]) / (2.0 * ds)

    def speed(self, s: Any) -> Any:
        """``v(s)`` (m/s) at the stations ``s`` (m); before 0 the first speed, past the end the
        last; vectorised."""
        s = np.asarray(s, dtype=float)
        inside = np.clip(s, self.stations[0], self.stations[-1])
        i = self._segment(inside)
        a = self._segment_acceleration(i)
        v2 = self.speeds[i] ** 2 + 2.0 * a * (inside - self.stations[i])
        out = np.sqrt(np.maximum(v2, 0.0))
        return float(out) if out.ndim == 0 else out

    def acceleration(self, s: Any) -> Any:
        """``dv/dt = v dv/ds`` (m/s^2) of the profile at the stations ``s`` (m); 0 outside the
        road; vectorised."""
        s = np.asarray(s, dtype=float)
        a = self._segment_acceleration(self._segment(s))
        out = np.where((s >= self.stations[0]) & (s < self.stations[-1]), a, 0.0)
        return float(out) if out.ndim == 0 else out

    def _at_time(self, t: Any) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        i = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, self.times.size - 2)
        a = self._segment_acceleration(i)
        tau = np.clip(t - self.times[i], 0.0, None)
        end = t >= self.times[-1]
        tau = np.where(end, 0.0, tau)
        v = np.where(end, self.speeds[-1], self.speeds[i] + a * tau)
        s = np.where(
            end,
            self.stations[-1] + self.speeds[-1] * (t - self.times[-1]),
            self.stations[i] + self.speeds[i] * tau + 0.5 * a * tau**2,
        )
        before = t < self.times[0]
        s = np.where(before, self.stations[0] + self.speeds[0] * (t - self.times[0]), s)
        v = np.where(before, self.speeds[0], v)
        return s, v

    def time_at(self, s: Any) -> Any:
        """The time ``t(s)`` (s) at which the profile reaches the station ``s`` (m), the inverse
        of :meth:`station_at` (before 0 and past the end at the end speeds); vectorised."""
        s = np.asarray(s, dtype=float)
        inside = np.clip(s, self.stations[0], self.stations[-1])
        i = self._segment(inside)
        a = self._segment_acceleration(i)
        v = self.speeds[i]
        gone = inside - self.stations[i]
        # s - s_i = v tau + a tau^2 / 2, solved without cancellation
        tau = 2.0 * gone / (v + np.sqrt(np.maximum(v**2 + 2.0 * a * gone, 0.0)))
        t = self.times[i] + tau
        t = np.where(
            s > self.stations[-1], self.times[-1] + (s - self.stations[-1]) / self.speeds[-1], t
        )
        t = np.where(s < self.stations[0], (s - self.stations[0]) / self.speeds[0], t)
        return float(t) if t.ndim == 0 else t

    def station_at(self, t: Any) -> Any:
        """The station ``s(t)`` (m) reached ``t`` seconds after ``s = 0``; past the end (and
        before 0) at the end's (the start's) speed; vectorised."""
        s = self._at_time(t)[0]
        return float(s) if s.ndim == 0 else s

    def speed_at(self, t: Any) -> Any:
        """The speed ``v(t)`` (m/s) ``t`` seconds after ``s = 0``; vectorised."""
        v = self._at_time(t)[1]
        return float(v) if v.ndim == 0 else v


def curve_speed_profile(
    road: _Road,
    v_max: float,
    lateral_acceleration: float = DEFAULT_LATERAL_ACCELERATION,
    deceleration: float = DEFAULT_DECELERATION,
    acceleration: float = DEFAULT_ACCELERATION,
    station_step: float = DEFAULT_STATION_STEP,
) -> SpeedProfile:
    """The reference speed of the module's rule on ``road`` (a :class:`roads.Road` or a
    curvature profile with ``length``): cruise speed ``v_max`` (m/s), limits
    ``lateral_acceleration``, ``deceleration``, ``acceleration`` (m/s^2) and the station step
    ``station_step`` (m), all > 0 (else a one-line :class:`~roads.errors.RoadParameterError`
    naming the parameter). The profile starts at ``min(v_max, v(0))``: a curve at the very start
    is entered at its own speed."""
    v_max = positive_float("v_max", v_max, unit="m/s")
    a_lat = positive_float("lateral_acceleration", lateral_acceleration, unit="m/s^2")
    a_dec = positive_float("deceleration", deceleration, unit="m/s^2")
    a_acc = positive_float("acceleration", acceleration, unit="m/s^2")
    ds = positive_float("station_step", station_step, unit="m")
    length = float(road.length)
    n = max(1, math.ceil(length / ds))
    stations = np.linspace(0.0, n * ds, n + 1)
    kappa = np.abs(np.asarray(road.curvature(stations), dtype=float))
    # the curves rule, v^2 <= a_lat / |kappa|, worked in v^2 where it binds (no 1/0 on straights)
    v2 = np.full(n + 1, v_max**2)
    binding = kappa * v_max**2 > a_lat
    v2[binding] = a_lat / kappa[binding]
    for i in range(n - 1, -1, -1):  # braking for what lies ahead
        v2[i] = min(v2[i], v2[i + 1] + 2.0 * a_dec * ds)
    for i in range(1, n + 1):  # speeding up after it
        v2[i] = min(v2[i], v2[i - 1] + 2.0 * a_acc * ds)
    speeds = np.sqrt(v2)
    # each segment at constant acceleration: its time is 2 ds / (v_i + v_{i+1})
    times = np.concatenate(([0.0], np.cumsum(2.0 * ds / (speeds[:-1] + speeds[1:]))))
    return SpeedProfile(stations, speeds, times, a_lat, a_dec, a_acc)
