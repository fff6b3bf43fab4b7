"""``prevlane lane-keeping``: the paper's Section IV-B comparison on a generated or loaded road.

Runs the LQR alone, with the standard CBF and with the Prev-CBF (curvature preview) for each
input bound, prints the comparison table, writes records.jsonl (as runs finish), records.json
and four figures to --out.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from experiments.cli_args import add_barrier_arguments, add_road_arguments, output_directory


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    from dataclasses import fields

    from controllers.lqr import LqrWeights
    from experiments.lane_keeping import FILTERS, MAX_DURATION, LaneKeepingExperiment

    default = {f.name: f.default for f in fields(LaneKeepingExperiment)}
    lqr = LqrWeights()
    parser = subparsers.add_parser(
        "lane-keeping",
        help="paper IV-B: lane keeping with curvature preview, LQR alone vs standard CBF vs "
        "Prev-CBF",
        description=__doc__,
    )
    add_road_arguments(parser)
    parser.add_argument("--v0", type=float, default=default["v0"], help="speed (m/s)")
    parser.add_argument(
        "--u-max",
        type=float,
        nargs="+",
        default=list(default["u_max_values"]),
        help="steering bounds (rad), one set of runs each; as in the paper's Fig. 3",
    )
    parser.add_argument(
        "--filters",
        nargs="+",
        choices=FILTERS,
        default=list(default["filters"]),
        metavar="NAME",
        help="compositions to run for each bound: none (the LQR alone), standard (standard "
        "CBF), prev (sampled-data Prev-CBF), prev-ct (continuous-time Prev-CBF)",
    )
    add_barrier_arguments(parser)
    parser.add_argument("--dt", type=float, default=default["dt"], help="control period (s)")
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        help=f"simulated time (s) (default: the road's length / v0, at most {MAX_DURATION:g} s)",
    )
    parser.add_argument(
        "--preview-horizon", type=float, default=default["preview_horizon"], help="preview (s)"
    )
    parser.add_argument(
        "--preview-step", type=float, default=default["preview_step"], help="preview step (s)"
    )
    parser.add_argument(
        "--lqr-q",
        type=float,
        nargs=4,
        default=list(lqr.q),
        metavar=("Q_Y", "Q_NU", "Q_PSI", "Q_R"),
        help="diagonal of the LQR weight Q for [y, nu, psi, r]",
    )
    parser.add_argument("--lqr-r", type=float, default=lqr.r, help="LQR input weight R")
    for name, what in (("nu", "|nu| bound (m/s)"), ("r", "|r| bound (rad/s)")):
        parser.add_argument(
            f"--{name}-max",
            type=float,
            default=None,
            help=f"{what} of --f0-bound state-bounds (default: the largest of the LQR-alone run)",
        )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("results/lane-keeping"),
        help="output directory for records and figures, created if missing",
    )
    parser.add_argument("--no-figures", action="store_true", help="skip the figures")
    parser.add_argument("--json", action="store_true", help="print the records as JSON")
    parser.set_defaults(func=run)
    return parser


def header(experiment) -> str:
    """The line printed above the table: road, v0, LQR weights and the F0 bound."""
    q = ", ".join(f"{v:g}" for v in experiment.lqr.q)
    bound = experiment.f0_bound
    if bound == "state-bounds":
        nu, r = experiment.state_bounds
        how = (f"state-bounds (nu_max = {nu:.4g} m/s, r_max = {r:.4g} rad/s, "
               f"r_d_max = {experiment.r_d_max:.4g} rad/s)")  # fmt: skip
    elif bound == "trajectory":
        how = "trajectory (max |F0| of the LQR-alone run)"
    else:
        how = "given"
    return (
        f"Lane keeping (paper IV-B): road {experiment.road_label}, "
        f"{experiment.road_geometry.length:g} m; v0 = {experiment.v0:g} m/s; "
        f"dt = {experiment.dt:g} s, {experiment.config().n_steps * experiment.dt:g} s; "
        f"preview {experiment.preview_horizon:g} s; alpha(h) = {experiment.alpha:g} h\n"
        f"LQR Q = diag({q}), R = {experiment.lqr.r:g}, K = "
        f"[{', '.join(f'{k:.4g}' for k in experiment.gain[0])}]; "
        f"F0 bound {how}: F0_max = {experiment.f0_max:.0f} N"
    )


def run(args: argparse.Namespace) -> int:
    from controllers.lqr import LqrWeights
    from experiments.lane_keeping import LaneKeepingExperiment
    from experiments.tables import lane_keeping_table

    experiment = LaneKeepingExperiment(
        road=args.road, road_seed=args.seed,
        road_params=dict(args.road_param) if args.road_param else None,
        road_file=None if args.road_file is None else str(args.road_file),
        v0=args.v0, u_max_values=tuple(args.u_max), filters=tuple(args.filters),
        alpha=args.alpha, dt=args.dt, duration=args.duration,
        preview_horizon=args.preview_horizon, preview_step=args.preview_step,
        lqr=LqrWeights(q=tuple(args.lqr_q), r=args.lqr_r),
        f0_bound=args.f0_bound, nu_max=args.nu_max, r_max=args.r_max,
    )  # fmt: skip
    out = output_directory(args.out)
    partial = out / "records.jsonl"
    partial.write_text("")

    def on_record(record: dict) -> None:
        with partial.open("a") as fh:  # results are kept as they come
            fh.write(json.dumps(record) + "\n")

    def progress(done: int, total: int) -> None:
        print(f"\r  run {done}/{total}", end="", file=sys.stderr, flush=True)

    records, trajectories = experiment.run(progress=progress, on_record=on_record)
    print(file=sys.stderr)
    (out / "records.json").write_text(json.dumps(records, indent=1))
    figures = []
    if not args.no_figures:
        from experiments.lane_figures import all_figures

        figures = all_figures(experiment, records, trajectories, out)
    if args.json:
        print(json.dumps(records))
        return 0
    print(header(experiment))
    print(lane_keeping_table(records))
    print(f"records: {out / 'records.json'}")
    for path in figures:
        print(f"figure:  {path}")
    return 0
