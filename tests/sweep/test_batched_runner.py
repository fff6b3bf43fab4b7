"""The sweep runner steps the runs of a batch together with streamed metrics
(:func:`experiments.sweep.worker.execute_batch`,
:meth:`experiments.lane_keeping.LaneKeepingExperiment.run_records`): the rows are those of the
runs one by one, bit for bit (timing columns aside), a failing run inside a batch is stored as
failed while the others complete, and the memory of a sweep does not grow with its runs."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import pandas as pd
import psutil
import pytest
from prevlane.experiments.lane_keeping import BeyondInputBoundWarning, LaneKeepingExperiment
from prevlane.experiments.sweep import load_spec, make_batches, run_sweep
from prevlane.experiments.sweep.spec import Run
from prevlane.experiments.sweep.worker import (
    TIMING_COLUMNS,
    clear_cache,
    execute_batch,
    execute_run,
)

from prevlane.errors import ConfigurationError

from .conftest import SMALL_SPEC, comparable, write_spec

#: Metrics measured with the wall clock.
TIMING_METRICS = ("filter_us_median", "filter_us_p99")


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def _assert_same_records(together, alone) -> None:
    assert len(together) == len(alone)
    for a, b in zip(together, alone, strict=True):
        assert list(a) == list(b)  # same keys in the same order (the Parquet columns)
        for key in a:
            if key in TIMING_METRICS or key in TIMING_COLUMNS:
                continue
            assert _same(a[key], b[key]), (key, a[key], b[key])


@pytest.fixture(scope="module")
def experiment() -> LaneKeepingExperiment:
    """The default S-curve for 12 s: at 0.04 rad the Prev-CBFs report infeasible steps and the
    car leaves the band (the departure warning's LPs run on the streamed states), at 0.04 and
    0.07 the standard CBF has no authority (``a_max <= 0``, not simulated), the LQR alone leaves
    the band at every bound (latest rescue time, from its full trajectory)."""
    return LaneKeepingExperiment(duration=12.0)


PAIRS = [(f, u) for u in (0.04, 0.07, 0.18) for f in ("none", "standard", "prev", "prev-ct")]


def test_records_stepped_together_equal_run_one(experiment):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BeyondInputBoundWarning)
        alone = [experiment.run_one(f, u)[0] for f, u in PAIRS]
        together = experiment.run_records(PAIRS)
    _assert_same_records(together, alone)
    by_pair = dict(zip(PAIRS, alone, strict=True))
    assert by_pair[("prev", 0.04)]["infeasible_steps"] > 0
    assert by_pair[("prev", 0.04)]["warning_lead_time"] is not None
    assert by_pair[("standard", 0.04)]["reason"] == "a_max <= 0"
    assert by_pair[("none", 0.18)]["latest_rescue_time"] is not None


def test_a_stateful_driver_runs_one_by_one():
    """``hold`` remembers its past calls: not shared by a batch, same records."""
    e = LaneKeepingExperiment(duration=3.0, legacy_driver="hold", legacy_seed=1)
    pairs = [("prev", 0.18), ("standard", 0.5), ("prev-ct", 0.18)]
    _assert_same_records(e.run_records(pairs), [e.run_one(f, u)[0] for f, u in pairs])


def test_run_records_names_a_bad_pair(experiment):
    with pytest.raises(ConfigurationError, match="u_max"):
        experiment.run_records([("prev", 0.18), ("prev", -1.0)])
    with pytest.raises(ConfigurationError, match="filter"):
        experiment.run_records([("bogus", 0.18)])


@pytest.fixture
def small_runs(tmp_path: Path) -> list[Run]:
    clear_cache()
    return load_spec(write_spec(tmp_path, SMALL_SPEC)).runs()


def test_batch_rows_equal_one_by_one(small_runs):
    batches = make_batches(small_runs, batch_size=8)
    assert len(batches) == 1  # both roads in one batch, each road's runs next to each other
    (batch,) = batches
    assert [r.group_key for r in batch] == sorted(
        (r.group_key for r in batch), key=[r.group_key for r in batch].index
    )
    assert len({r.group_key for r in batch}) == 2 and len(batch) == 8
    _assert_same_records(execute_batch(batch), execute_batch(batch, together=False))
    assert len(make_batches(small_runs, batch_size=4)) == 2


def test_a_failing_run_inside_a_batch_is_recorded_and_the_others_complete(small_runs):
    """A run whose ``u_max`` the experiment rejects when it executes, in the batch of its road:
    the batch runs again one by one, that row has status ``error`` naming ``u_max``, the others
    are the rows they have alone."""
    batch = make_batches(small_runs, batch_size=8)[0]
    bad = Run("bad-run", {**batch[0].params, "u_max": -1.0}, batch[0].road_path, "small")
    assert bad.group_key == batch[0].group_key
    rows = execute_batch([*batch[:2], bad, *batch[2:]])
    assert [r["run_id"] for r in rows] == [r.run_id for r in (*batch[:2], bad, *batch[2:])]
    failed = rows[2]
    assert failed["status"] == "error" and failed["error_type"] == "ConfigurationError"
    assert "u_max" in failed["error"] and "-1" in failed["error"]
    good = rows[:2] + rows[3:]
    assert all(r["status"] == "ok" for r in good)
    _assert_same_records(good, [execute_run(r) for r in batch])


def test_sweep_together_equals_one_by_one(tmp_path: Path):
    spec = load_spec(write_spec(tmp_path, SMALL_SPEC))
    clear_cache()
    together = run_sweep(spec, tmp_path / "together", progress=False)
    clear_cache()
    alone = run_sweep(spec, tmp_path / "alone", progress=False, together=False)
    assert (together.ok, alone.ok) == (8, 8)
    pd.testing.assert_frame_equal(
        comparable(tmp_path / "together"), comparable(tmp_path / "alone"), check_exact=True
    )


def test_together_must_be_a_bool(tmp_path: Path):
    spec = load_spec(write_spec(tmp_path, SMALL_SPEC))
    with pytest.raises(ConfigurationError, match="together must be true or false, got 1"):
        run_sweep(spec, tmp_path / "out", progress=False, together=1)


#: ``roads`` random roads x 10 bounds x 2 filters, 0.2 s episodes, no rescue-time LPs.
MEMORY_SPEC = """
name = "memory"
plant = "lane-keeping"
duration = 0.2

[[road]]
generator = "random"
seeds = {{start = {start}, count = {roads}}}
params = {{length = 200.0, design_speed = 12.0}}

[grid]
u_max = [0.1, 0.12, 0.14, 0.16, 0.18, 0.2, 0.25, 0.3, 0.4, 0.5]
filters = ["standard", "prev"]

[options]
rescue_time = false
"""


def test_sweep_memory_does_not_grow_with_its_runs(tmp_path: Path):
    """A 10 000-run sweep stays under 1 GB if a run adds under 100 kB: measured on 160 runs
    after a warm-up sweep of 40 (imports, caches, allocator pools)."""
    warm = load_spec(write_spec(tmp_path, MEMORY_SPEC.format(start=0, roads=2), "warm.toml"))
    spec = load_spec(write_spec(tmp_path, MEMORY_SPEC.format(start=100, roads=8), "big.toml"))
    clear_cache()
    assert run_sweep(warm, tmp_path / "warm", progress=False).ok == warm.n_runs
    before = psutil.Process().memory_info().rss
    result = run_sweep(spec, tmp_path / "big", progress=False)
    growth = psutil.Process().memory_info().rss - before
    assert result.ok == spec.n_runs == 160
    assert growth / spec.n_runs < 100e3, f"{growth / spec.n_runs / 1e3:.1f} kB per run"


def test_memory_benchmark_row():
    """``prevlane bench sweep``'s row (e), scaled down: a fresh process runs the sweep and
    reports its peak resident set."""
    from prevlane.experiments.bench_sweep import TARGET_SWEEP_RSS_MB, memory_benchmark

    row = memory_benchmark(40)
    assert row["sweep_memory_runs"] == 40 and row["sweep_memory_failed_runs"] == 0
    assert 0 < row["sweep_10k_rss_start_mb"] <= row["sweep_10k_rss_mb"] < TARGET_SWEEP_RSS_MB
