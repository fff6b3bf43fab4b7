"""Metrics of a closed-loop run (docs/metrics.md), pure functions of a Trajectory."""

from __future__ import annotations

from typing import Any

import numpy as np

from prevlane.filter import INTERVENTION_TOL
from prevlane.sim import Trajectory

#: Metric names, in table order. Every record also carries the run's parameters.
METRIC_NAMES = (
    "safe",
    "max_abs_y",
    "min_h",
    "first_intervention_time",
    "intervention_l1",
    "intervention_l2",
    "active_fraction",
    "infeasible_steps",
    "stopping_time_min",
    "stopping_time_median",
    "stopping_time_max",
    "intervention_toggles",
    "filter_us_median",
    "filter_us_p99",
    "tracking_rms",
    "input_tv",
    "first_violation_time",
)

#: Default tolerance on ``max |y| <= y_max`` for ``safe`` (units of y): the sampled-data creep
#: of a filter is reported in ``max_abs_y``, and ``safe`` allows this much of it.
SAFE_TOL = 1e-3
#: ``first_violation_time`` is the first time ``|y| > y_max + VIOLATION_TOL``: a filter holding
#: the output at the bound to rounding (``0.6 + 1e-16``) has not left it.
VIOLATION_TOL = 1e-9


def empty_metrics() -> dict[str, None]:
    """Every metric of :data:`METRIC_NAMES` as None: the record of a run that was not simulated
    has the same keys as the others."""
    return dict.fromkeys(METRIC_NAMES)


def first_time(t: np.ndarray, mask: np.ndarray) -> float | None:
    """First ``t`` where ``mask`` holds, or None."""
    hits = np.flatnonzero(mask)
    return float(t[hits[0]]) if hits.size else None


def trajectory_metrics(
    traj: Trajectory, y_max: float, safe_tol: float = SAFE_TOL
) -> dict[str, Any]:
    """All metrics of docs/metrics.md (plus ``first_violation_time``) for one run.

    Intervention is measured against the saturated legacy input (``u_nominal``): saturation at
    the actuator bound is not counted as a filter intervention.
    """
    dt = traj.dt
    du = traj.u - traj.u_nominal
    du_abs = np.max(np.abs(du), axis=1)
    active = du_abs > INTERVENTION_TOL
    abs_y = np.abs(traj.y)
    h = np.fmin(traj.h_up, traj.h_lo)
    finite_h = h[np.isfinite(h)]
    stops = traj.stopping_time[np.isfinite(traj.stopping_time) & (traj.stopping_time > 0.0)]
    times_us = traj.filter_time[np.isfinite(traj.filter_time)] * 1e6
    tv = float(np.sum(np.abs(np.diff(traj.u, axis=0)))) if traj.n_steps > 1 else 0.0
    return {
        "safe": bool(abs_y.max() <= y_max + safe_tol),
        "max_abs_y": float(abs_y.max()),
        "min_h": float(finite_h.min()) if finite_h.size else None,
        "first_intervention_time": first_time(traj.t, active),
        "intervention_l1": float(np.sum(np.abs(du)) * dt),
        "intervention_l2": float(np.sum(du * du) * dt),
        "active_fraction": float(active.mean()),
        "infeasible_steps": int(np.count_nonzero(~traj.feasible)),
        "stopping_time_min": float(stops.min()) if stops.size else None,
        "stopping_time_median": float(np.median(stops)) if stops.size else None,
        "stopping_time_max": float(stops.max()) if stops.size else None,
        "intervention_toggles": int(np.count_nonzero(active[1:] != active[:-1])),
        "filter_us_median": float(np.median(times_us)) if times_us.size else None,
        "filter_us_p99": float(np.percentile(times_us, 99)) if times_us.size else None,
        "tracking_rms": float(np.sqrt(np.mean(traj.y * traj.y))),
        "input_tv": tv,
        "first_violation_time": first_time(traj.t, abs_y > y_max + VIOLATION_TOL),
    }
