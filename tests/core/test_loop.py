"""The one closed loop (:class:`prevlane.loop.ClosedLoop`): a step, its checks, and the two
drivers that share it (:func:`prevlane.sim.simulate` and the highway-env environment)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from prevlane import ConfigurationError, PreviewCBF, PrevlaneRuntimeError, SafetyFilter
from prevlane.errors import NonFiniteError, ShapeError
from prevlane.loop import ClosedLoop, StepRecord
from prevlane.plants import exoskeleton as exo
from prevlane.preview import PreviewGrid
from prevlane.sampled import SampledPreviewCBF
from prevlane.schedule import PreviewSchedule
from prevlane.signals import as_signal
from prevlane.sim import ExactStepper, SimulationConfig, simulate

DT = 0.01
STEPS = 40
GRID = PreviewGrid.uniform(0.5, 0.01)


class _HeldPreviewCBF(PreviewCBF):
    """A barrier of another class that declares the control period it was built for."""

    def __init__(self, system, y_max, u_max, period):
        super().__init__(system, y_max, u_max)
        self.period = period


def _legacy(t, x, preview):
    return [2.0 * math.sin(3.0 * t) - 5.0 * x[0]]


def _parts(dt=DT, steps=STEPS, signal=exo.interaction_torque):
    system = exo.joint_system()
    stepper = ExactStepper(system, dt)
    schedule = PreviewSchedule(as_signal(signal), GRID, 0.0, dt, steps)
    return system, stepper, schedule


def test_simulate_is_the_loop_stepped():
    """simulate's trajectory is, bit for bit, a ClosedLoop stepped by hand on the same parts."""
    system, stepper, schedule = _parts()
    flt = SafetyFilter(SampledPreviewCBF(system, 0.05, 1.2, period=DT))
    config = SimulationConfig(dt=DT, duration=STEPS * DT, preview_horizon=0.5, preview_step=0.01)
    traj = simulate(system, [0.01, 0.0], exo.interaction_torque, _legacy, config, flt)
    loop = ClosedLoop(stepper, schedule, [0.01, 0.0], legacy=_legacy, safety_filter=flt)
    records = [loop.step() for _ in range(STEPS)]
    assert loop.done and loop.k == STEPS
    np.testing.assert_array_equal(traj.x, [records[0].x] + [r.x_next for r in records])
    np.testing.assert_array_equal(traj.u, [r.u for r in records])
    np.testing.assert_array_equal(traj.u_legacy, [r.u_legacy for r in records])
    np.testing.assert_array_equal(traj.h_up, [r.result.h_up for r in records])
    np.testing.assert_array_equal(traj.t, [r.t for r in records])
    assert traj.intervened.any()  # the filter acted in this run


def test_a_step_records_and_advances():
    system, stepper, schedule = _parts()
    loop = ClosedLoop(stepper, schedule, [0.02, -0.1], u_max=0.5)
    x0 = loop.x
    record = loop.step([3.0])
    assert isinstance(record, StepRecord)
    assert record.k == 0 and record.t == 0.0 and record.x is x0 and record.result is None
    np.testing.assert_array_equal(record.u_legacy, [3.0])
    np.testing.assert_array_equal(record.u, [0.5])  # clipped to the bound without a filter
    d = schedule.at_steps
    np.testing.assert_array_equal(record.x_next, stepper.step(x0, np.array([0.5]), d[0], d[1]))
    assert loop.x is record.x_next and loop.k == 1 and loop.t == pytest.approx(DT)
    np.testing.assert_array_equal(loop.preview.values, schedule.values(1))
    assert loop.step([-3.0]).u[0] == -0.5


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_rejected_input_names_the_step_and_does_not_advance(bad):
    system, stepper, schedule = _parts()
    loop = ClosedLoop(stepper, schedule, [0.0, 0.0])
    loop.step([0.1])
    x = loop.x
    with pytest.raises(
        NonFiniteError,
        match=r"^the legacy controller returned a non-finite "
        r"input at t = 0\.01 s \(step 1\)",
    ):
        loop.step([bad])
    with pytest.raises(ShapeError, match=r"shape \(2,\); it must have shape \(1,\)"):
        loop.step([0.1, 0.2])
    with pytest.raises(ShapeError, match=r"returned 'left', not an input of shape \(1,\)"):
        loop.step("left")
    assert loop.k == 1 and loop.x is x
    assert loop.step([0.1]).k == 1


def test_without_a_legacy_controller_every_step_needs_an_input():
    _, stepper, schedule = _parts()
    loop = ClosedLoop(stepper, schedule, [0.0, 0.0], source="the policy")
    pattern = r"^the policy gave no input \(None\) at t = 0 s \(step 0\) and the loop has no"
    with pytest.raises(ShapeError, match=pattern):
        loop.step()
    assert loop.k == 0


