"""``prevlane report DIR``: figures, summary tables and a Markdown report of a sweep.

Reads the results stored by ``prevlane sweep`` in ``DIR/runs/`` and writes
``DIR/figures/*.png`` (fraction safe and intervention L1 against u_max per filter, first
intervention and stopping-time distributions, filter compute time), ``DIR/summary.csv``,
``DIR/summary.md`` and ``DIR/report.md`` (which embeds the figures and links the videos found in
``DIR/videos/``). ``--video RUN_ID`` first renders ``DIR/videos/RUN_ID.mp4`` of that run with
``prevlane render`` (highway-env, offscreen). ``--html`` also writes ``DIR/index.html``: the
summary and paired tables (sortable), the figures and side-by-side videos of the chosen runs
(the worst departure of the legacy alone, the largest and smallest paired differences of the
first intervention), a self-contained folder.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from prevlane.experiments.cli_args import output_file


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "report",
        help="figures, summary table (CSV, Markdown) and report.md of a sweep directory",
        description=__doc__,
    )
    parser.add_argument("dir", type=Path, help="output directory of prevlane sweep")
    parser.add_argument("--pdf", action="store_true", help="also save the figures as PDF")
    parser.add_argument(
        "--title",
        default=None,
        help="title of report.md (default: Sweep report: NAME of the sweep)",
    )
    parser.add_argument(
        "--csv",
        type=Path,
        default=None,
        metavar="FILE",
        help="also write every stored row (one per run) to FILE as CSV (default: not written)",
    )
    parser.add_argument(
        "--video",
        action="append",
        default=None,
        metavar="RUN_ID",
        help="render DIR/videos/RUN_ID.mp4 of a lane-keeping run with prevlane "
        "render first (repeatable; needs highway-env) (default: no video)",
    )
    parser.add_argument(
        "--fps", type=float, default=25.0, help="frames per second of --video and --html videos"
    )
    parser.add_argument(
        "--html",
        action="store_true",
        help="also write DIR/index.html with the tables, figures and videos of the chosen runs",
    )
    parser.add_argument(
        "--no-videos",
        action="store_true",
        help="with --html: no videos (the page shows the tables and figures only)",
    )
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from prevlane.experiments.sweep.report import build_report
    from prevlane.experiments.sweep.store import read_results

    from prevlane.errors import ConfigurationError, PrevlaneRuntimeError

    if not (args.dir / "runs").is_dir():
        raise ConfigurationError(
            f"{str(args.dir)!r} holds no sweep results (no {str(args.dir / 'runs')!r}; run "
            f"prevlane sweep SPEC --out {args.dir})"
        )
    if args.csv is not None:
        output_file(args.csv, "--csv")
    if not (math.isfinite(args.fps) and args.fps > 0):
        raise ConfigurationError(f"--fps must be a finite number > 0, got {args.fps}")
    if args.no_videos and not args.html:
        raise ConfigurationError("--no-videos applies to --html only; add --html or drop it")
    html_videos, html_notes = [], []
    if args.html and not args.no_videos:
        from prevlane.experiments.html_report import sweep_videos

        html_videos, html_notes = sweep_videos(args.dir, fps=args.fps)
    if args.video:
        from prevlane.experiments.sweep.report import render_run_videos

        try:
            for path in render_run_videos(args.dir, args.video, fps=args.fps):
                print(f"video:   {path}")
        # render_run_videos raises these plain types for a run id that is not stored, a run
        # that cannot be rendered and a missing highway-env or ffmpeg
        except LookupError as exc:
            raise ConfigurationError(f"--video: {exc.args[0] if exc.args else exc}") from None
        except RuntimeError as exc:
            if isinstance(exc, PrevlaneRuntimeError):
                raise
            raise PrevlaneRuntimeError(f"--video: {exc}") from None
    report = build_report(args.dir, pdf=args.pdf, title=args.title)
    if args.html:
        from prevlane.experiments.html_report import sweep_html

        page = sweep_html(report, videos=html_videos, notes=html_notes)
        print(f"html:    {page}")
    if args.csv is not None:
        read_results(args.dir).to_csv(args.csv, index=False)
        print(f"rows:    {args.csv}")
    print(f"report:  {report.report} ({report.n_rows} runs)")
    print(f"summary: {report.summary_csv}, {report.summary_md}")
    for path in report.figures.values():
        print(f"figure:  {path}")
    for path in report.videos:
        print(f"video:   {path}")
    return 0
