"""The sampled-data Prev-CBF against ODE oracles, finite differences and brute force, and the
no-chattering property it exists for."""

from __future__ import annotations

import control
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from prevlane import (
    ConfigurationError,
    FilterStatus,
    Preview,
    PreviewCBF,
    PreviewGrid,
    SafetyFilter,
)
from prevlane.plants import bicycle, exoskeleton
from prevlane.sampled import SampledPreviewCBF
from prevlane.sim import ExactStepper, SimulationConfig, simulate

PERIOD = 0.01


def _ode_barriers_after_hold(system, x, preview, u, period, u_max, y_max):
    """(H_up, H_lo) by integration: hold u for one period, then brake until ydot = 0; the
    braked extreme on the side the output moves to, its value after the hold on the other."""
    A, B, Bd, C = system.A, system.B[:, 0], system.Bd, system.C[0]
    CA = C @ A

    def d(t):
        return np.array([np.interp(t, preview.times, col) for col in preview.values.T])

    def rate(t, z):
        return CA @ z + C @ Bd @ d(t)

    hold = solve_ivp(
        lambda t, z: A @ z + B * u + Bd @ d(t),
        (0.0, period),
        x,
        method="DOP853",
        rtol=1e-12,
        atol=1e-14,
    )
    x1 = hold.y[:, -1]
    s1 = np.sign(rate(period, x1))
    u_b = -s1 * np.sign(system.CAB[0, 0]) * u_max

    def stop(t, z):
        return rate(t, z)

    stop.terminal = True
    knots = preview.times[preview.times > period]
    z, t0 = x1, period
    extreme = C @ x1
    if s1 != 0:
        for t1 in knots:  # integrate cell by cell: d has kinks at the knots
            seg = solve_ivp(
                lambda t, z: A @ z + B * u_b + Bd @ d(t),
                (t0, t1),
                z,
                method="DOP853",
                rtol=1e-12,
                atol=1e-14,
                events=stop,
            )
            if seg.t_events[0].size:
                extreme = C @ seg.y_events[0][0]
                break
            z, t0 = seg.y[:, -1], t1
        else:
            raise AssertionError("no stop inside the preview")
    up = extreme if s1 > 0 else C @ x1
    lo = extreme if s1 < 0 else C @ x1
    return y_max - up, y_max + lo


@pytest.fixture(scope="module")
def lane():
    params = bicycle.BicycleParams(v0=20.0)
    system = bicycle.lateral_system(params)
    grid = PreviewGrid.uniform(3.0, 0.01)
    return params, system, grid


def _curve_preview(grid, v0, rng):
    s = v0 * grid.times
    start = rng.uniform(0.0, 30.0)
    kappa = np.clip((s - start) / 40.0, 0.0, 1.0) / rng.uniform(80.0, 300.0)
    return Preview(grid, v0 * kappa * rng.choice([-1.0, 1.0]))


def test_barriers_after_hold_match_ode(lane):
    params, system, grid = lane
    rng = np.random.default_rng(11)
    cbf = SampledPreviewCBF(system, 0.6, 0.18, period=PERIOD)
    worst = 0.0
    for _ in range(12):
        x = np.array(
            [rng.uniform(-0.55, 0.55), rng.normal(0, 0.2), rng.normal(0, 0.02), rng.normal(0, 0.05)]
        )
        preview = _curve_preview(grid, params.v0, rng)
        u = rng.uniform(-0.18, 0.18)
        values = cbf._barriers_after_hold(u, x, preview)
        oracle = _ode_barriers_after_hold(system, x, preview, u, PERIOD, 0.18, 0.6)
        for (H, _), H_ode in zip(values, oracle, strict=True):
            worst = max(worst, abs(H - H_ode))
    assert worst <= 1e-9, worst


def test_gradient_matches_central_differences(lane):
    params, system, grid = lane
    rng = np.random.default_rng(5)
    cbf = SampledPreviewCBF(system, 0.6, 0.18, period=PERIOD)
    checked = 0
    for _ in range(40):
        x = np.array(
            [rng.uniform(-0.5, 0.5), rng.normal(0, 0.3), rng.normal(0, 0.02), rng.normal(0, 0.05)]
        )
        preview = _curve_preview(grid, params.v0, rng)
        u, du = rng.uniform(-0.15, 0.15), 1e-6
        centre = cbf._barriers_after_hold(u, x, preview)
        plus = cbf._barriers_after_hold(u + du, x, preview)
        minus = cbf._barriers_after_hold(u - du, x, preview)
        for i in (0, 1):
            fd = (plus[i][0] - minus[i][0]) / (2 * du)
            grad = centre[i][1]
            if abs(grad) > 1e-6:
                assert fd == pytest.approx(grad, rel=1e-5, abs=1e-9)
                checked += 1
    assert checked >= 20


