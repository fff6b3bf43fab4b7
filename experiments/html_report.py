"""A self-contained HTML report (``index.html``) of a lane-keeping run or of a sweep.

``prevlane lane-keeping --out DIR --html`` and ``prevlane report DIR --html`` write
``DIR/index.html``: the tables (sortable: a click on a column header sorts by it, a second
click reverses; a few lines of inline JavaScript), the figures and side-by-side videos (H.264
mp4 with a PNG poster frame, :mod:`experiments.run_videos`) of the chosen runs. Every file it
refers to lies in ``DIR`` (relative links) and nothing is fetched from the network, so the
folder can be copied or archived and opened anywhere.

Chosen runs. Lane keeping: at the input bound where the legacy driver alone leaves the band
furthest, "LQR alone | LQR + Prev-CBF" and "Prev-CBF | standard CBF". Sweep
(:func:`sweep_videos`): the road where the legacy alone leaves the band furthest (legacy alone |
Prev-CBF), and the roads with the largest and the smallest paired difference of the first
intervention time, Prev-CBF minus standard CBF (Prev-CBF | standard CBF).
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "HtmlTable",
    "HtmlVideo",
    "LANE_KEEPING_COLUMNS",
    "lane_keeping_html",
    "sweep_html",
    "sweep_videos",
    "write_index",
]

#: The poster frame of a lane-keeping video shows this long (s) after the first Prev-CBF
#: intervention.
POSTER_AFTER = 0.2
#: Record columns of the lane-keeping table, with their headers.
LANE_KEEPING_COLUMNS = (
    ("filter", "filter"),
    ("legacy", "legacy"),
    ("u_max", "u_max (rad)"),
    ("safe", "safe"),
    ("max_abs_y", "max |y| (m)"),
    ("departure_time", "leaves (s)"),
    ("first_intervention_time", "first interv. (s)"),
    ("latest_rescue_time", "t* (s)"),
    ("rescue_margin", "margin (s)"),
    ("warning_lead_time", "warned (s)"),
    ("intervention_l1", "|u-k| L1 (rad s)"),
    ("intervention_l2", "|u-k| L2 (rad^2 s)"),
    ("input_tv", "input TV (rad)"),
    ("feasible", "feasible"),
    ("infeasible_steps", "infeasible steps"),
    ("filter_us_median", "filter (us)"),
)

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1400px;
       color: #1d1f21; padding: 0 1em; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.6em; }
table { border-collapse: collapse; font-size: 0.85em; margin: 0.5em 0 1em; }
th, td { border: 1px solid #ccd; padding: 0.25em 0.5em; text-align: right; }
th { background: #eef0f4; cursor: pointer; user-select: none; white-space: nowrap; }
th[aria-sort="ascending"]::after { content: " \\25B2"; }
th[aria-sort="descending"]::after { content: " \\25BC"; }
td.text { text-align: left; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #dde; }
figure video { max-width: 100%; background: #000; }
figcaption { font-size: 0.9em; color: #444; max-width: 70em; }
p.note { color: #8a4b00; }
"""

#: Sorts the rows of every ``table.sortable`` by the clicked column: numbers numerically, text
#: alphabetically, empty cells last; a second click reverses the order.
_SCRIPT = """
document.querySelectorAll("table.sortable").forEach(function (table) {
  var heads = table.tHead.rows[0].cells;
  Array.prototype.forEach.call(heads, function (th, col) {
    th.addEventListener("click", function () {
      var asc = th.getAttribute("aria-sort") !== "ascending";
      Array.prototype.forEach.call(heads, function (h) { h.removeAttribute("aria-sort"); });
      th.setAttribute("aria-sort", asc ? "ascending" : "descending");
      var body = table.tBodies[0];
      var rows = Array.prototype.slice.call(body.rows);
      rows.sort(function (a, b) {
        var x = a.cells[col].getAttribute("data-value");
        var y = b.cells[col].getAttribute("data-value");
        if (x === "" || y === "") { return (x === "") - (y === ""); }
        var nx = Number(x), ny = Number(y);
        var c = (isNaN(nx) || isNaN(ny)) ? x.localeCompare(y) : nx - ny;
        return asc ? c : -c;
      });
      rows.forEach(function (r) { body.appendChild(r); });
    });
  });
});
"""


@dataclass(frozen=True)
class HtmlVideo:
    """A video of the page: the mp4, its poster PNG (or None), a title and a caption."""

    path: Path
    poster: Path | None
    title: str
    caption: str = ""


