"""A sweep process killed with SIGKILL mid-run resumes with every run stored exactly once."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from experiments import cli
from experiments.sweep import load_spec, read_results

from .conftest import write_spec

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


def part_files(out: Path) -> list[Path]:
    runs = out / "runs"
    return sorted(runs.glob("part-*.parquet")) if runs.is_dir() else []


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
def test_killed_sweep_resumes_with_every_run_once(tmp_path: Path) -> None:
    spec_path = write_spec(tmp_path, KILL_SPEC)
    out = tmp_path / "out"
    command = [sys.executable, "-m", "experiments.cli", "sweep", str(spec_path), "--out",
               str(out), "--no-progress", "--no-compact"]  # fmt: skip
    proc = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)  # fmt: skip
    try:
        deadline = time.monotonic() + 120.0
        while len(part_files(out)) < 2:
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "the sweep stored nothing in 120 s"
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    stored = read_results(out, dedupe=False)
    n_runs = load_spec(spec_path).n_runs
    assert 2 <= len(stored) < n_runs, "the kill was not mid-run"
    assert stored["run_id"].is_unique and (stored["status"] == "ok").all()
    before = stored.set_index("run_id")

    # resume: the same command finishes the rest and never runs a stored run again
    assert cli.main(command[3:-1]) == 0
    final = read_results(out, dedupe=False)
    ids = {r.run_id for r in load_spec(spec_path).runs()}
    assert len(final) == n_runs and final["run_id"].is_unique
    assert set(final["run_id"]) == ids and (final["status"] == "ok").all()
    after = final.set_index("run_id").loc[before.index]
    assert (after["finished_at"] == before["finished_at"]).all()  # the stored rows, untouched
    assert not list((out / "runs").glob(".tmp-*"))
