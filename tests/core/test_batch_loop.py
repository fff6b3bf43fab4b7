"""B episodes stepped together (:class:`prevlane.loop.BatchClosedLoop`,
:func:`prevlane.sim.simulate_batch`) are the same episodes run one by one with
:func:`prevlane.sim.simulate`: to 1e-12 for any batch, bit for bit for a batch of one; bad
shapes raise one-line errors naming the parameter (and the episode)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import solve_continuous_are

from prevlane import ConfigurationError, LinearSystem, PrevlaneRuntimeError, SafetyFilter
from prevlane.errors import NonFiniteError, ShapeError
from prevlane.factory import make_filter
from prevlane.loop import BatchClosedLoop, ClosedLoop
from prevlane.preview import PreviewGrid
from prevlane.sampled import SampledPreviewCBF
from prevlane.schedule import PreviewSchedule
from prevlane.signals import as_signal
from prevlane.sim import ExactStepper, SimulationConfig, simulate, simulate_batch
from tests.core.batch_cases import CONFIG, DT, ROADS, U_MAX, V0, X0
from tests.core.core_oracles import (
    EXO_U_MAX,
    EXO_Y_MAX,
    LK,
    LK_Y_MAX,
    exo_torque,
    lane_matrices,
)

#: Largest difference allowed between a batched episode and the same episode alone.
ATOL = 1e-12


@pytest.fixture(scope="module")
def lane() -> LinearSystem:
    return LinearSystem(*lane_matrices())


@pytest.fixture(scope="module")
def lqr(lane):
    """``u = -K x``: the LQR of Q = diag(0.1, 0.01, 0.1, 0.01), R = 10 (no feedforward: the
    filter has work on the bends)."""
    Q, R = np.diag([0.1, 0.01, 0.1, 0.01]), np.array([[10.0]])
    P = solve_continuous_are(lane.A, lane.B, Q, R)
    K = np.linalg.solve(R, lane.B.T @ P)

    def legacy(t, x, preview):
        return -K @ x

    return legacy


def _filter(name, system, u_max):
    a_max = 0.5 * LK["Cf"] * u_max / LK["M"] if name == "standard" else None
    return make_filter(name, system, LK_Y_MAX, u_max, period=DT, a_max=a_max)


def _assert_same(batched, alone, exact=False):
    """Two trajectories equal: to :data:`ATOL` (bit for bit with ``exact``) in every float
    column, exactly in the flags and statuses."""
    for name in ("x", "y", "u", "u_legacy", "u_nominal", "h_up", "h_lo", "stopping_time", "d"):
        got, want = getattr(batched, name), getattr(alone, name)
        if exact:
            np.testing.assert_array_equal(got, want, err_msg=name)
        else:
            np.testing.assert_allclose(got, want, rtol=0.0, atol=ATOL, err_msg=name)
    for name in ("t", "intervened", "feasible", "status"):
        np.testing.assert_array_equal(getattr(batched, name), getattr(alone, name), err_msg=name)


def _one_by_one(system, legacy, names, u_maxes=U_MAX, x0=X0, roads=ROADS, **options):
    return [
        simulate(system, x, road, legacy, CONFIG, _filter(name, system, u), u, **options)
        for x, road, name, u in zip(x0, roads, names, u_maxes, strict=True)
    ]


def _batched(system, legacy, names, u_maxes=U_MAX, x0=X0, roads=ROADS, **options):
    filters = [_filter(name, system, u) for name, u in zip(names, u_maxes, strict=True)]
    return simulate_batch(
        system, x0, list(roads), legacy, CONFIG, filters, list(u_maxes), **options
    )


def test_batch_of_one_is_simulate_bit_for_bit(lane, lqr):
    alone = simulate(lane, X0[2], ROADS[2], lqr, CONFIG, _filter("prev", lane, 0.18))
    (batched,) = simulate_batch(
        lane, X0[2:3], [ROADS[2]], lqr, CONFIG, [_filter("prev", lane, 0.18)]
    )
    _assert_same(batched, alone, exact=True)
    np.testing.assert_array_equal(batched.filter_time.shape, alone.filter_time.shape)
    assert alone.intervened.any()  # the filter acted in this run


@pytest.mark.parametrize("name", ["none", "standard", "prev"])
def test_batch_equals_one_by_one(lane, lqr, name):
    names = [name] * len(ROADS)
    batched = _batched(lane, lqr, names)
    alone = _one_by_one(lane, lqr, names)
    for b, a in zip(batched, alone, strict=True):
        _assert_same(b, a)
    if name != "none":
        assert any(a.intervened.any() for a in alone)


def test_mixed_filters_and_an_infeasible_episode_in_one_batch(lane, lqr):
    """One batch of the three filters on four roads, initial states and bounds; the last
    episode (a sharp arc at u_max = 0.03) has infeasible steps, the Prev-CBF's episode on the
    right bend none."""
    names = ["none", "standard", "prev", "prev"]
    batched = _batched(lane, lqr, names)
    alone = _one_by_one(lane, lqr, names)
    for b, a in zip(batched, alone, strict=True):
        _assert_same(b, a)
    assert not alone[3].feasible.all() and (alone[3].status != "ok").any()
    assert alone[2].feasible.all() and alone[2].intervened.any()


def test_batch_with_an_input_delay_equals_one_by_one(lane, lqr):
    """A delay of 3 periods: the delay-aware Prev-CBF of each episode gets its own inputs in
    flight."""
    names = ["prev", "none", "prev"]
    delay = 3 * DT

    def delayed_filter(name, u):
        if name == "none":
            return None
        bounds = (-V0 * 0.05, V0 * 0.05)  # beyond every road's curvature
        return make_filter(
            name, lane, LK_Y_MAX, u, period=DT, input_delay=delay, disturbance_bounds=bounds
        )

    config = SimulationConfig(dt=DT, duration=1.5, preview_horizon=2.0, preview_step=0.01)
    u_maxes = U_MAX[:3]
    filters = [delayed_filter(n, u) for n, u in zip(names, u_maxes, strict=True)]
    flight = [[0.0, 0.01, 0.02], None, [-0.01, 0.0, 0.0]]
    batched = simulate_batch(
        lane,
        X0[:3],
        list(ROADS[:3]),
        lqr,
        config,
        filters,
        list(u_maxes),
        input_delay=delay,
        inputs_in_flight0=flight,
    )
    for i, (name, u) in enumerate(zip(names, u_maxes, strict=True)):
        alone = simulate(
            lane,
            X0[i],
            ROADS[i],
            lqr,
            config,
            delayed_filter(name, u),
            u,
            input_delay=delay,
            inputs_in_flight0=flight[i],
        )
        _assert_same(batched[i], alone)
        np.testing.assert_allclose(batched[i].u_applied, alone.u_applied, rtol=0.0, atol=ATOL)
        if i == 2:
            assert alone.intervened.any()


class _PlainStepper:
    """A plant with the stepper interface and no ``stacked`` matrix (as a plant that is not one
    linear map would be): the batch steps each episode with it."""

    def __init__(self, stepper):
        self.system, self.dt, self._stepper = stepper.system, stepper.dt, stepper

    def step(self, x, u, d_now, d_next):
        return self._stepper.step(x, u, d_now, d_next)


def test_a_stepper_without_a_product_steps_each_episode(lane, lqr):
    stepper = ExactStepper(lane, DT)
    schedules = [PreviewSchedule(as_signal(r), CONFIG.grid, 0.0, DT, 50) for r in ROADS]
    plain = BatchClosedLoop(_PlainStepper(stepper), schedules, X0, legacy=lqr, u_max=0.1)
    shared = BatchClosedLoop(stepper, schedules, X0, legacy=lqr, u_max=0.1)
    for _ in range(50):
        for p, s in zip(plain.step(), shared.step(), strict=True):
            np.testing.assert_allclose(p.x_next, s.x_next, rtol=0.0, atol=ATOL)
    assert plain.done and shared.done and plain.k == 50
    np.testing.assert_allclose(plain.x, shared.x, rtol=0.0, atol=ATOL)


def test_given_inputs_drive_each_episode(lane):
    """Inputs given to step (the environment's actions) act row by row: (B,) for one input."""
    stepper = ExactStepper(lane, DT)
    schedules = [PreviewSchedule(as_signal(r), CONFIG.grid, 0.0, DT, 3) for r in ROADS[:2]]
    batch = BatchClosedLoop(stepper, schedules, X0[:2], u_max=[0.1, 0.2])
    records = batch.step([0.15, -0.5])
    np.testing.assert_array_equal([r.u[0] for r in records], [0.1, -0.2])
    for i, record in enumerate(records):
        d = schedules[i].at_steps
        want = stepper.step(X0[i], record.u, d[0], d[1])
        np.testing.assert_allclose(record.x_next, want, rtol=0.0, atol=ATOL)
        assert batch.episodes[i].x is record.x_next
    assert batch.x.shape == (2, 4) and batch.k == 1 and batch.size == 2


# -- bad input --------------------------------------------------------------------------------


def _one_line(exc_info, *words):
    message = str(exc_info.value)
    assert "\n" not in message
    for word in words:
        assert word in message, message


def _schedules(n, steps=5, count=2):
    return [PreviewSchedule(as_signal(r), CONFIG.grid, 0.0, DT, steps) for r in ROADS[:count]]


def test_bad_shapes_name_the_parameter(lane, lqr):
    stepper = ExactStepper(lane, DT)
    with pytest.raises(ShapeError) as info:
        BatchClosedLoop(stepper, _schedules(2), X0, legacy=lqr)
    _one_line(info, "x0", "(2, 4)", "(4, 4)")
    assert info.value.field == "x0"
    with pytest.raises(ShapeError) as info:
        BatchClosedLoop(stepper, _schedules(2), X0[:2], legacy=lqr, u_max=[0.1, 0.2, 0.3])
    _one_line(info, "u_max", "2 values", "got 3")
    with pytest.raises(ConfigurationError) as info:
        BatchClosedLoop(stepper, _schedules(2)[0], X0[:1], legacy=lqr)
    _one_line(info, "schedules", "PreviewSchedule")
    with pytest.raises(ShapeError) as info:
        BatchClosedLoop(stepper, [], np.zeros((0, 4)), legacy=lqr)
    _one_line(info, "schedules", "at least one")
    uneven = [*_schedules(2, steps=5, count=1), *_schedules(2, steps=6, count=1)]
    with pytest.raises(ConfigurationError) as info:
        BatchClosedLoop(stepper, uneven, X0[:2], legacy=lqr)
    _one_line(info, "n_steps", "[5, 6]")
    with pytest.raises(ConfigurationError) as info:
        simulate_batch(lane, X0[:1], ROADS[0], lqr, CONFIG)
    _one_line(info, "disturbances", "list")


def test_an_episode_error_names_the_episode(lane, lqr):
    stepper = ExactStepper(lane, DT)
    x0 = X0[:2].copy()
    x0[1, 2] = math.nan
    with pytest.raises(NonFiniteError) as info:
        BatchClosedLoop(stepper, _schedules(2), x0, legacy=lqr)
    _one_line(info, "episode 1:", "x0")
    flt = _filter("prev", lane, 0.1)
    with pytest.raises(ConfigurationError) as info:
        BatchClosedLoop(stepper, _schedules(2), X0[:2], safety_filters=flt)
    _one_line(info, "safety_filters", "one filter per episode")
    other = LinearSystem(*lane_matrices())
    with pytest.raises(ConfigurationError) as info:
        BatchClosedLoop(
            stepper, _schedules(2), X0[:2], safety_filters=[flt, _filter("prev", other, 0.1)]
        )
    _one_line(info, "episode 1:", "same LinearSystem")


def test_bad_given_inputs_raise_before_any_episode_advances(lane):
    stepper = ExactStepper(lane, DT)
    batch = BatchClosedLoop(stepper, _schedules(2), X0[:2], u_max=0.1)
    x = batch.x
    with pytest.raises(ShapeError) as info:
        batch.step(np.zeros((3, 1)))
    _one_line(info, "u_legacy", "(2, 1)", "(3, 1)")
    with pytest.raises(ShapeError) as info:
        batch.step("left")
    _one_line(info, "u_legacy", "(2, 1)")
    with pytest.raises(NonFiniteError) as info:
        batch.step([0.0, math.inf])
    _one_line(info, "episode 1:", "non-finite", "step 0")
    assert batch.k == 0 and all(e.k == 0 for e in batch.episodes)
    np.testing.assert_array_equal(batch.x, x)
    batch.step([0.0, 0.0])  # still usable
    assert batch.k == 1


def test_a_legacy_failure_names_its_episode_and_stops_the_batch(lane, lqr):
    def broken(t, x, preview):
        return [math.nan] if t > 0.015 else [0.0]

    stepper = ExactStepper(lane, DT)
    batch = BatchClosedLoop(stepper, _schedules(2), X0[:2], legacy=[lqr, broken], u_max=0.1)
    batch.step()
    batch.step()
    with pytest.raises(NonFiniteError) as info:
        batch.step()
    _one_line(info, "episode 1:", "non-finite", "step 2")
    with pytest.raises(PrevlaneRuntimeError) as info:
        batch.step()
    _one_line(info, "episode 1 failed", "new batch")


def test_a_finished_batch_refuses_a_step(lane):
    batch = BatchClosedLoop(ExactStepper(lane, DT), _schedules(2, steps=1), X0[:2], u_max=0.1)
    batch.step([0.0, 0.0])
    assert batch.done
    with pytest.raises(PrevlaneRuntimeError):
        batch.step([0.0, 0.0])


# -- property -------------------------------------------------------------------------------


@settings(max_examples=10, deadline=None)
@given(
    B=st.integers(1, 4),
    seed=st.integers(0, 2**16),
    u_max=st.floats(0.3, 2.0),
)
def test_any_batch_of_exoskeleton_episodes_equals_one_by_one(exo_system, B, seed, u_max):
    """Random initial states inside the bound, phase-shifted torques and bounds: batched ==
    alone, to 1e-12 (bit for bit for B = 1)."""
    rng = np.random.default_rng(seed)
    config = SimulationConfig(dt=DT, duration=0.6, preview_horizon=0.5, preview_step=0.01)
    x0 = np.column_stack([rng.uniform(-0.8, 0.8, B) * EXO_Y_MAX, rng.uniform(-0.5, 0.5, B)])
    shifts = rng.uniform(0.0, 2.0, B)
    torques = [lambda t, s=s: 2.0 * exo_torque(np.asarray(t) + s) for s in shifts]
    bounds = [u_max * EXO_U_MAX / 1.2 * (1 + 0.2 * i) for i in range(B)]

    def legacy(t, x, preview):
        return np.array([3.0 * math.sin(4.0 * t) - 4.0 * x[0]])

    def flt(u):
        return SafetyFilter(SampledPreviewCBF(exo_system, EXO_Y_MAX, u, period=DT))

    batched = simulate_batch(
        exo_system, x0, torques, legacy, config, [flt(u) for u in bounds], bounds
    )
    for i in range(B):
        alone = simulate(exo_system, x0[i], torques[i], legacy, config, flt(bounds[i]), bounds[i])
        _assert_same(batched[i], alone, exact=B == 1)


def test_the_grid_of_the_schedules_may_differ(lane, lqr):
    """The preview grid is the filter's: two episodes with different grids step together."""
    stepper = ExactStepper(lane, DT)
    grids = [PreviewGrid.uniform(2.0, 0.01), PreviewGrid.uniform(1.5, 0.05)]
    schedules = [
        PreviewSchedule(as_signal(r), g, 0.0, DT, 20) for r, g in zip(ROADS, grids, strict=False)
    ]
    batch = BatchClosedLoop(stepper, schedules, X0[:2], legacy=lqr, u_max=0.1)
    for _ in range(20):
        records = batch.step()
    for i in range(2):
        loop = ClosedLoop(stepper, schedules[i], X0[i], legacy=lqr, u_max=0.1)
        for _ in range(20):
            alone = loop.step()
        np.testing.assert_allclose(records[i].x_next, alone.x_next, rtol=0.0, atol=ATOL)


def test_restart_and_active_episodes_step_as_alone(lane, lqr):
    """Episodes restarted and stepped on their own (a vector environment's autoreset) stay each
    the ClosedLoop of its episode."""
    stepper = ExactStepper(lane, DT)
    schedules = _schedules(4, steps=8, count=3)
    batch = BatchClosedLoop(stepper, schedules, X0[:3], legacy=lqr, u_max=0.1)
    alone = [
        ClosedLoop(stepper, s, x, legacy=lqr, u_max=0.1)
        for s, x in zip(schedules, X0, strict=False)
    ]
    masks = [None, [True, False, True], [True, True, False], None]
    for mask in masks:
        records = batch.step(active=None if mask is None else np.array(mask))
        for i, record in enumerate(records):
            if mask is not None and not mask[i]:
                assert record is None
                continue
            want = alone[i].step()
            np.testing.assert_allclose(record.x_next, want.x_next, rtol=0.0, atol=ATOL)
    with pytest.raises(PrevlaneRuntimeError):
        _ = batch.k  # episodes 1 and 2 are one step behind episode 0
    fresh = PreviewSchedule(as_signal(ROADS[3]), CONFIG.grid, 0.0, DT, 3)
    episode = batch.restart(1, fresh, X0[3], legacy=lqr, u_max=0.05)
    assert batch.episodes[1] is episode and episode.k == 0
    alone[1] = ClosedLoop(stepper, fresh, X0[3], legacy=lqr, u_max=0.05)
    for _ in range(3):
        for i, record in enumerate(batch.step()):
            np.testing.assert_allclose(record.x_next, alone[i].step().x_next, rtol=0.0, atol=ATOL)
    with pytest.raises(PrevlaneRuntimeError) as info:
        batch.step()
    _one_line(info, "episode 1", "all its 3 steps")
    with pytest.raises(ShapeError) as info:
        batch.step(active=[1, 0, 1])
    _one_line(info, "active", "bool", "(3,)")
    with pytest.raises(ConfigurationError) as info:
        batch.restart(3, fresh, X0[0])
    _one_line(info, "i must be", "0 .. 2", "got 3")
