"""The shared simulation core against ODE integration, and its input checks."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from prevlane import ConfigurationError, PreviewCBF, SafetyFilter, ShapeError
from prevlane.plants import exoskeleton as exo
from prevlane.signals import SampledSignal, as_signal
from prevlane.sim import ExactStepper, SimulationConfig, simulate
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

    sol = solve_ivp(rhs, (0.0, 20.0), [0.0, 0.0], t_eval=traj.t[::1000], rtol=1e-10,
                    atol=1e-12, max_step=1e-3)  # fmt: skip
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
        simulate(system, np.zeros(2), np.sin, lambda t, x, p: [0.0, 1.0],
                 SimulationConfig(duration=0.01))  # fmt: skip
    with pytest.raises(ShapeError, match="disturbance"):
        simulate(system, np.zeros(2), lambda t: np.zeros((np.size(t), 2)),
                 lambda t, x, p: [0.0], SimulationConfig(duration=0.01))  # fmt: skip