def test_stepping_past_the_last_step_is_an_error():
    _, stepper, schedule = _parts(steps=2)
    loop = ClosedLoop(stepper, schedule, [0.0, 0.0], legacy=_legacy)
    loop.step()
    loop.step()
    with pytest.raises(PrevlaneRuntimeError, match="all its 2 steps"):
        loop.step()


def _other_dt_schedule():
    return PreviewSchedule(as_signal(exo.interaction_torque), GRID, 0.0, 0.02, STEPS)


def _two_disturbances():
    return PreviewSchedule(as_signal(lambda t: np.zeros((np.size(t), 2))), GRID, 0.0, DT, STEPS)


@pytest.mark.parametrize(
    ("change", "error", "pattern"),
    [
        (
            {"schedule": _other_dt_schedule},
            ConfigurationError,
            r"^schedule\.dt \(0\.02 s\) must equal the stepper's control period dt \(0\.01 s\)",
        ),
        (
            {"schedule": _two_disturbances},
            ShapeError,
            r"^the disturbance gives 2 value\(s\) per time but Bd has 1 column\(s\)",
        ),
        (
            {"schedule": lambda: "a schedule"},
            ConfigurationError,
            r"^schedule must be a prevlane\.schedule\.PreviewSchedule, got str",
        ),
        ({"x0": [math.nan, 0.0]}, NonFiniteError, r"^x0 must be finite"),
        ({"x0": [0.0, 0.0, 0.0]}, ShapeError, r"^x0 must have shape \(2,\), got \(3,\)"),
        ({"legacy": 0.5}, ConfigurationError, r"^legacy must be a callable"),
        ({"u_max": 0.0}, ConfigurationError, r"^u_max must be > 0"),
        (
            {"safety_filter": lambda s: PreviewCBF(s, 0.2, 1.2)},
            ConfigurationError,
            r"^safety_filter must be a SafetyFilter",
        ),
        (
            {"safety_filter": lambda s: SafetyFilter(PreviewCBF(exo.joint_system(), 0.2, 1.2))},
            ConfigurationError,
            r"^safety_filter must be built on the same LinearSystem",
        ),
        (
            {"safety_filter": lambda s: SafetyFilter(_HeldPreviewCBF(s, 0.2, 1.2, period=0.02))},
            ConfigurationError,
            r"^_HeldPreviewCBF\.period \(0\.02 s\) must equal the loop's "
            r"control period dt \(0\.01 s\)",
        ),
    ],
    ids=[
        "schedule-dt",
        "schedule-disturbances",
        "schedule-type",
        "x0-nan",
        "x0-shape",
        "legacy-not-callable",
        "u_max",
        "barrier-as-filter",
        "filter-other-system",
        "filter-period",
    ],
)
def test_parts_that_do_not_fit_are_rejected_before_any_step(change, error, pattern):
    system, stepper, schedule = _parts()
    kwargs = {"x0": [0.0, 0.0]}
    for key, value in change.items():
        if key == "schedule":
            schedule = value()
        elif key == "safety_filter":
            kwargs[key] = value(system)
        else:
            kwargs[key] = value
    x0 = kwargs.pop("x0")
    with pytest.raises(error, match=pattern):
        ClosedLoop(stepper, schedule, x0, **kwargs)


def test_input_bound_defaults_to_the_filters_then_to_none():
    system, stepper, schedule = _parts()
    flt = SafetyFilter(PreviewCBF(system, 0.2, 0.7))
    np.testing.assert_array_equal(
        ClosedLoop(stepper, schedule, [0, 0], safety_filter=flt).bound, [0.7]
    )
    free = ClosedLoop(stepper, schedule, [0, 0])
    assert np.isinf(free.bound).all() and free.step([1e9]).u[0] == 1e9


# -- the environment drives the same loop ------------------------------------------------------


def test_env_steps_are_the_loops_steps():
    """The environment's state after each action is, bit for bit, that of a ClosedLoop on the
    environment's model and yaw-rate schedule given the same actions."""
    from prevlane.roads import RoadCurvatureSignal

    import prevlane.envs as penvs

    env = penvs.LaneKeepingEnv(config={"duration": 1.0, "u_max": 0.05})
    env.reset(seed=0, options={"initial_state": [0.3, 0.0, 0.01, 0.0]})
    schedule = PreviewSchedule(
        RoadCurvatureSignal(env.road_geometry, env.v0, env.s0), env.grid, 0.0, env.dt, env.n_steps
    )
    loop = ClosedLoop(ExactStepper(env.system, env.dt), schedule, env.state, u_max=env.u_max)
    actions = np.random.default_rng(1).uniform(-0.08, 0.08, size=env.n_steps)
    for action in actions:
        _, _, terminated, truncated, info = env.step(np.array([action]))
        record = loop.step([action])
        np.testing.assert_array_equal(env.state, record.x_next)
        assert info["u"] == record.u[0]
        np.testing.assert_array_equal(env.preview.values, loop.preview.values)
    assert truncated and not terminated and loop.done


