"""The vectorised step of a batch (:mod:`prevlane.batch_path`): the legacy inputs, the ``prev``
filter and the plants of ``B`` episodes in one call each equal the episodes run one by one
with :func:`prevlane.sim.simulate`, bit for bit, on mixed roads and input bounds, with
infeasible steps (recovery input) inside the batch; the compiled batch filter equals
:meth:`SafetyFilter.step` row by row on random states near the bound (hypothesis)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from prevlane.controllers.lqr import LaneKeepingLQR

from prevlane import LinearSystem
from prevlane.batch_path import VectorPath
from prevlane.factory import make_filter
from prevlane.loop import BatchClosedLoop
from prevlane.preview import Preview
from prevlane.schedule import PreviewSchedule
from prevlane.signals import as_signal
from prevlane.sim import ExactStepper, Trajectory, simulate, simulate_batch
from tests.core.batch_cases import CONFIG, DT, ROADS, U_MAX, X0
from tests.core.batch_cases import arc as _arc
from tests.core.core_oracles import LK, LK_Y_MAX, lane_matrices

#: Every column of a trajectory but the filter's wall-clock time (and the period ``dt``).
COLUMNS = tuple(
    field.name
    for field in dataclasses.fields(Trajectory)
    if field.name not in ("filter_time", "dt")
)


@pytest.fixture(scope="module")
def lane() -> LinearSystem:
    return LinearSystem(*lane_matrices())


@pytest.fixture(scope="module")
def lqr() -> LaneKeepingLQR:
    """The lane-keeping LQR with a weak feedforward, so the filter has work on the bends."""
    return LaneKeepingLQR([0.05, 0.02, 0.9, 0.05])


def _prev(system, u_max):
    return make_filter("prev", system, LK_Y_MAX, u_max, period=DT)


def _batch(lane, lqr, u_max=U_MAX, roads=ROADS, x0=X0, filters=None):
    schedules = [
        PreviewSchedule(as_signal(road), CONFIG.grid, 0.0, DT, CONFIG.n_steps) for road in roads
    ]
    if filters is None:
        filters = [_prev(lane, u) for u in u_max]
    return BatchClosedLoop(
        ExactStepper(lane, DT), schedules, x0, legacy=lqr, safety_filters=filters
    )


def _alone(lane, lqr, i, u_max=U_MAX):
    return simulate(lane, X0[i], ROADS[i], lqr, CONFIG, _prev(lane, u_max[i]))


@pytest.mark.parametrize("record", ["full", "metrics"])
def test_vectorised_batch_is_one_by_one_bit_for_bit(lane, lqr, record):
    together = simulate_batch(
        lane, X0, list(ROADS), lqr, CONFIG, [_prev(lane, u) for u in U_MAX], record=record
    )
    statuses = set()
    for i, trajectory in enumerate(together):
        alone = _alone(lane, lqr, i)
        statuses |= set(alone.status.tolist())
        for name in COLUMNS:
            got = getattr(trajectory, name)
            if got is None:
                assert record == "metrics"
                continue
            assert np.array_equal(got, getattr(alone, name), equal_nan=got.dtype.kind == "f"), (
                f"episode {i}: {name}"
            )
    # the sharp arc at u_max 0.03 leaves the status-OK path: those rows are the filter's own
    assert statuses - {"ok"}, statuses


def test_a_batch_without_filters_is_vectorised_and_one_by_one_bit_for_bit(lane, lqr):
    """No filter: each row's legacy input clipped to its bound (the loop's clip), the same
    numbers as the episodes alone, including the rows whose input saturates."""
    schedules = [
        PreviewSchedule(as_signal(road), CONFIG.grid, 0.0, DT, CONFIG.n_steps) for road in ROADS
    ]
    batch = BatchClosedLoop(ExactStepper(lane, DT), schedules, X0, legacy=lqr, u_max=list(U_MAX))
    steps = [batch.step_arrays() for _ in range(CONFIG.n_steps)]
    assert isinstance(batch._vector, VectorPath)
    saturated = 0
    for i in range(len(ROADS)):
        alone = simulate(lane, X0[i], ROADS[i], lqr, CONFIG, None, u_max=U_MAX[i])
        u = np.array([step.u[i, 0] for step in steps])
        assert np.array_equal(u, alone.u[:, 0]), i
        assert np.array_equal(steps[-1].x_next[i], alone.x[-1]), i
        saturated += int(np.sum(np.abs(u) == U_MAX[i]))
        assert {step.status[i] for step in steps} == {"none"}
    assert saturated > 0


def test_the_vectorised_path_is_taken_and_its_rows_leave_it_when_infeasible(lane, lqr):
    batch = _batch(lane, lqr)
    steps = [batch.step_arrays() for _ in range(CONFIG.n_steps)]
    assert isinstance(batch._vector, VectorPath)
    status = np.array([step.status for step in steps])
    assert (status[:, :3] == "ok").all()
    assert (status[:, 3] != "ok").any()
    assert not np.array([step.feasible for step in steps])[:, 3].all()


def test_episodes_read_after_vectorised_steps_are_at_the_batch_state(lane, lqr):
    batch = _batch(lane, lqr)
    for _ in range(57):
        last = batch.step_arrays()
    for i, episode in enumerate(batch.episodes):
        alone = _alone(lane, lqr, i)
        assert episode.k == 57
        assert np.array_equal(episode.x, alone.x[57])
        assert np.array_equal(episode.x, last.x_next[i])
        assert episode.preview.values[0, 0] == alone.d[57, 0]
    # per-episode steps and vectorised steps interleave
    records = batch.step()
    again = batch.step_arrays()
    for i in range(len(ROADS)):
        alone = _alone(lane, lqr, i)
        assert np.array_equal(records[i].x_next, alone.x[58])
        assert np.array_equal(again.x_next[i], alone.x[59])


def test_a_batch_that_does_not_qualify_steps_episode_by_episode(lane, lqr):
    """A row with the standard CBF: no vectorised path, the same numbers."""
    a_max = 0.5 * LK["Cf"] * 0.18 / LK["M"]
    filters = [_prev(lane, u) for u in U_MAX[:3]]
    filters.append(make_filter("standard", lane, LK_Y_MAX, 0.18, period=DT, a_max=a_max))
    batch = _batch(lane, lqr, filters=filters)
    first = batch.step_arrays()
    assert batch._vector is None
    assert first.status[3] in ("ok", "no_authority")
    steps = [first] + [batch.step_arrays() for _ in range(CONFIG.n_steps - 1)]
    alone = _alone(lane, lqr, 1)
    assert np.array_equal(np.array([s.u[1, 0] for s in steps]), alone.u[:, 0])


def test_a_restarted_episode_steps_at_its_own_step_on_the_vectorised_path(lane, lqr):
    """After a restart the rows are at different steps (a vector environment's autoreset);
    rows left out of ``active`` keep their state; every row still equals its episode alone."""
    batch = _batch(lane, lqr)
    for _ in range(10):
        batch.step_arrays()
    longer = CONFIG.n_steps + 150  # its samples need a longer table than the batch's
    schedule = PreviewSchedule(as_signal(ROADS[0]), CONFIG.grid, 0.0, DT, longer)
    batch.restart(2, schedule, X0[0], legacy=lqr, safety_filter=_prev(lane, U_MAX[0]))
    active = np.array([True, True, True, False])
    for _ in range(20):
        step = batch.step_arrays(active=active)
    assert isinstance(batch._vector, VectorPath)
    assert step.k.tolist() == [29, 29, 19, -1]
    assert np.isnan(step.u[3, 0]) and step.status[3] == "none"
    with pytest.raises(Exception, match="different steps"):
        _ = batch.k
    first, second = _alone(lane, lqr, 0), _alone(lane, lqr, 3)
    assert np.array_equal(step.x_next[0], first.x[30])
    assert np.array_equal(step.x_next[2], first.x[20])  # road 0 from X0[0] again
    assert np.array_equal(step.x_next[3], second.x[10])  # held at step 10
    assert step.u[2, 0] == first.u[19, 0]
    episodes = batch.episodes
    assert [episode.k for episode in episodes] == [30, 30, 20, 10]
    assert np.array_equal(episodes[2].x, first.x[20])


@settings(max_examples=60, deadline=None)
@given(
    y=st.floats(-0.65, 0.65),
    nu=st.floats(-1.0, 1.0),
    psi=st.floats(-0.08, 0.08),
    r=st.floats(-0.3, 0.3),
    kappa=st.floats(-0.05, 0.05),
    u_legacy=st.floats(-0.4, 0.4),
    u_max=st.sampled_from([0.03, 0.1, 0.18]),
)
def test_the_batch_filter_equals_the_filter_row_by_row(lane, y, nu, psi, r, kappa, u_legacy, u_max):
    """Random states near and past the bound: every row the kernel takes equals
    ``SafetyFilter.step`` bit for bit, and every row it leaves is one the filter does not
    solve with status OK."""
    road = _arc(0.2, 10.0, kappa)
    schedule = PreviewSchedule(as_signal(road), CONFIG.grid, 0.0, DT, CONFIG.n_steps)
    x = np.array([y, nu, psi, r])
    filters = [_prev(lane, u_max), _prev(lane, u_max)]
    loop = BatchClosedLoop(
        ExactStepper(lane, DT),
        [schedule, schedule],
        np.array([x, -x]),
        legacy=LaneKeepingLQR([0.05, 0.02, 0.9, 0.05]),
        safety_filters=filters,
    )
    path = VectorPath.build(loop._stepper, loop._episodes)
    assert path is not None
    X = np.array([x, -x])
    k = 3
    legacy = np.array([[u_legacy], [-u_legacy]])
    step = path.step(np.full(2, k, dtype=np.intp), X, legacy)
    reference = [
        _prev(lane, u_max).step(X[i], Preview(CONFIG.grid, schedule.values(k)), legacy[i, 0])
        for i in range(2)
    ]
    for i, result in enumerate(reference):
        assert step.status[i] == result.status.value
        assert step.u[i, 0] == result.u[0]
        assert step.intervened[i] == result.intervened
        assert step.feasible[i] == result.feasible
        for name in ("h_up", "h_lo", "stopping_time"):
            want = getattr(result, name)
            got = getattr(step, name)[i]
            assert (np.isnan(got) and (want is None or np.isnan(want))) or got == want, name


def test_linear_feedback_is_the_controller(lqr):
    """The legacy protocol: ``k_d d(t) - K x`` evaluated in the batch is ``lqr(t, x, preview)``
    bit for bit."""
    rng = np.random.default_rng(3)
    X = rng.normal(size=(200, 4)) * [0.5, 1.0, 0.05, 0.2]
    d = rng.normal(size=(200, 1)) * 0.5
    gain, d_gain = lqr.linear_feedback()
    batched = (d_gain * d).sum(axis=1) - np.matmul(X[:, None, :], gain[:, None])[:, 0, 0]
    grid = CONFIG.grid
    for i in range(200):
        values = np.full((grid.n_samples, 1), d[i, 0])
        assert lqr(0.0, X[i], Preview(grid, values))[0] == batched[i]
