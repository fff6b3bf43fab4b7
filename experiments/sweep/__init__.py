"""Declarative sweeps over roads x speeds x input bounds x filters x alpha.

- :mod:`.spec`: the TOML spec (validated frozen dataclasses) and its expansion into runs with
  stable run ids;
- :mod:`.worker`: execution of runs (in the driver or in a worker), failures recorded as rows;
- :mod:`.store`: kill-safe Parquet storage under ``DIR/runs/`` and the reader;
- :mod:`.runner`: :func:`run_sweep`, in process, on a process pool or on a Dask cluster;
- :mod:`.report`: figures, summary tables and ``DIR/report.md``.

Command line: ``prevlane sweep SPEC --out DIR`` and ``prevlane report DIR``.
"""

from prevlane.experiments.sweep.runner import SweepResult, make_batches, run_sweep
from prevlane.experiments.sweep.spec import (
    Run,
    SpecError,
    SweepSpec,
    UnknownSpecKeyError,
    load_spec,
    parse_spec,
    run_id_of,
)
from prevlane.experiments.sweep.store import ResultStore, read_results, read_status
from prevlane.experiments.sweep.worker import TIMING_COLUMNS

__all__ = [
    "TIMING_COLUMNS",
    "ResultStore",
    "Run",
    "SpecError",
    "SweepResult",
    "SweepSpec",
    "UnknownSpecKeyError",
    "load_spec",
    "make_batches",
    "parse_spec",
    "read_results",
    "read_status",
    "run_id_of",
    "run_sweep",
]
