"""Argument types, help formatting and output paths shared by the ``prevlane`` subcommands."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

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
    from roads import ROAD_GENERATORS
    from roads.defaults import DEFAULT_ROAD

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


def add_barrier_arguments(parser: argparse.ArgumentParser) -> None:
    """``--alpha`` and ``--f0-bound``, the barrier settings of the lane-keeping commands."""
    from prevlane.classk import DEFAULT_GAMMA

    parser.add_argument(
        "--alpha", type=float, default=DEFAULT_GAMMA, help="gain gamma of alpha(h) = gamma h (1/s)"
    )
    parser.add_argument(
        "--f0-bound",
        default="state-bounds",
        help="standard CBF bound on |F0|: state-bounds, trajectory or a number (N)",
    )
