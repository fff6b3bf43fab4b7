"""Argument types shared by the ``prevlane`` subcommands."""

from __future__ import annotations

import argparse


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
