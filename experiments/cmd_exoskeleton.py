"""``prevlane exoskeleton``: the paper's Section IV-A comparison, table, JSON and figures."""

from __future__ import annotations

import argparse
from pathlib import Path

from prevlane.experiments.cli_args import (
    add_float_options,
    add_results_arguments,
    add_run_arguments,
    defaults_of,
    given_options,
    output_directory,
    print_results,
    run_options,
    run_recorded,
)


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    from prevlane.experiments.exoskeleton import FILTERS, ExoskeletonExperiment

    default = defaults_of(ExoskeletonExperiment)  # what the options left unset (None) become
    parser = subparsers.add_parser(
        "exoskeleton",
        help="paper IV-A: exoskeleton with torque preview, no filter vs standard CBF vs Prev-CBF "
        "(vs MPC)",
        description=__doc__,
    )
    add_run_arguments(
        parser,
        default,
        FILTERS,
        "input bounds (N m), one set of runs each; as in the paper's Section IV-A",
        "filters to run for each bound: none (no filter), standard (standard CBF), prev "
        "(Prev-CBF), mpc (MPC safety filter; slow at the 1 ms period)",
    )
    add_float_options(
        parser,
        default,
        [
            ("--alpha", "alpha", "gain gamma of alpha(h) = gamma h (1/s)"),
            ("--dt", "dt", "control period (s)"),
            ("--duration", "duration", "simulated time (s)"),
            ("--preview-horizon", "preview_horizon", "preview (s)"),
        ],
    )
    add_results_arguments(parser, Path("results/exoskeleton"), "records and figures")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from prevlane.experiments.exo_figures import figure_interventions, figure_trajectories
    from prevlane.experiments.exoskeleton import ExoskeletonExperiment
    from prevlane.experiments.tables import exoskeleton_table

    experiment = ExoskeletonExperiment(
        **run_options(args),
        **given_options(args, "alpha", "dt", "duration", "preview_horizon"),
    )
    out = output_directory(args.out)
    records, trajectories = run_recorded(experiment, out)
    figures = [
        figure_trajectories(
            trajectories, records, experiment.params.y_max, out / "exo_trajectories.png"
        ),
        figure_interventions(records, trajectories, out / "exo_interventions.png"),
    ]
    header = (
        f"Exoskeleton (paper IV-A): tau_e = 0.43 sin(0.2 pi t), k = 0, from rest, "
        f"dt = {experiment.dt:g} s, {experiment.duration:g} s, alpha(h) = "
        f"{experiment.alpha:g} h, edot_max = {experiment.derived_edot_max:g} rad/s"
    )
    return print_results(records, out, figures, args.json, header, exoskeleton_table(records))
