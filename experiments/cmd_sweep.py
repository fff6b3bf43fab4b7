"""``prevlane sweep SPEC --out DIR``: run a declarative sweep (TOML spec), resumable.

Runs in process by default; ``--workers N`` uses a local process pool, ``--scheduler ADDRESS``
an existing Dask cluster and ``--dask-local N`` a local Dask cluster of N worker processes.
Finished runs are stored in ``DIR/runs/*.parquet`` as they come back (one row per run, with the
run id, all parameters and metrics, and ``status``/``error`` for failed runs). Re-running the
same command skips the runs already stored, so a killed sweep resumes where it stopped.
``prevlane report DIR`` makes figures and tables of the results.

The spec is checked whole before any run starts (every parameter of every run, by the experiment
that will execute it; ``--dry-run`` checks it too): a bad value stops the command with a one-line
error naming its TOML key and exit status 2.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "sweep",
        help="run a sweep of roads x speeds x input bounds x filters x alpha (TOML spec), "
        "in process or on Dask; resumable",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "spec", type=Path, help="sweep spec (TOML), e.g. experiments/sweep_example.toml"
    )
    parser.add_argument(
        "--out", type=Path, default=None, help="output directory (default results/sweep-NAME)"
    )
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="local process pool of N processes (default: in process, unless --scheduler "
        "or --dask-local is given)",
    )
    where.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="address of an existing Dask scheduler, tcp://host:8786 (default: no cluster)",
    )
    where.add_argument(
        "--dask-local",
        type=int,
        default=None,
        metavar="N",
        help="start a local Dask cluster of N worker processes (default: no cluster)",
    )
    parser.add_argument(
        "--batch-size",
        type=int,
        default=None,
        metavar="N",
        help="runs per batch: stepped together, and one task of a worker (default: chosen, "
        "up to 64 and at least 4 tasks per worker)",
    )
    parser.add_argument(
        "--retry-failed", action="store_true", help="run again the runs stored with status 'error'"
    )
    parser.add_argument(
        "--dry-run",
        action="store_true",
        help="print the number of runs (total, stored, to do) and stop",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--no-compact", action="store_true", help="keep one Parquet file per finished batch"
    )
    parser.set_defaults(func=run)
    return parser


def _error(exc: Exception) -> int:
    """Print ``exc`` as one line on stderr; the exit status of a usage error (2)."""
    message = " ".join(str(exc).splitlines())
    print(f"prevlane sweep: error: {message}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    from prevlane.experiments.sweep.runner import plan, run_sweep
    from prevlane.experiments.sweep.spec import load_spec
    from prevlane.experiments.sweep.store import SweepLockedError

    from prevlane.errors import ConfigurationError

    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    sweep_log = logging.getLogger("prevlane.experiments.sweep")
    sweep_log.addHandler(handler)
    sweep_log.setLevel(logging.INFO)
    try:
        spec = load_spec(args.spec)
    except ConfigurationError as exc:
        return _error(exc)
    out: Path = args.out if args.out is not None else Path("results") / f"sweep-{spec.name}"
    runs, todo = plan(spec, out, args.retry_failed)
    print(
        f"sweep {spec.name!r} ({spec.plant}): {len(runs)} runs, {len(runs) - len(todo)} "
        f"stored in {out}, {len(todo)} to run",
        file=sys.stderr,
    )
    if args.dry_run:
        return 0
    try:
        result = run_sweep(
            spec,
            out,
            workers=args.workers,
            scheduler=args.scheduler,
            dask_local=args.dask_local,
            batch_size=args.batch_size,
            retry_failed=args.retry_failed,
            progress=not args.no_progress,
            compact=not args.no_compact,
        )
    except (ConfigurationError, SweepLockedError) as exc:
        return _error(exc)
    rate = f", {result.episodes_per_s:.2f} runs/s" if result.executed else ""
    startup = (
        f" (+ {result.startup_s:.1f} s to start the workers)" if result.startup_s > 0.05 else ""
    )
    print(
        f"{result.mode}: ran {result.executed} runs in {result.elapsed_s:.1f} s{rate}{startup} "
        f"({result.ok} ok, {result.failed} failed, {result.lost} lost); "
        f"{result.skipped} were stored already",
        file=sys.stderr,
    )
    for failure in result.failures[:5]:
        print(
            f"  {failure['status']} {failure['run_id']}: {failure['error_type']}: "
            f"{failure['error']}",
            file=sys.stderr,
        )
    if result.interrupted:
        print(
            f"interrupted: the finished runs are stored in {out}; run the same command to resume",
            file=sys.stderr,
        )
        return 130
    print(f"results: {out / 'runs'} (prevlane report {out})", file=sys.stderr)
    return 0
