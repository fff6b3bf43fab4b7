"""The shared simulation core against ODE integration, and its input checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from prevlane import ConfigurationError, PreviewCBF, SafetyFilter
from prevlane.errors import NonFiniteError, ShapeError
from prevlane.plants import exoskeleton as exo
from prevlane.sampled import SampledPreviewCBF
from prevlane.signals import SampledSignal, as_signal
from prevlane.sim import DEFAULT_DT, ExactStepper, SimulationConfig, simulate
from prevlane.system import LinearSystem


def _random_system(rng: np.random.Generator) -> LinearSystem:
    A = rng.normal(size=(3, 3)) - np.eye(3)
    C = np.array([[1.0, 0.0, 0.0]])
    B = np.array([[0.0], [1.0], [0.5]])
    A[0, 1:] = [1.0, 0.3]  # C A B != 0
    return LinearSystem(A, B, rng.normal(size=(3, 2)), C)


def test_exact_step_matches_ode_with_linear_disturbance():
    rng = np.random.default_rng(3)
    system = _random_system(rng)
    dt = 0.05
    stepper = ExactStepper(system, dt)
    x0, u = rng.normal(size=3), rng.normal(size=1)
    d0, d1 = rng.normal(size=2), rng.normal(size=2)

    def rhs(t, x):
        d = d0 + (d1 - d0) * t / dt
        return system.A @ x + system.B @ u + system.Bd @ d

    sol = solve_ivp(rhs, (0.0, dt), x0, rtol=1e-12, atol=1e-14, method="DOP853")
    np.testing.assert_allclose(stepper.step(x0, u, d0, d1), sol.y[:, -1], rtol=0, atol=1e-12)


def test_uncontrolled_run_matches_ode_over_twenty_seconds():
    system = exo.joint_system()
    config = SimulationConfig(dt=1e-3, duration=20.0)
    traj = simulate(system, np.zeros(2), exo.interaction_torque, lambda t, x, p: [0.0], config)

    def rhs(t, x):
        # the plant sees the first-order hold of the torque between control instants
        k = np.floor(t / 1e-3)
        t0, t1 = k * 1e-3, (k + 1) * 1e-3
        d = exo.interaction_torque(t0) + (t - t0) / 1e-3 * (
            exo.interaction_torque(t1) - exo.interaction_torque(t0)
        )
        return system.A @ x + system.Bd[:, 0] * d

    sol = solve_ivp(
        rhs, (0.0, 20.0), [0.0, 0.0], t_eval=traj.t[::1000], rtol=1e-10, atol=1e-12, max_step=1e-3
    )
    np.testing.assert_allclose(traj.x[:-1:1000], sol.y.T, atol=1e-9)
    assert traj.n_steps == 20000 and traj.status[0] == "none"


def test_filtered_run_records_every_field():
    system = exo.joint_system()
    flt = SafetyFilter(PreviewCBF(system, 0.2, 1.2))
    config = SimulationConfig(dt=2e-3, duration=4.0)
    traj = simulate(system, np.zeros(2), exo.interaction_torque, lambda t, x, p: [0.0], config, flt)
    assert traj.u.shape == (2000, 1) and traj.x.shape == (2001, 2)
    assert np.all(traj.feasible) and traj.intervened.any()
    assert np.all(np.abs(traj.u) <= 1.2 + 1e-12)
    assert np.all(np.isfinite(traj.filter_time)) and np.all(traj.filter_time > 0)
    assert np.all(np.fmin(traj.h_up, traj.h_lo) >= -1e-6)
    assert np.max(np.abs(traj.y)) <= 0.2 + 1e-4


def test_sampled_signal_and_callables():
    sig = SampledSignal([0.0, 1.0, 2.0], [0.0, 1.0, 0.0])
    np.testing.assert_allclose(sig.sample(np.array([0.5, 1.5, 3.0]))[:, 0], [0.5, 0.5, 0.0])
    scalar_only = as_signal(lambda t: float(np.cos(t)))  # not array-aware
    np.testing.assert_allclose(scalar_only.sample(np.array([0.0, np.pi]))[:, 0], [1.0, -1.0])
    assert as_signal(np.sin).n_disturbances == 1


def test_bad_simulation_inputs_name_the_parameter():
    system = exo.joint_system()
    with pytest.raises(ConfigurationError, match="dt"):
        SimulationConfig(dt=0.0)
    with pytest.raises(ConfigurationError, match="preview_step"):
        SimulationConfig(preview_horizon=0.1, preview_step=0.2)
    with pytest.raises(ShapeError, match="x0"):
        simulate(system, np.zeros(3), np.sin, lambda t, x, p: [0.0], SimulationConfig())
    with pytest.raises(ShapeError, match="legacy"):
        simulate(
            system, np.zeros(2), np.sin, lambda t, x, p: [0.0, 1.0], SimulationConfig(duration=0.01)
        )
    with pytest.raises(ShapeError, match="disturbance"):
        simulate(
            system,
            np.zeros(2),
            lambda t: np.zeros((np.size(t), 2)),
            lambda t, x, p: [0.0],
            SimulationConfig(duration=0.01),
        )


# -- the loop's period, non-finite inputs -----------------------------------------------------


class _HeldPreviewCBF(PreviewCBF):
    """A barrier of another class that declares the control period it was built for."""

    def __init__(self, system, y_max, u_max, period):
        super().__init__(system, y_max, u_max)
        self.period = period


@pytest.mark.parametrize(
    ("make_barrier", "period", "dt"),
    [
        (SampledPreviewCBF, 0.01, 0.05),
        (SampledPreviewCBF, 0.05, 0.01),
        (_HeldPreviewCBF, 0.02, 0.01),
    ],
    ids=["sampled-10ms-in-50ms", "sampled-50ms-in-10ms", "any-barrier-with-period"],
)
def test_barrier_period_must_equal_the_loop_dt(make_barrier, period, dt):
    """A barrier built for one control period in a loop of another would be unsafe unflagged:
    rejected before the run, naming both values."""
    system = exo.joint_system()
    flt = SafetyFilter(make_barrier(system, 0.2, 1.2, period=period))
    config = SimulationConfig(dt=dt, duration=0.5, preview_horizon=3.0, preview_step=0.05)
    with pytest.raises(ConfigurationError, match=rf"period \({period} s\).*dt \({dt} s\)"):
        simulate(system, np.zeros(2), exo.interaction_torque, lambda t, x, p: [0.0], config, flt)


def test_barrier_period_equal_to_dt_up_to_rounding_runs():
    system = exo.joint_system()
    flt = SafetyFilter(SampledPreviewCBF(system, 0.2, 1.2, period=0.1 + 0.2 - 0.3 + 0.01))
    config = SimulationConfig(dt=0.01, duration=0.05)
    traj = simulate(system, np.zeros(2), exo.interaction_torque, lambda t, x, p: [0.0], config, flt)
    assert traj.n_steps == 5 and np.all(traj.feasible)


def test_a_barrier_passed_as_the_filter_is_named():
    system = exo.joint_system()
    with pytest.raises(ConfigurationError, match=r"^safety_filter must be a SafetyFilter"):
        simulate(
            system,
            np.zeros(2),
            exo.interaction_torque,
            lambda t, x, p: [0.0],
            SimulationConfig(duration=0.05),
            PreviewCBF(system, 0.2, 1.2),
        )


def test_default_control_period_is_the_experiments():
    """One default dt, 10 ms, for the library and the lane-keeping experiment."""
    from prevlane.experiments.lane_keeping import LaneKeepingExperiment

    assert DEFAULT_DT == 0.01
    assert SimulationConfig().dt == DEFAULT_DT
    assert LaneKeepingExperiment.__dataclass_fields__["dt"].default == DEFAULT_DT


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_x0_is_rejected_before_the_run(bad):
    system = exo.joint_system()
    calls = []

    def legacy(t, x, p):
        calls.append(t)
        return [0.0]

    with pytest.raises(NonFiniteError, match=r"^x0 must be finite"):
        simulate(
            system, [bad, 0.0], exo.interaction_torque, legacy, SimulationConfig(duration=0.05)
        )
    assert calls == []  # before any step


@pytest.mark.parametrize("bad", [math.nan, math.inf])
@pytest.mark.parametrize("filtered", [False, True], ids=["no-filter", "filter"])
def test_non_finite_legacy_input_names_the_controller_and_the_step(bad, filtered):
    system = exo.joint_system()
    flt = SafetyFilter(SampledPreviewCBF(system, 0.2, 1.2, period=0.01)) if filtered else None

    def legacy(t, x, p):
        return [bad if t > 0.015 else 0.0]

    pattern = r"^the legacy controller returned a non-finite input at t = 0\.02 s \(step 2\)"
    with pytest.raises(NonFiniteError, match=pattern):
        simulate(
            system,
            np.zeros(2),
            exo.interaction_torque,
            legacy,
            SimulationConfig(dt=0.01, duration=0.1),
            flt,
        )


def test_non_finite_legacy_input_with_two_inputs():
    system = LinearSystem(
        [[0.0, 1.0], [-2.0, -2.0]], [[0.0, 0.0], [1.0, 0.5]], [[0.0], [1.0]], [[1.0, 0.0]]
    )
    with pytest.raises(NonFiniteError, match=r"at t = 0 s \(step 0\): \[0\.0, nan\]"):
        simulate(
            system,
            np.zeros(2),
            np.sin,
            lambda t, x, p: [0.0, math.nan],
            SimulationConfig(duration=0.05),
        )


def test_a_legacy_controller_that_is_not_callable_is_rejected_before_the_run():
    system = exo.joint_system()
    with pytest.raises(ConfigurationError, match=r"^legacy must be a callable .* got float"):
        simulate(system, np.zeros(2), np.sin, 0.5, SimulationConfig(duration=0.05))


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        (
            {"preview_horizon": 3.0, "preview_step": 0.07},
            r"^preview_step \(0\.07 s\) must divide "
            r"preview_horizon \(3\.0 s\)",
        ),
        (
            {"dt": 5.0, "preview_horizon": 3.0},
            r"^preview_horizon \(3\.0 s\) must exceed the "
            r"control period dt \(5\.0 s\)",
        ),
        (
            {"dt": 0.5, "preview_horizon": 0.5, "preview_step": 0.5},
            r"must exceed the control "
            r"period dt \(0\.5 s\)",
        ),
        (
            {"dt": 0.5, "duration": 0.2, "preview_horizon": 3.0},
            r"^duration \(0\.2 s\) must be "
            r"at least one control period",
        ),
    ],
    ids=[
        "step-not-dividing-horizon",
        "dt-beyond-horizon",
        "dt-equal-horizon",
        "dt-beyond-duration",
    ],
)
def test_inconsistent_timing_is_rejected(kwargs, pattern):
    with pytest.raises(ConfigurationError, match=pattern):
        SimulationConfig(**kwargs)


def test_a_given_stepper_advances_the_plant_and_must_be_on_the_system():
    """``simulate(..., stepper=...)`` steps the plant it is given (here the exact
    discretisation built by hand, which must give the default run bit for bit, and one that
    records its calls) and refuses a stepper of another system before the run."""
    system = exo.joint_system()
    config = SimulationConfig(dt=2e-3, duration=1.0)
    flt = SafetyFilter(PreviewCBF(system, 0.2, 1.2))

    def legacy(t, x, p):
        return [0.0]

    base = simulate(system, np.zeros(2), exo.interaction_torque, legacy, config, flt)

    class Counting(ExactStepper):
        calls = 0

        def step(self, x, u, d_now, d_next):
            Counting.calls += 1
            return super().step(x, u, d_now, d_next)

    given = simulate(
        system,
        np.zeros(2),
        exo.interaction_torque,
        legacy,
        config,
        SafetyFilter(PreviewCBF(system, 0.2, 1.2)),
        stepper=Counting(system, 2e-3),
    )
    assert Counting.calls == config.n_steps
    np.testing.assert_array_equal(given.x, base.x)
    np.testing.assert_array_equal(given.u, base.u)
    with pytest.raises(ConfigurationError, match="stepper must advance the plant of system"):
        simulate(
            system,
            np.zeros(2),
            exo.interaction_torque,
            legacy,
            config,
            stepper=ExactStepper(exo.joint_system(), 2e-3),
        )
