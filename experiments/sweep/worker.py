"""Execution of sweep runs, in the driver process or in a worker (process pool, Dask).

:func:`execute_batch` is the task sent to workers: it runs a list of :class:`~.spec.Run` and
returns one flat row (a dict of Parquet-friendly scalars) per run. It never raises for a failing
run: the row then has ``status = "error"`` and the exception in ``error_type`` / ``error``.

Experiments are built inside the worker and kept in a small per-process cache keyed by
:attr:`Run.group_key` (everything but ``u_max`` and ``filter``), so the runs of one road share
the road, the LQR gain and the LQR-alone reference run. The cache changes nothing in the
results: an experiment is a pure function of its parameters.
"""

from __future__ import annotations

import contextlib
import json
import math
import multiprocessing
import os
import socket
import threading
import time
import traceback
from collections import OrderedDict
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from prevlane.experiments.sweep.spec import KNOWLEDGE_OPTIONS, Run

from prevlane.errors import PrevlaneRuntimeError

__all__ = [
    "RESULT_COLUMNS",
    "TIMING_COLUMNS",
    "build_experiment",
    "execute_batch",
    "execute_run",
    "execute_together",
    "exit_with_parent",
    "flat_value",
]

#: Columns added by the sweep to every row.
RESULT_COLUMNS = (
    "run_id",
    "sweep",
    "status",
    "error_type",
    "error",
    "wall_time_s",
    "finished_at",
    "worker",
)
#: Columns that depend on timing or on where a run was executed: excluded when comparing the
#: results of two executions of the same spec.
TIMING_COLUMNS = ("filter_us_median", "filter_us_p99", "wall_time_s", "finished_at", "worker")
#: Experiments kept per worker process.
CACHE_SIZE = 4

_CACHE: OrderedDict[str, Any] = OrderedDict()
#: The vehicle scenarios of the CommonRoad runs, by group key (as :data:`_CACHE`).
_SCENARIOS: OrderedDict[str, Any] = OrderedDict()


def flat_value(value: Any) -> Any:
    """A Parquet-friendly scalar: mappings and sequences become JSON text, numpy scalars Python
    scalars, non-finite floats stay floats."""
    if isinstance(value, Mapping):
        return json.dumps({str(k): _jsonable(v) for k, v in value.items()}, sort_keys=True)
    if isinstance(value, list | tuple):
        return json.dumps([_jsonable(v) for v in value])
    if hasattr(value, "item") and callable(value.item) and getattr(value, "ndim", 1) == 0:
        return value.item()
    if hasattr(value, "tolist"):
        return json.dumps(value.tolist())
    return value


