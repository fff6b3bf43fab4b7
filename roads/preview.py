"""Curvature preview: the lane-keeping disturbance ``d = r_d = v0 * kappa`` ahead of the car.

At constant speed ``v0`` (m/s) the car is at arc length ``s_ego + v0 t`` after ``t`` seconds, so
the desired yaw rate ahead is ``r_d(t) = v0 * kappa(s_ego + v0 t)`` (rad/s), the previewed
disturbance of the lane-keeping model (docs/plants.md, paper section IV-B). The samples are
taken on a :class:`prevlane.preview.PreviewGrid` (times relative to now, s); the
:class:`prevlane.preview.Preview` interpolates them linearly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from prevlane.roads._checks import finite_float, nonnegative_float

from prevlane.preview import Preview, PreviewGrid

__all__ = [
    "ProfileSpeedSignal",
    "ProfiledCurvatureSignal",
    "RoadCurvatureSignal",
    "curvature_preview",
    "curvature_preview_values",
]


class _HasCurvature(Protocol):
    def curvature(self, s: Any) -> Any: ...


def curvature_preview_values(
    road: _HasCurvature, s_ego: float, v0: float, times: Any
) -> np.ndarray:
    """``v0 * kappa(s_ego + v0 * t_k)`` (rad/s) for the times ``t_k`` (s); shape (N+1,).

    ``road`` is a :class:`~roads.geometry.Road` or a :class:`~roads.profile.CurvatureProfile`;
    ``s_ego`` (m) is the car's arc length now, ``v0`` (m/s, >= 0) its speed; ``times`` is a
    :class:`~prevlane.preview.PreviewGrid` or a 1-D array of times (not validated here: this is
    the fast path, called every control step). Curvature is 0 past both ends of the road.
    """
    if not (isinstance(s_ego, float | int) and math.isfinite(s_ego)):
        s_ego = finite_float("s_ego", s_ego)
    if not (isinstance(v0, float | int) and v0 >= 0.0 and math.isfinite(v0)):
        v0 = nonnegative_float("v0", v0)
    t = times.times if isinstance(times, PreviewGrid) else np.asarray(times, dtype=float)
    return v0 * np.asarray(road.curvature(s_ego + v0 * t), dtype=float)


def curvature_preview(
    road: _HasCurvature, s_ego: float, v0: float, grid: PreviewGrid | Any
) -> Preview:
    """The preview ``Preview(grid, v0 * kappa(s_ego + v0 * t_k))`` of the desired yaw rate.

    ``grid`` is a :class:`~prevlane.preview.PreviewGrid` or anything it accepts (times in s,
    starting at 0, strictly increasing). See :func:`curvature_preview_values` for the arguments.
    """
    grid = grid if isinstance(grid, PreviewGrid) else PreviewGrid(grid)
    return Preview(grid, curvature_preview_values(road, s_ego, v0, grid))


@dataclass(frozen=True, eq=False)
class RoadCurvatureSignal:
    """The previewable disturbance ``d(t) = v0 * kappa(s0 + v0 t)`` (rad/s) of a road.

    A :class:`prevlane.signals.Signal` (vectorised ``sample``) and a callable ``d(t)``;
    ``t`` (s) is time since the car was at arc length ``s0`` (m), ``v0`` (m/s) its speed. With
    ``yaw_rate=False`` it gives the curvature ``kappa(s0 + v0 t)`` (1/m) itself (what the
    environment puts in its observation); ``yaw_rate=True`` is exactly ``v0`` times that,
    sample for sample.
    """

    road: _HasCurvature
    v0: float
    s0: float = 0.0
    yaw_rate: bool = True

    @property
    def n_disturbances(self) -> int:
        return 1

    def arc_length(self, t: Any) -> Any:
        """``s(t) = s0 + v0 t`` (m)."""
        return self.s0 + self.v0 * np.asarray(t, dtype=float)

    def __call__(self, t: Any) -> Any:
        kappa = np.asarray(self.road.curvature(self.arc_length(t)), dtype=float)
        out = self.v0 * kappa if self.yaw_rate else kappa
        return float(out) if out.ndim == 0 else out

    def sample(self, times: np.ndarray) -> np.ndarray:
        return self(np.asarray(times, dtype=float)).reshape(-1, 1)


@dataclass(frozen=True, eq=False)
class ProfiledCurvatureSignal:
    """The previewable disturbance ``d(t) = v(t) kappa(s(t))`` (rad/s) of a road driven at a
    speed profile (:class:`roads.speed.SpeedProfile`): ``s(t)`` and ``v(t)`` the profile's
    station and speed ``t`` seconds after it was at the station ``s0`` (m).

    The counterpart of :class:`RoadCurvatureSignal` (same interface) for a car that slows for
    curves; ``yaw_rate=False`` gives ``kappa(s(t))`` (1/m).
    """

    road: _HasCurvature
    profile: Any
    s0: float = 0.0
    yaw_rate: bool = True

    @property
    def n_disturbances(self) -> int:
        return 1

    def profile_time(self, t: Any) -> Any:
        """The profile's own time (s, from its station 0) ``t`` seconds after ``s0``."""
        t = np.asarray(t, dtype=float)
        return t if self.s0 == 0.0 else t + self.profile.time_at(self.s0)

    def arc_length(self, t: Any) -> Any:
        """``s(t)`` (m) of the profile."""
        return self.profile.station_at(self.profile_time(t))

    def speed(self, t: Any) -> Any:
        """``v(t)`` (m/s) of the profile."""
        return self.profile.speed_at(self.profile_time(t))

    def __call__(self, t: Any) -> Any:
        tau = self.profile_time(t)
        kappa = np.asarray(self.road.curvature(self.profile.station_at(tau)), dtype=float)
        out = np.asarray(self.profile.speed_at(tau)) * kappa if self.yaw_rate else kappa
        return float(out) if out.ndim == 0 else out

    def sample(self, times: np.ndarray) -> np.ndarray:
        return self(np.asarray(times, dtype=float)).reshape(-1, 1)


@dataclass(frozen=True, eq=False)
class ProfileSpeedSignal:
    """The reference speed ``v(t)`` (m/s) of a :class:`ProfiledCurvatureSignal` as a signal of
    its own (``sample`` at the same times gives the factor of its yaw rate, bit for bit)."""

    signal: ProfiledCurvatureSignal

    @property
    def n_disturbances(self) -> int:
        return 1

    def __call__(self, t: Any) -> Any:
        out = np.asarray(self.signal.speed(t), dtype=float)
        return float(out) if out.ndim == 0 else out

    def sample(self, times: np.ndarray) -> np.ndarray:
        return self(np.asarray(times, dtype=float)).reshape(-1, 1)
