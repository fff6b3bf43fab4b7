"""``prevlane render``: an offscreen mp4 of the lane-keeping scene (highway-env) with overlays.

The LQR of the lane-keeping experiment drives ``prevlane/LaneKeeping-v0``, alone or through the
safety-filter wrapper, on the same road with the same parameters as ``prevlane lane-keeping``
(so the video shows exactly what the table measured). Overlays: the corridor ``|y| <= y_max``,
the preview window on the road ahead, the ego's trail and a HUD (time, y, steering, u - k, h,
stopping time, "FILTER ACTIVE"). ``--side-by-side`` puts one panel per filter in one video (default
``none prev``: LQR alone | LQR + Prev-CBF, same road, same time). Without it, one video per
filter (``FILE-<filter>.mp4`` when there are several). H.264 (yuv420p) in an .mp4, streamed to
ffmpeg; no display needed. ``--duration D`` simulates D s (D / dt steps) and writes D * fps
frames, frame j showing t = j / fps. ``--plant st|std|mb`` (with ``--vehicle N``,
``--friction MU``, ``--model-margin none|auto|M``) drives a CommonRoad vehicle instead of the
linear bicycle, as ``prevlane lane-keeping`` does: the ego is drawn from the vehicle's own global
pose and heading, and each panel is the run ``prevlane lane-keeping`` with the same flags
measures.

Example (15 s of the default road, side by side, next to the lane-keeping records)::

    prevlane render --side-by-side --duration 15 --out results/lane-keeping/lane-keeping.mp4
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from prevlane.experiments.cli_args import (
    add_float_options,
    add_road_arguments,
    add_setting_groups,
    add_timing_arguments,
    defaults_of,
    given,
    lane_keeping_experiment,
    naming_flags,
)
from prevlane.experiments.run_videos import PANEL_LABELS

#: Default ``--out``: next to the records of ``prevlane lane-keeping`` (its default ``--out``).
DEFAULT_OUT = Path("results/lane-keeping/lane-keeping.mp4")


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be WIDTHxHEIGHT (px), got {text!r}") from None
    if w < 16 or h < 16 or w % 2 or h % 2:
        raise argparse.ArgumentTypeError(f"size must be even and >= 16x16 px, got {text!r}")
    return w, h


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    from prevlane.experiments.lane_keeping import LaneKeepingExperiment

    from prevlane.plants.bicycle import DEFAULT_U_MAX

    # options not given stay None: the experiment and the environment fill in their defaults
    default = {**defaults_of(LaneKeepingExperiment), "u_max": DEFAULT_U_MAX}
    parser = subparsers.add_parser(
        "render",
        help="offscreen mp4 of the highway-env lane-keeping scene (LQR alone / with filters)",
        description=__doc__,
    )
    road = add_road_arguments(parser, seed_help="seed of a random road (and of the traffic)")
    road.add_argument("--lanes", type=int, default=None, help="number of lanes (default: road's)")
    road.add_argument(
        "--traffic",
        type=int,
        default=None,
        help="IDM vehicles on the other lanes (needs --lanes >= 2) (default: none)",
    )
    add_float_options(
        parser,
        default,
        [("--v0", "v0", "speed (m/s)"), ("--u-max", "u_max", "steering bound (rad)")],
    )
    parser.add_argument(
        "--filters",
        nargs="+",
        default=None,
        choices=tuple(PANEL_LABELS),
        help="compositions to show (default: none prev with --side-by-side, else prev)",
    )
    add_timing_arguments(
        parser, default, "simulated time and video length (s) (default: the road's length / v0)"
    )
    add_setting_groups(parser)
    parser.add_argument("--fps", type=float, default=25.0, help="frames per second, default 25")
    parser.add_argument(
        "--departure-warning",
        action="store_true",
        help="compute the early departure warning at every step (up to a feasibility LP "
        "each; env config key departure_warning) for the HUD",
    )
    parser.add_argument(
        "--size",
        type=_size,
        default=(1280, 720),
        metavar="WxH",
        help="video size (px), default 1280x720 (split between panels)",
    )
    parser.add_argument(
        "--side-by-side",
        action="store_true",
        help="one video with a panel per filter (default none | prev)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_OUT,
        help="output file (.mp4), default %(default)s",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    """Check the arguments, render, print one line per video and per panel. Bad arguments raise
    :class:`prevlane.errors.ConfigurationError` before anything is simulated (the ``prevlane``
    entry point prints them as one line, exit status 2)."""
    import numpy as np
    from prevlane.experiments.vehicle_study import (
        composition_filters,
        vehicle_options,
        vehicle_scenario,
    )

    from prevlane.envs.video import check_mp4_path
    from prevlane.errors import ConfigurationError
    from prevlane.plants.bicycle import DEFAULT_U_MAX

    filters = args.filters or (["none", "prev"] if args.side_by_side else ["prev"])
    check_mp4_path(args.out, "--out")
    vehicle, margin, curve = vehicle_options(args)
    if not (math.isfinite(args.fps) and args.fps > 0):
        raise ConfigurationError(f"--fps must be a finite number > 0, got {args.fps}")
    with naming_flags():
        if args.u_max is not None:
            u_max_values = (args.u_max,)
        else:  # a scenario's own bound, else the library's default steering bound
            u_max_values = None if args.scenario is not None else (DEFAULT_U_MAX,)
        compositions = composition_filters(filters, vehicle)
        experiment = lane_keeping_experiment(
            args, **given(u_max_values=u_max_values, filters=compositions)
        )
        if vehicle is not None:  # the options a vehicle plant does not take, before any work
            vehicle_scenario(experiment, vehicle, curve)
    results = render_videos(
        experiment,
        filters,
        args,
        vehicle=vehicle,
        model_margin=margin,
        curve_lateral_acceleration=curve,
    )
    y_max = experiment.params.y_max
    for result in results:
        w, h = result["size"]
        print(
            f"video: {result['path']} ({result['frames']} frames, {w}x{h}, "
            f"{result['fps']:g} fps, H.264 yuv420p)"
        )
        for name, infos in zip(result["filters"], result["infos"], strict=True):
            ys = np.array([i["y"] for i in infos])
            active = sum(bool(i.get("intervened")) for i in infos[1:])
            print(
                f"  {name:<8} max|y| = {np.max(np.abs(ys)):.3f} m (y_max = {y_max:g}), "
                f"filter active in {active} of {len(infos) - 1} steps"
            )
    return 0


def render_videos(
    experiment,
    filters: list[str],
    args: argparse.Namespace,
    *,
    vehicle=None,
    model_margin="none",
    curve_lateral_acceleration=None,
) -> list[dict]:
    """Render the requested videos; returns :func:`prevlane.envs.video.record`'s results.
    Each panel is :func:`prevlane.experiments.run_videos.experiment_panel`: the run the
    experiment's table measures, with its own copy of the legacy driver; ``vehicle`` (a
    :class:`prevlane.plants.vehicle.VehicleModel`, None: the linear plant) and
    ``model_margin`` and ``curve_lateral_acceleration`` as that function takes them."""
    from prevlane.experiments.run_videos import experiment_panel, panel_duration

    from prevlane.envs.video import record

    u_max = float(experiment.u_max_values[0])
    duration = panel_duration(experiment, vehicle, curve_lateral_acceleration)
    width, height = args.size
    scene = given(lanes=args.lanes, traffic=args.traffic)

    def panel(name: str, panel_width: int):
        made = experiment_panel(
            experiment,
            name,
            u_max,
            panel_width,
            height,
            seed=0 if args.seed is None else args.seed,
            departure_warning=args.departure_warning,
            scene=scene,
            vehicle=vehicle,
            model_margin=model_margin,
            curve_lateral_acceleration=curve_lateral_acceleration,
        )
        a_max = getattr(made.env, "a_max", None)
        if name == "standard" and a_max is not None and a_max <= 0.0:
            print(
                f"prevlane render: note: the standard CBF has a_max = {a_max:.3g} "
                "m/s^2 <= 0 at this u_max (infeasible: it brakes at every step)",
                file=sys.stderr,
            )
        return made

    out = Path(args.out)
    jobs: list[tuple[Path, list[str]]] = []
    if args.side_by_side or len(filters) == 1:
        jobs.append((out, list(filters)))
    else:
        jobs += [(out.with_name(f"{out.stem}-{name}{out.suffix}"), [name]) for name in filters]
    results = []
    for path, names in jobs:
        panel_width = (width // len(names)) // 2 * 2
        panels = [panel(name, panel_width) for name in names]
        try:
            result = record(
                panels,
                path,
                duration=duration,
                fps=args.fps,
                progress=not args.no_progress,
                description=f"render {path.name}",
            )
        finally:
            for p in panels:
                p.env.close()
        result["filters"] = names
        results.append(result)
    return results
