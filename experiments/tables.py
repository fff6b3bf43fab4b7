"""Plain-text tables of experiment records for the terminal, with units and a legend.

A column is ``(key, header)`` or ``(key, header, meaning)``: the header carries the unit, the
meaning goes to the legend printed under the table. :func:`lane_keeping_table` and
:func:`exoskeleton_table` are the tables of the two paper experiments.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from prevlane.experiments.lane_keeping import DEPARTURE_TOL
from prevlane.experiments.metrics import SAFE_TOL

from prevlane.filter import INTERVENTION_TOL

Column = tuple[str, str] | tuple[str, str, str]

#: Columns shared by both experiments.
_FEASIBLE = (
    "feasible",
    "feasible",
    "the filter met its condition at every step; - without a filter; no (a_max <= 0): the "
    "standard CBF has no authority at this u_max and was not run",
)
_FIRST = (
    "first_intervention_time",
    "first interv. (s)",
    f"first time the filter changed the saturated legacy input k by more than "
    f"{INTERVENTION_TOL:g}; - never",
)
_STOP = ("stopping_time_median", "T_s median (s)", "median stopping time of the braking input")
_INFEASIBLE = (
    "infeasible_steps",
    "infeasible (steps)",
    "control steps where no input met the condition (the recovery input was applied)",
)
_TOGGLES = (
    "intervention_toggles",
    "toggles (count)",
    "switches of the filter between intervening and not (chattering when large)",
)
_FILTER_TIME = ("filter_us_median", "filter (us)", "median wall time of one filter step")


def _l1(unit: str) -> Column:
    """``intervention_l1`` in ``unit`` (the input's unit times s)."""
    return (
        "intervention_l1",
        f"|u-k| L1 ({unit})",
        "integral of |u - sat(k)| dt: the filter's total change of the legacy input",
    )


#: The lane-keeping table (:mod:`experiments.lane_keeping` records).
LANE_KEEPING_COLUMNS: tuple[Column, ...] = (
    (
        "filter",
        "filter",
        "none = LQR alone (saturated at u_max), standard = standard CBF, prev = sampled-data "
        "Prev-CBF, prev-ct = continuous-time Prev-CBF, mpc = MPC safety filter, prev-servo = "
        "Prev-CBF planning through the steering servo (CommonRoad plants)",
    ),
    ("u_max", "u_max (rad)", "steering bound"),
    (
        "a_max",
        "a_max (m/s^2)",
        "standard CBF's guaranteed lateral deceleration (Cf u_max - F0_max) / M; - for the others",
    ),
    _FEASIBLE,
    ("safe", "safe", f"max|y| <= y_max + {SAFE_TOL:g} m"),
    ("max_abs_y", "max|y| (m)"),
    ("departure_time", "leaves (s)", f"first time |y| > y_max + {DEPARTURE_TOL:g} m; - never"),
    _FIRST,
    (
        "latest_rescue_time",
        "t* (s)",
        "latest rescue time: the last instant of the LQR-alone run (none) from which some "
        "|u| <= u_max still keeps |y| <= y_max over the preview horizon; - if it stays inside "
        "(or cannot be rescued even at the start)",
    ),
    (
        "rescue_margin",
        "margin (s)",
        "t* - first interv.: how long before the last possible rescue the filter acted (< 0: "
        "later than t*); - if either is -",
    ),
    (
        "warning_lead_time",
        "warned (s)",
        "leaves - first early departure warning: how long before the car left the band the "
        "preview showed that no |u| <= u_max could keep |y| <= y_max over the preview horizon; "
        "- if it never leaves",
    ),
    _l1("rad s"),
    _STOP,
    _INFEASIBLE,
    _TOGGLES,
    ("input_tv", "input_tv (rad)", "total variation sum |u[k+1] - u[k]| of the applied input"),
    _FILTER_TIME,
)

#: The exoskeleton table (:mod:`experiments.exoskeleton` records).
EXOSKELETON_COLUMNS: tuple[Column, ...] = (
    (
        "filter",
        "filter",
        "none = no filter (k = 0), standard = standard CBF (a_max of eq. 18), prev = Prev-CBF, "
        "mpc = MPC safety filter",
    ),
    ("u_max", "u_max (N m)", "torque bound"),
    (
        "a_max",
        "a_max (rad/s^2)",
        "standard CBF's guaranteed deceleration (eq. 18); - for the others",
    ),
    _FEASIBLE,
    ("safe", "safe", f"max|e| <= y_max + {SAFE_TOL:g} rad"),
    ("max_abs_y", "max|e| (rad)"),
    _FIRST,
    _l1("N m s"),
    _STOP,
    _INFEASIBLE,
    _TOGGLES,
    _FILTER_TIME,
)


def _cell(record: dict[str, Any], key: str, digits: int) -> str:
    value = record.get(key)
    if value is None:
        return "-"
    if isinstance(value, bool):
        if not value and key == "feasible" and record.get("reason"):
            return f"no ({record['reason']})"
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def format_table(
    records: Sequence[dict[str, Any]], columns: Sequence[Column], digits: int = 4
) -> str:
    """Rows of ``records`` under ``columns``, right-aligned, then a legend of the columns that
    have a meaning. A missing or None value shows as ``-``; a False ``feasible`` shows the
    record's ``reason`` when it has one."""
    cells = [[_cell(r, column[0], digits) for column in columns] for r in records]
    headers = [column[1] for column in columns]
    widths = [max([len(h)] + [len(row[i]) for row in cells]) for i, h in enumerate(headers)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(headers, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    lines.extend("  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True)) for row in cells)
    legend = [f"  {column[1]}: {column[2]}" for column in columns if len(column) > 2]
    if legend:
        lines.extend(["", "legend:", *legend])
    return "\n".join(lines)


def lane_keeping_table(records: Sequence[dict[str, Any]]) -> str:
    """The lane-keeping table with its legend (:data:`LANE_KEEPING_COLUMNS`)."""
    return format_table(records, LANE_KEEPING_COLUMNS)


def exoskeleton_table(records: Sequence[dict[str, Any]]) -> str:
    """The exoskeleton table with its legend (:data:`EXOSKELETON_COLUMNS`)."""
    return format_table(records, EXOSKELETON_COLUMNS)


#: The value-of-preview table (rows of :func:`experiments.preview_study.summarise`).
PREVIEW_STUDY_COLUMNS: tuple[Column, ...] = (
    (
        "label",
        "filter",
        "Prev-CBF, limited = the preview known exactly for T_p, only |kappa| <= K beyond; the "
        "references: the standard CBF and the Prev-CBF with an exact 3 s preview",
    ),
    ("horizon", "T_p (s)", "preview horizon; - for the references"),
    ("roads", "roads", "roads the row is over"),
    (
        "u_max_min_max",
        "min u_max (rad)",
        "smallest steering bound at which the filter is feasible at every step and keeps "
        f"|y| <= y_max + {SAFE_TOL:g} m, on every road (the largest over the roads; - if some "
        "road needs more than the bisection's upper end)",
    ),
    ("u_max_min_mean", "mean (rad)", "that bound averaged over the roads"),
    ("u_max", "at u_max (rad)", "the common steering bound of the columns to the right"),
    (
        "intervention_l1",
        "|u-k| L1 (rad s)",
        "integral of |u - sat(k)| dt, mean over the roads",
    ),
    (
        "first_intervention_time",
        "first interv. (s)",
        "first time the filter changed the input, mean over the roads where it did",
    ),
    ("active_fraction", "interv. steps", "fraction of the steps at which the filter intervened"),
    ("unsafe", "unsafe (roads)", f"roads with max|y| > y_max + {SAFE_TOL:g} m at u_max"),
    (
        "infeasible",
        "infeasible (roads)",
        "roads where the filter was infeasible at some step, or not run (the standard CBF "
        "without authority at u_max, a_max <= 0)",
    ),
)


def preview_study_table(rows: Sequence[dict[str, Any]]) -> str:
    """The value-of-preview table with its legend (:data:`PREVIEW_STUDY_COLUMNS`)."""
    return format_table(rows, PREVIEW_STUDY_COLUMNS)
