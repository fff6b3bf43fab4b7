"""A Dask worker killed (SIGKILL) while it executes a sweep task: the task runs again on another
worker (the scheduler's ``allowed-failures``), or, once a task has outlived that many worker
deaths, its runs are stored as ``lost`` with the reason (``KilledWorker``) and the next
``run_sweep`` of the same spec runs them; no run is ever missing from the store."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
from prevlane.experiments.sweep import load_spec, read_results, read_status, run_sweep
from prevlane.experiments.sweep.runner import _lost_rows, plan

from .conftest import comparable, write_spec

pytestmark = pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")

#: 2 roads x 2 filters, 30 s each: a task of one run takes long enough to be killed in flight.
DEATH_SPEC = """
name = "death"
plant = "lane-keeping"
duration = 30.0

[[road]]
generator = "random"
seeds = [0, 5]
params = {length = 600.0, design_speed = 12.0, straight_length = [10.0, 40.0]}

[grid]
u_max = [0.18]
filters = ["standard", "prev"]
"""

#: Longest wait (s) for a task to start on a worker.
START_TIMEOUT_S = 60.0


def _cluster(allowed_failures: int) -> Any:
    import dask
    from distributed import LocalCluster

    settings = {
        "distributed.worker.profile.enabled": False,
        "distributed.scheduler.allowed-failures": allowed_failures,
    }
    with dask.config.set(settings):
        return LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
        )


def _sweep_while_killing(spec_path: Path, out: Path, allowed_failures: int) -> tuple[Any, str]:
    """Run the sweep of ``spec_path`` on a fresh 2-worker cluster and SIGKILL the process of the
    first worker seen executing a sweep task; ``(SweepResult, key of the killed task)``."""
    from distributed import Client

    cluster = _cluster(allowed_failures)
    try:
        with Client(cluster) as client:
            pids = client.run(os.getpid)
            outcome: dict[str, Any] = {}

            def sweep() -> None:
                try:
                    outcome["result"] = run_sweep(
                        load_spec(spec_path), out, client=client, batch_size=1, progress=False
                    )
                except BaseException as exc:  # noqa: BLE001 - re-raised by the test thread
                    outcome["error"] = exc

            thread = threading.Thread(target=sweep)
            thread.start()
            killed_key = None
            deadline = time.monotonic() + START_TIMEOUT_S
            while killed_key is None and time.monotonic() < deadline and thread.is_alive():
                for address, keys in client.processing().items():
                    running = [k for k in keys if str(k).startswith("execute_batch")]
                    if running and address in pids:
                        os.kill(pids[address], signal.SIGKILL)
                        killed_key = running[0]
                        break
                else:
                    time.sleep(0.005)
            thread.join()
            story = cluster.scheduler.story(killed_key) if killed_key is not None else []
    finally:
        cluster.close()
    if "error" in outcome:
        raise outcome["error"]
    assert killed_key is not None, "no sweep task was seen running on a worker"
    # the scheduler took the task off the killed worker while it was processing there
    assert any(entry[1] == "processing" and entry[2] != "memory" for entry in story), story
    return outcome["result"], str(killed_key)


def test_lost_rows_name_the_reason_and_are_run_again(tmp_path: Path) -> None:
    """The rows of a task that never came back keep the run's parameters and say why; the plan
    of the next sweep holds those runs again."""
    from distributed import KilledWorker
    from distributed.scheduler import WorkerState
    from prevlane.experiments.sweep import ResultStore

    spec = load_spec(write_spec(tmp_path, DEATH_SPEC))
    runs = spec.runs()
    worker = WorkerState(
        address="tcp://127.0.0.1:1",
        status=None,
        pid=1,
        name="w",
        nthreads=1,
        memory_limit=0,
        local_directory=str(tmp_path),
        nanny=None,
        server_id="w",
    )
    reason = KilledWorker("execute_batch-1", worker, 0)
    rows = _lost_rows(runs[:1], reason)
    assert rows[0]["status"] == "lost" and rows[0]["error_type"] == "KilledWorker"
    assert "execute_batch-1" in rows[0]["error"] and rows[0]["filter"] == runs[0].params["filter"]
    out = tmp_path / "out"
    with ResultStore(out) as store:
        store.write(rows)
    assert read_status(out) == {runs[0].run_id: "lost"}
    _, todo = plan(spec, out)
    assert [r.run_id for r in todo] == [r.run_id for r in runs]


@pytest.mark.slow
def test_killed_worker_task_is_retried(tmp_path: Path) -> None:
    """Default allowance: the killed task runs again elsewhere and the sweep's rows equal those
    of an uninterrupted in-process sweep."""
    spec_path = write_spec(tmp_path, DEATH_SPEC)
    result, _ = _sweep_while_killing(spec_path, tmp_path / "dask", allowed_failures=3)
    assert (result.ok, result.failed, result.lost) == (4, 0, 0)
    run_sweep(load_spec(spec_path), tmp_path / "inline", progress=False)
    pd.testing.assert_frame_equal(
        comparable(tmp_path / "dask"), comparable(tmp_path / "inline"), check_exact=True
    )


@pytest.mark.slow
def test_killed_worker_task_is_stored_lost_then_resumed(tmp_path: Path) -> None:
    """No allowance: the runs of the tasks on the killed worker (the one it was executing and
    any queued behind it) are stored as ``lost`` with ``KilledWorker`` and the task key, the
    others complete, and the next sweep runs the lost ones only."""
    spec_path = write_spec(tmp_path, DEATH_SPEC)
    out = tmp_path / "dask"
    result, key = _sweep_while_killing(spec_path, out, allowed_failures=0)
    assert result.executed == 4 and result.lost >= 1 and result.ok + result.lost == 4
    frame = read_results(out).set_index("run_id")
    assert len(frame) == 4
    lost = frame[frame["status"] == "lost"]
    assert len(lost) == result.lost and lost["error_type"].eq("KilledWorker").all()
    assert lost["error"].str.contains(key, regex=False).any()
    resumed = run_sweep(load_spec(spec_path), out, progress=False)
    assert (resumed.skipped, resumed.executed, resumed.ok) == (result.ok, result.lost, result.lost)
    assert set(read_status(out).values()) == {"ok"}
    run_sweep(load_spec(spec_path), tmp_path / "inline", progress=False)
    # the store keeps the text type of the error columns once a lost row held text there; their
    # values (all missing now) are compared as objects
    resumed_rows, inline_rows = comparable(out), comparable(tmp_path / "inline")
    for frame in (resumed_rows, inline_rows):
        for column in ("error", "error_type"):
            frame[column] = frame[column].astype(object).where(frame[column].notna(), None)
    pd.testing.assert_frame_equal(resumed_rows, inline_rows, check_exact=True)