def test_barrier_is_concave_in_the_input(lane):
    """Away from turning points (random states, ydot after the hold keeps its sign over the
    input range) the braked extreme is a maximum of affine functions of u, so H is concave in u.
    Near a turning point at the bound it is not: tests/test_sampled_safeguards.py."""
    params, system, grid = lane
    rng = np.random.default_rng(8)
    cbf = SampledPreviewCBF(system, 0.6, 0.18, period=PERIOD)
    us = np.linspace(-0.18, 0.18, 61)
    for _ in range(6):
        x = np.array(
            [rng.uniform(-0.5, 0.5), rng.normal(0, 0.3), rng.normal(0, 0.02), rng.normal(0, 0.05)]
        )
        preview = _curve_preview(grid, params.v0, rng)
        H = np.array([[v[0] for v in cbf._barriers_after_hold(u, x, preview)] for u in us])
        second = H[2:] - 2 * H[1:-1] + H[:-2]
        assert np.all(second <= 1e-12), second.max()


def test_filter_projection_matches_brute_force(lane):
    params, system, grid = lane
    rng = np.random.default_rng(21)
    cbf = SampledPreviewCBF(system, 0.6, 0.18, period=PERIOD, alpha=10.0)
    flt = SafetyFilter(cbf)
    us = np.linspace(-0.18, 0.18, 1201)
    spacing = us[1] - us[0]
    active = infeasible = 0
    for _ in range(40):
        x = np.array(
            [
                rng.uniform(0.4, 0.6),
                rng.uniform(0.0, 0.8),
                rng.uniform(0.0, 0.03),
                rng.normal(0, 0.05),
            ]
        )
        preview = _curve_preview(grid, params.v0, rng)
        k = rng.uniform(-0.18, 0.18)
        res = flt.step(x, preview, k)
        ev = PreviewCBF(system, 0.6, 0.18).evaluate(x, preview)
        targets = [h - PERIOD * 10.0 * h for h in (ev.h_up, ev.h_lo)]
        targets = [
            max(t, 0.0) if h >= 0 else t for t, h in zip(targets, (ev.h_up, ev.h_lo), strict=True)
        ]
        ok = np.array(
            [
                all(
                    v[0] >= t - 1e-12
                    for v, t in zip(cbf._barriers_after_hold(u, x, preview), targets, strict=True)
                )
                for u in us
            ]
        )
        if not ok.any():
            assert not res.feasible and res.status in (
                FilterStatus.H_NEGATIVE,
                FilterStatus.EMPTY_SET,
            )
            assert res.u[0] == pytest.approx(ev.u_brake[0])
            infeasible += 1
            continue
        assert res.feasible
        best = us[ok][np.argmin(np.abs(us[ok] - k))]
        # the exact projection lies within one grid spacing of the best grid point
        assert abs(res.u[0] - best) <= spacing + 1e-12
        values = cbf._barriers_after_hold(res.u[0], x, preview)
        assert all(v[0] >= t - 1e-10 for v, t in zip(values, targets, strict=True))
        active += res.intervened
    assert active >= 10 and infeasible >= 1, (active, infeasible)


def _lane_run(system, params, barrier_cls, dt, kappa=None, duration=25.0, **kwargs):
    K, _, _ = control.lqr(bicycle.statespace(params), np.diag([1.0, 0.0, 0.1, 0.0]), [[200.0]])

    def s_curve_kappa(s):  # clothoid in over 40 m, R = 100 m for 300 m, clothoid out
        ramp = np.clip((s - 60.0) / 40.0, 0, 1) - np.clip((s - 400.0) / 40.0, 0, 1)
        return ramp / 100.0

    kappa = s_curve_kappa if kappa is None else kappa

    def legacy(t, x, preview):
        return -(K @ (x - np.array([0.0, 0.0, 0.0, preview.values[0, 0]])))

    config = SimulationConfig(dt=dt, duration=duration, preview_horizon=3.0, preview_step=0.01)
    barrier = barrier_cls(system, 0.6, 0.1, **kwargs)
    return simulate(
        system,
        np.zeros(4),
        lambda t: params.v0 * kappa(params.v0 * np.asarray(t)),
        legacy,
        config,
        SafetyFilter(barrier),
        u_max=0.1,
    )


