"""What the ``prevlane bench`` commands share: checks of their counts, one-thread BLAS, the
target lines, the output.

Every benchmark result carries ``kernel`` (:data:`prevlane.prediction.KERNEL_DESCRIPTION`: the
braking-prediction path that was timed) and its report prints it.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from collections.abc import Callable
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

#: ``(description, passed, measured)`` of one target.
TargetCheck = tuple[str, bool, str]


def check_counts(**counts: Any) -> None:
    """Raise :class:`prevlane.errors.ConfigurationError` naming the first of ``counts`` (name:
    value) that is not an integer >= 1; benchmarks call it before any work starts."""
    from prevlane.errors import ConfigurationError

    for name, value in counts.items():
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
            raise ConfigurationError(f"{name} must be an integer >= 1, got {value!r}")


def single_threaded_blas() -> Any:
    """A context that limits BLAS to one thread while timing.

    The matrices here are tiny; on a loaded machine OpenBLAS worker threads otherwise turn some
    ``expm``/LAPACK calls into multi-millisecond stalls that swamp the p99.
    """
    return threadpool_limits(limits=1, user_api="blas")


def target_lines(checks: list[TargetCheck]) -> list[str]:
    """``target: ...: PASS (measured)`` for each check."""
    return [
        f"target: {text}: {'PASS' if passed else 'FAIL'} ({measured})"
        for text, passed, measured in checks
    ]


def report(lines: list[str], checks: list[TargetCheck]) -> str:
    """A report: ``lines``, a blank line, then :func:`target_lines` of ``checks``."""
    return "\n".join([*lines, "", *target_lines(checks)])


def software(**versions: Any) -> dict[str, Any]:
    """The versions a result records: ``python``, ``numpy``, then ``versions`` (name: version)
    in their order, then ``machine`` (``platform.machine()``)."""
    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        **versions,
        "machine": platform.machine(),
    }


def add_output_arguments(parser: argparse.ArgumentParser) -> None:
    """``--json`` and ``--strict``, read by :func:`emit`."""
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--strict", action="store_true", help="exit with status 1 if a target fails"
    )


def emit(
    result: dict[str, Any],
    args: argparse.Namespace,
    format_report: Callable[[dict[str, Any]], str],
    target_checks: Callable[[dict[str, Any]], list[TargetCheck]],
) -> int:
    """Print ``result`` (JSON with ``--json``, else the report); exit status 1 under
    ``--strict`` if a target failed, else 0."""
    print(json.dumps(result, indent=2) if args.json else format_report(result))
    sys.stdout.flush()
    if args.strict and not all(passed for _, passed, _ in target_checks(result)):
        return 1
    return 0
