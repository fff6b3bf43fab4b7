"""A sweep killed with SIGKILL (mid-run, inside a part write, inside the final merge; in process
or on a process pool) leaves no process behind, and the same command resumes it to the results of
an uninterrupted run with every run stored exactly once."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pandas as pd
import psutil
import pytest
from prevlane.experiments import cli
from prevlane.experiments.sweep import load_spec, read_results, run_sweep
from prevlane.experiments.sweep.store import STOP_AT_ENV

from .conftest import comparable, write_spec

pytestmark = pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")

#: 3 roads x 2 u_max x 2 filters = 12 runs of 5 s (a few seconds in process).
KILL_SPEC = """
name = "kill"
plant = "lane-keeping"
duration = 5.0

[[road]]
generator = "random"
seeds = {start = 0, count = 3}
params = {length = 320.0, design_speed = 12.0, straight_length = [10.0, 40.0]}

[grid]
u_max = [0.08, 0.18]
filters = ["prev", "prev-ct"]
"""

ROOT = Path(__file__).resolve().parents[2]
#: Longest time (s) a worker may outlive its killed driver.
ORPHAN_GRACE_S = 10.0


def part_files(out: Path) -> list[Path]:
    runs = out / "runs"
    return sorted(runs.glob("part-*.parquet")) if runs.is_dir() else []


def tmp_files(out: Path) -> list[Path]:
    runs = out / "runs"
    return sorted(runs.glob(".tmp-*")) if runs.is_dir() else []


def sweep_command(spec_path: Path, out: Path, *options: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "prevlane.experiments.cli",
        "sweep",
        str(spec_path),
        "--out",
        str(out),
        "--no-progress",
        *options,
    ]


def lock_holders(processes: list[psutil.Process], lock: Path) -> list[int]:
    """Pids of the processes that have the file ``lock`` open."""
    holders = []
    for process in processes:
        with contextlib.suppress(psutil.NoSuchProcess):
            if str(lock.resolve()) in {f.path for f in process.open_files()}:
                holders.append(process.pid)
    return holders


def alive(processes: list[psutil.Process]) -> list[psutil.Process]:
    """The processes still running (a zombie has exited: only its exit status is left)."""
    out = []
    for process in processes:
        try:
            if process.is_running() and process.status() != psutil.STATUS_ZOMBIE:
                out.append(process)
        except psutil.NoSuchProcess:
            pass
    return out


def kill_driver(
    command: list[str], ready: Callable[[subprocess.Popen], bool], env: dict[str, str] | None = None
) -> list[psutil.Process]:
    """Start the sweep ``command`` in a session of its own, wait until ``ready(driver)``, then
    SIGKILL the driver alone; return its descendants as listed just before the kill."""
    proc = subprocess.Popen(
        command,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
        env=env,
    )
    try:
        deadline = time.monotonic() + 120.0
        while not ready(proc):
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "the sweep did not get there in 120 s"
            time.sleep(0.01)
        children = psutil.Process(proc.pid).children(recursive=True)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    except BaseException:
        with contextlib.suppress(ProcessLookupError):  # the session started here: all of it
            os.killpg(proc.pid, signal.SIGKILL)
        raise
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    return children


def assert_no_orphans(children: list[psutil.Process]) -> None:
    """Every process of ``children`` ends within :data:`ORPHAN_GRACE_S` of the driver's kill."""
    deadline = time.monotonic() + ORPHAN_GRACE_S
    while alive(children) and time.monotonic() < deadline:
        time.sleep(0.05)
    left = alive(children)
    for process in left:  # clean up before failing
        with contextlib.suppress(psutil.NoSuchProcess):
            process.kill()
    assert not left, f"{len(left)} worker(s) outlived the driver by {ORPHAN_GRACE_S} s"


def resume(command: list[str]) -> str:
    """Run ``command`` to the end (as a new process, like a user would); return its stderr."""
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    return done.stderr


#: A driver that holds the lock of ``sys.argv[1]``, starts the sweep's process pool and waits.
POOL_DRIVER = """
import os, sys, time
from prevlane.experiments.sweep.runner import _Pool
from prevlane.experiments.sweep.store import ResultStore
store = ResultStore(sys.argv[1])
store.lock()
pool = _Pool(2)
print(sorted({f.result() for f in [pool.pool.submit(os.getpid) for _ in range(4)]}), flush=True)
time.sleep(600)
"""


def test_pool_workers_end_with_their_driver(tmp_path: Path) -> None:
    from prevlane.experiments.sweep.store import ResultStore, SweepLockedError

    out = tmp_path / "out"
    holders: list[int] = []

    def ready(proc: subprocess.Popen) -> bool:
        assert proc.stdout.readline(), "the driver printed nothing"  # the pool ran its tasks
        holders.extend(
            lock_holders(psutil.Process(proc.pid).children(recursive=True), out / ".lock")
        )
        with pytest.raises(SweepLockedError):
            ResultStore(out).lock()  # the driver holds it
        return True

    workers = kill_driver([sys.executable, "-c", POOL_DRIVER, str(out)], ready)
    assert_no_orphans(workers)
    assert len(workers) >= 2, "the pool workers were not found"
    assert not holders, "pool workers held the lock of the output directory"
    store = ResultStore(out)
    store.lock()  # no orphan holds it
    store.unlock()