def _max_between_samples(system, traj, v0, sub=10):
    """max |y| on a grid 10 times finer than the control period (exact propagation)."""
    stepper = ExactStepper(system, traj.dt / sub)
    worst = 0.0
    for k in np.flatnonzero(np.abs(traj.y) > 0.6 - 1e-2):
        x = traj.x[k]
        d0, d1 = traj.d[k], traj.d[min(k + 1, traj.n_steps - 1)]
        for j in range(sub):
            da, db = d0 + (d1 - d0) * j / sub, d0 + (d1 - d0) * (j + 1) / sub
            x = stepper.step(x, traj.u[k], da, db)
            worst = max(worst, abs(float(system.C[0] @ x)))
    return worst


def _holding_phases(traj, y_max):
    near = np.abs(traj.y) > y_max - 1e-3
    return int(np.count_nonzero(near[1:] & ~near[:-1]) + near[0])


@pytest.mark.parametrize("dt", [0.01, pytest.param(0.001, marks=pytest.mark.slow)])
def test_sampled_filter_holds_the_edge_without_chattering(lane, dt):
    params, system, _ = lane
    traj = _lane_run(system, params, SampledPreviewCBF, dt, period=dt)
    active = np.abs(traj.u - traj.u_nominal)[:, 0] > 1e-6
    toggles = int(np.count_nonzero(active[1:] != active[:-1]))
    phases = _holding_phases(traj, 0.6)
    assert phases >= 1  # the filter does hold the car at the edge on this road
    assert toggles <= 4 * phases, (toggles, phases)
    assert np.max(np.abs(traj.y)) <= 0.6 + 1e-4
    between = _max_between_samples(system, traj, params.v0)
    assert between <= 0.6 + 1e-4, between
    # the plain continuous-time Prev-CBF chatters on the same run (the reason for the above)
    plain = _lane_run(system, params, PreviewCBF, dt)
    plain_active = np.abs(plain.u - plain.u_nominal)[:, 0] > 1e-6
    assert np.count_nonzero(plain_active[1:] != plain_active[:-1]) > 50 * max(toggles, 1)
    assert np.sum(np.abs(np.diff(plain.u[:, 0]))) > 10 * np.sum(np.abs(np.diff(traj.u[:, 0])))


def test_sampled_filter_holds_through_a_long_arc_without_chattering(lane):
    """A 60 s hold on a steady R = 90 m arc: one holding phase, a handful of switches."""
    params, system, _ = lane

    def arc(s):
        return np.clip((s - 40.0) / 40.0, 0.0, 1.0) / 90.0

    traj = _lane_run(system, params, SampledPreviewCBF, 0.01, kappa=arc, duration=60.0, period=0.01)
    active = np.abs(traj.u - traj.u_nominal)[:, 0] > 1e-6
    assert active.mean() > 0.8  # the filter holds the car at the edge most of the run
    assert np.count_nonzero(active[1:] != active[:-1]) <= 4
    assert np.max(np.abs(traj.y)) <= 0.6 + 1e-9


def test_exoskeleton_sampled_filter_is_safe():
    system = exoskeleton.joint_system()
    config = SimulationConfig(dt=1e-3, duration=10.0, preview_horizon=3.0, preview_step=0.01)
    traj = simulate(
        system,
        np.zeros(2),
        exoskeleton.interaction_torque,
        lambda t, x, p: [0.0],
        config,
        SafetyFilter(SampledPreviewCBF(system, 0.2, 1.1, period=1e-3)),
    )
    assert np.all(traj.feasible)
    assert np.max(np.abs(traj.y)) <= 0.2 + 1e-9


def test_bad_sampled_parameters(lane):
    _, system, grid = lane
    with pytest.raises(ConfigurationError, match="period"):
        SampledPreviewCBF(system, 0.6, 0.1, period=0.0)
    short = Preview(PreviewGrid.uniform(0.01, 0.01), [0.0, 0.0])
    cbf = SampledPreviewCBF(system, 0.6, 0.1, period=0.02)
    with pytest.raises(ConfigurationError, match="period"):
        cbf.evaluate(np.zeros(4), short)
