"""Argument types shared by the ``prevlane`` subcommands."""

from __future__ import annotations

import argparse
from pathlib import Path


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
    parser: argparse.ArgumentParser, seed_help: str = "seed of a random road"
) -> argparse._ArgumentGroup:
    """The ``road`` group (``--road``, ``--seed``, ``--road-param``, ``--road-file``) of the
    lane-keeping commands; returned so that a command can add its own road options."""
    road = parser.add_argument_group("road")
    road.add_argument(
        "--road",
        default=None,
        metavar="NAME",
        help="road generator: straight, arc, s-curve, random (default s-curve)",
    )
    road.add_argument("--seed", type=int, default=None, help=seed_help)
    road.add_argument(
        "--road-param",
        type=road_param,
        action="append",
        default=None,
        metavar="KEY=VALUE",
        help="generator parameter (repeatable); replaces the built-in defaults",
    )
    road.add_argument("--road-file", type=Path, default=None, help="JSON road file")
    return road


def add_barrier_arguments(parser: argparse.ArgumentParser) -> None:
    """``--alpha`` and ``--f0-bound``, the barrier settings of the lane-keeping commands."""
    parser.add_argument(
        "--alpha",
        type=float,
        default=None,
        help="gain gamma of alpha(h) = gamma h (1/s), default 10",
    )
    parser.add_argument(
        "--f0-bound",
        default="state-bounds",
        help="standard CBF bound on |F0|: state-bounds, trajectory or a number "
        "(N); default state-bounds",
    )