def _jsonable(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def parameter_columns(run: Run) -> dict[str, Any]:
    """The run's parameters as flat columns (known even when the run fails)."""
    params = dict(run.params)
    options = params.pop("options", {}) or {}
    row: dict[str, Any] = {}
    for key, value in params.items():
        row[key] = flat_value(value)
    if "road_file" in params:
        row["road_path"] = run.road_path  # where the driver found the file (not in the id)
    for key, value in options.items():
        if key == "lqr":
            row["lqr_q"] = flat_value(value["q"])
            row["lqr_r"] = value["r"]
        else:
            row[key] = flat_value(value)
    return row


def run_from_row(row: Mapping[str, Any]) -> Run:
    """The :class:`Run` of a stored row (the inverse of :func:`parameter_columns`)."""

    def value(key: str) -> Any:
        v = row.get(key)
        try:
            import pandas as pd

            return None if v is None or (not isinstance(v, list | dict) and pd.isna(v)) else v
        except (TypeError, ValueError):
            return v

    def loads(key: str) -> Any:
        v = value(key)
        return json.loads(v) if isinstance(v, str) else v

    plant = row["plant"]
    params: dict[str, Any] = {"plant": plant}
    if plant == "lane-keeping":
        params.update(
            road=value("road"),
            road_params=loads("road_params"),
            road_file=value("road_file"),
            v0=float(row["v0"]),
        )
        seed = value("road_seed")
        params["road_seed"] = None if seed is None else int(seed)
        if params["road_file"] is not None:
            params.update(road=None, road_seed=None, road_params=None)
        options = {
            "f0_bound": value("f0_bound") or "state-bounds",
            "nu_max": value("nu_max"),
            "r_max": value("r_max"),
        }
        if value("lqr_q") is not None:
            options["lqr"] = {"q": loads("lqr_q"), "r": float(row["lqr_r"])}
    else:
        options = {"edot_max": value("edot_max"), "tau_amplitude": value("tau_amplitude")}
    for key in ("u_max", "alpha", "dt", "duration", "preview_horizon", "preview_step"):
        params[key] = None if value(key) is None else float(row[key])
    params.update(filter=row["filter"], options=options)
    if plant == "lane-keeping" and value("plant_model") is not None:
        # a CommonRoad run: the record's model_margin is the margin used, its choice the axis
        from prevlane.experiments.vehicle_study import parse_model_margin

        params.update(
            plant_model=row["plant_model"],
            vehicle=int(row["vehicle"]),
            friction=float(row["friction"]),
            model_margin=parse_model_margin(value("model_margin_choice")),
        )
        if value("curve_lateral_acceleration") is not None:
            params["curve_lateral_acceleration"] = float(row["curve_lateral_acceleration"])
    return Run(str(row.get("run_id", "")), params, value("road_path"), str(row.get("sweep", "")))


def build_experiment(runs: Run | Sequence[Run]) -> Any:
    """The experiment object (``LaneKeepingExperiment`` or ``ExoskeletonExperiment``) of a run,
    or of runs that share one :attr:`Run.group_key`, built but not run.

    Building checks every parameter (the ``u_max`` and ``filter`` of each run included), builds
    the road and the simulation timing, and simulates nothing (the LQR-alone reference run and
    the filters are made when a run executes). A parameter that is not allowed raises the
    experiment's ``ConfigurationError`` (its message names the experiment's parameter). The
    worker builds the experiment it runs with this function, and :func:`parse_spec
    <experiments.sweep.spec.parse_spec>` builds the experiment of every group of a spec with it
    when the spec is loaded, so a spec that loads holds no run that its experiment rejects.
    """
    runs = [runs] if isinstance(runs, Run) else list(runs)
    if not runs or len({r.group_key for r in runs}) != 1:
        raise ValueError(
            f"build_experiment takes runs of one group key, got {len(runs)} runs "
            f"of {len({r.group_key for r in runs})} groups"
        )
    run = runs[0]
    p = run.params
    options = p.get("options", {}) or {}
    u_max_values = tuple(dict.fromkeys(r.params["u_max"] for r in runs))
    filters = tuple(dict.fromkeys(r.params["filter"] for r in runs))
    if p["plant"] == "lane-keeping":
        from prevlane.experiments.lane_keeping import LaneKeepingExperiment

        data: dict[str, Any] = {
            "v0": p["v0"],
            "u_max_values": u_max_values,
            "filters": filters,
            "alpha": p["alpha"],
            "dt": p["dt"],
            "duration": p["duration"],
            "preview_horizon": p["preview_horizon"],
            "preview_step": p["preview_step"],
            "f0_bound": options.get("f0_bound", "state-bounds"),
            "nu_max": options.get("nu_max"),
            "r_max": options.get("r_max"),
        }
        if options.get("lqr") is not None:
            data["lqr"] = {"q": tuple(options["lqr"]["q"]), "r": options["lqr"]["r"]}
        if options.get("rescue_time") is False:
            data["rescue_time"] = False
        for key in KNOWLEDGE_OPTIONS:
            if options.get(key) is not None:
                data[key] = options[key]
        if p.get("road_file") is not None:
            data["road_file"] = run.road_path or p["road_file"]
        else:
            data.update(road=p["road"], road_seed=p["road_seed"], road_params=p["road_params"])
        experiment = LaneKeepingExperiment.from_dict(data)
        vehicle = vehicle_model(run)
        if vehicle is not None:  # the options a CommonRoad plant does not take are refused
            from prevlane.experiments.vehicle_study import parse_model_margin, vehicle_scenario

            vehicle_scenario(experiment, vehicle, p.get("curve_lateral_acceleration"))
            parse_model_margin(p["model_margin"])
        return experiment
    if p["plant"] == "exoskeleton":
        from prevlane.experiments.exoskeleton import ExoskeletonExperiment

        from prevlane.plants.exoskeleton import TAU_AMPLITUDE

        return ExoskeletonExperiment(
            u_max_values=u_max_values,
            filters=filters,
            alpha=p["alpha"],
            dt=p["dt"],
            duration=p["duration"],
            preview_horizon=p["preview_horizon"],
            preview_step=p["preview_step"],
            edot_max=options.get("edot_max"),
            tau_amplitude=options.get("tau_amplitude", TAU_AMPLITUDE),
        )
    raise ValueError(f"unknown plant {p['plant']!r}")


def vehicle_model(run: Run) -> Any:
    """The CommonRoad :class:`~prevlane.plants.vehicle.VehicleModel` of a lane-keeping run with
    the sweep axes ``plant``, ``vehicle``, ``friction`` (its params ``plant_model``, ...), or
    None for the linear plant."""
    p = run.params
    if p.get("plant_model") is None:
        return None
    from prevlane.plants.vehicle import VehicleModel

    return VehicleModel(model=p["plant_model"], vehicle=p["vehicle"], friction=p["friction"])


def _run_record(run: Run) -> dict[str, Any]:
    """The record of one run: the experiment's own (:meth:`run_one`), or on a CommonRoad plant
    :func:`experiments.vehicle_study.run_vehicle_experiment`'s, with the group's scenario kept
    (its LQR-alone reference run and ``auto`` margins)."""
    experiment = _experiment(run)
    name, u_max = run.params["filter"], run.params["u_max"]
    vehicle = vehicle_model(run)
    if vehicle is None:
        record, _ = experiment.run_one(name, u_max)
        return record
    from prevlane.experiments.vehicle_study import run_vehicle_experiment, vehicle_scenario

    key = run.group_key
    if key not in _SCENARIOS:
        _SCENARIOS[key] = vehicle_scenario(
            experiment, vehicle, run.params.get("curve_lateral_acceleration")
        )
        while len(_SCENARIOS) > CACHE_SIZE:
            _SCENARIOS.popitem(last=False)
    records, _ = run_vehicle_experiment(
        experiment,
        vehicle,
        run.params["model_margin"],
        pairs=[(name, u_max)],
        scenario=_SCENARIOS[key],
    )
    record = records[0]
    # one column type for none, auto and a number of metres (model_margin holds the metres)
    record["model_margin_choice"] = str(record["model_margin_choice"])
    # the road's label, as the linear records name it; the road column stays the run's own
    record["road_name"] = record.pop("road")
    return record


def _experiment(run: Run) -> Any:
    key = run.group_key
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    experiment = build_experiment(run)
    _CACHE[key] = experiment
    while len(_CACHE) > CACHE_SIZE:
        _CACHE.popitem(last=False)
    return experiment


def clear_cache() -> None:
    """Forget the cached experiments of this process."""
    _CACHE.clear()
    _SCENARIOS.clear()


def _worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def execute_run(run: Run) -> dict[str, Any]:
    """Run one sweep run; return its row (parameters, metrics, status; never raises)."""
    start = time.perf_counter()
    row = parameter_columns(run)
    try:
        record = _run_record(run)
        for key, value in record.items():
            row[key] = flat_value(value)
        row.update(status="ok", error_type=None, error=None)
    except Exception as exc:  # a failing run is a result, not the end of the sweep
        frames = traceback.extract_tb(exc.__traceback__)
        where = f" (at {frames[-1].filename}:{frames[-1].lineno})" if frames else ""
        row.update(status="error", error_type=type(exc).__name__, error=f"{exc}{where}")
    row.update(
        run_id=run.run_id,
        sweep=run.sweep,
        wall_time_s=time.perf_counter() - start,
        finished_at=time.time(),
        worker=_worker_name(),
    )
    return row


def one_blas_thread() -> contextlib.AbstractContextManager[Any]:
    """BLAS limited to one thread: the matrices are tiny and workers share the cores."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl is a dependency
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def execute_batch(runs: Iterable[Run], together: bool = True) -> list[dict[str, Any]]:
    """Rows of ``runs``, in order, executed in this process (the task of a worker).

    ``together``: the lane-keeping runs are stepped together (:func:`execute_together`);
    False: one by one (:func:`execute_run`). The rows are the same either way (the timing
    columns aside).
    """
    runs = list(runs)
    with one_blas_thread():
        if not together:
            return [execute_run(run) for run in runs]
        return execute_together(runs)


def execute_together(runs: Sequence[Run]) -> list[dict[str, Any]]:
    """Rows of ``runs``, the lane-keeping runs on the linear plant stepped together with
    streamed metrics (:func:`~experiments.lane_keeping.run_records_together`: the filtered
    runs of every road with the same plant model, timing and loop options in one batch);
    other plants, and a batch of one run, go one by one. When any run of the batch fails,
    every run of it goes again one by one (:func:`execute_run`), so the failing run is stored
    as failed and the others complete with the rows they would have had alone.
    ``wall_time_s`` of a run stepped together is its share of the batch's time (the batch's
    time / its number of runs).
    """
    if (
        len(runs) < 2
        or any(run.params["plant"] != "lane-keeping" for run in runs)
        or any(vehicle_model(run) is not None for run in runs)
    ):
        return [execute_run(run) for run in runs]
    from prevlane.experiments.lane_keeping import run_records_together

    start = time.perf_counter()
    try:
        groups: dict[str, list[int]] = {}
        for i, run in enumerate(runs):
            groups.setdefault(run.group_key, []).append(i)
        jobs = [
            (
                _experiment(runs[indices[0]]),
                [(runs[i].params["filter"], runs[i].params["u_max"]) for i in indices],
            )
            for indices in groups.values()
        ]
        records: list[dict[str, Any]] = [{}] * len(runs)
        for indices, job_records in zip(groups.values(), run_records_together(jobs), strict=True):
            for i, record in zip(indices, job_records, strict=True):
                records[i] = record
    except Exception:  # noqa: BLE001 - found again, and recorded, run by run
        return [execute_run(run) for run in runs]
    share = (time.perf_counter() - start) / len(runs)
    finished, worker = time.time(), _worker_name()
    rows = []
    for run, record in zip(runs, records, strict=True):
        row = parameter_columns(run)
        for key, value in record.items():
            row[key] = flat_value(value)
        row.update(status="ok", error_type=None, error=None)
        row.update(
            run_id=run.run_id,
            sweep=run.sweep,
            wall_time_s=share,
            finished_at=finished,
            worker=worker,
        )
        rows.append(row)
    return rows


def exit_with_parent() -> None:
    """Initializer of a pool worker: end the worker (``os._exit``) as soon as its driver ends.

    A worker of a :class:`concurrent.futures.ProcessPoolExecutor` waits for tasks on a pipe that
    it holds both ends of, so a driver killed with SIGKILL (no clean-up) would leave it waiting
    forever. A daemon thread here waits on the parent's sentinel
    (:func:`multiprocessing.parent_process`): a pipe whose write end only the driver holds, at
    EOF the moment the driver dies, however it dies (the kernel closes its descriptors). With
    the *forkserver* and *spawn* start methods of :mod:`.runner` no other process inherits that
    end (a *fork* would give it to the sibling workers, which then keep each other alive), and
    the worker's parent may be the fork server rather than the driver, so the sentinel is the
    one signal that tracks the driver itself. ``os._exit`` is safe: a worker writes no file (the
    driver stores the results); a task in flight is lost and runs again when the sweep resumes.
    """
    parent = multiprocessing.parent_process()
    if parent is None:
        raise PrevlaneRuntimeError("exit_with_parent runs in a process started by multiprocessing")

    def watch() -> None:
        parent.join()  # returns when the driver's end of the sentinel pipe is closed
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def warm_up() -> str:
    """Import the plant modules (a few seconds for python-control); returns the worker name."""
    import prevlane.experiments.exoskeleton  # noqa: F401
    import prevlane.experiments.lane_keeping  # noqa: F401

    return _worker_name()
