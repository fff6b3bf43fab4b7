"""Paired comparisons of two filters on the same runs (road, initial state, speed, bound, ...).

Two runs are a *pair* when every parameter of :data:`PAIR_COLUMNS` present in the results is
equal and only ``filter`` differs: the same road (generator, seed, parameters or file and its
content), the same initial state and legacy driver, the same ``v0``, ``u_max``, ``alpha``,
timing and barrier settings. For each pair of filters ``(A, B)`` of :data:`FILTER_PAIRS` found
in the results and each metric of :data:`METRICS` the per-pair difference is

    D_i = m_i(A) - m_i(B)        (units of the metric)                                    (1)

and over the pairs of one condition (``u_max`` and the parameters that vary, see
:func:`paired_table`) we report

- the median of ``D`` and its 95 % bootstrap interval (percentile method of
  :func:`scipy.stats.bootstrap`, ``BOOTSTRAP_RESAMPLES`` resamples, seeded, so a report is
  reproducible);
- the sign test: ``k`` pairs where ``A`` is better (later for the first intervention, smaller
  for the intervention L1 and L2 and the input total variation, feasible where ``B`` is not),
  ``n`` pairs that are not tied (``|D| <= tie_atol`` of the metric), the fraction ``k / n``
  and the two-sided p-value of :func:`scipy.stats.binomtest` ``(k, n, 1/2)``.

Pairs where neither filter intervened say nothing about which intervenes later or less: they
are left out of the intervention metrics (counted in ``n_neither``) and kept for the
feasibility. A run that never intervened, paired with one that did, has no first intervention
time: it counts as intervening at ``+inf`` (later than any run that did), so it enters the sign
test; the median and its interval are over the pairs with a finite difference (``n_finite``:
both runs intervened). Runs that were not simulated (a
standard CBF without authority, ``a_max <= 0``) enter only the feasibility comparison (they
are infeasible); failed runs enter nothing.

:func:`margin_table` summarises, per filter, the margin before the latest rescue time,
``rescue_margin = t* - first_intervention_time`` (s), which is >= 0 when the filter
intervened no later than the last instant a rescue was possible.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from prevlane.experiments.sweep.frame import numeric_column
from prevlane.experiments.sweep.report_figures import save_figure

from prevlane.filter import INTERVENTION_TOL

__all__ = [
    "BOOTSTRAP_RESAMPLES",
    "FILTER_PAIRS",
    "METRICS",
    "PAIR_COLUMNS",
    "PairedMetric",
    "PairedStats",
    "margin_table",
    "paired_differences",
    "paired_figure",
    "paired_stats",
    "paired_table",
    "pair_columns",
]

#: Parameters that must be equal for two runs to be a pair (those present in the results).
PAIR_COLUMNS = (
    "plant",
    "scenario",
    "road",
    "road_seed",
    "road_params",
    "road_file",
    "road_file_sha256",
    "initial_state",
    "legacy",
    "legacy_seed",
    "v0",
    "u_max",
    "alpha",
    "dt",
    "duration",
    "preview_horizon",
    "preview_step",
    "f0_bound",
    "lqr_q",
    "lqr_r",
    "nu_max",
    "r_max",
    "edot_max",
    "tau_amplitude",
)
#: Filter pairs compared, (A, B): D = m(A) - m(B).
FILTER_PAIRS = (("prev", "standard"), ("prev", "mpc"), ("standard", "mpc"))
#: Markers of the u_max lines of a paired figure.
PAIR_MARKERS = ("o", "s", "^", "v", "D", "P")
#: Resamples of the bootstrap interval.
BOOTSTRAP_RESAMPLES = 4999
#: Confidence level of the bootstrap interval.
CONFIDENCE = 0.95


@dataclass(frozen=True)
class PairedMetric:
    """A compared metric: its column, label, unit, which direction is better and ``tie_atol``
    (units of the metric): differences ``|D| <= tie_atol`` are ties in the sign test."""

    column: str
    label: str
    unit: str
    larger_is_better: bool
    tie_atol: float

    @property
    def better_word(self) -> str:
        """How ``A`` is better: ``later``, ``smaller`` or ``feasible``."""
        if self.column == "first_intervention_time":
            return "later"
        if self.column == "feasible":
            return "feasible"
        return "larger" if self.larger_is_better else "smaller"


#: The compared metrics. Ties: first interventions are instants of the control grid, equal or
#: at least one period apart; the input metrics resolve what the intervention threshold
#: ``prevlane.filter.INTERVENTION_TOL`` (1e-6 rad) resolves over one second, so that the
#: solver tolerance of an optimisation-based filter (OSQP) does not decide a sign.
METRICS = (
    PairedMetric("first_intervention_time", "first intervention", "s", True, 1e-9),
    PairedMetric("intervention_l1", "intervention L1", "rad s", False, INTERVENTION_TOL),
    PairedMetric("intervention_l2", "intervention L2", "rad^2 s", False, INTERVENTION_TOL**2),
    PairedMetric("input_tv", "input total variation", "rad", False, INTERVENTION_TOL),
    PairedMetric("feasible", "feasible", "1", True, 0.0),
)
METRIC_BY_COLUMN = {m.column: m for m in METRICS}


@dataclass(frozen=True)
class PairedStats:
    """Statistics of the differences ``D`` (1) of one filter pair, metric and condition.

    ``n_pairs``: pairs with a value for both runs; ``n_finite``: of those, pairs with a finite
    ``D`` (the median and the interval are over these); ``n_better``, ``n_worse``, ``n_ties``:
    the sign test's counts; ``better_fraction = n_better / (n_better + n_worse)``;
    ``p_value``: two-sided binomial test of ``n_better`` against 1/2. NaN where undefined.
    """

    n_pairs: int
    n_finite: int
    median: float
    ci_low: float
    ci_high: float
    n_better: int
    n_worse: int
    n_ties: int
    better_fraction: float
    p_value: float


def pair_columns(frame: Any) -> list[str]:
    """The columns of :data:`PAIR_COLUMNS` present in ``frame``."""
    return [c for c in PAIR_COLUMNS if c in frame]


def _key_text(value: Any) -> str:
    """A hashable, exact text of a parameter value (lists and None included)."""
    if isinstance(value, float) and math.isnan(value):
        return "None"
    if isinstance(value, list | tuple | np.ndarray):
        return repr([float(v) if isinstance(v, int | float) else v for v in value])
    return repr(value)


def _metric_values(frame: Any, column: str) -> np.ndarray:
    """The metric of each row; a first intervention that never happened is ``+inf``."""
    values = numeric_column(frame, column)
    if column == "first_intervention_time":
        simulated = ~np.isnan(numeric_column(frame, "max_abs_y"))
        values = np.where(simulated & np.isnan(values), np.inf, values)
    return values


def _usable(frame: Any, column: str) -> Any:
    """Rows that enter the comparison of ``column``: status ok; simulated unless feasibility."""
    rows = frame[frame["status"] == "ok"] if "status" in frame else frame
    if column != "feasible" and "max_abs_y" in rows:
        rows = rows[~np.isnan(numeric_column(rows, "max_abs_y"))]
    return rows


def paired_differences(frame: Any, first: str, second: str, column: str) -> Any:
    """The pairs of filters ``first`` (A) and ``second`` (B) for the metric ``column``.

    A DataFrame with the pair columns (the values of A's run), ``a``, ``b`` (the metric of each
    run), ``diff = a - b`` (1), ``intervened_a`` and ``intervened_b`` (whether each run's
    filter changed the input at all) and, when the results have run ids, ``run_id_a`` and
    ``run_id_b``; one row per pair where both runs have a value (``+inf - +inf`` is a tie, 0).
    Raises ``ValueError`` if two runs of one filter share every pair column.
    """
    keys = pair_columns(frame)
    rows = _usable(frame, column)
    ids = ["run_id"] if "run_id" in rows else []
    sides = []
    for name in (first, second):
        side = rows[rows["filter"] == name][keys + ids].copy()
        side["_key"] = [
            "|".join(_key_text(v) for v in values)
            for values in side[keys].itertuples(index=False, name=None)
        ]
        side["value"] = _metric_values(rows[rows["filter"] == name], column)
        side["intervened"] = ~np.isnan(
            numeric_column(rows[rows["filter"] == name], "first_intervention_time")
        )
        if ids:
            side = side.rename(columns={"run_id": f"run_id_{'a' if name == first else 'b'}"})
        side = side[~np.isnan(side["value"].to_numpy())]
        if side["_key"].duplicated().any():
            raise ValueError(
                f"runs of filter {name!r} are not told apart by the pair columns {keys}"
            )
        sides.append(side)
    right = ["_key", "value", "intervened"] + (["run_id_b"] if ids else [])
    merged = sides[0].merge(sides[1][right], on="_key", suffixes=("_a", "_b"))
    a = merged.pop("value_a").to_numpy(dtype=float)
    b = merged.pop("value_b").to_numpy(dtype=float)
    with np.errstate(invalid="ignore"):
        diff = np.where(np.isinf(a) & np.isinf(b) & (a == b), 0.0, a - b)
    merged = merged.drop(columns="_key").reset_index(drop=True)
    merged["a"], merged["b"], merged["diff"] = a, b, diff
    return merged


def paired_stats(
    diff: Sequence[float] | np.ndarray,
    larger_is_better: bool,
    tie_atol: float = 0.0,
    *,
    seed: int = 0,
    n_resamples: int = BOOTSTRAP_RESAMPLES,
) -> PairedStats:
    """:class:`PairedStats` of the differences ``diff`` (1) (NaN entries dropped); ``|D| <=
    tie_atol`` is a tie, ``larger_is_better`` says which sign is better for ``A``.

    The interval is the percentile bootstrap of the median (:func:`scipy.stats.bootstrap`,
    ``rng = numpy.random.default_rng(seed)``) at :data:`CONFIDENCE`; with fewer than two finite
    differences it is NaN, with constant ones it is that constant.
    """
    from scipy import stats

    d = np.asarray(diff, dtype=float)
    d = d[~np.isnan(d)]
    finite = d[np.isfinite(d)]
    better_mask = d > tie_atol if larger_is_better else d < -tie_atol
    worse_mask = d < -tie_atol if larger_is_better else d > tie_atol
    n_better, n_worse = int(better_mask.sum()), int(worse_mask.sum())
    n_signed = n_better + n_worse
    median = float(np.median(finite)) if finite.size else math.nan
    if finite.size >= 2 and np.ptp(finite) > 0.0:
        result = stats.bootstrap(
            (finite,),
            np.median,
            n_resamples=n_resamples,
            confidence_level=CONFIDENCE,
            method="percentile",
            rng=np.random.default_rng(seed),
        )
        # the medians of resamples lie in the data's range; the percentile interpolation can
        # round past it by an ulp, which would put the interval outside what was measured
        low, high = (
            float(np.clip(v, finite.min(), finite.max())) for v in result.confidence_interval
        )
    elif finite.size >= 2:
        low = high = median
    else:
        low = high = math.nan
    return PairedStats(
        n_pairs=int(d.size),
        n_finite=int(finite.size),
        median=median,
        ci_low=low,
        ci_high=high,
        n_better=n_better,
        n_worse=n_worse,
        n_ties=int(d.size) - n_signed,
        better_fraction=n_better / n_signed if n_signed else math.nan,
        p_value=float(stats.binomtest(n_better, n_signed, 0.5).pvalue) if n_signed else math.nan,
    )


def compared_pairs(pairs: Any, metric: PairedMetric) -> Any:
    """The rows of :func:`paired_differences` that enter the comparison of ``metric``: every
    pair for the feasibility, the pairs where at least one filter intervened otherwise."""
    if metric.column == "feasible":
        return pairs
    return pairs[pairs["intervened_a"].to_numpy() | pairs["intervened_b"].to_numpy()]


def present_pairs(frame: Any) -> list[tuple[str, str]]:
    """The pairs of :data:`FILTER_PAIRS` whose two filters both have runs in ``frame``."""
    names = set(frame["filter"].dropna()) if "filter" in frame else set()
    return [(a, b) for a, b in FILTER_PAIRS if a in names and b in names]


def paired_table(frame: Any, conditions: Sequence[str] = (), *, seed: int = 0) -> Any:
    """One row of :class:`PairedStats` per (filter pair, metric, condition).

    A condition is one value of each column of ``conditions`` (the parameters that vary in the
    results, e.g. ``v0``) and of ``u_max``; its pairs are the roads (and initial states) run
    under it, less, for the intervention metrics, those where neither filter intervened
    (``n_neither``; module docstring). Columns: the conditions, ``u_max``, ``first``,
    ``second``, ``metric``, ``unit``, ``better``, ``n_neither`` and the fields of
    :class:`PairedStats`. Empty when no pair is present.
    """
    import pandas as pd

    rows = []
    group_cols = [c for c in conditions if c != "u_max" and c in frame] + ["u_max"]
    for first, second in present_pairs(frame):
        for metric in METRICS:
            pairs = paired_differences(frame, first, second, metric.column)
            if pairs.empty:
                continue
            for values, group in pairs.groupby(group_cols, sort=True, dropna=False):
                values = values if isinstance(values, tuple) else (values,)
                compared = compared_pairs(group, metric)
                stats_ = paired_stats(
                    compared["diff"].to_numpy(),
                    metric.larger_is_better,
                    metric.tie_atol,
                    seed=seed,
                )
                row: dict[str, Any] = dict(zip(group_cols, values, strict=True))
                row.update(
                    first=first,
                    second=second,
                    metric=metric.column,
                    unit=metric.unit,
                    better=metric.better_word,
                    n_neither=len(group) - len(compared),
                    **asdict(stats_),
                )
                rows.append(row)
    return pd.DataFrame(rows)


def margin_table(frame: Any, conditions: Sequence[str] = (), *, seed: int = 0) -> Any:
    """Per filter (not ``none``) and condition: the runs with a margin before ``t*``, its
    median and bootstrap interval (s) and the fraction of those runs with ``rescue_margin >=
    0``. Empty when the results carry no ``rescue_margin``."""
    import pandas as pd

    if "rescue_margin" not in frame:
        return pd.DataFrame()
    rows_in = _usable(frame, "rescue_margin")
    rows_in = rows_in[rows_in["filter"] != "none"]
    group_cols = [c for c in conditions if c != "u_max" and c in frame] + ["filter", "u_max"]
    rows = []
    for values, group in rows_in.groupby(group_cols, sort=True, dropna=False):
        margin = numeric_column(group, "rescue_margin")
        margin = margin[~np.isnan(margin)]
        if margin.size == 0:
            continue
        s = paired_stats(margin, True, seed=seed)
        values = values if isinstance(values, tuple) else (values,)
        row = dict(zip(group_cols, values, strict=True))
        row.update(
            runs=int(margin.size),
            median=s.median,
            ci_low=s.ci_low,
            ci_high=s.ci_high,
            nonnegative_fraction=float(np.mean(margin >= 0.0)),
        )
        rows.append(row)
    return pd.DataFrame(rows)


def paired_figure(
    frame: Any,
    metric: PairedMetric,
    path: Path,
    *,
    labels: dict[str, str] | None = None,
    pdf: bool = False,
) -> Path | None:
    """``path``: the sorted per-pair differences (1) of ``metric``, one panel per filter pair,
    one line per ``u_max``; a dashed line at 0 (and a PDF beside it with ``pdf``). None
    (nothing written) when no pair exists. ``labels``: display name of each filter."""
    import matplotlib.pyplot as plt

    labels = labels or {}
    panels = []
    for first, second in present_pairs(frame):
        pairs = compared_pairs(paired_differences(frame, first, second, metric.column), metric)
        if not pairs.empty:
            panels.append((first, second, pairs))
    if not panels:
        return None
    fig, axes = plt.subplots(
        1, len(panels), figsize=(4.8 * len(panels), 3.6), squeeze=False, constrained_layout=True
    )
    sign = "> 0" if metric.larger_is_better else "< 0"
    fig.suptitle(
        f"paired {metric.label}: difference A - B per pair ({sign}: A {metric.better_word})",
        fontsize=10,
    )
    for ax, (first, second, pairs) in zip(axes[0], panels, strict=True):
        u_values = sorted(set(pairs["u_max"])) if "u_max" in pairs else [None]
        for j, u in enumerate(u_values):
            sub = pairs if u is None else pairs[pairs["u_max"] == u]
            d = np.sort(sub["diff"].to_numpy())
            finite = np.isfinite(d)
            rank = (np.arange(d.size) + 0.5) / d.size
            label = f"u_max = {u:g}: " if u is not None else ""
            label += f"{d.size} pairs"
            if not finite.all():
                label += f", {int((~finite).sum())} where one run never intervened (not drawn)"
            ax.plot(
                rank[finite],
                d[finite],
                marker=PAIR_MARKERS[j % len(PAIR_MARKERS)],
                markersize=3,
                linewidth=1,
                color=f"C{j % 10}",
                label=label,
            )
        ax.axhline(0.0, color="0.3", linestyle="--", linewidth=0.8)
        la, lb = labels.get(first, first), labels.get(second, second)
        ax.set_xlabel("fraction of pairs (sorted by difference)")
        ax.set_ylabel(f"{metric.label} ({metric.unit})", fontsize=8)
        ax.set_title(f"A = {la}, B = {lb}", fontsize=9)
        ax.set_xlim(0.0, 1.0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    return save_figure(fig, path, pdf)