def test_env_non_finite_action_names_the_step_and_does_not_advance():
    import prevlane.envs as penvs

    env = penvs.LaneKeepingEnv(config={"duration": 0.5})
    env.reset(seed=0)
    env.step(np.array([0.01]))
    state, t = env.state, env.t
    with pytest.raises(
        NonFiniteError,
        match=r"^the policy returned a non-finite input at "
        r"t = 0\.01 s \(step 1\): \[nan\]",
    ):
        env.step(np.array([math.nan]))
    np.testing.assert_array_equal(env.state, state)
    assert env.t == t
    env.step(np.array([0.0]))  # the episode goes on


def test_env_rejects_any_filter_whose_period_is_not_dt():
    """The loop's period check, not only for SampledPreviewCBF: any barrier (or filter) that
    declares a period must have been built for the environment's dt."""
    import prevlane.envs as penvs

    base = penvs.LaneKeepingEnv()
    held = SafetyFilter(_HeldPreviewCBF(base.system, base.y_max, base.u_max, period=0.02))
    pattern = r"_HeldPreviewCBF\.period \(0\.02 s\) must equal .* dt \(0\.01 s\)"
    with pytest.raises(ConfigurationError, match=pattern):
        base.check_filter(held)
    with pytest.raises(ConfigurationError, match=pattern):
        penvs.SafetyFilterWrapper(base, held)
    base.check_filter(SafetyFilter(_HeldPreviewCBF(base.system, base.y_max, base.u_max, 0.01)))


# -- the input delay and the observed previews ---------------------------------------------------


def _lane_parts(steps=STEPS):
    from prevlane.plants import bicycle

    system = bicycle.lateral_system(bicycle.BicycleParams())
    stepper = ExactStepper(system, DT)
    signal = as_signal(lambda t: 0.25 * np.sin(0.9 * np.asarray(t)) + 0.05)
    schedule = PreviewSchedule(signal, GRID, 0.0, DT, steps)
    return system, stepper, schedule


def test_no_delay_is_the_plain_loop_bit_for_bit():
    """input_delay = 0 (given or left out): each step applies the input it chose, and the states
    are those of the exact stepper driven by hand with the filter's inputs, bit for bit."""
    system, stepper, schedule = _parts()
    flt = SafetyFilter(SampledPreviewCBF(system, 0.05, 1.2, period=DT))
    loops = [
        ClosedLoop(stepper, schedule, [0.01, 0.0], legacy=_legacy, safety_filter=flt),
        ClosedLoop(
            stepper, schedule, [0.01, 0.0], legacy=_legacy, safety_filter=flt, input_delay=0
        ),
    ]
    runs = [[loop.step() for _ in range(STEPS)] for loop in loops]
    x = np.array([0.01, 0.0])
    for k, (a, b) in enumerate(zip(*runs, strict=True)):
        assert a.u_applied is a.u and b.u_applied is b.u
        np.testing.assert_array_equal(a.u, b.u)
        np.testing.assert_array_equal(a.x, x)
        x = stepper.step(x, a.u, schedule.at_steps[k], schedule.at_steps[k + 1])
        np.testing.assert_array_equal(a.x_next, x)
        np.testing.assert_array_equal(b.x_next, x)
    assert loops[0].inputs_in_flight.shape == (0,)