@dataclass(frozen=True)
class HtmlTable:
    """A sortable table: a title, ``rows`` (mappings), ``columns`` ``(key, header)`` (keys
    missing from every row are left out) and a note below it."""

    title: str
    rows: Sequence[Mapping[str, Any]]
    columns: Sequence[tuple[str, str]]
    note: str = ""
    id: str = field(default="")


def _missing(value: Any) -> bool:
    if value is None:
        return True
    try:
        return isinstance(value, float) and math.isnan(value)
    except TypeError:
        return False


def _cell(value: Any) -> tuple[str, str, bool]:
    """``(shown text, sort value, is text)`` of a table cell."""
    if _missing(value):
        return "-", "", False
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        return ("yes" if value else "no"), ("1" if value else "0"), False
    if isinstance(value, int | float) or hasattr(value, "dtype"):
        number = float(value)
        shown = f"{number:.4g}" if not float(number).is_integer() else f"{number:g}"
        return shown, repr(number), False
    if isinstance(value, list | tuple):
        text = "[" + ", ".join(_cell(v)[0] for v in value) + "]"
        return text, text, True
    return str(value), str(value), True


def _table_html(table: HtmlTable) -> str:
    columns = [(k, h) for k, h in table.columns if any(k in row for row in table.rows)]
    attr = f' id="{html.escape(table.id)}"' if table.id else ""
    out = [f'<table class="sortable"{attr}>', "<thead><tr>"]
    out += [f'<th scope="col">{html.escape(h)}</th>' for _, h in columns]
    out.append("</tr></thead><tbody>")
    for row in table.rows:
        cells = []
        for key, _ in columns:
            shown, value, text = _cell(row.get(key))
            cls = ' class="text"' if text else ""
            cells.append(f'<td{cls} data-value="{html.escape(value)}">{html.escape(shown)}</td>')
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


def _rel(path: Path, out: Path) -> str:
    return html.escape(path.resolve().relative_to(out.resolve()).as_posix(), quote=True)


def write_index(
    out_dir: str | Path,
    title: str,
    *,
    intro: Sequence[str] = (),
    tables: Sequence[HtmlTable] = (),
    figures: Sequence[tuple[Path, str]] = (),
    videos: Sequence[HtmlVideo] = (),
    notes: Sequence[str] = (),
) -> Path:
    """Write ``out_dir/index.html``: ``intro`` paragraphs, the videos, the ``tables``, the
    ``figures`` (``(png path, caption)``) and ``notes``. Every path must lie in ``out_dir``
    (``ValueError`` otherwise: the page must be self-contained). Returns the page's path."""
    out = Path(out_dir)
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{html.escape(title)}</title>",
        f"<style>{_STYLE}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
    ]
    parts += [f"<p>{html.escape(p)}</p>" for p in intro]
    parts += [f'<p class="note">{html.escape(n)}</p>' for n in notes]
    if videos:
        parts.append("<h2>Videos</h2>")
        for video in videos:
            poster = f' poster="{_rel(video.poster, out)}"' if video.poster else ""
            parts += [
                "<figure>",
                f'<video controls muted playsinline preload="metadata"{poster}>',
                f'<source src="{_rel(video.path, out)}" type="video/mp4">',
                "</video>",
                f"<figcaption><strong>{html.escape(video.title)}</strong>"
                + (f": {html.escape(video.caption)}" if video.caption else "")
                + f' (<a href="{_rel(video.path, out)}">mp4</a>)</figcaption>',
                "</figure>",
            ]
    for table in tables:
        parts.append(f"<h2>{html.escape(table.title)}</h2>")
        parts.append(_table_html(table))
        if table.note:
            parts.append(f"<p>{html.escape(table.note)}</p>")
    if figures:
        parts.append("<h2>Figures</h2>")
        for path, caption in figures:
            src = _rel(path, out)
            parts += [
                "<figure>",
                f'<a href="{src}"><img src="{src}" alt="{html.escape(path.stem)}"></a>',
                f"<figcaption>{html.escape(caption)}</figcaption>" if caption else "",
                "</figure>",
            ]
    parts += [f"<script>{_SCRIPT}</script>", "</body></html>", ""]
    page = out / "index.html"
    page.write_text("\n".join(parts), encoding="utf-8")
    return page


def _videos_unavailable() -> str | None:
    """Why no video can be rendered here (highway-env or ffmpeg missing), or None."""
    try:
        import highway_env  # noqa: F401
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
    except Exception as exc:  # ImportError, RuntimeError (no ffmpeg binary)
        return f"{type(exc).__name__}: {exc}"
    return None


