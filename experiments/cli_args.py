"""Argument types, help formatting and output paths shared by the ``prevlane`` subcommands."""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from prevlane.errors import ConfigurationError

#: reST inline literals of the module docstrings used as descriptions: ``x``.
_LITERAL = re.compile(r"``(.+?)``", re.DOTALL)


def plain_text(text: str) -> str:
    """``text`` with reST inline literals (double backquotes) and literal-block markers (a
    closing ``::``) shown plainly, for the terminal."""
    return re.sub(r"::$", ":", _LITERAL.sub(r"\1", text), flags=re.MULTILINE)


def default_text(value: object) -> str:
    """A default as it is typed on the command line: ``20`` (not ``20.0``), lists as their
    space-separated items, paths as themselves."""
    if isinstance(value, list | tuple):
        return " ".join(default_text(v) for v in value)
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def library_default(text: str, value: object) -> str:
    """The help ``text`` of an option that defaults to "not given" (None), ending with the
    default the library fills in: ``"speed (m/s) (default: 20)"``."""
    return f"{text} (default: {default_text(value)})"


def defaults_of(parameters: type) -> dict[str, object]:
    """The default of each field of the dataclass ``parameters`` (an experiment), which the
    options of a command leave to it."""
    from dataclasses import fields

    return {f.name: f.default for f in fields(parameters)}


def given(**options: object) -> dict[str, object]:
    """The options given on the command line (not None), as keyword arguments for the library,
    which fills in the others."""
    return {name: value for name, value in options.items() if value is not None}


