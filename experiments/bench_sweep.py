"""Benchmark of sweeps: ``prevlane bench sweep``.

(a) Throughput: the same sweep (random roads x 2 input bounds x the standard CBF and the
    sampled-data Prev-CBF, lane keeping at 20 m/s, 100 Hz) run in process and on a local Dask
    cluster of ``--dask-workers`` worker processes (default 2, one thread each), both through
    :func:`experiments.sweep.run_sweep` into a temporary directory (Parquet writes included).
    Reported: episodes (runs) per second of each and their ratio, the best of ``--rounds``
    alternations; cluster start and worker imports are excluded (printed apart). The results
    are compared row for row (timing columns aside). A control measures how many CPUs
    ``--dask-workers`` busy processes get before and after (``cpu_capacity``): other load on
    the machine lowers it, and the ratio with it.
(b) One episode: 30 s of lane keeping at 100 Hz (3000 steps, 3 s preview every 10 ms) with the
    Prev-CBF on a 600 m random road, no rendering: the closed-loop simulation alone (the LQR-alone
    reference run the F0 bound needs is computed once beforehand), median over ``--repeats``;
    the full record (``run_one``: simulation + metrics) is timed too, and ``prev-ct`` and the
    standard CBF for comparison.
(c) Batch: ``--batch`` 10 s Prev-CBF episodes on as many random roads (lane keeping at 20 m/s,
    100 Hz), in process, one by one (each ``run_trajectory``, today's path of a run) and stepped
    together by :func:`prevlane.sim.simulate_batch` (the vectorised step of
    :mod:`prevlane.batch_path`: one call each for the legacy inputs, the filters and the plants);
    episodes per second of each (best of ``--rounds``) and whether every trajectory is the same
    bit for bit.
(d) Vector environment: ``--vector-envs`` lane-keeping episodes with the Prev-CBF filtering
    small random actions, :data:`VECTOR_STEPS` steps of the native vector environment
    (:class:`prevlane.envs.vector.LaneKeepingVectorEnv`) and of gymnasium's ``SyncVectorEnv``
    over as many ``SafetyFilterWrapper(gym.make(...), "prev")``; environment steps per second
    of each (construction and reset excluded).
(e) Memory: a sweep of ``--memory-runs`` (default 10 000) lane-keeping runs of
    :data:`MEMORY_EPISODE_S` s in process (random roads x 10 input bounds x the standard CBF and
    the Prev-CBF, batches stepped together with streamed metrics, no rescue-time LPs, Parquet
    writes included) in a fresh Python process; its peak resident set size (``ru_maxrss``)
    is ``sweep_10k_rss_mb``, and the resident set after the imports ``sweep_10k_rss_start_mb``.

Targets (printed with PASS/FAIL): ratio >= 1.7 on 2 workers, the Prev-CBF episode <= 0.15 s,
batched >= 10 x one by one, the native vector env >= 10 x SyncVectorEnv and the memory
sweep under :data:`TARGET_SWEEP_RSS_MB` (issue 16).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from typing import Any

from prevlane.experiments.bench_common import (
    TargetCheck,
    add_benchmark_parser,
    check_counts,
    report,
    single_threaded_blas,
)

from prevlane.plants.bicycle import DEFAULT_U_MAX

#: Targets printed with PASS/FAIL.
TARGET_RATIO = 1.7
TARGET_EPISODE_S = 0.15
TARGET_BATCH_SPEEDUP = 10.0
#: Peak resident set (MB) allowed to the memory sweep of (e).
TARGET_SWEEP_RSS_MB = 1024.0
#: Simulated time (s) of each run of the memory sweep (e): short, so 10 000 runs take minutes.
MEMORY_EPISODE_S = 0.2
#: Input bounds (rad) of the memory sweep (e), each with both filters on every road.
MEMORY_U_MAX = (0.1, 0.12, 0.14, 0.16, 0.18, 0.2, 0.25, 0.3, 0.4, 0.5)
#: Steps of each vector environment in (d).
VECTOR_STEPS = 100
#: Trajectory columns compared between the batched and the one-by-one episodes of (c).
BATCH_COLUMNS = ("x", "u", "u_legacy", "h_up", "h_lo", "stopping_time", "intervened", "status")

COMMAND_GROUP = "bench"


def bench_spec(roads: int, duration: float):
    """The sweep of (a): ``roads`` random roads x u_max (0.1, 0.18) x (standard, prev)."""
    from prevlane.experiments.sweep.spec import parse_spec

    return parse_spec(
        {
            "name": "bench",
            "plant": "lane-keeping",
            "duration": duration,
            "road": {
                "generator": "random",
                "seeds": {"start": 0, "count": roads},
                "params": {"length": 320.0, "design_speed": 12.0, "straight_length": [10.0, 40.0]},
            },
            "grid": {"u_max": [0.1, 0.18], "filters": ["standard", "prev"]},
        }
    )


def throughput_benchmark(
    roads: int = 16, duration: float = 10.0, dask_workers: int = 2, rounds: int = 2
) -> dict[str, Any]:
    """(a): episodes per second in process and on a local Dask cluster.

    ``rounds`` alternations (in process, Dask, in process, ...) on one cluster; the best round
    of each counts (other load on the machine only ever slows a round down). Worker caches are
    cleared between rounds.
    """
    import dask
    from distributed import Client, LocalCluster
    from prevlane.experiments.sweep import TIMING_COLUMNS, read_results, run_sweep
    from prevlane.experiments.sweep.runner import LOCAL_CLUSTER_CONFIG
    from prevlane.experiments.sweep.worker import clear_cache

    spec = bench_spec(roads, duration)
    out: dict[str, Any] = {
        "runs": spec.n_runs,
        "episode_duration_s": duration,
        "dask_workers": dask_workers,
        "rounds": rounds,
    }
    inline_rates, dask_rates, failed = [], [], 0
    with tempfile.TemporaryDirectory(prefix="prevlane-bench-sweep-") as tmp:
        start = time.perf_counter()
        with dask.config.set(LOCAL_CLUSTER_CONFIG):
            cluster = LocalCluster(
                n_workers=dask_workers, threads_per_worker=1, processes=True, dashboard_address=":0"
            )
        try:
            with Client(cluster) as client:
                out["cluster_start_s"] = time.perf_counter() - start
                for i in range(rounds):
                    clear_cache()
                    inline = run_sweep(spec, os.path.join(tmp, f"inline{i}"), progress=False)
                    client.run(clear_cache)
                    on_dask = run_sweep(
                        spec, os.path.join(tmp, f"dask{i}"), client=client, progress=False
                    )
                    if i == 0:
                        out["dask_worker_startup_s"] = on_dask.startup_s
                    inline_rates.append(inline.episodes_per_s)
                    dask_rates.append(on_dask.episodes_per_s)
                    failed += inline.failed + inline.lost + on_dask.failed + on_dask.lost
        finally:
            cluster.close()
        out["episodes_per_s_in_process"] = max(inline_rates)
        out["episodes_per_s_dask"] = max(dask_rates)
        out["episodes_per_s_in_process_rounds"] = inline_rates
        out["episodes_per_s_dask_rounds"] = dask_rates
        out["in_process_s"] = spec.n_runs / out["episodes_per_s_in_process"]
        out["dask_s"] = spec.n_runs / out["episodes_per_s_dask"]
        out["ratio"] = out["episodes_per_s_dask"] / out["episodes_per_s_in_process"]
        a = read_results(os.path.join(tmp, "inline0")).drop(columns=list(TIMING_COLUMNS))
        b = read_results(os.path.join(tmp, "dask0")).drop(columns=list(TIMING_COLUMNS))
        a = a.sort_values("run_id").reset_index(drop=True)
        b = b.sort_values("run_id").reset_index(drop=True)[list(a.columns)]
        out["identical_results"] = bool(a.shape == b.shape and a.equals(b))
        out["failed_runs"] = failed
    return out


def _busy_loop(n: int) -> float:
    t0 = time.perf_counter()
    total = 0
    for i in range(n):
        total += i
    return time.perf_counter() - t0


def cpu_capacity(processes: int = 2, n: int = 8_000_000) -> float:
    """How many CPUs ``processes`` busy processes get: ``processes * t_alone / t_together``.

    A control for (a): about ``processes`` on an idle machine with that many cores; lower when
    other work (or a hypervisor) takes CPU time, which caps the Dask speed-up the same way.
    """
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=processes) as pool:
        list(pool.map(_busy_loop, [1000] * processes))  # start the processes
        alone = min(pool.submit(_busy_loop, n).result() for _ in range(2))
        together = list(pool.map(_busy_loop, [n] * processes))
    return processes * alone / statistics.mean(together)


def episode_benchmark(repeats: int = 7, u_max: float = DEFAULT_U_MAX) -> dict[str, Any]:
    """(b): one 30 s lane-keeping episode at 100 Hz per filter (median of ``repeats``)."""
    from prevlane.experiments.lane_keeping import LaneKeepingExperiment

    experiment = LaneKeepingExperiment(
        road="random",
        road_seed=0,
        road_params={"length": 600.0, "design_speed": 14.0},
        duration=30.0,
        u_max_values=(u_max,),
        filters=("prev",),
    )
    out: dict[str, Any] = {"episode_steps": experiment.config().n_steps, "episode_u_max": u_max}
    with single_threaded_blas():
        _ = experiment.reference  # the LQR-alone run behind the F0 bound: once
        for name in ("prev", "prev-ct", "standard"):
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                experiment.run_trajectory(name, u_max)
                times.append(time.perf_counter() - t0)
            key = name.replace("-", "_")
            out[f"episode_{key}_s_median"] = statistics.median(times)
            out[f"episode_{key}_s_min"] = min(times)
        times = []
        for _ in range(max(3, repeats // 2)):
            t0 = time.perf_counter()
            record, _ = experiment.run_one("prev", u_max)
            times.append(time.perf_counter() - t0)
        out["episode_prev_run_one_s_median"] = statistics.median(times)
        out["episode_prev_safe"] = record.get("safe")
    return out


def batch_benchmark(
    episodes: int = 32, rounds: int = 2, u_max: float = DEFAULT_U_MAX
) -> dict[str, Any]:
    """(c): ``episodes`` 10 s Prev-CBF episodes one by one and as one batch (best of
    ``rounds``); the batch's filters are built on the first experiment's model (all the
    experiments have the same speed, hence the same matrices)."""
    import numpy as np
    from prevlane.experiments.lane_keeping import LaneKeepingExperiment

    from prevlane.factory import make_filter
    from prevlane.sim import simulate_batch

    experiments = [
        LaneKeepingExperiment(
            road="random",
            road_seed=seed,
            road_params={"length": 320.0, "design_speed": 12.0},
            duration=10.0,
            u_max_values=(u_max,),
            filters=("prev",),
        )
        for seed in range(episodes)
    ]
    first = experiments[0]
    system, config = first.system, first.config()

    def one_by_one() -> list[Any]:
        return [e.run_trajectory("prev", u_max) for e in experiments]

    def batched() -> list[Any]:
        filters = [
            make_filter("prev", system, e.params.y_max, u_max, alpha=e.alpha, period=e.dt)
            for e in experiments
        ]
        return simulate_batch(
            system,
            np.array([e.x0 for e in experiments]),
            [e.disturbance for e in experiments],
            [e.legacy for e in experiments],
            config,
            filters,
        )

    alone_rates, batch_rates = [], []
    with single_threaded_blas():
        for e in experiments:
            _ = e.reference  # the LQR-alone run behind the F0 bound: once, outside the timing
        for _ in range(rounds):
            t0 = time.perf_counter()
            alone = one_by_one()
            alone_rates.append(episodes / (time.perf_counter() - t0))
            t0 = time.perf_counter()
            together = batched()
            batch_rates.append(episodes / (time.perf_counter() - t0))
    identical = all(
        np.array_equal(getattr(a, name), getattr(b, name))
        for a, b in zip(alone, together, strict=True)
        for name in BATCH_COLUMNS
    )
    return {
        "batch_episodes": episodes,
        "episodes_per_s_one_by_one": max(alone_rates),
        "episodes_per_s_batched": max(batch_rates),
        "batch_speedup": max(batch_rates) / max(alone_rates),
        "batch_identical_results": identical,
    }


def vector_env_benchmark(num_envs: int = 64, steps: int = VECTOR_STEPS) -> dict[str, Any]:
    """(d): environment steps per second of the native vector environment and of
    ``SyncVectorEnv``, both ``num_envs`` wide with the ``prev`` filter."""
    import gymnasium as gym
    import numpy as np

    from prevlane.envs import ENV_ID, SafetyFilterWrapper
    from prevlane.envs.vector import LaneKeepingVectorEnv

    keys = {"road": "random", "u_max": DEFAULT_U_MAX}

    def wrapped() -> Any:
        return SafetyFilterWrapper(gym.make(ENV_ID, **keys), "prev")

    rates = {}
    with single_threaded_blas():
        for name, env in (
            ("vector_env_steps_per_s", LaneKeepingVectorEnv(num_envs, filter="prev", **keys)),
            ("sync_vector_env_steps_per_s", gym.vector.SyncVectorEnv([wrapped] * num_envs)),
        ):
            env.reset(seed=0)
            rng = np.random.default_rng(0)
            actions = rng.uniform(-0.05, 0.05, (steps, num_envs, 1))
            t0 = time.perf_counter()
            for a in actions:
                env.step(a)
            rates[name] = num_envs * steps / (time.perf_counter() - t0)
            env.close()
    return {
        "vector_envs": num_envs,
        **rates,
        "vector_env_speedup": rates["vector_env_steps_per_s"]
        / rates["sync_vector_env_steps_per_s"],
    }


def memory_spec(runs: int):
    """The sweep of (e): ``ceil(runs / 20)`` random roads x :data:`MEMORY_U_MAX` x (standard,
    prev), so at least ``runs`` runs."""
    import math

    from prevlane.experiments.sweep.spec import parse_spec

    per_road = 2 * len(MEMORY_U_MAX)
    return parse_spec(
        {
            "name": "memory",
            "plant": "lane-keeping",
            "duration": MEMORY_EPISODE_S,
            "road": {
                "generator": "random",
                "seeds": {"start": 0, "count": math.ceil(runs / per_road)},
                "params": {"length": 200.0, "design_speed": 12.0},
            },
            "grid": {"u_max": list(MEMORY_U_MAX), "filters": ["standard", "prev"]},
            "options": {"rescue_time": False},
        }
    )


def _rss_mb() -> float:
    """Resident set of this process now (MB), from ``/proc`` where there is one."""
    import resource

    try:
        with open("/proc/self/statm") as statm:
            return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):  # no /proc: the peak so far instead
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def memory_sweep(runs: int) -> dict[str, Any]:
    """(e) in this process (:func:`memory_benchmark` runs it in a fresh one): the sweep of
    :func:`memory_spec` into a temporary directory; its peak resident set (MB)."""
    import resource
    import sys

    from prevlane.experiments.sweep import run_sweep

    spec = memory_spec(runs)
    start_mb = _rss_mb()
    with tempfile.TemporaryDirectory(prefix="prevlane-bench-memory-") as tmp:
        t0 = time.perf_counter()
        result = run_sweep(spec, tmp, progress=False)
        elapsed = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    peak_mb = peak / 2**20 if sys.platform == "darwin" else peak / 1024  # bytes / kB
    return {
        "sweep_memory_runs": result.executed,
        "sweep_memory_failed_runs": result.failed + result.lost,
        "sweep_memory_episode_s": MEMORY_EPISODE_S,
        "sweep_memory_s": elapsed,
        "sweep_10k_rss_start_mb": start_mb,
        "sweep_10k_rss_mb": peak_mb,
    }


def memory_benchmark(runs: int = 10_000) -> dict[str, Any]:
    """(e): :func:`memory_sweep` in a fresh Python process (so that its peak resident set is
    the sweep's, not the other benchmarks')."""
    import json
    import subprocess
    import sys

    code = (
        "import json, sys; from prevlane.experiments.bench_sweep import memory_sweep; "
        f"print(json.dumps(memory_sweep({int(runs)})))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    if done.returncode != 0:
        from prevlane.errors import PrevlaneRuntimeError

        raise PrevlaneRuntimeError(
            f"the memory sweep failed (exit {done.returncode}): {done.stderr.strip()[-2000:]}"
        )
    return json.loads(done.stdout.strip().splitlines()[-1])


def run_benchmark(
    roads: int = 16,
    duration: float = 10.0,
    dask_workers: int = 2,
    repeats: int = 7,
    rounds: int = 2,
    batch: int = 32,
    vector_envs: int = 64,
    memory_runs: int = 10_000,
) -> dict[str, Any]:
    """(a) to (e) of the module docstring; returns a JSON-ready dict."""
    import numpy

    from prevlane._validation import positive_float
    from prevlane.prediction import KERNEL_DESCRIPTION

    check_counts(
        roads=roads,
        dask_workers=dask_workers,
        repeats=repeats,
        rounds=rounds,
        batch=batch,
        vector_envs=vector_envs,
        memory_runs=memory_runs,
    )
    positive_float("duration", duration)
    result: dict[str, Any] = {
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "cpu_count": os.cpu_count(),
        "kernel": KERNEL_DESCRIPTION,
    }
    result.update(episode_benchmark(repeats))
    result.update(batch_benchmark(batch, rounds))
    result.update(vector_env_benchmark(vector_envs))
    result.update(memory_benchmark(memory_runs))
    before = cpu_capacity(dask_workers)
    result.update(throughput_benchmark(roads, duration, dask_workers, rounds))
    result["cpu_capacity"] = [before, cpu_capacity(dask_workers)]
    return result


def target_checks(result: dict[str, Any]) -> list[TargetCheck]:
    return [
        (
            f"Dask ({result['dask_workers']} workers) / in process >= {TARGET_RATIO:g}",
            result["ratio"] >= TARGET_RATIO,
            f"{result['ratio']:.2f}",
        ),
        (
            f"30 s Prev-CBF episode at 100 Hz <= {TARGET_EPISODE_S:g} s (median)",
            result["episode_prev_s_median"] <= TARGET_EPISODE_S,
            f"{result['episode_prev_s_median']:.3f} s",
        ),
        (
            "identical results in process and on Dask",
            result["identical_results"],
            "yes" if result["identical_results"] else "no",
        ),
        (
            f"batched episodes/s >= {TARGET_BATCH_SPEEDUP:g} x one by one",
            result["batch_speedup"] >= TARGET_BATCH_SPEEDUP,
            f"{result['batch_speedup']:.2f} x",
        ),
        (
            f"native vector env steps/s >= {TARGET_BATCH_SPEEDUP:g} x SyncVectorEnv "
            f"({result['vector_envs']} envs, prev)",
            result["vector_env_speedup"] >= TARGET_BATCH_SPEEDUP,
            f"{result['vector_env_speedup']:.2f} x",
        ),
        (
            "identical trajectories batched and one by one",
            result["batch_identical_results"],
            "yes" if result["batch_identical_results"] else "no",
        ),
        (
            f"{result['sweep_memory_runs']}-run sweep, streamed metrics: peak RSS < "
            f"{TARGET_SWEEP_RSS_MB:g} MB",
            result["sweep_10k_rss_mb"] < TARGET_SWEEP_RSS_MB
            and result["sweep_memory_failed_runs"] == 0,
            f"{result['sweep_10k_rss_mb']:.0f} MB",
        ),
    ]


def format_report(result: dict[str, Any]) -> str:
    r = result
    lines = [
        f"prevlane sweep benchmark: python {r['python']}, numpy {r['numpy']}, "
        f"{r['cpu_count']} CPUs, kernel: {r['kernel']}",
        "",
        f"(a) {r['runs']} lane-keeping runs of {r['episode_duration_s']:g} s at 100 Hz "
        f"(random roads x u_max 0.1, 0.18 x standard, prev); best of {r['rounds']} rounds",
        f"    in process:          {r['episodes_per_s_in_process']:7.2f} episodes/s "
        f"({r['in_process_s']:.1f} s)",
        f"    Dask, {r['dask_workers']} workers:      {r['episodes_per_s_dask']:7.2f} episodes/s "
        f"({r['dask_s']:.1f} s; + {r['cluster_start_s']:.1f} s cluster start, "
        f"{r['dask_worker_startup_s']:.1f} s worker imports)",
        "    rounds (episodes/s): in process "
        + ", ".join(f"{v:.2f}" for v in r["episodes_per_s_in_process_rounds"])
        + "; Dask "
        + ", ".join(f"{v:.2f}" for v in r["episodes_per_s_dask_rounds"]),
        f"    ratio: {r['ratio']:.2f}; identical results: {r['identical_results']}; "
        f"failed runs: {r['failed_runs']}",
        f"    control: {r['dask_workers']} busy processes got {r['cpu_capacity'][0]:.2f} CPUs "
        f"before and {r['cpu_capacity'][1]:.2f} after",
        "",
        f"(b) one 30 s episode at 100 Hz ({r['episode_steps']} steps, u_max = "
        f"{r['episode_u_max']:g} rad), simulation only, median (min):",
    ]
    for label, key in (
        ("Prev-CBF (sampled, prev)", "prev"),
        ("Prev-CBF (continuous, prev-ct)", "prev_ct"),
        ("standard CBF", "standard"),
    ):
        lines.append(
            f"    {label:<32}{r[f'episode_{key}_s_median']:.3f} s "
            f"({r[f'episode_{key}_s_min']:.3f} s)"
        )
    full = r["episode_prev_run_one_s_median"]
    lines.append(f"    {'prev with metrics (run_one)':<32}{full:.3f} s")
    lines += [
        "",
        f"(c) {r['batch_episodes']} Prev-CBF episodes of 10 s at 100 Hz, best of {r['rounds']} "
        f"rounds:",
        f"    one by one:          {r['episodes_per_s_one_by_one']:7.2f} episodes/s",
        f"    batched:             {r['episodes_per_s_batched']:7.2f} episodes/s "
        f"({r['batch_speedup']:.2f} x); identical: {r['batch_identical_results']}",
        "",
        f"(d) {r['vector_envs']} lane-keeping environments with the Prev-CBF, "
        f"{VECTOR_STEPS} steps:",
        f"    native vector env:   {r['vector_env_steps_per_s']:9.0f} env steps/s "
        f"({r['vector_env_speedup']:.2f} x)",
        f"    SyncVectorEnv:       {r['sync_vector_env_steps_per_s']:9.0f} env steps/s",
        "",
        f"(e) {r['sweep_memory_runs']} lane-keeping runs of {r['sweep_memory_episode_s']:g} s in "
        f"process ({r['sweep_memory_s']:.0f} s, {r['sweep_memory_failed_runs']} failed):",
        f"    peak RSS {r['sweep_10k_rss_mb']:.0f} MB ({r['sweep_10k_rss_start_mb']:.0f} MB "
        f"after the imports)",
    ]
    return report(lines, target_checks(r))


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``sweep`` under ``prevlane bench``."""
    return add_benchmark_parser(
        subparsers,
        "sweep",
        doc=__doc__,
        help="episodes/s in process vs on a local Dask cluster; time of a 30 s episode",
        options=(
            ("--roads", int, 16, "random roads in the throughput sweep (4 runs each)"),
            ("--duration", float, 10.0, "simulated time per throughput run (s)"),
            ("--dask-workers", int, 2, "worker processes of the local Dask cluster"),
            ("--repeats", int, 7, "repeats of the 30 s episode"),
            ("--batch", int, 32, "episodes of the batched-vs-one-by-one comparison"),
            ("--vector-envs", int, 64, "environments of the vector-env comparison"),
            (
                "--memory-runs",
                int,
                10_000,
                "runs of the memory sweep (peak RSS, key sweep_10k_rss_mb)",
            ),
            ("--rounds", int, 2, "alternations in process / Dask; the best of each counts"),
        ),
        benchmark=run_benchmark,
        format_report=format_report,
        target_checks=target_checks,
    )
