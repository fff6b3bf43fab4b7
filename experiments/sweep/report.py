"""Figures, summary tables and a Markdown report of a sweep directory (``prevlane report DIR``).

Written to ``DIR``:

- ``figures/safe_fraction.png``: fraction of runs with ``safe`` (max |y| <= y_max + tolerance)
  against ``u_max``, one line per filter, with a 95 % Wilson interval;
- ``figures/intervention_l1.png``: ``intervention_l1`` (integral of |u - k| dt) against
  ``u_max``, median and interquartile range over the runs;
- ``figures/first_intervention.png``: distribution (ECDF over all simulated runs) of
  ``first_intervention_time``; runs that never intervene keep the curve below 1;
- ``figures/stopping_time.png``: distribution of each run's ``stopping_time_median``;
- ``figures/filter_time.png``: filter compute time per step (each run's median and p99, us);
- ``figures/paired_METRIC.png``: per-pair differences of two filters run on the same road
  (first intervention, intervention L1 and L2, input total variation, feasibility), sorted
  (:mod:`.paired`);
- ``summary.csv`` and ``summary.md``: one row per (condition, filter, u_max);
- ``paired.csv``: median, bootstrap interval and sign test of each paired difference
  (:func:`.paired.paired_table`), and ``margins.csv``: each filter's margin before the latest
  rescue time (:func:`.paired.margin_table`), when the runs allow them;
- ``report.md``: the above embedded, failed runs, and links to ``videos/*.mp4`` if present.

When other parameters (plant, v0, alpha, dt, preview horizon, F0 bound) take several values in
the results, each figure gets one panel per combination ("condition"), up to
:data:`MAX_PANELS`; beyond that the conditions are pooled (and the report says so).

Runs of the standard CBF with ``a_max <= 0`` are not simulated (no authority for that
``u_max``): they appear in the tables as ``not run`` and are left out of the fractions.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from prevlane.experiments.sweep import paired
from prevlane.experiments.sweep.store import read_results

__all__ = ["CONDITION_COLUMNS", "MAX_PANELS", "Report", "build_report", "summary_table"]

#: Parameters that define a condition (a panel) when they take several values.
CONDITION_COLUMNS = ("plant", "v0", "alpha", "dt", "preview_horizon", "f0_bound")
#: Most panels per figure.
MAX_PANELS = 9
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
VIDEO_SUFFIXES = (".mp4", ".webm", ".gif")


@dataclass
class Report:
    """Paths written by :func:`build_report`."""

    out_dir: Path
    report: Path
    summary_csv: Path
    summary_md: Path
    figures: dict[str, Path] = field(default_factory=dict)
    videos: list[Path] = field(default_factory=list)
    n_rows: int = 0
    paired_csv: Path | None = None
    margins_csv: Path | None = None
    paired_table: Any = None
    margin_table: Any = None


def _numeric(frame: Any, column: str) -> np.ndarray:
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


def _conditions(frame: Any) -> list[str]:
    return [c for c in CONDITION_COLUMNS if c in frame and frame[c].nunique(dropna=True) > 1]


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
        ok = ok[~np.isnan(_numeric(ok, "max_abs_y"))]
    return ok


def summary_table(frame: Any) -> Any:
    """One row per (condition, filter, u_max) with counts and the main metrics."""
    import pandas as pd

    keys = _conditions(frame) + ["filter", "u_max"]
    keys = [k for k in keys if k in frame]
    rows = []
    if frame.empty or not keys:
        return pd.DataFrame()
    for values, group in frame.groupby(keys, dropna=False, sort=True):
        values = values if isinstance(values, tuple) else (values,)
        row: dict[str, Any] = dict(zip(keys, values, strict=True))
        status = group["status"] if "status" in group else pd.Series(["ok"] * len(group))
        ok = group[status == "ok"]
        sim = _simulated(group)
        safe = _numeric(sim, "safe")
        n_sim = len(sim)
        k_safe = int(np.nansum(safe))
        lo, hi = wilson_interval(k_safe, n_sim)
        first = _numeric(sim, "first_intervention_time")
        row.update(
            {
                "runs": len(group),
                "failed": int((status != "ok").sum()),
                "not_run": len(ok) - n_sim,
                "simulated": n_sim,
                "safe_fraction": k_safe / n_sim if n_sim else math.nan,
                "safe_ci_low": lo,
                "safe_ci_high": hi,
                "max_abs_y_max": float(np.nanmax(_numeric(sim, "max_abs_y")))
                if n_sim
                else math.nan,
                "intervened_fraction": float(np.mean(~np.isnan(first))) if n_sim else math.nan,
                "first_intervention_median": _nanmedian(first),
                "intervention_l1_median": _nanmedian(_numeric(sim, "intervention_l1")),
                "infeasible_steps_mean": _nanmean(_numeric(sim, "infeasible_steps")),
                "stopping_time_median": _nanmedian(_numeric(sim, "stopping_time_median")),
                "toggles_median": _nanmedian(_numeric(sim, "intervention_toggles")),
                "input_tv_median": _nanmedian(_numeric(sim, "input_tv")),
                "filter_us_median": _nanmedian(_numeric(sim, "filter_us_median")),
                "filter_us_p99_median": _nanmedian(_numeric(sim, "filter_us_p99")),
            }
        )
        rows.append(row)
    table = pd.DataFrame(rows)
    order = {n: i for i, n in enumerate(FILTER_ORDER)}
    table["_f"] = table["filter"].map(lambda n: order.get(n, 99))
    sort_keys = [k for k in keys if k != "filter"] + ["_f"]
    sort_keys.remove("u_max")
    return table.sort_values(sort_keys + ["u_max"]).drop(columns="_f").reset_index(drop=True)


def _nanmedian(values: np.ndarray) -> float:
    values = values[~np.isnan(values)]
    return float(np.median(values)) if values.size else math.nan


def _nanmean(values: np.ndarray) -> float:
    values = values[~np.isnan(values)]
    return float(np.mean(values)) if values.size else math.nan


def _markdown_table(table: Any, columns: Sequence[tuple[str, str]]) -> str:
    present = [(k, h) for k, h in columns if k in table]
    lines = [
        "| " + " | ".join(h for _, h in present) + " |",
        "|" + "|".join("---:" if k != "filter" else ":---" for k, _ in present) + "|",
    ]
    for _, row in table.iterrows():
        lines.append("| " + " | ".join(_fmt(row[k]) for k, _ in present) + " |")
    return "\n".join(lines)


SUMMARY_MD_COLUMNS = [
    ("plant", "plant"),
    ("v0", "v0 (m/s)"),
    ("alpha", "alpha (1/s)"),
    ("dt", "dt (s)"),
    ("preview_horizon", "preview (s)"),
    ("f0_bound", "F0 bound"),
    ("filter", "filter"),
    ("u_max", "u_max"),
    ("runs", "runs"),
    ("failed", "failed"),
    ("not_run", "not run"),
    ("safe_fraction", "safe"),
    ("safe_ci_low", "safe CI low"),
    ("safe_ci_high", "safe CI high"),
    ("max_abs_y_max", "max abs y (m)"),
    ("intervened_fraction", "intervened"),
    ("first_intervention_median", "first interv. (s)"),
    ("intervention_l1_median", "L1 median"),
    ("infeasible_steps_mean", "infeasible steps"),
    ("stopping_time_median", "T_s median (s)"),
    ("toggles_median", "toggles"),
    ("filter_us_median", "filter us"),
    ("filter_us_p99_median", "filter us p99"),
]


# -- figures -------------------------------------------------------------------------------------


def _panels(frame: Any, conditions: list[str]) -> list[tuple[str, Any]]:
    if not conditions:
        return [("", frame)]
    out = []
    for values, group in frame.groupby(conditions, dropna=False, sort=True):
        values = values if isinstance(values, tuple) else (values,)
        title = ", ".join(f"{c} = {_fmt(v)}" for c, v in zip(conditions, values, strict=True))
        out.append((title, group))
    return out


def _figure(n_panels: int, width: float = 4.6, height: float = 3.4):
    import matplotlib.pyplot as plt

    cols = min(3, n_panels)
    rows = math.ceil(n_panels / cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(width * cols, height * rows), squeeze=False, constrained_layout=True
    )
    for ax in axes.flat[n_panels:]:
        ax.set_visible(False)
    return fig, list(axes.flat[:n_panels])


def _u_label(frame: Any) -> str:
    plants = list(frame["plant"].dropna().unique()) if "plant" in frame else []
    unit = U_MAX_UNITS.get(plants[0]) if len(plants) == 1 else None
    return f"input bound u_max ({unit})" if unit else "input bound u_max"


def _save(fig: Any, path: Path, pdf: bool) -> Path:
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=150)
    if pdf:
        fig.savefig(path.with_suffix(".pdf"))
    plt.close(fig)
    return path


def _fig_safe(panels, filters, u_label, path, pdf) -> Path:
    fig, axes = _figure(len(panels))
    for ax, (title, group) in zip(axes, panels, strict=True):
        for name in filters:
            sub = _simulated(group[group["filter"] == name])
            if sub.empty:
                continue
            us, frac, lo, hi = [], [], [], []
            for u, g in sub.groupby("u_max", sort=True):
                k, n = int(np.nansum(_numeric(g, "safe"))), len(g)
                a, b = wilson_interval(k, n)
                us.append(u)
                frac.append(k / n)
                lo.append(a)
                hi.append(b)
            color = FILTER_COLORS.get(name)
            marker, line = FILTER_STYLES.get(name, ("o", "-"))
            ax.plot(
                us,
                frac,
                marker=marker,
                linestyle=line,
                color=color,
                markersize=5,
                label=FILTER_LABELS.get(name, name),
            )
            ax.fill_between(us, lo, hi, color=color, alpha=0.15, linewidth=0)
        ax.set_ylim(-0.03, 1.03)
        ax.set_xlabel(u_label)
        ax.set_ylabel("fraction of runs safe")
        ax.set_title(title or "fraction safe (95 % Wilson interval)", fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    return _save(fig, path, pdf)


def _fig_l1(panels, filters, u_label, path, pdf) -> Path:
    fig, axes = _figure(len(panels))
    for ax, (title, group) in zip(axes, panels, strict=True):
        for name in filters:
            if name == "none":
                continue
            sub = _simulated(group[group["filter"] == name])
            if sub.empty:
                continue
            stats = []
            for u, g in sub.groupby("u_max", sort=True):
                v = _numeric(g, "intervention_l1")
                v = v[~np.isnan(v)]
                if v.size:
                    stats.append((u, *np.percentile(v, [25, 50, 75])))
            if not stats:
                continue
            u, q1, q2, q3 = np.array(stats).T
            color = FILTER_COLORS.get(name)
            marker, line = FILTER_STYLES.get(name, ("o", "-"))
            ax.plot(
                u,
                q2,
                marker=marker,
                linestyle=line,
                color=color,
                markersize=5,
                label=FILTER_LABELS.get(name, name),
            )
            ax.fill_between(u, q1, q3, color=color, alpha=0.15, linewidth=0)
        ax.set_xlabel(u_label)
        ax.set_ylabel("intervention L1 = integral |u - k| dt")
        ax.set_title(title or "intervention (median, interquartile range)", fontsize=9)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    return _save(fig, path, pdf)


def ecdf_steps(values: np.ndarray, total: int) -> tuple[np.ndarray, np.ndarray]:
    """The empirical distribution of the finite entries of ``values`` over ``total`` runs, as
    step vertices ``(x, F)`` for ``step(where="post")``: ``F(x) = #{v <= x} / total`` from
    :func:`scipy.stats.ecdf`, starting at 0 at the smallest value. Runs without a value (NaN)
    count in ``total``, so the curve ends at ``#values / total``; empty arrays when there is no
    value."""
    from scipy import stats

    values = values[~np.isnan(values)]
    if values.size == 0 or total == 0:
        return np.empty(0), np.empty(0)
    cdf = stats.ecdf(values).cdf
    x = cdf.quantiles
    y = cdf.probabilities * (values.size / total)
    return np.concatenate([[x[0]], x]), np.concatenate([[0.0], y])


def _ecdf(ax, values: np.ndarray, total: int, **kwargs: Any) -> None:
    if total == 0:
        return
    x, y = ecdf_steps(values, total)
    if x.size == 0:
        ax.plot([], [], **kwargs)
        return
    ax.step(x, y, where="post", **kwargs)


def _fig_ecdf(
    panels, filters, column, xlabel, ylabel, title0, path, pdf, skip=("none",), of_all: bool = True
) -> Path:
    fig, axes = _figure(len(panels))
    for ax, (title, group) in zip(axes, panels, strict=True):
        for name in filters:
            if name in skip:
                continue
            sub = _simulated(group[group["filter"] == name])
            values = _numeric(sub, column)
            n_with = int(np.count_nonzero(~np.isnan(values)))
            total = len(sub) if of_all else n_with
            if total == 0:
                continue
            label = f"{FILTER_LABELS.get(name, name)} ({n_with}/{len(sub)})"
            _ecdf(
                ax,
                values,
                total,
                color=FILTER_COLORS.get(name),
                label=label,
                linestyle=FILTER_STYLES.get(name, ("o", "-"))[1],
            )
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_ylim(-0.03, 1.03)
        ax.set_title(title or title0, fontsize=9)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    return _save(fig, path, pdf)


def _fig_filter_time(frame, filters, path, pdf) -> Path:
    fig, axes = _figure(1, width=6.0)
    ax = axes[0]
    data, labels, p99 = [], [], []
    for name in filters:
        sub = _simulated(frame[frame["filter"] == name])
        med = _numeric(sub, "filter_us_median")
        med = med[~np.isnan(med)]
        if med.size == 0:
            continue
        data.append(med)
        labels.append(FILTER_LABELS.get(name, name))
        tail = _numeric(sub, "filter_us_p99")
        p99.append(_nanmedian(tail))
    if data:
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=8)
        ax.plot(
            range(1, len(p99) + 1),
            p99,
            "D",
            color="tab:red",
            label="median over runs of the per-run p99",
        )
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no filter timings", ha="center", va="center", transform=ax.transAxes)
    ax.set_ylabel("filter time per step (us): per-run median")
    ax.set_title("filter compute time", fontsize=9)
    ax.grid(alpha=0.3, axis="y")
    return _save(fig, path, pdf)


# -- videos --------------------------------------------------------------------------------------


def render_run_videos(
    out_dir: str | Path,
    run_ids: Sequence[str],
    *,
    fps: float = 25.0,
    size: tuple[int, int] = (1280, 720),
    progress: bool = False,
) -> list[Path]:
    """Render ``DIR/videos/RUN_ID.mp4`` for each lane-keeping run (via ``prevlane render``).

    The run's experiment is rebuilt from its stored parameters (road, v0, u_max, filter, alpha,
    dt, duration, preview, LQR weights, F0 bound) and passed to
    :func:`experiments.cmd_render.render_videos`. Raises ``LookupError`` for an unknown run id
    and ``RuntimeError`` when rendering is not available.
    """
    from prevlane.experiments.sweep.worker import build_experiment, run_from_row

    try:
        from prevlane.experiments.cmd_render import render_videos
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise RuntimeError(f"prevlane render is not available: {exc}") from None
    out = Path(out_dir)
    frame = read_results(out)
    by_id = frame.set_index("run_id") if "run_id" in frame else None
    paths = []
    for run_id in run_ids:
        if by_id is None or run_id not in by_id.index:
            raise LookupError(f"no run {run_id!r} in {str(out / 'runs')!r}")
        row = by_id.loc[run_id].to_dict()
        row["run_id"] = run_id
        if row.get("plant") != "lane-keeping":
            raise RuntimeError(f"run {run_id}: only lane-keeping runs can be rendered")
        run = run_from_row(row)
        experiment = build_experiment(run)
        path = out / "videos" / f"{run_id}.mp4"
        path.parent.mkdir(parents=True, exist_ok=True)
        args = _render_defaults()
        args.__dict__.update(
            size=size,
            lanes=None,
            traffic=0,
            seed=run.params["road_seed"],
            out=path,
            side_by_side=False,
            fps=fps,
            no_progress=not progress,
        )
        render_videos(experiment, [run.params["filter"]], args)
        paths.append(path)
    return paths


def _render_defaults() -> argparse.Namespace:
    """The options of ``prevlane render`` at their defaults (what its renderer reads)."""
    from prevlane.experiments import cmd_render

    parser = argparse.ArgumentParser(prog="prevlane")
    cmd_render.add_parser(parser.add_subparsers())
    return parser.parse_args(["render"])


# -- the report ----------------------------------------------------------------------------------


def build_report(out_dir: str | Path, *, pdf: bool = False, title: str | None = None) -> Report:
    """Read the results in ``out_dir`` and write the figures, tables and ``report.md``."""
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "cairo"):
        matplotlib.use("Agg")
    out = Path(out_dir)
    frame = read_results(out)
    meta: dict[str, Any] = {}
    meta_path = out / "sweep.json"
    if meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, ValueError):
            meta = {}
    figures_dir = out / "figures"
    report = Report(
        out, out / "report.md", out / "summary.csv", out / "summary.md", n_rows=len(frame)
    )
    table = summary_table(frame) if len(frame) else None
    if table is not None and not table.empty:
        table.to_csv(report.summary_csv, index=False)
        report.summary_md.write_text(_markdown_table(table, SUMMARY_MD_COLUMNS) + "\n")
    else:
        report.summary_csv.write_text("")
        report.summary_md.write_text("(no results)\n")

    pooled = False
    sim = _simulated(frame) if len(frame) else frame
    if len(sim):
        conditions = _conditions(sim)
        panels = _panels(sim, conditions)
        if len(panels) > MAX_PANELS:
            panels, pooled = [("all conditions pooled", sim)], True
        filters = _filters(sim)
        u_label = _u_label(sim)
        figs = report.figures
        figs["safe_fraction"] = _fig_safe(
            panels, filters, u_label, figures_dir / "safe_fraction.png", pdf
        )
        figs["intervention_l1"] = _fig_l1(
            panels, filters, u_label, figures_dir / "intervention_l1.png", pdf
        )
        figs["first_intervention"] = _fig_ecdf(
            panels,
            filters,
            "first_intervention_time",
            "first intervention time (s)",
            "fraction of runs intervened by t",
            "first intervention (ECDF over all runs)",
            figures_dir / "first_intervention.png",
            pdf,
        )
        figs["stopping_time"] = _fig_ecdf(
            panels,
            filters,
            "stopping_time_median",
            "per-run median stopping time T_s (s)",
            "fraction of runs",
            "stopping time (ECDF over runs with T_s)",
            figures_dir / "stopping_time.png",
            pdf,
            of_all=False,
        )
        figs["filter_time"] = _fig_filter_time(sim, filters, figures_dir / "filter_time.png", pdf)
    if len(frame):
        _paired_outputs(frame, report, figures_dir, pdf)

    videos_dir = out / "videos"
    if videos_dir.is_dir():
        report.videos = sorted(p for p in videos_dir.iterdir() if p.suffix in VIDEO_SUFFIXES)
    report.report.write_text(_report_text(out, frame, meta, report, pooled, title))
    return report


#: Parameters besides the condition columns that make a paired condition when they vary.
PAIRED_CONDITIONS = ("legacy", "scenario")


def _paired_outputs(frame: Any, report: Report, figures_dir: Path, pdf: bool) -> None:
    """The paired tables (paired.csv, margins.csv) and figures (figures/paired_*.png)."""
    conditions = _conditions(frame) + [
        c for c in PAIRED_CONDITIONS if c in frame and frame[c].nunique(dropna=True) > 1
    ]
    table = paired.paired_table(frame, conditions)
    if not table.empty:
        report.paired_table = table
        report.paired_csv = report.out_dir / "paired.csv"
        table.to_csv(report.paired_csv, index=False)
        for metric in paired.METRICS:
            path = paired.paired_figure(
                frame,
                metric,
                figures_dir / f"paired_{metric.column}.png",
                labels=FILTER_LABELS,
                pdf=pdf,
            )
            if path is not None:
                report.figures[f"paired_{metric.column}"] = path
    margins = paired.margin_table(frame, conditions)
    if not margins.empty:
        report.margin_table = margins
        report.margins_csv = report.out_dir / "margins.csv"
        margins.to_csv(report.margins_csv, index=False)


def _paired_text(report: Report) -> list[str]:
    """The report.md section of the paired comparisons (empty without pairs)."""
    table = report.paired_table
    if table is None:
        return []
    lines = [
        "## Paired comparisons",
        "",
        "Runs are paired when only the filter differs (same road, initial state, speed, "
        "u_max, alpha, timing). `A - B`: median of the per-pair differences with its 95 % "
        "bootstrap interval; `A better`: pairs where A intervened later / has the smaller "
        "value / is feasible where B is not, out of the pairs that are not tied, with the "
        "two-sided sign-test p-value. A run that never intervened counts as later than any "
        "that did; pairs where neither filter intervened are left out of the intervention "
        "metrics (`neither`) and kept for the feasibility. Also as CSV: "
        f"[{report.paired_csv.name}]({report.paired_csv.name}).",
        "",
    ]
    cond = [c for c in table.columns if c not in _PAIRED_FIELDS]
    head = [*cond, "A - B", "metric", "pairs", "neither", "median (95 % CI)", "A better", "p"]
    lines += ["| " + " | ".join(head) + " |", "|" + "|".join(["---:"] * len(head)) + "|"]
    for _, row in table.iterrows():
        ci = (
            f"{_fmt(row['median'])} [{_fmt(row['ci_low'])}, {_fmt(row['ci_high'])}]"
            if not _missing(row["median"])
            else "-"
        )
        signed = row["n_better"] + row["n_worse"]
        better = f"{row['n_better']}/{signed} {row['better']}" if signed else "all tied"
        cells = [_fmt(row[c]) for c in cond] + [
            f"{FILTER_LABELS.get(row['first'], row['first'])} - "
            f"{FILTER_LABELS.get(row['second'], row['second'])}",
            f"{row['metric']} ({row['unit']})",
            str(row["n_pairs"]),
            str(row["n_neither"]),
            ci,
            better,
            _fmt(row["p_value"]),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    margins = report.margin_table
    if margins is not None:
        lines += [
            "### Margin before the latest rescue time",
            "",
            "`rescue_margin = t* - first intervention` (s), t* the latest instant from which "
            "some admissible input still keeps the LQR-alone run in the band: >= 0 when the "
            f"filter acted in time. Also as CSV: [{report.margins_csv.name}]"
            f"({report.margins_csv.name}).",
            "",
        ]
        cond = [c for c in margins.columns if c not in _MARGIN_FIELDS]
        head = [*cond, "runs", "median (95 % CI) (s)", "margin >= 0"]
        lines += ["| " + " | ".join(head) + " |", "|" + "|".join(["---:"] * len(head)) + "|"]
        for _, row in margins.iterrows():
            cells = [_fmt(row[c]) for c in cond] + [
                str(row["runs"]),
                f"{_fmt(row['median'])} [{_fmt(row['ci_low'])}, {_fmt(row['ci_high'])}]",
                _fmt(row["nonnegative_fraction"]),
            ]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return lines


_PAIRED_FIELDS = (
    "first",
    "second",
    "metric",
    "unit",
    "better",
    "n_neither",
    *paired.PairedStats.__dataclass_fields__,
)
_MARGIN_FIELDS = ("runs", "median", "ci_low", "ci_high", "nonnegative_fraction")


FIGURE_CAPTIONS = {
    "safe_fraction": "Fraction of runs with max |y| <= y_max (+ tolerance) against the input "
    "bound, per filter; shaded: 95 % Wilson interval.",
    "intervention_l1": "Intervention L1 (integral of |u - k| dt, k the saturated legacy input) "
    "against the input bound: median and interquartile range over the runs.",
    "first_intervention": "Time of the first intervention (|u - k| > 1e-6), ECDF over all "
    "simulated runs (in brackets: runs that intervened / runs).",
    "stopping_time": "Distribution of each run's median stopping time T_s (runs with T_s).",
    "filter_time": "Filter compute time per step: per-run median (box) and the median of the "
    "per-run 99th percentiles (diamonds).",
    **{
        f"paired_{m.column}": f"Paired {m.label} ({m.unit}): difference A - B of two filters "
        "on the same road, one point per pair, sorted; one line per u_max; dashed: no "
        "difference."
        for m in paired.METRICS
    },
}


def _road_label(row: Any) -> str:
    if not _missing(row.get("road_file")):
        return f"road file {row.get('road_file')}"
    if _missing(row.get("road")):
        return "-"
    seed = row.get("road_seed")
    return f"road {row.get('road')}" + ("" if _missing(seed) else f" seed {seed}")


def _report_text(
    out: Path, frame: Any, meta: dict[str, Any], report: Report, pooled: bool, title: str | None
) -> str:
    name = meta.get("name") or out.name
    lines = [f"# {title or f'Sweep report: {name}'}", ""]
    if meta.get("description"):
        lines += [meta["description"], ""]
    status = frame.get("status")
    n_ok = int((status == "ok").sum()) if status is not None else 0
    n_err = int((status == "error").sum()) if status is not None else 0
    n_lost = int((status == "lost").sum()) if status is not None else 0
    plants = ", ".join(sorted(frame["plant"].dropna().unique())) if "plant" in frame else "-"
    planned = meta.get("n_runs")
    lines += [
        f"- plant: {plants}",
        f"- runs stored: {len(frame)}"
        + (f" of {planned} in the spec" if planned else "")
        + f" ({n_ok} ok, {n_err} failed, {n_lost} lost)",
        f"- generated: {time.strftime('%Y-%m-%d %H:%M:%S')} from `{out / 'runs'}`",
    ]
    for key, label in (
        ("road", "roads"),
        ("v0", "v0 (m/s)"),
        ("u_max", "u_max"),
        ("filter", "filters"),
        ("alpha", "alpha (1/s)"),
        ("dt", "dt (s)"),
        ("preview_horizon", "preview horizon (s)"),
        ("duration", "duration (s)"),
        ("f0_bound", "F0 bound"),
    ):
        if key in frame and frame[key].notna().any():
            if key == "filter":
                values = _filters(frame)
            else:
                raw = sorted(set(frame[key].dropna()), key=lambda v: (str(type(v)), v))
                values = list(dict.fromkeys(_fmt(v) for v in raw))
            if key == "road" and "road_seed" in frame:
                cols = [c for c in ("road", "road_seed", "road_file") if c in frame]
                n_roads = frame[cols].astype(str).drop_duplicates()
                values = [f"{', '.join(values)} ({len(n_roads)} roads)"]
            lines.append(
                f"- {label}: {', '.join(values[:12])}" + (" ..." if len(values) > 12 else "")
            )
    lines.append("")
    if pooled:
        lines += [f"More than {MAX_PANELS} conditions: the figures pool them; see the table.", ""]

    lines += [
        "## Summary",
        "",
        report.summary_md.read_text().rstrip(),
        "",
        f"Also as CSV: [{report.summary_csv.name}]({report.summary_csv.name}). `safe` is "
        "the fraction of simulated runs with max |y| <= y_max + 1 mm (95 % Wilson interval "
        "in the CI columns); `not run`: standard CBF with a_max <= 0 at that u_max (no "
        "authority), left out of the fractions; medians are over runs.",
        "",
    ]
    if report.figures:
        lines += ["## Figures", ""]
        for key, path in report.figures.items():
            rel = path.relative_to(out).as_posix()
            lines += [f"![{key}]({rel})", "", FIGURE_CAPTIONS.get(key, ""), ""]

    lines += _paired_text(report)

    if n_err or n_lost:
        failed = frame[frame["status"] != "ok"]
        lines += [
            "## Failed runs",
            "",
            "| run_id | status | filter | u_max | road | error |",
            "|:---|:---|:---|---:|:---|:---|",
        ]
        for _, row in failed.head(50).iterrows():
            road = _road_label(row)
            error = f"{row.get('error_type')}: {row.get('error')}".replace("|", "\\|")
            lines.append(
                f"| {row['run_id']} | {row['status']} | {row.get('filter')} | "
                f"{_fmt(row.get('u_max'))} | {road} | {error[:200]} |"
            )
        if len(failed) > 50:
            lines.append(f"| ... | {len(failed) - 50} more | | | | |")
        lines.append("")

    if report.videos:
        lines += ["## Videos", ""]
        by_id = frame.set_index("run_id") if "run_id" in frame else None
        for path in report.videos:
            rel = path.relative_to(out).as_posix()
            what = ""
            if by_id is not None and path.stem in by_id.index:
                row = by_id.loc[path.stem]
                what = (
                    f": {row.get('filter')}, u_max = {_fmt(row.get('u_max'))}, {_road_label(row)}"
                )
            lines.append(f"- [{path.name}]({rel}){what}")
        lines.append("")
    return "\n".join(lines)