@pytest.fixture(scope="module")
def kill_spec(tmp_path_factory) -> Path:
    return write_spec(tmp_path_factory.mktemp("kill"), KILL_SPEC)


@pytest.fixture(scope="module")
def uninterrupted(kill_spec: Path) -> pd.DataFrame:
    """The results of the kill spec run in process without interruption."""
    out = kill_spec.parent / "uninterrupted"
    assert run_sweep(load_spec(kill_spec), out, progress=False).ok == 12
    return comparable(out)


def test_killed_sweep_resumes_with_every_run_once(kill_spec, uninterrupted, tmp_path) -> None:
    out = tmp_path / "out"
    command = sweep_command(kill_spec, out, "--no-compact", "--batch-size", "4")
    kill_driver(command, lambda proc: len(part_files(out)) >= 2)
    stored = read_results(out, dedupe=False)
    n_runs = load_spec(kill_spec).n_runs
    assert 2 <= len(stored) < n_runs, "the kill was not mid-run"
    assert stored["run_id"].is_unique and (stored["status"] == "ok").all()
    before = stored.set_index("run_id")

    # resume: the same command finishes the rest and never runs a stored run again
    assert cli.main(command[3:]) == 0
    final = read_results(out, dedupe=False)
    ids = {r.run_id for r in load_spec(kill_spec).runs()}
    assert len(final) == n_runs and final["run_id"].is_unique
    assert set(final["run_id"]) == ids and (final["status"] == "ok").all()
    after = final.set_index("run_id").loc[before.index]
    assert (after["finished_at"] == before["finished_at"]).all()  # the stored rows, untouched
    assert not tmp_files(out)
    pd.testing.assert_frame_equal(comparable(out), uninterrupted, check_exact=True)


@pytest.mark.slow
def test_killed_pool_sweep_leaves_no_worker_and_resumes(kill_spec, uninterrupted, tmp_path):
    out = tmp_path / "out"
    command = sweep_command(kill_spec, out, "--workers", "2", "--no-compact")
    holders: list[int] = []

    def ready(proc: subprocess.Popen) -> bool:
        if not part_files(out):
            return False
        holders.extend(
            lock_holders(psutil.Process(proc.pid).children(recursive=True), out / ".lock")
        )
        return True

    children = kill_driver(command, ready)
    assert_no_orphans(children)
    assert len(children) >= 2, "the pool workers were not found"
    assert not holders, "pool workers held the lock of the output directory"
    stored = read_results(out, dedupe=False)
    assert 1 <= len(stored) < len(uninterrupted), "the kill was not mid-run"

    assert f"{len(stored)} stored in" in resume(command)
    final = read_results(out, dedupe=False)
    assert final["run_id"].is_unique and len(final) == len(uninterrupted)
    after = final.set_index("run_id").loc[stored["run_id"]]
    assert (after["finished_at"].to_numpy() == stored["finished_at"].to_numpy()).all()
    pd.testing.assert_frame_equal(comparable(out), uninterrupted, check_exact=True)


def stopped(proc: subprocess.Popen) -> bool:
    """True once the driver stopped itself at the test hook's point."""
    try:
        return psutil.Process(proc.pid).status() == psutil.STATUS_STOPPED
    except psutil.NoSuchProcess:
        return False


@pytest.mark.slow
def test_kill_inside_a_part_write(kill_spec, uninterrupted, tmp_path) -> None:
    out = tmp_path / "out"
    command = sweep_command(kill_spec, out, "--workers", "2")
    children = kill_driver(command, stopped, env={**os.environ, STOP_AT_ENV: "write"})
    assert len(children) >= 2, "the pool workers were not found"
    assert_no_orphans(children)
    # killed between writing the first part and renaming it: a temporary file, no part
    assert len(tmp_files(out)) == 1 and not part_files(out)
    assert read_results(out).empty

    assert "0 stored" in resume(command)
    assert not tmp_files(out) and len(part_files(out)) == 1
    pd.testing.assert_frame_equal(comparable(out), uninterrupted, check_exact=True)


@pytest.mark.slow
def test_kill_inside_the_final_merge(kill_spec, uninterrupted, tmp_path) -> None:
    out = tmp_path / "out"
    command = sweep_command(kill_spec, out, "--workers", "2")
    children = kill_driver(command, stopped, env={**os.environ, STOP_AT_ENV: "merge"})
    assert_no_orphans(children)
    # killed once the merged file was in place, before the merged parts were removed: every run
    # is stored twice, and read once
    n_runs = len(uninterrupted)
    assert len(part_files(out)) > 2 and len(read_results(out, dedupe=False)) == 2 * n_runs
    pd.testing.assert_frame_equal(comparable(out), uninterrupted, check_exact=True)

    assert f"{n_runs} stored in" in resume(command)
    assert len(part_files(out)) == 1 and len(read_results(out, dedupe=False)) == n_runs
    pd.testing.assert_frame_equal(comparable(out), uninterrupted, check_exact=True)
