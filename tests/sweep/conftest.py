"""Shared helpers of the sweep tests: small specs and one local Dask cluster per module."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pandas as pd
import pytest
from prevlane.experiments.sweep import TIMING_COLUMNS, SweepSpec, load_spec, read_results

#: 2 random roads x 2 input bounds x 2 filters, 5 s each (8 runs, about a second in process).
#: At u_max = 0.08 the standard CBF has no authority on these roads (a_max <= 0): its runs are
#: recorded without a trajectory, which the comparisons cover too.
SMALL_SPEC = """
name = "small"
plant = "lane-keeping"
duration = 5.0

[[road]]
generator = "random"
seeds = [0, 5]
params = {length = 320.0, design_speed = 12.0, straight_length = [10.0, 40.0]}

[grid]
u_max = [0.08, 0.18]
filters = ["standard", "prev"]
"""

#: The same plus a road file that is removed once the spec is loaded (see
#: :func:`load_with_missing_road`): its runs fail when they execute.
MISSING_ROAD = """
[[road]]
files = ["missing.json"]
"""


def load_with_missing_road(folder: Path) -> tuple[SweepSpec, Path]:
    """SMALL_SPEC + MISSING_ROAD loaded, then the road file removed (as on a worker that cannot
    read it): ``(spec, road file)``. A spec is checked whole when it loads, so a run can only
    fail afterwards, for a reason like this one. The experiments cached in this process are
    cleared (one of an earlier test may hold the same road)."""
    from prevlane.experiments.sweep.worker import clear_cache
    from prevlane.roads import make_road, save_road

    road = folder / "missing.json"
    save_road(make_road("arc", radius=100.0, angle=0.5), road)
    spec = load_spec(write_spec(folder, SMALL_SPEC + MISSING_ROAD))
    road.unlink()
    clear_cache()
    return spec, road


def comparable(out: Path) -> pd.DataFrame:
    """The stored results of ``out`` without the timing columns, by run id (column order fixed):
    equal for two executions of the same spec."""
    frame = read_results(out).drop(columns=list(TIMING_COLUMNS))
    frame = frame.sort_values("run_id").reset_index(drop=True)
    return frame[sorted(frame.columns)]


def write_spec(folder: Path, text: str, name: str = "spec.toml") -> Path:
    path = folder / name
    path.write_text(textwrap.dedent(text))
    return path


@pytest.fixture
def small_spec(tmp_path: Path) -> Path:
    return write_spec(tmp_path, SMALL_SPEC)


@pytest.fixture(scope="module")
def dask_cluster():
    """A local Dask cluster of 2 worker processes, shared by the tests of a module."""
    import dask
    from distributed import LocalCluster

    with dask.config.set({"distributed.worker.profile.enabled": False}):
        cluster = LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
        )
    try:
        yield cluster
    finally:
        cluster.close()
