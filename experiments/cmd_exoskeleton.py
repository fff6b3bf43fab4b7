"""``prevlane exoskeleton``: the paper's Section IV-A comparison, table, JSON and figures."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from experiments.cli_args import output_directory


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    from dataclasses import fields

    from experiments.exoskeleton import FILTERS, ExoskeletonExperiment

    default = {f.name: f.default for f in fields(ExoskeletonExperiment)}
    parser = subparsers.add_parser(
        "exoskeleton",
        help="paper IV-A: exoskeleton with torque preview, no filter vs standard CBF vs Prev-CBF",
        description=__doc__,
    )
    parser.add_argument(
        "--u-max",
        type=float,
        nargs="+",
        default=list(default["u_max_values"]),
        help="input bounds (N m), one set of runs each; as in the paper's Section IV-A",
    )
    parser.add_argument(
        "--filters",
        nargs="+",
        choices=FILTERS,
        default=list(default["filters"]),
        metavar="NAME",
        help="filters to run for each bound: none (no filter), standard (standard CBF), "
        "prev (Prev-CBF)",
    )
    parser.add_argument(
        "--alpha",
        type=float,
        default=default["alpha"],
        help="gain gamma of alpha(h) = gamma h (1/s)",
    )
    parser.add_argument("--dt", type=float, default=default["dt"], help="control period (s)")
    parser.add_argument(
        "--duration", type=float, default=default["duration"], help="simulated time (s)"
    )
    parser.add_argument(
        "--preview-horizon", type=float, default=default["preview_horizon"], help="preview (s)"
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("results/exoskeleton"),
        help="output directory for records and figures, created if missing",
    )
    parser.add_argument("--json", action="store_true", help="print the records as JSON")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from experiments.exo_figures import figure_interventions, figure_trajectories
    from experiments.exoskeleton import ExoskeletonExperiment
    from experiments.tables import exoskeleton_table

    experiment = ExoskeletonExperiment(
        u_max_values=tuple(args.u_max), filters=tuple(args.filters), alpha=args.alpha,
        dt=args.dt, duration=args.duration, preview_horizon=args.preview_horizon,
    )  # fmt: skip
    out = output_directory(args.out)
    partial = out / "records.jsonl"
    partial.write_text("")

    def progress(done: int, total: int) -> None:
        print(f"\r  run {done}/{total}", end="", file=sys.stderr, flush=True)

    records, trajectories = [], {}
    pairs = [(u, f) for u in experiment.u_max_values for f in experiment.filters]
    for i, (u_max, name) in enumerate(pairs):
        record, traj = experiment.run_one(name, u_max)
        records.append(record)
        with partial.open("a") as fh:  # results are kept as they come
            fh.write(json.dumps(record) + "\n")
        if traj is not None:
            trajectories[(name, u_max)] = traj
        progress(i + 1, len(pairs))
    print(file=sys.stderr)
    (out / "records.json").write_text(json.dumps(records, indent=1))
    figures = [
        figure_trajectories(trajectories, records, experiment.params.y_max,
                            out / "exo_trajectories.png"),
        figure_interventions(records, trajectories, out / "exo_interventions.png"),
    ]  # fmt: skip
    if args.json:
        print(json.dumps(records))
        return 0
    print(
        f"Exoskeleton (paper IV-A): tau_e = 0.43 sin(0.2 pi t), k = 0, from rest, "
        f"dt = {experiment.dt:g} s, {experiment.duration:g} s, alpha(h) = "
        f"{experiment.alpha:g} h, edot_max = {experiment.derived_edot_max:g} rad/s"
    )
    print(exoskeleton_table(records))
    print(f"records: {out / 'records.json'}")
    for path in figures:
        print(f"figure:  {path}")
    return 0