def test_the_delayed_plant_is_the_plant_with_the_shifted_input():
    """input_delay = q dt: the state after K steps equals solve_ivp's integration of
    x' = A x + B u(t - tau_d) + Bd d(t), with u(t - tau_d) the input chosen q steps earlier (the
    inputs in flight at the start before), d linear between the control instants."""
    from scipy.integrate import solve_ivp

    system, stepper, schedule = _lane_parts()
    q, steps = 3, STEPS
    flight0 = [0.02, -0.01, 0.03]
    chosen = 0.05 * np.sin(0.7 * np.arange(steps))
    loop = ClosedLoop(
        stepper, schedule, [0.1, 0.0, 0.0, 0.0], input_delay=q * DT, inputs_in_flight0=flight0
    )
    np.testing.assert_array_equal(loop.inputs_in_flight, flight0)
    records = [loop.step([u]) for u in chosen]
    applied = np.concatenate([flight0, chosen[: steps - q]])
    np.testing.assert_array_equal([r.u_applied[0] for r in records], applied)
    np.testing.assert_array_equal([r.u[0] for r in records], chosen)
    np.testing.assert_array_equal(loop.inputs_in_flight, chosen[steps - q :])
    d = schedule.at_steps[:, 0]
    A, B, Bd = system.A, system.B[:, 0], system.Bd[:, 0]
    x = np.array([0.1, 0.0, 0.0, 0.0])
    for k in range(steps):

        def rhs(t, z, k=k):
            dk = d[k] + (d[k + 1] - d[k]) * (t - k * DT) / DT
            return A @ z + B * applied[k] + Bd * dk

        sol = solve_ivp(rhs, (k * DT, (k + 1) * DT), x, rtol=1e-12, atol=1e-14, method="DOP853")
        x = sol.y[:, -1]
        np.testing.assert_allclose(records[k].x_next, x, rtol=0, atol=1e-11)


def test_a_delay_aware_barrier_gets_the_inputs_in_flight():
    """A barrier with an inputs_in_flight attribute is given the loop's queue before each filter
    step: the queue it sees is the inputs chosen at the previous q steps."""
    from prevlane.limited import LimitedPreviewCBF

    system, stepper, schedule = _lane_parts()
    barrier = LimitedPreviewCBF(
        system, 0.6, 0.18, period=DT, disturbance_bounds=(-0.3, 0.3), input_delay=2 * DT
    )
    seen = []

    class Spy(SafetyFilter):
        def step(self, x, preview, u_legacy):
            seen.append(self.barrier.inputs_in_flight.copy())
            return super().step(x, preview, u_legacy)

    loop = ClosedLoop(stepper, schedule, np.zeros(4), safety_filter=Spy(barrier), input_delay=0.02)
    records = [loop.step([0.1 * (-1) ** k]) for k in range(6)]
    np.testing.assert_array_equal(seen[0], [0.0, 0.0])
    for k in range(2, 6):
        np.testing.assert_array_equal(seen[k], [records[k - 2].u[0], records[k - 1].u[0]])


@pytest.mark.parametrize(
    ("options", "error", "pattern"),
    [
        (dict(input_delay=-0.01), ConfigurationError, "input_delay must be >= 0"),
        (dict(input_delay=0.015), ConfigurationError, "whole multiple of the control period"),
        (dict(input_delay=True), ConfigurationError, "input_delay must be a number"),
        (dict(input_delay=0.02, inputs_in_flight0=[0.0]), ShapeError, "inputs_in_flight0"),
        (
            dict(input_delay=0.02, inputs_in_flight0=[0.0, math.nan]),
            NonFiniteError,
            "inputs_in_flight0",
        ),
        (dict(observed=object()), ConfigurationError, "observed must give previews"),
    ],
)
def test_bad_delay_options_are_rejected(options, error, pattern):
    system, stepper, schedule = _lane_parts()
    with pytest.raises(error, match=pattern):
        ClosedLoop(stepper, schedule, np.zeros(4), **options)


def test_a_barrier_built_for_another_delay_is_rejected():
    from prevlane.limited import LimitedPreviewCBF

    system, stepper, schedule = _lane_parts()
    barrier = LimitedPreviewCBF(
        system, 0.6, 0.18, period=DT, disturbance_bounds=(-0.3, 0.3), input_delay=2 * DT
    )
    with pytest.raises(ConfigurationError, match="must equal the loop's input_delay"):
        ClosedLoop(stepper, schedule, np.zeros(4), safety_filter=SafetyFilter(barrier))


def test_the_filter_sees_the_observed_previews_and_the_plant_the_true_disturbance():
    """With observed previews the legacy controller and the filter get them; the plant's state
    is that of the true disturbance (the same as without them, for the same inputs)."""
    from prevlane.preview_error import PreviewErrorSchedule

    system, stepper, schedule = _lane_parts()
    observed = PreviewErrorSchedule(schedule, (0.01, 0.02), seed=3)
    got = []

    def legacy(t, x, preview):
        got.append(preview.values.copy())
        return [0.01]

    plain = ClosedLoop(stepper, schedule, np.zeros(4), legacy=legacy)
    seen = ClosedLoop(stepper, schedule, np.zeros(4), legacy=legacy, observed=observed)
    for k in range(5):
        a, b = plain.step(), seen.step()
        np.testing.assert_array_equal(a.x_next, b.x_next)
        np.testing.assert_array_equal(got[-1], observed.values(k))
        np.testing.assert_array_equal(got[-2], schedule.values(k))
