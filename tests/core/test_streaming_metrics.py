"""Runs recorded with ``record="metrics"`` (:func:`prevlane.sim.simulate`,
:func:`prevlane.sim.simulate_batch`) keep the columns of :data:`prevlane.sim.METRIC_COLUMNS`
bit for bit as a full record, so every metric of :func:`experiments.metrics.trajectory_metrics`
is the same to the last bit (the wall-clock filter timings aside), on mixed roads, filters,
input bounds, input delays and infeasible steps; they hold less memory per step."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from prevlane.experiments.metrics import trajectory_metrics

from prevlane import ConfigurationError, LinearSystem
from prevlane.sim import METRIC_COLUMNS, SimulationConfig, simulate, simulate_batch
from tests.core.core_oracles import LK_Y_MAX
from tests.core.test_batch_loop import CONFIG, ROADS, U_MAX, X0, _filter, lane, lqr  # noqa: F401

#: Metrics measured with the wall clock: they differ between any two executions.
TIMING_METRICS = ("filter_us_median", "filter_us_p99")
#: The MPC filter takes 7-35 s a run here (a QP over the horizon each step): slow.
FILTERS = ("none", "standard", "prev", "prev-ct", pytest.param("mpc", marks=pytest.mark.slow))


def _same_metrics(streamed, full) -> None:
    a, b = trajectory_metrics(streamed, LK_Y_MAX), trajectory_metrics(full, LK_Y_MAX)
    assert list(a) == list(b)
    for key in a:
        if key in TIMING_METRICS:
            assert (a[key] is None) == (b[key] is None), key
        elif isinstance(a[key], float) and math.isnan(a[key]):
            assert math.isnan(b[key]), key
        else:
            assert a[key] == b[key], (key, a[key], b[key])
            assert type(a[key]) is type(b[key]), key


def _same_columns(streamed, full) -> None:
    for name in METRIC_COLUMNS:
        got, want = getattr(streamed, name), getattr(full, name)
        if name == "filter_time":  # wall clock: only where it is defined
            np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
        else:
            np.testing.assert_array_equal(got, want, err_msg=name)
    assert streamed.status is None and streamed.intervened is None
    assert streamed.u_applied is None


def _run(system, legacy, name, road, x0, u_max, record, **options):
    f = None if name == "none" else _filter(name, system, u_max)
    return simulate(system, x0, road, legacy, CONFIG, f, u_max, record=record, **options)


@pytest.mark.parametrize("name", FILTERS)
@pytest.mark.parametrize("episode", range(len(ROADS)))
def test_streamed_metrics_equal_recorded(lane, lqr, name, episode):  # noqa: F811
    road, x0, u_max = ROADS[episode], X0[episode], U_MAX[episode]
    full = _run(lane, lqr, name, road, x0, u_max, "full")
    streamed = _run(lane, lqr, name, road, x0, u_max, "metrics")
    _same_columns(streamed, full)
    _same_metrics(streamed, full)


def test_streamed_metrics_cover_infeasible_steps_and_a_delay(lane, lqr):  # noqa: F811
    """The sharp arc at ``u_max = 0.03`` makes the filter report infeasible steps; with an
    input delay the full record keeps ``u_applied`` apart and the streamed one drops it."""
    full = _run(lane, lqr, "prev", ROADS[3], X0[3], 0.03, "full")
    assert (~full.feasible).any()
    _same_metrics(_run(lane, lqr, "prev", ROADS[3], X0[3], 0.03, "metrics"), full)
    delayed = {"input_delay": 0.05}
    full = _run(lane, lqr, "standard", ROADS[0], X0[0], 0.18, "full", **delayed)
    streamed = _run(lane, lqr, "standard", ROADS[0], X0[0], 0.18, "metrics", **delayed)
    assert full.u_applied is not full.u
    _same_columns(streamed, full)
    _same_metrics(streamed, full)


def test_batched_streamed_metrics_equal_one_by_one_recorded(lane, lqr):  # noqa: F811
    names = ("prev", "standard", "prev-ct", "none")
    filters = [
        None if n == "none" else _filter(n, lane, u) for n, u in zip(names, U_MAX, strict=True)
    ]
    batched = simulate_batch(
        lane, X0, list(ROADS), lqr, CONFIG, filters, list(U_MAX), record="metrics"
    )
    for traj, name, road, x0, u_max in zip(batched, names, ROADS, X0, U_MAX, strict=True):
        full = _run(lane, lqr, name, road, x0, u_max, "full")
        _same_columns(traj, full)
        _same_metrics(traj, full)


@settings(
    max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    kappa=st.floats(-0.04, 0.04),
    u_max=st.floats(0.02, 0.5),
    name=st.sampled_from(("none", "standard", "prev")),
    y0=st.floats(-0.5, 0.5),
)
def test_streamed_equals_recorded_property(lane, lqr, kappa, u_max, name, y0):  # noqa: F811
    config = SimulationConfig(dt=0.01, duration=1.0, preview_horizon=1.0, preview_step=0.01)
    road = lambda t: 20.0 * kappa * np.ones_like(np.asarray(t, dtype=float))  # noqa: E731
    x0 = np.array([y0, 0.0, 0.0, 0.0])
    runs = {
        record: simulate(
            lane,
            x0,
            road,
            lqr,
            config,
            None if name == "none" else _filter(name, lane, u_max),
            u_max,
            record=record,
        )
        for record in ("full", "metrics")
    }
    _same_columns(runs["metrics"], runs["full"])
    _same_metrics(runs["metrics"], runs["full"])


def _peak_bytes(system: LinearSystem, legacy, record: str) -> int:
    f = _filter("prev", system, 0.18)
    tracemalloc.start()
    try:
        simulate(system, X0[0], ROADS[0], legacy, CONFIG, f, record=record)
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_streamed_run_holds_less_memory(lane, lqr):  # noqa: F811
    """Peak traced memory of one run (caches warmed by a first run): the streamed record
    keeps no per-step Python objects, the full one a tuple of filter fields per step."""
    _peak_bytes(lane, lqr, "full")
    full, streamed = _peak_bytes(lane, lqr, "full"), _peak_bytes(lane, lqr, "metrics")
    assert streamed < 0.75 * full, (streamed, full)


@pytest.mark.parametrize("bad", ["partial", None, True, 1])
def test_bad_record_is_named(lane, lqr, bad):  # noqa: F811
    with pytest.raises(ConfigurationError, match=r"record must be one of 'full', 'metrics'"):
        simulate(lane, X0[0], ROADS[0], lqr, CONFIG, record=bad)
    with pytest.raises(ConfigurationError, match=r"record must be one of"):
        simulate_batch(lane, X0[:1], [ROADS[0]], lqr, CONFIG, record=bad)
