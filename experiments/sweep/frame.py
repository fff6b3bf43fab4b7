"""What the sweep report reads from a results frame (one row per run): the filters' order,
colours and labels, numeric columns with missing values as NaN, the runs that were simulated,
the Wilson interval of a proportion and the value formatting of the tables."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "FILTER_COLORS",
    "FILTER_LABELS",
    "FILTER_ORDER",
    "FILTER_STYLES",
    "U_MAX_UNITS",
    "numeric_column",
    "wilson_interval",
]

FILTER_ORDER = ("none", "standard", "prev", "prev-ct", "mpc")


FILTER_COLORS = {
    "none": "0.45",
    "standard": "tab:orange",
    "prev": "tab:blue",
    "prev-ct": "tab:green",
    "mpc": "tab:purple",
}


FILTER_LABELS = {
    "none": "LQR alone",
    "standard": "standard CBF",
    "prev": "Prev-CBF (sampled)",
    "prev-ct": "Prev-CBF (continuous)",
    "mpc": "MPC safety filter",
}


#: Marker and line style per filter (lines often coincide: styles keep them apart).
FILTER_STYLES = {
    "none": ("o", "-"),
    "standard": ("s", "--"),
    "prev": ("^", "-"),
    "prev-ct": ("v", ":"),
    "mpc": ("D", "-."),
}


U_MAX_UNITS = {"lane-keeping": "rad", "exoskeleton": "N m"}


def numeric_column(frame: Any, column: str) -> np.ndarray:
    """Column ``column`` of ``frame`` as floats, NaN where missing (None, or no such column)."""
    import pandas as pd

    if column not in frame:
        return np.full(len(frame), np.nan)
    values = frame[column]
    if values.dtype == object:
        values = values.map(lambda v: np.nan if v is None else float(v))
    return pd.to_numeric(values, errors="coerce").to_numpy(dtype=float)


def _filters(frame: Any) -> list[str]:
    names = list(dict.fromkeys(frame["filter"].dropna())) if "filter" in frame else []
    return sorted(names, key=lambda n: (FILTER_ORDER.index(n) if n in FILTER_ORDER else 99, n))


def _missing(value: Any) -> bool:
    import pandas as pd

    try:
        return value is None or bool(pd.isna(value))
    except (TypeError, ValueError):  # arrays
        return False


def _fmt(value: Any) -> str:
    if _missing(value):
        return "-"
    if isinstance(value, bool | np.bool_):
        return "yes" if value else "no"
    if isinstance(value, float | np.floating):
        return f"{value:.4g}"
    return str(value)


def wilson_interval(k: int, n: int) -> tuple[float, float]:
    """95 % Wilson score interval of the proportion ``k / n`` (NaN, NaN for ``n = 0``):
    :meth:`scipy.stats.binomtest(k, n).proportion_ci(method="wilson") <scipy.stats.binomtest>`."""
    from scipy import stats

    if n == 0:
        return math.nan, math.nan
    ci = stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    return float(ci.low), float(ci.high)


def _simulated(frame: Any) -> Any:
    """Rows that have a trajectory (status ok and not a standard CBF with a_max <= 0)."""
    ok = frame[frame["status"] == "ok"] if "status" in frame else frame
    if "max_abs_y" in ok:
        ok = ok[~np.isnan(numeric_column(ok, "max_abs_y"))]
    return ok


def _nanmedian(values: np.ndarray) -> float:
    values = values[~np.isnan(values)]
    return float(np.median(values)) if values.size else math.nan


def _nanmean(values: np.ndarray) -> float:
    values = values[~np.isnan(values)]
    return float(np.mean(values)) if values.size else math.nan
