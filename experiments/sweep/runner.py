"""Running a sweep: in process, on a local process pool, or on a Dask distributed cluster.

:func:`run_sweep` expands the spec, skips the runs already stored in the output directory
(status ``ok`` or ``error``; ``lost`` runs always, ``error`` runs with ``retry_failed``), sends
the rest as batches to an executor and stores every batch's rows as soon as it comes back
(:class:`~.store.ResultStore`, kill-safe). A batch is at most ``batch_size`` runs that share
everything but their road, filter and input bound (:attr:`~.spec.Run.batch_key`: speed,
control period, preview horizon, alpha and plant options), the runs of one road next to each
other; the worker builds each road and its LQR-alone reference run once, and steps the filtered
lane-keeping runs of all the batch's roads together
(:func:`~experiments.lane_keeping.run_records_together`; the ``prev`` runs on the vectorised
path of :mod:`prevlane.batch_path`), each keeping only the columns its metrics need
(``record="metrics"``: ``8 (n + 2 m + 4) + 1`` bytes per step and run while it steps and
``8 (2 + m)`` more once assembled, 105 bytes for the lane-keeping model, so a batch of 64 runs of
30 s at 100 Hz holds about 20 MB); a batch in which a
run fails runs again one by one, so that run is stored as failed and the others complete
(``together=False``: always one by one; the rows are the same either way, timing columns
aside). ``batch_size`` None (the default) chooses it: :func:`auto_batch_size`.

Executors:

- in process (default): each batch is stored when it finishes (a kill loses the runs of the
  batch in flight, which the next :func:`run_sweep` runs again); ``together=False``: each run
  is stored as it finishes;
- ``workers=N``: a :class:`concurrent.futures.ProcessPoolExecutor` of N processes (see
  :class:`_Pool`: they never hold the lock of the output directory and end with their driver
  however it ends, so a killed sweep can be resumed at once);
- ``scheduler=ADDRESS``: an existing Dask cluster (``distributed.Client(ADDRESS)``); the
  workers must be able to import ``experiments`` (the same prevlane installed) and read road
  files at the paths the driver sees;
- ``dask_local=N``: a ``distributed.LocalCluster(n_workers=N, threads_per_worker=1,
  processes=True)`` started for the sweep and closed after it;
- ``client=``: a ``distributed.Client`` the caller manages (tests, benchmarks).

With a pool or a cluster a batch is stored when it comes back, so a kill loses at most the runs
of the batches in flight (never a run that was stored). A Dask worker that dies (killed, out of
memory, its node gone) takes the tasks it was executing or holding back to the scheduler, which
runs them again on another worker; a task on which ``distributed.scheduler.allowed-failures``
workers (the scheduler's setting, 3 by default) have died already comes back as
``KilledWorker``, and its runs are stored with status ``lost``, ``error_type`` and ``error``
saying so; the sweep goes on with the other batches, and the next :func:`run_sweep` of the same
spec and directory runs the ``lost`` runs again (``tests/sweep/test_worker_death.py``). A process
pool whose worker dies breaks as a whole: the runs of its unfinished batches are stored ``lost``
the same way. Results do not depend on the executor:
every run is a pure function of its parameters (the timing columns of
:data:`~.worker.TIMING_COLUMNS` aside).
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from prevlane.experiments.sweep.spec import Run, SweepSpec
from prevlane.experiments.sweep.store import ResultStore, read_status
from prevlane.experiments.sweep.worker import (
    execute_batch,
    execute_run,
    exit_with_parent,
    one_blas_thread,
    parameter_columns,
)

from prevlane.errors import ConfigurationError

__all__ = [
    "DEFAULT_BATCH_SIZE",
    "MAX_AUTO_BATCH_SIZE",
    "SweepResult",
    "auto_batch_size",
    "make_batches",
    "run_sweep",
]

log = logging.getLogger(__name__)

#: Largest number of runs in one batch when :func:`run_sweep` chooses (``batch_size=None``): the
#: vectorised step's gain per run levels off beyond a few dozen episodes, and a kill of an
#: in-process sweep loses the batch in flight.
MAX_AUTO_BATCH_SIZE = 64
#: The batch size of :func:`make_batches` when none is given.
DEFAULT_BATCH_SIZE = MAX_AUTO_BATCH_SIZE
#: Dask settings of the clusters started here (``dask_local``; an existing cluster keeps its
#: own). The worker's statistical profiler (a sample every 10 ms) and the event-loop wake-ups
#: (tick 20 ms, system and memory monitors 0.5 s and 0.1 s) take the GIL from the simulation
#: thread; a sweep needs none of them at that rate (they cost the driver about 40 % more CPU).
LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.memory.monitor-interval": "1s",
}
#: Modules imported by the fork server of the process pool (see :class:`_Pool`).
POOL_PRELOAD = (
    "prevlane.experiments.sweep.worker",
    "prevlane.experiments.lane_keeping",
    "prevlane.experiments.exoskeleton",
)
#: Part files written before they are merged into one during a sweep.
COMPACT_EVERY = 256


@dataclass
class SweepResult:
    """What one call of :func:`run_sweep` did.

    ``startup_s``: starting the executor (cluster start aside: imports on the workers);
    ``elapsed_s``: from the first task sent to the last row stored.
    """

    out_dir: Path
    mode: str
    n_runs: int
    skipped: int
    executed: int = 0
    ok: int = 0
    failed: int = 0
    lost: int = 0
    elapsed_s: float = 0.0
    startup_s: float = 0.0
    interrupted: bool = False
    failures: list[dict[str, Any]] = field(default_factory=list)

    @property
    def episodes_per_s(self) -> float:
        return self.executed / self.elapsed_s if self.elapsed_s > 0 else float("nan")


def make_batches(
    runs: Sequence[Run], batch_size: int = DEFAULT_BATCH_SIZE, min_batches: int = 1
) -> list[list[Run]]:
    """Runs sharing :attr:`Run.batch_key` in batches of at most ``batch_size`` (as even as
    possible; the runs of a road, :attr:`Run.group_key`, next to each other), split further
    until there are ``min_batches`` (to keep every worker busy)."""
    for name, value in (("batch_size", batch_size), ("min_batches", min_batches)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ConfigurationError(f"{name} must be an int >= 1, got {value!r}")
    by_road: dict[str, list[Run]] = {}
    for run in runs:
        by_road.setdefault(run.group_key, []).append(run)
    groups: dict[str, list[Run]] = {}
    for road_runs in by_road.values():
        groups.setdefault(road_runs[0].batch_key, []).extend(road_runs)
    batches = []
    for group in groups.values():
        batches.extend(_split(group, math.ceil(len(group) / batch_size)))
    while len(batches) < min_batches:
        largest = max(range(len(batches)), key=lambda i: len(batches[i]), default=None)
        if largest is None or len(batches[largest]) < 2:
            break
        batches[largest : largest + 1] = _split(batches[largest], 2)
    return batches


def auto_batch_size(n_runs: int, n_workers: int) -> int:
    """The batch size :func:`run_sweep` uses when given none: as large as
    :data:`MAX_AUTO_BATCH_SIZE`, and small enough that ``n_runs`` make at least 4 batches per
    worker of a pool or cluster (in process: one batch may hold them all)."""
    per_task = n_runs if n_workers <= 1 else math.ceil(n_runs / (4 * n_workers))
    return max(1, min(MAX_AUTO_BATCH_SIZE, per_task))


def _split(runs: list[Run], parts: int) -> list[list[Run]]:
    size, extra = divmod(len(runs), parts)
    out, start = [], 0
    for i in range(parts):
        stop = start + size + (i < extra)
        out.append(runs[start:stop])
        start = stop
    return out


def _lost_rows(batch: Sequence[Run], exc: BaseException) -> list[dict[str, Any]]:
    rows = []
    for run in batch:
        row = parameter_columns(run)
        row.update(
            run_id=run.run_id,
            sweep=run.sweep,
            status="lost",
            error_type=type(exc).__name__,
            error=str(exc) or repr(exc),
            wall_time_s=None,
            finished_at=time.time(),
            worker=None,
        )
        rows.append(row)
    return rows


# -- executors -----------------------------------------------------------------------------------


class _Inline(AbstractContextManager):
    """In process: each batch stepped together (:func:`~.worker.execute_batch`) and stored when
    it finishes, or (``together`` False) each run stored as it finishes."""

    mode = "in process"
    n_workers = 1

    def __init__(self, together: bool = True) -> None:
        self.together = together

    def start(self) -> None:
        return None

    def results(self, batches: list[list[Run]]) -> Iterator[list[dict[str, Any]]]:
        with one_blas_thread():
            for batch in batches:
                if self.together:
                    yield execute_batch(batch)
                else:
                    for run in batch:
                        yield [execute_run(run)]

    def __exit__(self, *exc: object) -> None:
        return None


class _Pool(AbstractContextManager):
    """A process pool of ``workers`` processes started by *forkserver* (*spawn* where there is
    none), each running :func:`~.worker.exit_with_parent`.

    Not by *fork*: a forked worker would hold every descriptor of the driver, the flock of
    ``DIR/.lock`` among them (so an orphan keeps the output directory locked), and the pipes of
    its siblings. The fork server is a fresh interpreter that imports
    :data:`POOL_PRELOAD` once, so that the workers forked from it start without importing them
    (the preload applies when this process starts its fork server, i.e. to its first pool). As
    with every start method but *fork*, a script that runs a pool needs the
    ``if __name__ == "__main__":`` guard (the workers import the main module).
    """

    together = True

    def __init__(self, workers: int) -> None:
        from concurrent.futures import ProcessPoolExecutor

        self.mode = f"process pool of {workers}"
        self.workers = self.n_workers = workers
        if "forkserver" in multiprocessing.get_all_start_methods():
            context = multiprocessing.get_context("forkserver")
            context.set_forkserver_preload(list(POOL_PRELOAD))
        else:
            context = multiprocessing.get_context("spawn")
        self.pool = ProcessPoolExecutor(
            max_workers=workers, mp_context=context, initializer=exit_with_parent
        )

    def start(self) -> None:
        from prevlane.experiments.sweep.worker import warm_up

        for future in [self.pool.submit(warm_up) for _ in range(self.workers)]:
            future.result()

    def results(self, batches: list[list[Run]]) -> Iterator[list[dict[str, Any]]]:
        from concurrent.futures import as_completed

        futures = {
            self.pool.submit(execute_batch, batch, self.together): batch for batch in batches
        }
        for future in as_completed(futures):
            batch = futures.pop(future)
            try:
                yield future.result()
            except Exception as exc:  # the process died (BrokenProcessPool) or pickling failed
                yield _lost_rows(batch, exc)

    def __exit__(self, *exc: object) -> None:
        self.pool.shutdown(wait=exc[0] is None, cancel_futures=True)


class _Dask(AbstractContextManager):
    together = True

    def __init__(
        self, client: Any = None, scheduler: str | None = None, dask_local: int | None = None
    ) -> None:
        from distributed import Client

        self.cluster = None
        self.own_client = client is None
        if client is not None:
            self.client = client
            self.mode = f"Dask cluster {client.scheduler.address}"
        elif scheduler is not None:
            self.client = Client(scheduler, timeout="30s")
            self.mode = f"Dask cluster {scheduler}"
        else:
            import dask
            from distributed import LocalCluster

            with dask.config.set(LOCAL_CLUSTER_CONFIG):
                self.cluster = LocalCluster(
                    n_workers=dask_local,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=":0",
                )
            self.client = Client(self.cluster)
            self.mode = f"local Dask cluster of {dask_local} workers"
            log.info("Dask dashboard: %s", self.client.dashboard_link)
        self.futures: list[Any] = []
        self.n_workers = 1

    def start(self) -> None:
        """Import the plant modules on every worker (fails early if they cannot)."""
        from prevlane.experiments.sweep.worker import warm_up

        self.client.run(warm_up)
        self.n_workers = max(1, sum(self.client.nthreads().values()))

    def results(self, batches: list[list[Run]]) -> Iterator[list[dict[str, Any]]]:
        from distributed import as_completed

        futures = {}
        for batch in batches:
            future = self.client.submit(execute_batch, batch, self.together, pure=False)
            futures[future.key] = (future, batch)
        self.futures = [f for f, _ in futures.values()]
        for future in as_completed(self.futures):
            _, batch = futures.pop(future.key)
            try:
                rows = future.result()
            except Exception as exc:  # KilledWorker, CommClosedError, ...
                rows = _lost_rows(batch, exc)
            future.release()
            yield rows

    def __exit__(self, *exc: object) -> None:
        try:
            if self.futures:
                self.client.cancel(self.futures)
        except Exception:  # noqa: BLE001 - closing anyway
            pass
        if self.own_client:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def _executor(
    workers: int | None, scheduler: str | None, dask_local: int | None, client: Any
) -> AbstractContextManager:
    chosen = [
        name
        for name, value in (
            ("workers", workers),
            ("scheduler", scheduler),
            ("dask_local", dask_local),
            ("client", client),
        )
        if value is not None
    ]
    if len(chosen) > 1:
        raise ConfigurationError(f"choose one executor, got {chosen}")
    for name, value in (("workers", workers), ("dask_local", dask_local)):
        if value is not None and (
            isinstance(value, bool) or not isinstance(value, int) or value < 1
        ):
            raise ConfigurationError(f"{name} must be an int >= 1, got {value!r}")
    if workers is not None:
        return _Pool(workers)
    if scheduler is not None or dask_local is not None or client is not None:
        return _Dask(client=client, scheduler=scheduler, dask_local=dask_local)
    return _Inline()


# -- the sweep -----------------------------------------------------------------------------------


def plan(
    spec: SweepSpec, out_dir: str | Path, retry_failed: bool = False
) -> tuple[list[Run], list[Run]]:
    """``(all runs, runs still to do)`` given what ``out_dir`` holds."""
    runs = spec.runs()
    stored = read_status(out_dir)
    keep = {"ok"} if retry_failed else {"ok", "error"}
    todo = [r for r in runs if stored.get(r.run_id) not in keep]
    return runs, todo


def run_sweep(
    spec: SweepSpec,
    out_dir: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    dask_local: int | None = None,
    client: Any = None,
    batch_size: int | None = None,
    retry_failed: bool = False,
    progress: bool = True,
    compact: bool = True,
    together: bool = True,
) -> SweepResult:
    """Run the runs of ``spec`` not yet stored in ``out_dir`` (see the module docstring).

    A ``KeyboardInterrupt`` stops the sweep after storing what came back; the result then has
    ``interrupted = True``. ``progress``: a tqdm bar on stderr (runs done, rate, time left).
    ``together``: the runs of a batch are stepped together with streamed metrics
    (:func:`~.worker.execute_batch`), False: one by one; the rows are the same.
    ``batch_size``: runs per batch (an int >= 1), None: :func:`auto_batch_size`.
    """
    if batch_size is not None and (
        isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1
    ):
        raise ConfigurationError(
            f"batch_size must be an int >= 1 or None (chosen), got {batch_size!r}",
            field="batch_size",
        )
    if not isinstance(together, bool):
        raise ConfigurationError(f"together must be true or false, got {together!r}")
    out = Path(out_dir)
    store = ResultStore(out)
    with store:
        runs, todo = plan(spec, out, retry_failed)
        store.write_json(
            "sweep.json",
            {
                "name": spec.name,
                "plant": spec.plant,
                "description": spec.description,
                "n_runs": len(runs),
                "spec": spec.source,
                "updated": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            },
        )
        executor = _executor(workers, scheduler, dask_local, client) if todo else _Inline()
        executor.together = together  # type: ignore[attr-defined]
        result = SweepResult(out, executor.mode, len(runs), len(runs) - len(todo))
        from tqdm import tqdm

        bar = tqdm(
            total=len(runs),
            initial=result.skipped,
            unit="run",
            file=sys.stderr,
            desc=spec.name,
            disable=not progress,
            dynamic_ncols=True,
            smoothing=0.05,
        )
        written = 0
        start = time.perf_counter()
        try:
            with executor:
                executor.start()
                result.startup_s = time.perf_counter() - start
                # in process: any batching; else at least 4 tasks per worker (load balance)
                min_batches = 1 if executor.n_workers == 1 else 4 * executor.n_workers
                size = (
                    auto_batch_size(len(todo), executor.n_workers)
                    if batch_size is None
                    else batch_size
                )
                batches = make_batches(todo, size, min_batches)
                start = time.perf_counter()
                for rows in executor.results(batches):
                    store.write(rows)
                    written += 1
                    for row in rows:
                        status = row.get("status")
                        result.executed += 1
                        if status == "ok":
                            result.ok += 1
                        else:
                            result.failed += status == "error"
                            result.lost += status == "lost"
                            if len(result.failures) < 20:
                                result.failures.append(
                                    {
                                        k: row.get(k)
                                        for k in ("run_id", "status", "error_type", "error")
                                    }
                                )
                    bar.update(len(rows))
                    if result.failed or result.lost:
                        bar.set_postfix(failed=result.failed + result.lost, refresh=False)
                    if compact and written % COMPACT_EVERY == 0:
                        store.compact()
        except KeyboardInterrupt:
            result.interrupted = True
        finally:
            bar.close()
            result.elapsed_s = time.perf_counter() - start
        if compact and not result.interrupted:
            store.compact()
    return result
