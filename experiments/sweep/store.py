"""Kill-safe storage of sweep results: small Parquet files under ``DIR/runs/``.

Each batch of finished rows is written to ``DIR/runs/.tmp-<pid>-<n>.parquet``, flushed to disk
(``fsync``) and renamed to ``DIR/runs/part-<time ns>-<pid>-<n>.parquet`` with :func:`os.replace`,
which is atomic: a reader sees a whole file or none. A process killed at any moment therefore
leaves only whole part files (and perhaps a temporary file, ignored and removed later).

:func:`read_results` concatenates every part file and keeps one row per ``run_id`` (by
status rank, see :data:`STATUS_RANK`, then the latest), so duplicates left by an interrupted
compaction or by two sweeps writing the same runs never show. :meth:`ResultStore.compact`
merges the part files into one (written the same atomic way before the merged files are
removed).

``DIR/.lock`` is held (``fcntl.flock``) by the sweep writing to ``DIR``; the OS releases it
when the process dies, however it dies. Its descriptor is not inheritable (``O_CLOEXEC``, as every
file Python opens) and the process pool starts its workers as fresh interpreters that inherit
no descriptor (*forkserver* or *spawn*, see :mod:`.runner`), so no worker ever holds the lock.

Test hook: with the environment variable ``PREVLANE_SWEEP_STOP_AT`` set to ``write`` the writing
process stops itself (``SIGSTOP``) inside every atomic write, once the temporary file is on
disk and before it is renamed; with ``merge``, inside a merge, once the merged file is in place
and before the merged part files are removed. ``tests/sweep/test_kill.py`` kills it there.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import signal
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from prevlane.errors import PrevlaneRuntimeError

__all__ = ["ResultStore", "SweepLockedError", "read_results", "read_status"]

RUNS_DIR = "runs"
PART_PREFIX = "part-"
TMP_PREFIX = ".tmp-"
#: Row statuses: ``ok`` (the run finished; the standard CBF may still be infeasible, see
#: ``feasible``), ``error`` (the run raised; ``error_type``/``error`` say what), ``lost`` (its
#: task never came back: a worker died or the cluster failed; such runs are always re-run).
STATUS_RANK = {"ok": 2, "error": 1, "lost": 0}
#: Environment variable of the test hook (see the module docstring).
STOP_AT_ENV = "PREVLANE_SWEEP_STOP_AT"


class SweepLockedError(PrevlaneRuntimeError):
    """Another sweep process is writing to the same output directory."""


def _stop_at(point: str) -> None:
    """Stop this process here if the test hook asks for ``point`` (see the module docstring)."""
    if os.environ.get(STOP_AT_ENV) == point and hasattr(signal, "SIGSTOP"):
        os.kill(os.getpid(), signal.SIGSTOP)


def _part_files(runs_dir: Path) -> list[Path]:
    if not runs_dir.is_dir():
        return []
    return sorted(
        p for p in runs_dir.iterdir() if p.name.startswith(PART_PREFIX) and p.suffix == ".parquet"
    )


def _read_tables(files: Iterable[Path], columns: list[str] | None = None) -> pa.Table | None:
    tables = []
    for path in files:
        try:
            if columns is None:
                table = pq.read_table(path)
            else:
                names = pq.read_schema(path).names
                table = pq.read_table(path, columns=[c for c in columns if c in names])
        except FileNotFoundError:  # removed by a concurrent compaction: its rows are elsewhere
            continue
        tables.append(table)
    if not tables:
        return None
    return pa.concat_tables(tables, promote_options="permissive")


def _dedupe(table: pa.Table) -> pa.Table:
    """One row per run_id: ``ok`` before ``error`` before ``lost``, then the latest."""
    n = table.num_rows
    if n == 0:
        return table
    ids = table.column("run_id").to_pylist()
    status = table.column("status").to_pylist() if "status" in table.column_names else ["ok"] * n
    finished = (
        table.column("finished_at").to_pylist()
        if "finished_at" in table.column_names
        else [0.0] * n
    )
    best: dict[str, int] = {}
    for i, run_id in enumerate(ids):
        j = best.get(run_id)
        if j is None:
            best[run_id] = i
            continue
        rank_i = (STATUS_RANK.get(status[i], -1), finished[i] or 0.0, i)
        rank_j = (STATUS_RANK.get(status[j], -1), finished[j] or 0.0, j)
        if rank_i > rank_j:
            best[run_id] = i
    if len(best) == n:
        return table
    return table.take(sorted(best.values()))


def read_status(out_dir: str | Path) -> dict[str, str]:
    """``run_id -> status`` of every stored run (one per run id)."""
    table = _read_tables(
        _part_files(Path(out_dir) / RUNS_DIR), columns=["run_id", "status", "finished_at"]
    )
    if table is None:
        return {}
    table = _dedupe(table)
    status = (
        table.column("status").to_pylist()
        if "status" in table.column_names
        else ["ok"] * table.num_rows
    )
    return dict(zip(table.column("run_id").to_pylist(), status, strict=True))


def read_results(out_dir: str | Path, dedupe: bool = True):
    """Every stored row of ``out_dir`` as a :class:`pandas.DataFrame` (one row per run id)."""
    import pandas as pd

    table = _read_tables(_part_files(Path(out_dir) / RUNS_DIR))
    if table is None:
        return pd.DataFrame(columns=["run_id", "status"])
    if dedupe:
        table = _dedupe(table)
    # integer columns with nulls (road_seed of a road file, counts of failed runs) stay integers
    frame = table.to_pandas(types_mapper={pa.int64(): pd.Int64Dtype()}.get)
    order = ["run_id", "status"] + [c for c in frame.columns if c not in ("run_id", "status")]
    return frame[order].reset_index(drop=True)


def _table_from_rows(rows: list[Mapping[str, Any]]) -> pa.Table:
    columns: dict[str, None] = {}
    for row in rows:
        columns.update(dict.fromkeys(row))
    data = {c: [row.get(c) for row in rows] for c in columns}
    arrays = {}
    for name, values in data.items():
        try:
            arrays[name] = pa.array(values)
        except (pa.ArrowInvalid, pa.ArrowTypeError):  # mixed types: keep them readable as text
            arrays[name] = pa.array(
                [None if v is None else json.dumps(v, default=str) for v in values]
            )
    return pa.table(arrays)


class ResultStore:
    """The result directory of one sweep (see the module docstring)."""

    def __init__(self, out_dir: str | Path) -> None:
        self.out_dir = Path(out_dir)
        self.runs_dir = self.out_dir / RUNS_DIR
        self._seq = itertools.count()
        self._lock_file: Any = None

    # -- locking ---------------------------------------------------------------------------------

    def lock(self) -> None:
        """Take ``DIR/.lock``; :class:`SweepLockedError` if another process holds it."""
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX: no lock
            return
        handle = open(self.out_dir / ".lock", "a+")  # noqa: SIM115 - held until unlock()
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            raise SweepLockedError(
                f"another sweep is writing to {str(self.out_dir)!r} (it holds "
                f"{str(self.out_dir / '.lock')!r}); wait for it or use another --out"
            ) from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"{os.getpid()}\n")
        handle.flush()
        self._lock_file = handle
        self._remove_stale_tmp()

    def unlock(self) -> None:
        if self._lock_file is not None:
            self._lock_file.close()  # closing releases the flock
            self._lock_file = None

    def __enter__(self) -> ResultStore:
        self.lock()
        return self

    def __exit__(self, *exc: object) -> None:
        self.unlock()

    def _remove_stale_tmp(self) -> None:
        """Temporary files of dead writers (we hold the lock, so every writer is dead)."""
        for path in self.runs_dir.glob(f"{TMP_PREFIX}*"):
            with contextlib.suppress(OSError):
                path.unlink()

    # -- writing ---------------------------------------------------------------------------------

    def _atomic_write(self, table: pa.Table, prefix: str = PART_PREFIX) -> Path:
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        n = next(self._seq)
        tmp = self.runs_dir / f"{TMP_PREFIX}{os.getpid()}-{n}.parquet"
        final = self.runs_dir / f"{prefix}{time.time_ns():020d}-{os.getpid()}-{n:06d}.parquet"
        with open(tmp, "wb") as fh:
            pq.write_table(table, fh, compression="zstd")
            fh.flush()
            os.fsync(fh.fileno())
        _stop_at("write")
        os.replace(tmp, final)
        return final

    def write(self, rows: list[Mapping[str, Any]]) -> Path | None:
        """Store finished rows in a new part file (atomically); returns its path."""
        if not rows:
            return None
        return self._atomic_write(_table_from_rows(list(rows)))

    def part_files(self) -> list[Path]:
        return _part_files(self.runs_dir)

    def compact(self) -> Path | None:
        """Merge every part file into one (deduplicated); kill-safe (see the module docstring)."""
        files = self.part_files()
        if len(files) <= 1:
            return files[0] if files else None
        table = _read_tables(files)
        if table is None:
            return None
        merged = self._atomic_write(_dedupe(table))
        _stop_at("merge")
        for path in files:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
        return merged

    def write_json(self, name: str, data: Mapping[str, Any]) -> Path:
        """``DIR/name`` with ``data`` as JSON, written atomically."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        final = self.out_dir / name
        tmp = self.out_dir / f"{TMP_PREFIX}{os.getpid()}-{name}"
        tmp.write_text(json.dumps(data, indent=1, sort_keys=True, default=str))
        os.replace(tmp, final)
        return final