def given_options(args: argparse.Namespace, *names: str) -> dict[str, object]:
    """:func:`given` of the options ``names`` of ``args``, each the parameter of the same name
    (lists of values as tuples)."""
    values = {name: getattr(args, name) for name in names}
    return given(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


def flags_for(*names: str, **flags: str) -> dict[str, str]:
    """The flag of each parameter: ``--`` and the name with dashes (``input_delay``:
    ``--input-delay``), or the one given in ``flags`` (name: flag)."""
    return {**{name: "--" + name.replace("_", "-") for name in names}, **flags}


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """The help of every ``prevlane`` command.

    Descriptions keep their line breaks (they are the modules' docstrings), reST markup shows
    plainly, and the help of an option that takes a value and has a default ends with
    ``(default: VALUE)`` unless it already speaks of its default. An option whose default is
    None must say in its help what is used when it is not given (``tests/test_cli.py`` checks).
    """

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        return super()._fill_text(plain_text(text), width, indent)

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if (
            action.option_strings
            and action.nargs != 0
            and action.default is not None
            and action.default is not argparse.SUPPRESS
            and "default" not in text
        ):
            text += " (default: %(default)s)"
        return text

    def _expand_help(self, action: argparse.Action) -> str:
        shown = argparse.Namespace(**vars(action))  # a copy: the parser keeps the real default
        if shown.default is not None and shown.default is not argparse.SUPPRESS:
            shown.default = default_text(shown.default)
        return plain_text(super()._expand_help(shown))


def _make_directory(path: Path) -> str | None:
    """Create the directory ``path`` (and its parents) if missing; what prevents it, or None."""
    if path.exists() and not path.is_dir():
        return "it is a file"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return exc.strerror or str(exc)
    return None


def output_directory(path: Path, option: str = "--out") -> Path:
    """Create the directory ``path`` of ``option`` (and its parents) if missing; raise
    :class:`ConfigurationError` naming the option when it cannot be a directory."""
    problem = _make_directory(path)
    if problem is not None:
        raise ConfigurationError(
            f"{option} must be a directory that exists or can be created, got {str(path)!r} "
            f"({problem})"
        )
    return path


def output_file(path: Path, option: str) -> Path:
    """Make sure the file ``path`` of ``option`` can be written before any work starts: not a
    directory, in a directory that exists or is created now."""
    problem = "it is a directory" if path.is_dir() else None
    if problem is None:
        problem = _make_directory(path.parent)
        problem = None if problem is None else f"{str(path.parent)!r}: {problem}"
    if problem is not None:
        raise ConfigurationError(
            f"{option} must be a file in a directory that exists or can be created, got "
            f"{str(path)!r} ({problem})"
        )
    return path


def run_recorded(experiment: Any, out: Path, run: Any = None) -> tuple[list[dict], dict]:
    """``experiment.run()`` (or ``run(progress=..., on_record=...)``, which may ignore them)
    writing records.jsonl in ``out`` as the runs finish (kept if a later run fails) and
    records.json at the end, with the progress on stderr; returns its records and
    trajectories."""
    partial = out / "records.jsonl"
    partial.write_text("")

    def on_record(record: dict) -> None:
        with partial.open("a") as fh:
            fh.write(json.dumps(record) + "\n")

    def progress(done: int, total: int) -> None:
        print(f"\r  run {done}/{total}", end="", file=sys.stderr, flush=True)

    run = experiment.run if run is None else run
    records, trajectories = run(progress=progress, on_record=on_record)
    print(file=sys.stderr)
    (out / "records.json").write_text(json.dumps(records, indent=1))
    return records, trajectories


def print_results(
    records: list[dict], out: Path, figures: list[Path], as_json: bool, *text: str
) -> int:
    """The records as JSON (``as_json``), or ``text`` (header, table), the records file and the
    figures; the exit status 0."""
    if as_json:
        print(json.dumps(records))
        return 0
    for block in text:
        print(block)
    print(f"records: {out / 'records.json'}")
    for path in figures:
        print(f"figure:  {path}")
    return 0


def road_param(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` of ``--road-param``; the value is a float when it reads as one."""
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"road parameter must be KEY=VALUE, got {text!r}")
    key, value = text.split("=", 1)
    try:
        parsed: object = float(value)
    except ValueError:
        parsed = value
    return key.strip(), parsed


def add_road_arguments(
    parser: argparse.ArgumentParser,
    seed_help: str = "seed (an int >= 0) of --road random, which needs one; the other roads "
    "take none",
) -> argparse._ArgumentGroup:
    """The ``road`` group (``--road``, ``--seed``, ``--road-param``, ``--road-file``) of the
    lane-keeping commands; returned so that a command can add its own road options."""
    from prevlane.roads import ROAD_GENERATORS
    from prevlane.roads.defaults import DEFAULT_ROAD

    road = parser.add_argument_group("road")
    road.add_argument(
        "--road",
        default=None,
        metavar="NAME",
        help=f"road generator: {', '.join(sorted(ROAD_GENERATORS))} (default: {DEFAULT_ROAD})",
    )
    road.add_argument(
        "--seed",
        type=int,
        default=None,
        help=f"{seed_help} (default: not given)",
    )
    road.add_argument(
        "--road-param",
        type=road_param,
        action="append",
        default=None,
        metavar="KEY=VALUE",
        help="generator parameter (repeatable); replaces the built-in parameters (default: the "
        "built-in parameters of the generator, roads.defaults.ROAD_DEFAULTS)",
    )
    road.add_argument(
        "--road-file",
        type=Path,
        default=None,
        help="JSON road file to drive instead of a generated road (default: not given)",
    )
    return road


def add_float_options(
    parser: argparse.ArgumentParser,
    defaults: Mapping[str, object],
    options: Iterable[tuple[str, str, str]],
) -> None:
    """An option taking one float for each ``(option, field, help)``, not given by default; its
    help ends with ``defaults[field]``, the library's default."""
    for option, name, what in options:
        parser.add_argument(
            option, type=float, default=None, help=library_default(what, defaults[name])
        )


def add_vector_option(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    option: str,
    components: tuple[str, ...],
    help: str,
) -> None:
    """An option taking one float per name of ``components`` (its metavar), not given by
    default."""
    parser.add_argument(
        option, type=float, nargs=len(components), default=None, metavar=components, help=help
    )


def add_timing_arguments(
    parser: argparse.ArgumentParser, defaults: Mapping[str, object], duration_help: str
) -> None:
    """The barrier settings (:func:`add_barrier_arguments`), ``--dt``, ``--duration`` and
    ``--preview-horizon`` of the lane-keeping commands, not given by default (``defaults``: the
    experiment's)."""
    add_barrier_arguments(parser)
    add_float_options(parser, defaults, [("--dt", "dt", "control period (s)")])
    parser.add_argument("--duration", type=float, default=None, help=duration_help)
    add_float_options(parser, defaults, [("--preview-horizon", "preview_horizon", "preview (s)")])


def add_results_arguments(
    parser: argparse.ArgumentParser,
    out: Path,
    contents: str,
    figures: str | None = None,
    **switches: str,
) -> None:
    """``--out`` (the directory of ``contents``, default ``out``), ``--no-figures`` (skip the
    ``figures``) unless None, a flag ``--NAME`` for each of ``switches`` (name: help), then
    ``--json`` of the experiment commands."""
    parser.add_argument(
        "--out",
        type=Path,
        default=out,
        help=f"output directory for {contents}, created if missing",
    )
    if figures is not None:
        parser.add_argument("--no-figures", action="store_true", help=f"skip the {figures}")
    for name, text in switches.items():
        parser.add_argument(f"--{name}", action="store_true", help=text)
    parser.add_argument("--json", action="store_true", help="print the records as JSON")


def add_run_arguments(
    parser: argparse.ArgumentParser,
    defaults: Mapping[str, object],
    filters: Sequence[str],
    bounds_help: str,
    filters_help: str,
) -> None:
    """``--u-max`` (one set of runs per bound) and ``--filters`` of the experiment commands; not
    given: the experiment's ``defaults["u_max_values"]`` and ``defaults["filters"]``."""
    parser.add_argument(
        "--u-max",
        type=float,
        nargs="+",
        default=None,
        help=library_default(bounds_help, defaults["u_max_values"]),
    )
    parser.add_argument(
        "--filters",
        nargs="+",
        choices=filters,
        default=None,
        metavar="NAME",
        help=library_default(filters_help, defaults["filters"]),
    )


def run_options(args: argparse.Namespace) -> dict[str, object]:
    """``u_max_values`` and ``filters`` of :func:`add_run_arguments`, where given."""
    return given(
        u_max_values=None if args.u_max is None else tuple(args.u_max),
        filters=None if args.filters is None else tuple(args.filters),
    )


def add_barrier_arguments(parser: argparse.ArgumentParser) -> None:
    """``--alpha`` and ``--f0-bound``, the barrier settings of the lane-keeping commands (not
    given: the experiment's defaults)."""
    from prevlane.controllers.f0_bound import DEFAULT_F0_BOUND

    from prevlane.classk import DEFAULT_GAMMA

    parser.add_argument(
        "--alpha",
        type=float,
        default=None,
        help=library_default("gain gamma of alpha(h) = gamma h (1/s)", DEFAULT_GAMMA),
    )
    parser.add_argument(
        "--f0-bound",
        default=None,
        help=library_default(
            "standard CBF bound on |F0|: state-bounds, trajectory or a number (N)", DEFAULT_F0_BOUND
        ),
    )


def road_options(args: argparse.Namespace) -> dict[str, object]:
    """The road keys of the ``road`` group (:func:`add_road_arguments`) that were given."""
    return given(
        road=args.road,
        road_seed=args.seed,
        road_params=dict(args.road_param) if args.road_param else None,
        road_file=None if args.road_file is None else str(args.road_file),
    )


#: The flag of each setting of what the filter knows (:mod:`controllers.knowledge`).
KNOWLEDGE_FLAGS: Mapping[str, str] = flags_for(
    "curvature_bound", "preview_error", "preview_error_seed", "input_delay"
)


def add_knowledge_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``knowledge`` group of the lane-keeping commands: what the Prev-CBF knows of the road
    and the actuator (:mod:`controllers.knowledge`), each not given by default."""
    group = parser.add_argument_group(
        "what the filter knows",
        "a curvature bound, a preview error or an input delay makes prev the Prev-CBF for a "
        "limited, inexact preview and a delayed input (docs/limited_preview.md)",
    )
    group.add_argument(
        "--curvature-bound",
        type=float,
        default=None,
        metavar="K",
        help="|kappa| <= K on the whole road (1/m): beyond --preview-horizon prev knows only "
        "r_d in v0 [-K, K]; at least the road's max |kappa| (default: not given: prev knows "
        "nothing beyond the preview)",
    )
    group.add_argument(
        "--preview-error",
        type=float,
        nargs="+",
        default=None,
        metavar="E",
        help="E0 [E1]: the previewed curvature at look-ahead sigma is off by at most E0 + E1 "
        "sigma (1/m, 1/m per s of look-ahead; E1 default 0), E0 + E1 T_p <= K; needs "
        "--curvature-bound. The controllers see a seeded realisation, the plant the true road "
        "(default: not given: an exact preview)",
    )
    group.add_argument(
        "--preview-error-seed",
        type=int,
        default=None,
        help="seed (an int >= 0) of the preview error's realisation, only with --preview-error "
        "(default: 0)",
    )
    group.add_argument(
        "--input-delay",
        type=float,
        default=None,
        metavar="D",
        help="steering delay (s), a whole multiple of --dt: every run's input acts D after it is "
        "chosen; prev predicts under the inputs in flight (needs --curvature-bound) (default: "
        "not given: no delay)",
    )


def knowledge_options(args: argparse.Namespace) -> dict[str, object]:
    """The settings of :func:`add_knowledge_arguments` that were given."""
    return given_options(args, *KNOWLEDGE_FLAGS)


@contextmanager
def naming_flags(flags: Mapping[str, str] = KNOWLEDGE_FLAGS) -> Iterator[None]:
    """Raise a :class:`ConfigurationError` about a parameter of ``flags`` (its ``field``, with
    or without an index) again with the flag in front, so that the one-line message names what
    the user typed: ``--curvature-bound: curvature_bound must be > 0 (1/m), got -0.01``."""
    try:
        yield
    except ConfigurationError as exc:
        flag = flags.get((exc.field or "").split("[")[0])
        if flag is None:
            raise
        raise type(exc)(f"{flag}: {exc}", field=exc.field) from None


#: The flag of each legacy-driver setting of the lane-keeping command.
LEGACY_FLAGS: Mapping[str, str] = flags_for(
    "legacy_seed", "initial_state", legacy_driver="--legacy", legacy="--legacy"
)


def add_legacy_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``legacy driver`` group of ``prevlane lane-keeping``: ``--legacy``,
    ``--legacy-seed``, ``--initial-state`` and ``--scenario`` (:mod:`experiments.scenarios`),
    each not given by default (the experiment's defaults: the LQR from the centre line)."""
    from prevlane.controllers.drivers import DRIVERS
    from prevlane.experiments.scenarios import SCENARIOS

    group = parser.add_argument_group("legacy driver and scenario")
    group.add_argument(
        "--legacy",
        default=None,
        choices=DRIVERS,
        help="the legacy driver: lqr, hold (inattentive: holds the wheel for a while), "
        "pure-pursuit (short look-ahead path follower), delayed (reacts late); "
        "controllers.drivers (default: lqr)",
    )
    group.add_argument(
        "--legacy-seed",
        type=int,
        default=None,
        help="seed (an int >= 0) drawing the inattention window of --legacy hold or the delay "
        "of --legacy delayed (default: not given: their fixed defaults)",
    )
    add_vector_option(
        group,
        "--initial-state",
        ("Y", "NU", "PSI", "R"),
        "state [y, nu, psi, r] at the start (m, m/s, rad, rad/s) (default: zeros)",
    )
    group.add_argument(
        "--scenario",
        default=None,
        choices=tuple(SCENARIOS),
        help="a named scenario (road, v0, u_max, initial state, driver; experiments.scenarios): "
        f"{', '.join(SCENARIOS)}; the options given replace its values (default: none)",
    )


def experiment_builder(args: argparse.Namespace):
    """What builds the lane-keeping experiment of ``args``: the ``--scenario``'s
    ``experiment`` (whose keyword arguments replace the scenario's values), else
    :class:`~experiments.lane_keeping.LaneKeepingExperiment`."""
    if args.scenario is not None:
        from prevlane.experiments.scenarios import get_scenario

        return get_scenario(args.scenario).experiment
    from prevlane.experiments.lane_keeping import LaneKeepingExperiment

    return LaneKeepingExperiment


def legacy_options(args: argparse.Namespace) -> dict[str, object]:
    """The settings of :func:`add_legacy_arguments` that were given (not ``--scenario``)."""
    return given(legacy_driver=args.legacy) | given_options(args, "legacy_seed", "initial_state")


def add_setting_groups(parser: argparse.ArgumentParser) -> None:
    """The groups ``what the filter knows`` (:func:`add_knowledge_arguments`), ``legacy driver
    and scenario`` (:func:`add_legacy_arguments`) and ``plant (a CommonRoad vehicle)``
    (:func:`experiments.vehicle_study.add_vehicle_arguments`) of the lane-keeping commands."""
    from prevlane.experiments.vehicle_study import add_vehicle_arguments

    add_knowledge_arguments(parser)
    add_legacy_arguments(parser)
    add_vehicle_arguments(parser.add_argument_group("plant (a CommonRoad vehicle)"))


def lane_keeping_experiment(args: argparse.Namespace, **options: object):
    """The lane-keeping experiment (:func:`experiment_builder`) of the options the lane-keeping
    commands share that were given (road, knowledge, legacy driver, speed, barrier, timing),
    and ``options``; the library fills in the rest."""
    return experiment_builder(args)(
        **road_options(args),
        **knowledge_options(args),
        **legacy_options(args),
        **given_options(args, "v0", "alpha", "f0_bound", "dt", "duration", "preview_horizon"),
        **options,
    )