def _comparison_video(
    experiment: Any,
    names: tuple[str, str],
    u_max: float,
    path: Path,
    caption: str,
    **render: Any,
) -> HtmlVideo:
    """The side-by-side video of the filters ``names`` at ``u_max`` rendered to ``path``
    (:func:`~experiments.run_videos.render_comparison` with the options ``render``), titled by
    the panels' labels."""
    from prevlane.experiments.run_videos import PANEL_LABELS, render_comparison

    result = render_comparison(experiment, names, u_max, path, **render)
    title = " | ".join(PANEL_LABELS.get(n, n) for n in names)
    return HtmlVideo(path, Path(result["poster"]), title, caption)


# -- lane keeping ----------------------------------------------------------------------------------


def _worst_bound(records: Sequence[Mapping[str, Any]], u_max_values: Sequence[float]) -> float:
    """The bound where the legacy alone (``none``) leaves the band furthest (the first bound
    without ``none`` runs)."""
    alone = [r for r in records if r.get("filter") == "none" and r.get("max_abs_y") is not None]
    if not alone:
        return float(u_max_values[0])
    return float(max(alone, key=lambda r: r["max_abs_y"])["u_max"])


def lane_keeping_html(
    experiment: Any,
    records: Sequence[Mapping[str, Any]],
    figures: Sequence[Path],
    out_dir: str | Path,
    *,
    header: str = "",
    videos: bool = True,
    fps: float = 25.0,
    progress: bool = False,
    vehicle: Any = None,
    model_margin: Any = "none",
    curve_lateral_acceleration: float | None = None,
) -> Path:
    """``out_dir/index.html`` of a ``prevlane lane-keeping`` run: the records' table, the
    figures, and (``videos``) the two side-by-side videos of :mod:`this module <.html_report>`
    rendered to ``out_dir/videos/``, on the run's plant (``vehicle``, ``model_margin`` and
    ``curve_lateral_acceleration`` as :func:`~experiments.run_videos.experiment_panel` takes
    them; None: the linear plant). Returns the page's path."""
    out = Path(out_dir)
    items: list[HtmlVideo] = []
    notes: list[str] = []
    reason = _videos_unavailable() if videos else "not requested"
    if reason is not None and videos:
        notes.append(f"Videos not rendered: {reason}.")
    if reason is None:
        u_max = _worst_bound(records, experiment.u_max_values)
        by = {r["filter"]: r for r in records if r.get("u_max") == u_max}
        prev = by.get("prev", {})
        first = prev.get("first_intervention_time")
        poster_time = None if first is None else first + POSTER_AFTER
        pairs = [("none", "prev")]
        if experiment.a_max(u_max) > 0.0:
            pairs.append(("prev", "standard"))
        else:
            notes.append(
                f"No Prev-CBF | standard CBF video: the standard CBF has no authority at u_max "
                f"= {u_max:g} rad (a_max <= 0)."
            )
        caption = (
            f"u_max = {u_max:g} rad, road {experiment.road_label}, "
            f"v0 = {experiment.v0:g} m/s, legacy {experiment.legacy_driver}; poster at "
            + (
                f"t = {poster_time:.2f} s ({POSTER_AFTER:g} s after the first Prev-CBF "
                "intervention)"
                if poster_time is not None
                else "the middle of the run"
            )
        )
        items += [
            _comparison_video(
                experiment,
                names,
                u_max,
                out / "videos" / f"{names[0]}_vs_{names[1]}.mp4",
                caption,
                fps=fps,
                progress=progress,
                poster_time=poster_time,
                vehicle=vehicle,
                model_margin=model_margin,
                curve_lateral_acceleration=curve_lateral_acceleration,
            )
            for names in pairs
        ]
    table = HtmlTable(
        "Runs",
        records,
        LANE_KEEPING_COLUMNS,
        note="One row per run (records.json). Click a column header to sort.",
        id="runs",
    )
    return write_index(
        out,
        "Lane keeping: " + experiment.road_label,
        intro=[line for line in header.splitlines() if line],
        tables=[table],
        figures=[(Path(p), "") for p in figures if Path(p).suffix.lower() == ".png"],
        videos=items,
        notes=notes,
    )


# -- sweeps ------------------------------------------------------------------------------------


