"""Result storage: atomic part files, one row per run id, compaction, the directory lock."""

from __future__ import annotations

from pathlib import Path

import pytest
from prevlane.experiments.sweep.store import (
    ResultStore,
    SweepLockedError,
    read_results,
    read_status,
)


def row(run_id: str, status: str = "ok", t: float = 0.0, **extra):
    return {"run_id": run_id, "status": status, "finished_at": t, **extra}


def test_rows_are_concatenated_with_one_row_per_run(tmp_path: Path) -> None:
    store = ResultStore(tmp_path)
    with store:
        store.write([row("a", value=1.0), row("b", status="error", error="boom")])
        store.write([row("b", t=1.0, value=2.0), row("c", status="lost", t=2.0)])
        store.write([row("c", status="error", t=3.0, error="again"), row("a", t=9.0, value=3.0)])
    frame = read_results(tmp_path).set_index("run_id")
    assert sorted(frame.index) == ["a", "b", "c"]
    assert frame.loc["a", "value"] == 3.0  # the latest ok row
    assert frame.loc["b", "status"] == "ok"  # ok beats error
    assert frame.loc["c", "status"] == "error"  # error beats lost
    assert read_status(tmp_path) == {"a": "ok", "b": "ok", "c": "error"}
    assert len(read_results(tmp_path, dedupe=False)) == 6


def test_compaction_merges_files_and_keeps_the_rows(tmp_path: Path) -> None:
    store = ResultStore(tmp_path)
    with store:
        for i in range(5):
            store.write([row(f"r{i}", value=float(i), seed=None if i % 2 else i)])
        store.write([row("r0", t=5.0, value=10.0)])
        before = read_results(tmp_path)
        store.compact()
    assert len(store.part_files()) == 1
    after = read_results(tmp_path)
    assert (
        after.sort_values("run_id")
        .reset_index(drop=True)
        .equals(before.sort_values("run_id").reset_index(drop=True))
    )
    assert len(read_results(tmp_path, dedupe=False)) == 5


def test_temporary_and_foreign_files_are_ignored(tmp_path: Path) -> None:
    with ResultStore(tmp_path) as store:
        store.write([row("a")])
    runs = tmp_path / "runs"
    (runs / ".tmp-123-0.parquet").write_bytes(b"half a file")  # a writer killed mid-write
    (runs / "notes.txt").write_text("hello")
    assert list(read_results(tmp_path)["run_id"]) == ["a"]
    with ResultStore(tmp_path):  # the next writer removes the dead writer's temporary file
        pass
    assert not (runs / ".tmp-123-0.parquet").exists()


def test_one_writer_per_directory(tmp_path: Path) -> None:
    with ResultStore(tmp_path), pytest.raises(SweepLockedError, match="another sweep"):
        ResultStore(tmp_path).lock()
    with ResultStore(tmp_path):  # released
        pass


def test_empty_directory_reads_as_no_rows(tmp_path: Path) -> None:
    assert read_results(tmp_path).empty
    assert read_status(tmp_path) == {}
