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
from prevlane.experiments.sweep.frame import (
    FILTER_LABELS,
    FILTER_ORDER,
    _filters,
    _fmt,
    _missing,
    _nanmean,
    _nanmedian,
    _simulated,
    numeric_column,
    wilson_interval,
)
from prevlane.experiments.sweep.report_figures import (
    _fig_ecdf,
    _fig_filter_time,
    _fig_l1,
    _fig_safe,
    _panels,
    _u_label,
)
from prevlane.experiments.sweep.store import read_results

__all__ = ["CONDITION_COLUMNS", "MAX_PANELS", "Report", "build_report", "summary_table"]

#: Parameters that define a condition (a panel) when they take several values.
CONDITION_COLUMNS = ("plant", "v0", "alpha", "dt", "preview_horizon", "f0_bound")
#: Most panels per figure.
MAX_PANELS = 9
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


def _conditions(frame: Any) -> list[str]:
    return [c for c in CONDITION_COLUMNS if c in frame and frame[c].nunique(dropna=True) > 1]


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
        safe = numeric_column(sim, "safe")
        n_sim = len(sim)
        k_safe = int(np.nansum(safe))
        lo, hi = wilson_interval(k_safe, n_sim)
        first = numeric_column(sim, "first_intervention_time")
        row.update(
            {
                "runs": len(group),
                "failed": int((status != "ok").sum()),
                "not_run": len(ok) - n_sim,
                "simulated": n_sim,
                "safe_fraction": k_safe / n_sim if n_sim else math.nan,
                "safe_ci_low": lo,
                "safe_ci_high": hi,
                "max_abs_y_max": float(np.nanmax(numeric_column(sim, "max_abs_y")))
                if n_sim
                else math.nan,
                "intervened_fraction": float(np.mean(~np.isnan(first))) if n_sim else math.nan,
                "first_intervention_median": _nanmedian(first),
                "intervention_l1_median": _nanmedian(numeric_column(sim, "intervention_l1")),
                "infeasible_steps_mean": _nanmean(numeric_column(sim, "infeasible_steps")),
                "stopping_time_median": _nanmedian(numeric_column(sim, "stopping_time_median")),
                "toggles_median": _nanmedian(numeric_column(sim, "intervention_toggles")),
                "input_tv_median": _nanmedian(numeric_column(sim, "input_tv")),
                "filter_us_median": _nanmedian(numeric_column(sim, "filter_us_median")),
                "filter_us_p99_median": _nanmedian(numeric_column(sim, "filter_us_p99")),
            }
        )
        rows.append(row)
    table = pd.DataFrame(rows)
    order = {n: i for i, n in enumerate(FILTER_ORDER)}
    table["_f"] = table["filter"].map(lambda n: order.get(n, 99))
    sort_keys = [k for k in keys if k != "filter"] + ["_f"]
    sort_keys.remove("u_max")
    return table.sort_values(sort_keys + ["u_max"]).drop(columns="_f").reset_index(drop=True)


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
    dt, duration, preview, LQR weights, F0 bound, and the CommonRoad plant of a vehicle run)
    and passed to
    :func:`experiments.cmd_render.render_videos`. Raises ``LookupError`` for an unknown run id
    and ``RuntimeError`` when rendering is not available.
    """
    from prevlane.experiments.sweep.worker import build_experiment, run_from_row, vehicle_model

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
        render_videos(
            experiment,
            [run.params["filter"]],
            args,
            vehicle=vehicle_model(run),  # None: the linear plant
            model_margin=run.params.get("model_margin") or "none",
            curve_lateral_acceleration=run.params.get("curve_lateral_acceleration"),
        )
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
