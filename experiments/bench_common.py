"""What the ``prevlane bench`` commands share: checks of their counts, one-thread BLAS, the
paused garbage collector, the target lines, the output and the registration of the command.

Every benchmark result carries ``kernel`` (:data:`prevlane.prediction.KERNEL_DESCRIPTION`: the
braking-prediction path that was timed) and its report prints it.
"""

from __future__ import annotations

import argparse
import gc
import json
import platform
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

#: ``(description, passed, measured)`` of one target.
TargetCheck = tuple[str, bool, str]

#: An option of a benchmark command: ``(flag, type, default, help)``; its value is the keyword
#: argument of the flag's name (``--u-max``: ``u_max``) of the benchmark function.
BenchOption = tuple[str, type, Any, str]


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


@contextmanager
def gc_paused() -> Iterator[None]:
    """Collect garbage, then pause the cyclic garbage collector until the block ends (as
    ``timeit`` does): its pauses grow with the number of results kept alive and would otherwise
    dominate the p99."""
    gc.collect()
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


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


def add_benchmark_parser(
    subparsers: Any,
    name: str,
    *,
    doc: str | None,
    help: str,
    options: Sequence[BenchOption],
    benchmark: Callable[..., dict[str, Any]],
    format_report: Callable[[dict[str, Any]], str],
    target_checks: Callable[[dict[str, Any]], list[TargetCheck]],
) -> argparse.ArgumentParser:
    """Register the benchmark command ``name``, described by the first paragraph of its module
    docstring ``doc``: the ``options``, then ``--json`` and ``--strict``. It runs
    ``benchmark(**options)`` and prints the result with :func:`emit`."""
    parser = subparsers.add_parser(
        name, help=help, description=doc.split("\n\n")[0] if doc else None
    )
    for flag, kind, default, text in options:
        parser.add_argument(flag, type=kind, default=default, help=text)
    add_output_arguments(parser)
    keywords = [flag.removeprefix("--").replace("-", "_") for flag, *_ in options]

    def run(args: argparse.Namespace) -> int:
        result = benchmark(**{key: getattr(args, key) for key in keywords})
        return emit(result, args, format_report, target_checks)

    parser.set_defaults(func=run)
    return parser
