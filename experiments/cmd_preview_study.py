"""``prevlane preview-study``: the value of preview, how much preview buys how much ``u_max``.

Over the default road and ``--roads`` seeded random roads (designed for ``--design-speed``,
whose minimum radius gives the curvature bound beyond the preview), for each preview horizon
``T_p``: the smallest steering bound at which the limited-preview Prev-CBF stays feasible and
safe (bisection to ``--resolution``), and at the common bound ``--u-max`` the intervention L1,
the first intervention time and the fraction of intervening steps; the standard CBF and the
full-preview Prev-CBF are the reference lines. Writes records.json (one record per road and
filter), prints the table (over the roads) and draws preview_study.png.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from prevlane.experiments.cli_args import (
    defaults_of,
    given,
    library_default,
    output_directory,
    print_results,
)


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    from prevlane.experiments.preview_study import PreviewStudy

    default = defaults_of(PreviewStudy)
    parser = subparsers.add_parser(
        "preview-study",
        help="the value of preview: smallest safe u_max and interventions against the preview "
        "horizon, limited-preview Prev-CBF vs standard CBF vs full preview",
        description=__doc__,
    )
    parser.add_argument(
        "--roads",
        type=int,
        default=None,
        metavar="N",
        help=library_default("random roads besides the default road", default["roads"]),
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=None,
        help=library_default("seed of the first random road", default["road_seed"]),
    )
    parser.add_argument(
        "--road-length",
        type=float,
        default=None,
        help=library_default("length of each random road (m)", default["road_length"]),
    )
    parser.add_argument(
        "--design-speed",
        type=float,
        default=None,
        help=library_default(
            "design speed of the roads (m/s); the curvature bound is 1 / R_min of it",
            default["design_speed"],
        ),
    )
    parser.add_argument(
        "--horizons",
        type=float,
        nargs="+",
        default=None,
        metavar="T_P",
        help=library_default("preview horizons (s)", default["horizons"]),
    )
    parser.add_argument(
        "--u-max",
        type=float,
        default=None,
        help=library_default("steering bound of the intervention metrics (rad)", default["u_max"]),
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        help="simulated time of every run (s) (default: each road's length / v0)",
    )
    parser.add_argument(
        "--resolution",
        type=float,
        default=None,
        help=library_default("resolution of the bisection on u_max (rad)", default["resolution"]),
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("results/preview-study"),
        help="output directory for records, table and figure, created if missing",
    )
    parser.add_argument("--no-figures", action="store_true", help="skip the figure")
    parser.add_argument("--json", action="store_true", help="print the records as JSON")
    parser.set_defaults(func=run)
    return parser


#: The study's parameter of each option, for the error messages.
FLAGS = {
    "roads": "--roads",
    "road_seed": "--seed",
    "road_length": "--road-length",
    "design_speed": "--design-speed",
    "horizons": "--horizons",
    "u_max": "--u-max",
    "resolution": "--resolution",
    "duration": "--duration",
}


def run(args: argparse.Namespace) -> int:
    from prevlane.experiments.cli_args import naming_flags
    from prevlane.experiments.preview_study import PreviewStudy, figure, summarise
    from prevlane.experiments.tables import preview_study_table

    with naming_flags(FLAGS):
        study = PreviewStudy(
            **given(
                roads=args.roads,
                road_seed=args.seed,
                road_length=args.road_length,
                design_speed=args.design_speed,
                horizons=None if args.horizons is None else tuple(args.horizons),
                u_max=args.u_max,
                resolution=args.resolution,
                duration=args.duration,
            )
        )
    out = output_directory(args.out)

    def progress(done: int, total: int) -> None:
        print(f"\r  road and filter {done}/{total}", end="", file=sys.stderr, flush=True)

    records = study.run(progress=progress)
    print(file=sys.stderr)
    (out / "records.json").write_text(json.dumps(records, indent=1))
    rows = summarise(records)
    table = preview_study_table(rows)
    (out / "table.txt").write_text(table + "\n")
    figures = [] if args.no_figures else [figure(rows, out / "preview_study.png")]
    header = (
        f"The value of preview: lane keeping at v0 = {study.v0:g} m/s on the default road and "
        f"{study.roads} random road(s) ({study.road_length:g} m, seeds from {study.road_seed}), "
        f"|kappa| <= K = 1/R_min({study.design_speed:g} m/s) = {study.curvature_bound:.5g} "
        f"1/m; u_max bisection to {study.resolution:g} rad"
    )
    return print_results(records, out, figures, args.json, header, table)