def sweep_videos(
    out_dir: str | Path, *, fps: float = 25.0, progress: bool = False
) -> tuple[list[HtmlVideo], list[str]]:
    """Render the chosen runs of the sweep in ``out_dir`` (module docstring) to
    ``out_dir/videos/``; returns the videos and notes on what could not be rendered."""
    from prevlane.experiments.sweep import paired
    from prevlane.experiments.sweep.store import read_results
    from prevlane.experiments.sweep.worker import build_experiment, run_from_row, vehicle_model

    out = Path(out_dir)
    reason = _videos_unavailable()
    if reason is not None:
        return [], [f"Videos not rendered: {reason}."]
    frame = read_results(out)
    if "plant" in frame:
        frame = frame[frame["plant"] == "lane-keeping"]
    ok = frame[frame["status"] == "ok"] if "status" in frame else frame
    chosen: list[tuple[str, str, tuple[str, str], str]] = []  # (file, run id, filters, what)
    alone = ok[(ok["filter"] == "none") & ok["max_abs_y"].notna()] if "filter" in ok else ok[:0]
    if len(alone):
        row = alone.loc[alone["max_abs_y"].astype(float).idxmax()]
        chosen.append(
            (
                "worst_departure",
                row["run_id"],
                ("none", "prev"),
                f"worst departure of the legacy alone: max |y| = {float(row['max_abs_y']):.3g} m",
            )
        )
    if {"prev", "standard"} <= set(ok.get("filter", [])):
        diffs = paired.paired_differences(frame, "prev", "standard", "first_intervention_time")
        finite = diffs[diffs["diff"].map(math.isfinite)] if len(diffs) else diffs
        if len(finite):
            for label, index in (
                ("largest", finite["diff"].idxmax()),
                ("smallest", finite["diff"].idxmin()),
            ):
                row = finite.loc[index]
                chosen.append(
                    (
                        f"{label}_difference",
                        row["run_id_a"],
                        ("prev", "standard"),
                        f"{label} paired difference of the first intervention, Prev-CBF minus "
                        f"standard CBF: {row['diff']:+.3g} s",
                    )
                )
    notes = [] if chosen else ["No run to show in a video (no lane-keeping runs)."]
    by_id = ok.set_index("run_id")
    items = []
    done: dict[tuple[str, tuple[str, str]], HtmlVideo] = {}
    for stem, run_id, names, what in chosen:
        if (run_id, names) in done:  # the same run chosen twice
            continue
        row = by_id.loc[run_id].to_dict()
        row["run_id"] = run_id
        run = run_from_row(row)
        experiment = build_experiment(run)
        u_max = float(row["u_max"])
        if "standard" in names and experiment.a_max(u_max) <= 0.0:
            notes.append(f"{stem}: the standard CBF has no authority (a_max <= 0); no video.")
            continue
        video = _comparison_video(
            experiment,
            names,
            u_max,
            out / "videos" / f"{stem}.mp4",
            f"{what}; run {run_id}, road {experiment.road_label}, u_max = {u_max:g} rad",
            fps=fps,
            progress=progress,
            vehicle=vehicle_model(run),  # None: the linear plant
            model_margin=run.params.get("model_margin") or "none",
            curve_lateral_acceleration=run.params.get("curve_lateral_acceleration"),
        )
        done[(run_id, names)] = video
        items.append(video)
    return items, notes


def sweep_html(report: Any, *, videos: Sequence[HtmlVideo] = (), notes: Sequence[str] = ()) -> Path:
    """``index.html`` beside a sweep report (:class:`~experiments.sweep.report.Report`): the
    summary and paired tables, the figures (with their captions) and ``videos``."""
    import pandas as pd
    from prevlane.experiments.sweep.report import FIGURE_CAPTIONS, SUMMARY_MD_COLUMNS

    out = Path(report.out_dir)
    tables = []
    if report.summary_csv.is_file() and report.summary_csv.stat().st_size:
        summary = pd.read_csv(report.summary_csv)
        tables.append(
            HtmlTable(
                "Summary",
                summary.to_dict("records"),
                SUMMARY_MD_COLUMNS,
                note="One row per (condition, filter, u_max); summary.csv. Click a header to sort.",
                id="summary",
            )
        )
    if report.paired_table is not None:
        table = report.paired_table
        columns = [(c, c) for c in table.columns]
        tables.append(
            HtmlTable(
                "Paired comparisons",
                table.to_dict("records"),
                columns,
                note="Differences A - B of runs that differ only in the filter: median, 95 % "
                "bootstrap interval, sign test (paired.csv).",
                id="paired",
            )
        )
    figures = [(p, FIGURE_CAPTIONS.get(k, "")) for k, p in report.figures.items()]
    return write_index(
        out,
        f"Sweep report: {out.name}",
        intro=[f"{report.n_rows} stored runs; report.md holds the same in Markdown."],
        tables=tables,
        figures=figures,
        videos=videos,
        notes=notes,
    )
