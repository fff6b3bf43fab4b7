"""Caches of :class:`prevlane.prediction.BrakingPlan` (building one costs far more than a
prediction: matrix exponentials and the chunk matrices of the whole preview grid).

A :class:`PlanCache` per barrier keyed on the preview grid, backed by one process-wide cache
keyed on the system's matrices, so that runs of a sweep that rebuild equal systems share plans.
"""

from __future__ import annotations

import numpy as np

from prevlane.prediction import BrakingPlan
from prevlane.preview import PreviewGrid
from prevlane.system import LinearSystem

_PLAN_CACHE_SIZE = 16

#: Plans shared by every cache in the process, keyed on the system's matrices, the grid, the
#: input bound and the response matrix: runs of a sweep that rebuild the same system reuse them.
_SHARED_PLANS: dict[tuple, BrakingPlan] = {}
_SHARED_SIZE = 32


def _shared_plan(
    system: LinearSystem, grid: PreviewGrid, u_max: np.ndarray, response
) -> BrakingPlan:
    R = system.B if response is None else np.asarray(response, dtype=float)
    key = (
        system.A.tobytes(),
        system.B.tobytes(),
        system.Bd.tobytes(),
        system.C.tobytes(),
        system.A.shape,
        system.B.shape,
        system.Bd.shape,
        grid.key,
        np.asarray(u_max, dtype=float).tobytes(),
        R.tobytes(),
        R.shape,
    )
    plan = _SHARED_PLANS.pop(key, None)
    if plan is None:
        plan = BrakingPlan(system, grid, u_max, response)
        if len(_SHARED_PLANS) >= _SHARED_SIZE:
            _SHARED_PLANS.pop(next(iter(_SHARED_PLANS)))
    _SHARED_PLANS[key] = plan
    return plan


class PlanCache:
    """Small LRU cache of :class:`BrakingPlan` keyed on the preview grid's sample times (backed
    by a process-wide cache keyed on the matrices, so equal systems share plans)."""

    def __init__(
        self, system: LinearSystem, u_max: np.ndarray, response: np.ndarray | None = None
    ) -> None:
        self.system = system
        self.u_max = u_max
        self.response = response
        self._plans: dict[tuple[int, bytes], BrakingPlan] = {}

    def get(self, grid: PreviewGrid) -> BrakingPlan:
        key = grid.key
        plan = self._plans.pop(key, None)  # re-inserted below: most recently used last
        if plan is None:
            plan = _shared_plan(self.system, grid, self.u_max, self.response)
            if len(self._plans) >= _PLAN_CACHE_SIZE:
                self._plans.pop(next(iter(self._plans)))
        self._plans[key] = plan
        return plan
