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
    add_float_options,
    add_results_arguments,
    defaults_of,
    flags_for,
    given,
    given_options,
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
    add_float_options(
        parser,
        default,
        [
            ("--road-length", "road_length", "length of each random road (m)"),
            (
                "--design-speed",
                "design_speed",
                "design speed of the roads (m/s); the curvature bound is 1 / R_min of it",
            ),
        ],
    )
    parser.add_argument(
        "--horizons",
        type=float,
        nargs="+",
        default=None,
        metavar="T_P",
        help=library_default("preview horizons (s)", default["horizons"]),
    )
    add_float_options(
        parser, default, [("--u-max", "u_max", "steering bound of the intervention metrics (rad)")]
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        help="simulated time of every run (s) (default: each road's length / v0)",
    )
    add_float_options(
        parser,
        default,
        [("--resolution", "resolution", "resolution of the bisection on u_max (rad)")],
    )
    add_results_arguments(
        parser, Path("results/preview-study"), "records, table and figure", figures="figure"
    )
    parser.set_defaults(func=run)
    return parser


#: The options named as the study's parameters.
OPTIONS = ("roads", "road_length", "design_speed", "horizons", "u_max", "resolution", "duration")

#: The study's parameter of each option, for the error messages.
FLAGS = flags_for(*OPTIONS, road_seed="--seed")


def run(args: argparse.Namespace) -> int:
    from prevlane.experiments.cli_args import naming_flags
    from prevlane.experiments.preview_study import PreviewStudy, figure, summarise
    from prevlane.experiments.tables import preview_study_table

    with naming_flags(FLAGS):
        study = PreviewStudy(
            **given(road_seed=args.seed),
            **given_options(args, *OPTIONS),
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
