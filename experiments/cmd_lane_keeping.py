"""``prevlane lane-keeping``: the paper's Section IV-B comparison on a generated or loaded road.

Runs the LQR alone, with the standard CBF and with the Prev-CBF (curvature preview) for each
input bound, prints the comparison table, writes records.jsonl (as runs finish), records.json
and four figures to --out.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from prevlane.experiments.cli_args import (
    KNOWLEDGE_FLAGS,
    LEGACY_FLAGS,
    add_float_options,
    add_results_arguments,
    add_road_arguments,
    add_run_arguments,
    add_setting_groups,
    add_timing_arguments,
    add_vector_option,
    defaults_of,
    given,
    given_options,
    lane_keeping_experiment,
    library_default,
    naming_flags,
    output_directory,
    print_results,
    run_options,
    run_recorded,
)

from prevlane.servo_filter import SERVO_FILTER


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    from prevlane.controllers.lqr import LqrWeights
    from prevlane.experiments.lane_keeping import FILTERS, MAX_DURATION, LaneKeepingExperiment

    default = defaults_of(LaneKeepingExperiment)  # what the options left unset (None) become
    lqr = LqrWeights()
    parser = subparsers.add_parser(
        "lane-keeping",
        help="paper IV-B: lane keeping with curvature preview, LQR alone vs standard CBF vs "
        "Prev-CBF",
        description=__doc__,
    )
    add_road_arguments(parser)
    add_float_options(parser, default, [("--v0", "v0", "speed (m/s)")])
    add_run_arguments(
        parser,
        default,
        (*FILTERS, SERVO_FILTER),
        "steering bounds (rad), one set of runs each; as in the paper's Fig. 3",
        "compositions to run for each bound: none (the LQR alone), standard (standard CBF), prev "
        "(sampled-data Prev-CBF), prev-ct (continuous-time Prev-CBF), mpc (MPC safety filter); "
        f"with a CommonRoad --plant also {SERVO_FILTER} (the Prev-CBF planning through the "
        "steering servo)",
    )
    add_timing_arguments(
        parser,
        default,
        f"simulated time (s) (default: the road's length / v0, at most {MAX_DURATION:g} s)",
    )
    add_float_options(parser, default, [("--preview-step", "preview_step", "preview step (s)")])
    add_setting_groups(parser)
    add_vector_option(
        parser,
        "--lqr-q",
        ("Q_Y", "Q_NU", "Q_PSI", "Q_R"),
        library_default("diagonal of the LQR weight Q for [y, nu, psi, r]", lqr.q),
    )
    add_float_options(parser, {"r": lqr.r}, [("--lqr-r", "r", "LQR input weight R")])
    for name, what in (("nu", "|nu| bound (m/s)"), ("r", "|r| bound (rad/s)")):
        parser.add_argument(
            f"--{name}-max",
            type=float,
            default=None,
            help=f"{what} of --f0-bound state-bounds (default: the largest of the LQR-alone run)",
        )
    add_results_arguments(
        parser,
        Path("results/lane-keeping"),
        "records and figures",
        figures="figures",
        html="also write --out/index.html: the table (sortable), the figures and side-by-side "
        "videos (LQR alone | Prev-CBF, Prev-CBF | standard CBF; needs highway-env), a "
        "self-contained folder",
    )
    parser.set_defaults(func=run)
    return parser


def header(experiment, scenario=None) -> str:
    """The lines printed above the table: road, v0, LQR weights and the F0 bound; with a
    CommonRoad plant (its :class:`~experiments.vehicle_study.VehicleScenario` ``scenario``) a
    line on the plant and the speed."""
    q = ", ".join(f"{v:g}" for v in experiment.lqr.q)
    bound = experiment.f0_bound
    if bound == "state-bounds":
        nu, r = experiment.state_bounds
        how = (
            f"state-bounds (nu_max = {nu:.4g} m/s, r_max = {r:.4g} rad/s, "
            f"r_d_max = {experiment.r_d_max:.4g} rad/s)"
        )
    elif bound == "trajectory":
        how = "trajectory (max |F0| of the LQR-alone run)"
    else:
        how = "given"
    if scenario is None:
        duration = experiment.config().n_steps * experiment.dt
    else:
        duration = scenario.timing.n_steps * scenario.dt
    return (
        f"Lane keeping (paper IV-B): road {experiment.road_label}, "
        f"{experiment.road_geometry.length:g} m; v0 = {experiment.v0:g} m/s; "
        f"dt = {experiment.dt:g} s, {duration:g} s; "
        f"preview {experiment.preview_horizon:g} s{knowledge_text(experiment)}; "
        f"alpha(h) = {experiment.alpha:g} h\n"
        f"LQR Q = diag({q}), R = {experiment.lqr.r:g}, K = "
        f"[{', '.join(f'{k:.4g}' for k in experiment.gain[0])}]; "
        f"F0 bound {how}: F0_max = {experiment.f0_max:.0f} N{legacy_text(experiment)}"
    ) + ("" if scenario is None else "\n" + plant_text(scenario))


def plant_text(scenario) -> str:
    """The plant line of :func:`header`: model, parameter set, friction, and the speed."""
    from prevlane.plants.vehicle import VEHICLES

    vehicle = scenario.vehicle
    text = (
        f"plant {vehicle.model} (CommonRoad, set {vehicle.vehicle} {VEHICLES[vehicle.vehicle]}, "
        f"friction {vehicle.friction:g}); the LQR and filters on the identified linear model"
    )
    profile = scenario.speed_profile
    if profile is None:
        return text + f" at {scenario.v0:g} m/s"
    return text + (
        f", scheduled over the measured speed; slowing for curves to "
        f"{scenario.curve_lateral_acceleration:g} m/s^2 (reference speed {profile.min_speed:.3g}"
        f" to {profile.cruise_speed:.3g} m/s)"
    )


def legacy_text(experiment) -> str:
    """The legacy driver and the initial state when not the defaults, for the header:
    ``; legacy hold (InattentiveDriver(onset=3 s, duration=2 s)); x0 = [0.4, 0, 0, 0]``."""
    text = ""
    if experiment.legacy_driver != "lqr":
        text += f"; legacy {experiment.legacy_driver} ({experiment.legacy!r})"
    if experiment.initial_state is not None:
        text += f"; x0 = [{', '.join(f'{v:g}' for v in experiment.initial_state)}]"
    return text


def knowledge_text(experiment) -> str:
    """What the filter knows besides the preview, for the header (empty when nothing is
    given): ``, |kappa| <= 0.0125 1/m, preview error 0.001 + 0.001 sigma 1/m, input delay
    0.1 s``."""
    parts = []
    if experiment.curvature_bound is not None:
        parts.append(f"|kappa| <= {experiment.curvature_bound:g} 1/m")
    if experiment.preview_error is not None:
        e0, e1 = experiment.preview_error
        parts.append(
            f"preview error {e0:g} + {e1:g} sigma 1/m (seed {experiment.preview_error_seed})"
        )
    if experiment.input_delay is not None:
        parts.append(f"input delay {experiment.input_delay:g} s")
    return "".join(f", {part}" for part in parts)


def run(args: argparse.Namespace) -> int:
    from prevlane.experiments.tables import lane_keeping_table

    lqr = given(q=None if args.lqr_q is None else tuple(args.lqr_q), r=args.lqr_r)
    from prevlane.experiments.vehicle_study import (
        composition_filters,
        run_vehicle_experiment,
        vehicle_options,
        vehicle_scenario,
    )

    vehicle, margin, curve = vehicle_options(args)
    asked = None if args.filters is None else tuple(dict.fromkeys(args.filters))
    if asked is not None:  # the experiment holds the compositions; prev-servo runs beside them
        args.filters = list(composition_filters(asked, vehicle))
    with naming_flags({**KNOWLEDGE_FLAGS, **LEGACY_FLAGS}):
        experiment = _experiment(args, lqr)
        scenario = None if vehicle is None else vehicle_scenario(experiment, vehicle, curve)
    out = output_directory(args.out)
    if vehicle is None:
        records, trajectories = run_recorded(experiment, out)
    else:
        names = experiment.filters if asked is None else asked
        pairs = [(name, u) for u in experiment.u_max_values for name in names]
        records, trajectories = run_recorded(
            experiment,
            out,
            run=lambda **kw: run_vehicle_experiment(
                experiment, vehicle, margin, scenario=scenario, pairs=pairs, **kw
            ),
        )
    figures = []
    if not args.no_figures:
        from prevlane.experiments.lane_figures import all_figures

        figures = all_figures(experiment, records, trajectories, out)
    page = None
    if args.html:
        from prevlane.experiments.html_report import lane_keeping_html

        page = lane_keeping_html(
            experiment,
            records,
            figures,
            out,
            header=header(experiment, scenario),
            vehicle=vehicle,
            model_margin=margin,
            curve_lateral_acceleration=curve,
        )
    status = print_results(
        records, out, figures, args.json, header(experiment, scenario), lane_keeping_table(records)
    )
    if page is not None and not args.json:
        print(f"html:    {page}")
    return status


def _experiment(args: argparse.Namespace, lqr: dict):
    """The experiment of the options given (the library fills in the rest)."""
    from prevlane.controllers.lqr import LqrWeights

    return lane_keeping_experiment(
        args,
        **run_options(args),
        **given_options(args, "preview_step", "nu_max", "r_max"),
        **given(lqr=LqrWeights(**lqr) if lqr else None),
    )
