"""The straightforward Prev-CBF step (benchmark baseline and oracle) against ODE oracles."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from prevlane.experiments.straightforward import prevcbf_step
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from prevlane.plants import exoskeleton as exo

P = exo.ExoskeletonParams()
U_MAX = 1.115
GAMMA = 10.0


def _ode_stop(A, B, Bd, C, x0, times, values, u_b):
    """First zero of ydot under u_b with piecewise-linear d, by solve_ivp event detection.

    Integrated cell by cell so that the kinks of d fall on step boundaries.
    Returns (T_s, y(T_s)) or (None, nan).
    """
    B = np.asarray(B, float).ravel()
    Bd = np.asarray(Bd, float).reshape(len(x0), -1)
    C = np.asarray(C, float).ravel()
    CA = C @ A
    CBd = C @ Bd
    values = np.asarray(values, float).reshape(times.size, -1)
    s = np.sign(CA @ x0 + CBd @ values[0])
    x = np.asarray(x0, float)
    for j in range(times.size - 1):
        t0, t1 = times[j], times[j + 1]
        slope = (values[j + 1] - values[j]) / (t1 - t0)

        def d(t, j=j, t0=t0, slope=slope):
            return values[j] + slope * (t - t0)

        def f(t, z, d=d):
            return A @ z + B * u_b + Bd @ d(t)

        def event(t, z, d=d):
            return s * (CA @ z + CBd @ d(t))

        event.terminal = True
        event.direction = -1
        sol = solve_ivp(f, (t0, t1), x, method="DOP853", rtol=1e-13, atol=1e-15, events=event)
        if sol.t_events[0].size:
            return float(sol.t_events[0][0]), float(C @ sol.y_events[0][0])
        x = sol.y[:, -1]
    return None, math.nan


def _exo_preview(t_now: float, horizon: float, step: float):
    times = np.arange(round(horizon / step) + 1) * step
    return times, exo.interaction_torque(t_now + times)


@settings(max_examples=25, deadline=None)
@given(
    e=st.floats(-0.19, 0.19),
    edot=st.floats(-0.3, 0.3).filter(lambda v: abs(v) > 1e-3),
    t_now=st.floats(0.0, 10.0),
    u_max=st.floats(1.0, 3.0),
)
def test_stopping_time_matches_ode_on_exoskeleton(e, edot, t_now, u_max) -> None:
    times, values = _exo_preview(t_now, 2.0, 0.05)
    x = np.array([e, edot])
    r = prevcbf_step(P.A, P.B, P.Bd, P.C, x, times, values, u_max, P.y_max, GAMMA, 0.0)
    u_b = -np.sign(edot) * u_max
    assert r.u_brake == u_b
    t_ode, y_ode = _ode_stop(P.A, P.B, P.Bd, P.C, x, times, values, u_b)
    if t_ode is None:
        assert r.T_s is None and not r.feasible
        return
    assert r.T_s is not None
    assert abs(r.T_s - t_ode) < 1e-8
    assert abs(r.y_stop - y_ode) < 1e-9


def test_stopping_time_with_disturbance_in_ydot() -> None:
    """A system with ``C Bd != 0`` (d enters ydot directly), against the ODE oracle."""
    A = np.array([[0.0, 1.0], [-1.0, -0.5]])
    B = np.array([[0.0], [2.0]])
    Bd = np.array([[1.0, 0.0], [0.0, 1.0]])
    C = np.array([[1.0, 0.0]])
    times = np.linspace(0.0, 3.0, 31)
    values = np.column_stack([0.2 * np.sin(times), 0.5 * np.cos(2 * times)])
    for x in ([0.1, 0.4], [-0.2, -0.3], [0.0, 0.05]):
        x = np.array(x)
        r = prevcbf_step(A, B, Bd, C, x, times, values, 1.0, 1.0, GAMMA, 0.0)
        t_ode, y_ode = _ode_stop(A, B, Bd, C, x, times, values, r.u_brake)
        assert t_ode is not None and r.T_s is not None
        assert abs(r.T_s - t_ode) < 1e-8
        assert abs(r.y_stop - y_ode) < 1e-9
        assert r.ydot == pytest.approx(x[1] + values[0, 0])


def test_at_rest_gives_zero_stopping_time() -> None:
    times, values = _exo_preview(0.0, 2.0, 0.01)
    r = prevcbf_step(P.A, P.B, P.Bd, P.C, [0.05, 0.0], times, values, U_MAX, 0.2, GAMMA, 0.3)
    assert r.T_s == 0.0 and r.y_stop == 0.05
    assert r.u_brake == 0.0
    assert r.c_T == 0.0  # C B = 0: no authority at T_s = 0
    assert r.h_up == pytest.approx(0.15) and r.h_lo == pytest.approx(0.25)
    assert r.feasible and r.u == 0.3  # nothing constrains u


def test_no_stop_in_preview_is_reported() -> None:
    """Too little input authority to stop within a short preview: u_b, infeasible, T_s None."""
    times, values = _exo_preview(0.0, 0.2, 0.01)
    r = prevcbf_step(P.A, P.B, P.Bd, P.C, [0.0, 1.0], times, values, 0.5, 0.2, GAMMA, 0.0)
    assert r.T_s is None and not r.feasible
    assert r.u == r.u_brake == -0.5
    assert math.isnan(r.h_up) and r.h_lo == pytest.approx(0.2)


def test_constraint_is_envelope_form_and_clip() -> None:
    """u solves the 1-D QP: the clip of k to {s c_T u <= gamma h + s c_T u_b, |u| <= u_max}."""
    times, values = _exo_preview(2.0, 2.0, 0.01)
    x = np.array([0.15, 0.2])
    r = prevcbf_step(P.A, P.B, P.Bd, P.C, x, times, values, U_MAX, 0.2, GAMMA, 0.8)
    assert r.T_s is not None and r.T_s > 0
    c_T = float((P.C @ expm(P.A * r.T_s) @ P.B)[0, 0])
    assert r.c_T == pytest.approx(c_T, rel=1e-12)
    assert r.h_up == pytest.approx(0.2 - r.y_stop) and r.h_lo == pytest.approx(0.2 + 0.15)
    hi = (GAMMA * r.h_up + c_T * r.u_brake) / c_T
    expected = min(max(0.8, -U_MAX), min(hi, U_MAX))
    assert r.feasible
    assert r.u == pytest.approx(expected, abs=1e-12)
    # The braking input always satisfies the braking-side constraint when h >= 0.
    assert c_T * r.u_brake <= GAMMA * r.h_up + c_T * r.u_brake


def test_empty_interval_returns_brake() -> None:
    """Past the certified set (h < 0 far enough): no admissible input, u_b is applied."""
    times, values = _exo_preview(2.0, 2.0, 0.01)
    r = prevcbf_step(P.A, P.B, P.Bd, P.C, [0.25, 0.3], times, values, U_MAX, 0.2, GAMMA, 0.0)
    assert r.h_up < 0
    assert not r.feasible and r.u == r.u_brake == -U_MAX


def test_rejects_multi_input() -> None:
    with pytest.raises(ValueError, match="one column"):
        prevcbf_step(
            np.zeros((2, 2)),
            np.eye(2),
            np.zeros((2, 1)),
            [[1.0, 0.0]],
            [0.0, 0.0],
            [0.0, 1.0],
            [0.0, 0.0],
            1.0,
            1.0,
            1.0,
            0.0,
        )


@pytest.mark.parametrize("plant", ["exoskeleton", "bicycle"])
def test_core_filter_agrees_with_straightforward(plant: str) -> None:
    """The prevlane core's Prev-CBF step equals this independent implementation."""
    core = pytest.importorskip("prevlane")
    if not hasattr(core, "SafetyFilter"):
        pytest.skip("prevlane core not available")
    from prevlane.plants import bicycle

    rng = np.random.default_rng(3)
    if plant == "exoskeleton":
        p, u_max = P, U_MAX
        system = exo.joint_system(p)
        grid = core.PreviewGrid.uniform(2.0, 0.01)

        def draw():
            x = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.4, 0.4)])
            return x, exo.interaction_torque(rng.uniform(0, 10) + grid.times), rng.normal(0, 0.5)

    else:
        p, u_max = bicycle.BicycleParams(), 0.18
        system = bicycle.lateral_system(p)
        grid = core.PreviewGrid.uniform(3.0, 0.01)

        def draw():
            side = rng.choice([-1.0, 1.0])
            x = np.array(
                [
                    side * rng.uniform(0.4, 0.6),
                    rng.normal(0, 0.05),
                    side * rng.uniform(-0.01, 0.05),
                    rng.normal(0, 0.02),
                ]
            )
            kappa = rng.choice([-1, 1]) / rng.uniform(100, 400)
            d = p.v0 * kappa * np.clip((grid.times - rng.uniform(0, 2)) / 0.5, 0, 1)
            return x, d, rng.uniform(-u_max, u_max)

    flt = core.SafetyFilter(core.PreviewCBF(system, y_max=p.y_max, u_max=u_max, alpha=GAMMA))
    for _ in range(100):
        x, d, k = draw()
        res = flt.step(x, core.Preview(grid, d), k)
        ref = prevcbf_step(p.A, p.B, p.Bd, p.C, x, grid.times, d, u_max, p.y_max, GAMMA, k)
        assert bool(res.feasible) == ref.feasible
        assert float(res.u[0]) == pytest.approx(ref.u, abs=1e-9)
        if ref.T_s is None:
            assert math.isnan(res.stopping_time)
        else:
            assert res.stopping_time == pytest.approx(ref.T_s, abs=1e-10)
            assert res.h_up == pytest.approx(ref.h_up, abs=1e-10)
            assert res.h_lo == pytest.approx(ref.h_lo, abs=1e-10)
