"""Gain scheduling over the speed: a filter and a legacy controller per speed of a grid.

The lane-keeping model (:mod:`prevlane.plants.bicycle`) depends on the forward speed ``v``
(its ``A`` has ``1/v`` and ``v`` entries). A car that slows for curves needs, at each instant,
the model at its measured speed. :class:`SpeedScheduled` keeps one member per speed of a
:class:`SpeedGrid` (the grid ``v_ref - k dv``, ``k`` whole), builds a member on first use
(``build(v)``, for example a filter on the model identified at ``v``) and keeps it, and at each
call uses the member at the grid speed nearest the speed it reads (``speed()``, m/s, for
example :attr:`prevlane.plants.vehicle.VehiclePlant.speed`).

:class:`ScheduledFilter` is a safety filter of :class:`prevlane.loop.ClosedLoop`: its
:attr:`~ScheduledFilter.barrier` is the member at the grid's reference speed ``v_ref`` (built at
once; the loop checks it against the plant's model at ``v_ref``), and each
:meth:`~ScheduledFilter.step` is the current member's. :class:`ScheduledLegacy` is a legacy
controller the same way. Each member is exactly the filter (controller) of its speed: its
guarantee is that of a constant-speed model, so the speed's change over the preview and the
switch between members are model error (measured by ``experiments/vehicle_study.py``, not
proven).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Generic, TypeVar

import numpy as np

from prevlane._validation import positive_float
from prevlane.errors import ConfigurationError, NonFiniteError

__all__ = [
    "DEFAULT_SPEED_STEP",
    "MIN_GRID_SPEED",
    "ScheduledFilter",
    "ScheduledLegacy",
    "SpeedGrid",
    "SpeedScheduled",
]

#: Spacing ``dv`` (m/s) of the speed grid.
DEFAULT_SPEED_STEP = 0.5
#: The lowest grid speed (m/s): the lateral model has ``1/v`` terms.
MIN_GRID_SPEED = 1.0

Member = TypeVar("Member")


@dataclass(frozen=True)
class SpeedGrid:
    """The speeds ``v_ref - k dv`` (m/s), ``k`` whole, of at least :data:`MIN_GRID_SPEED`.

    ``reference``: ``v_ref`` (m/s), a grid speed; ``step``: ``dv`` (m/s). Both > 0, else a
    one-line :class:`~prevlane.errors.ConfigurationError` naming the field.
    """

    reference: float
    step: float = DEFAULT_SPEED_STEP

    def __post_init__(self) -> None:
        reference = positive_float("reference speed", self.reference, unit="m/s")
        if reference < MIN_GRID_SPEED:
            raise ConfigurationError(
                f"reference speed must be >= {MIN_GRID_SPEED:g} m/s, got {reference:g}",
                field="reference speed",
            )
        object.__setattr__(self, "reference", reference)
        object.__setattr__(self, "step", positive_float("speed_step", self.step, unit="m/s"))

    def index(self, speed: float) -> int:
        """``k`` of the grid speed nearest ``speed`` (m/s); below the lowest grid speed, the
        lowest."""
        k = round((self.reference - speed) / self.step)
        return min(k, self.lowest_index)

    @cached_property
    def lowest_index(self) -> int:
        """``k`` of the lowest grid speed: the largest ``k`` whose :meth:`speed` is at least
        :data:`MIN_GRID_SPEED` as computed (so that rounding cannot put it below)."""
        k = int(np.floor((self.reference - MIN_GRID_SPEED) / self.step)) + 1
        while self.speed(k) < MIN_GRID_SPEED:
            k -= 1
        return k

    def speed(self, index: int) -> float:
        """The grid speed ``v_ref - k dv`` (m/s) of ``index`` ``k``."""
        return self.reference - index * self.step


class SpeedScheduled(Generic[Member]):
    """One member per grid speed, built on first use; see the module docstring.

    ``build(v) -> member`` for a grid speed ``v`` (m/s); ``grid``: the :class:`SpeedGrid`;
    ``speed() -> v`` (m/s): the measured speed, read at each use.
    """

    def __init__(
        self, build: Callable[[float], Member], grid: SpeedGrid, speed: Callable[[], float]
    ) -> None:
        if not callable(build) or not callable(speed):
            raise ConfigurationError("build and speed must be callables (build(v), speed())")
        if not isinstance(grid, SpeedGrid):
            raise ConfigurationError(f"grid must be a SpeedGrid, got {type(grid).__name__}")
        self._build = build
        self._speed = speed
        self.grid = grid
        self._members: dict[int, Member] = {0: build(grid.reference)}

    @property
    def nominal(self) -> Member:
        """The member at the grid's reference speed."""
        return self._members[0]

    @property
    def speeds(self) -> tuple[float, ...]:
        """The grid speeds (m/s) whose members are built so far, increasing."""
        return tuple(sorted(self.grid.speed(k) for k in self._members))

    def current(self) -> Member:
        """The member at the grid speed nearest the measured speed (built if new)."""
        speed = float(self._speed())
        if not np.isfinite(speed):
            raise NonFiniteError(f"the measured speed is {speed}; a scheduled member needs it")
        k = self.grid.index(speed)
        member = self._members.get(k)
        if member is None:
            member = self._members[k] = self._build(self.grid.speed(k))
        return member


class ScheduledFilter(SpeedScheduled[Any]):
    """A safety filter per grid speed: ``step`` is the current member's ``step`` (its
    :class:`~prevlane.filter.FilterResult`); ``barrier`` the nominal member's barrier."""

    @property
    def barrier(self) -> Any:
        return self.nominal.barrier

    def step(self, x: np.ndarray, preview: Any, u_legacy: Any) -> Any:
        return self.current().step(x, preview, u_legacy)


class ScheduledLegacy(SpeedScheduled[Callable[..., np.ndarray]]):
    """A legacy controller per grid speed: ``legacy(t, x, preview)`` is the current member's."""

    def __call__(self, t: float, x: np.ndarray, preview: Any) -> np.ndarray:
        return self.current()(t, x, preview)
