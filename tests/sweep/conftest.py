"""Shared helpers of the sweep tests: small specs and one local Dask cluster per module."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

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

#: The same plus a road whose generator parameter is invalid (radius < 0): its runs fail.
FAILING_ROAD = """
[[road]]
generator = "arc"
params = {radius = -5.0}
"""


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
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                               dashboard_address=":0")  # fmt: skip
    try:
        yield cluster
    finally:
        cluster.close()
