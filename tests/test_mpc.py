"""The MPC predictive safety filter (:mod:`prevlane.mpc`): closed loop on generated roads, its
plan against an LP built here by simulation, its projection against brute force, the
recursive-feasibility argument of its terminal set step by step, and its input checks.

The constraints of a plan are rebuilt in this file from :class:`prevlane.sim.ExactStepper`
alone (free, impulse and step responses simulated period by period), not from
:class:`prevlane.mpc.OutputResponse`, and the LPs are solved by HiGHS, not OSQP.
"""

from __future__ import annotations

import math
import warnings
from typing import NamedTuple

import numpy as np
import pytest
from prevlane.experiments.lane_keeping import LaneKeepingExperiment
from scipy.optimize import linprog

from prevlane import (
    ConfigurationError,
    FilterStatus,
    LinearSystem,
    Preview,
    PreviewGrid,
    SampledPreviewCBF,
)
from prevlane import mpc as mpc_module
from prevlane.errors import NonFiniteError, PreviewTooShortError, ShapeError
from prevlane.mpc import DEFAULT_HORIZON, TIGHTENING, MpcSafetyFilter
from prevlane.plants import bicycle, exoskeleton
from prevlane.schedule import PreviewSchedule
from prevlane.signals import as_signal
from prevlane.sim import ExactStepper, SimulationConfig, simulate

Y_MAX = 0.6
DT = 0.01
U_MAX_VALUES = (0.1, 0.18, 0.3, 0.5)
#: |y| at the instants of a run whose every step was feasible: the plan's rows are tightened
#: below y_max by more than OSQP's tolerance, so the bound holds to rounding.
AT_INSTANTS_TOL = 1e-12
#: A legacy input whose LP margin (m) is beyond this either way is classified safe or unsafe;
#: closer to zero it lies on the boundary to within the solvers' tolerances.
MARGIN_TOL = 1e-7


# -- the plan's rows, built by simulation ------------------------------------------------------


class Rows(NamedTuple):
    """``y_j = free[j] + impulse[j] @ u + brake[j] * s`` for ``j = 0 .. N + M``, ``u`` the plan
    (N m,) ordered by period: ``free`` the output with no input, ``impulse[j, i m + c]`` the
    effect of input ``c`` at period ``i``, ``brake[j]`` the effect of the terminal braking
    ``s u_b^+`` held from step ``N`` (zero up to ``N``); ``band[j]`` the tightened bound."""

    free: np.ndarray
    impulse: np.ndarray
    brake: np.ndarray
    band: np.ndarray


def _simulate(stepper, x0, inputs, d):
    """Outputs at the instants 0 .. K under ``inputs`` (K, m) held one period each."""
    x, ys = np.array(x0, dtype=float), [float(stepper.system.C[0] @ x0)]
    for i, u in enumerate(np.asarray(inputs, dtype=float).reshape(len(inputs), -1)):
        x = stepper.step(x, u, d[i], d[i + 1])
        ys.append(float(stepper.system.C[0] @ x))
    return np.array(ys)


def _period_samples(preview: Preview, count: int) -> np.ndarray:
    times = DT * np.arange(count)
    return np.column_stack([np.interp(times, preview.times, c) for c in preview.values.T])


class PlanRows:
    """The rows of a plan of ``N`` periods with ``M`` terminal rows, by simulation; the parts
    that do not depend on the state are built once. ``u_max``: scalar or (m,)."""

    def __init__(self, stepper, N: int, M: int, u_max, y_max: float = Y_MAX) -> None:
        system = stepper.system
        m, total = system.n_inputs, N + M
        self.stepper, self.N, self.M, self.m = stepper, N, M, m
        self.u_max = np.broadcast_to(np.asarray(u_max, dtype=float), (m,))
        zero_d = np.zeros((total + 1, system.n_disturbances))
        zero_x = np.zeros(system.n_states)
        self.impulse = np.zeros((total + 1, N * m))
        for c in range(m):
            pulse_in = np.zeros((total, m))
            pulse_in[0, c] = 1.0
            pulse = _simulate(stepper, zero_x, pulse_in, zero_d)
            for i in range(N):
                self.impulse[i + 1 :, i * m + c] = pulse[1 : total + 1 - i]
        u_b = -system.braking_direction * self.u_max  # u_b^+, pushes y down
        held = _simulate(stepper, zero_x, np.tile(u_b, (total, 1)), zero_d)
        self.brake = np.zeros(total + 1)
        self.brake[N + 1 :] = held[1 : M + 1]
        self.band = y_max * (1.0 - TIGHTENING * np.arange(total + 1))

    def at(self, x0, preview) -> Rows:
        total = self.N + self.M
        d = _period_samples(preview, total + 1)
        free = _simulate(self.stepper, x0, np.zeros((total, self.m)), d)
        return Rows(free, self.impulse, self.brake, self.band)


def _rows(stepper, x0, preview, N, M, u_max) -> Rows:
    return PlanRows(stepper, N, M, u_max).at(x0, preview)


def _margin(rows: Rows, N: int, u_max, u0=None) -> float:
    """The largest ``e`` with every row ``e`` inside its bound (plan rows two-sided, terminal
    rows each on its own side) over admissible plans (``u_max`` scalar or (m,)), ``u_0``
    (scalar or (m,)) fixed if given; -inf if none."""
    m = rows.impulse.shape[1] // N
    j = np.arange(1, rows.free.size)
    plan, term = j[j <= N], j[j > N]
    G = rows.impulse
    A = [G[plan], -G[plan], G[term], -G[term]]
    b = [
        rows.band[plan] - rows.free[plan],
        rows.band[plan] + rows.free[plan],
        rows.band[term] - rows.free[term] - rows.brake[term],  # y^+ <= band
        rows.band[term] + rows.free[term] - rows.brake[term],  # y^- >= -band
    ]
    A = np.vstack([np.hstack([a, np.ones((a.shape[0], 1))]) for a in A])
    cost = np.zeros(N * m + 1)
    cost[-1] = -1.0
    box = np.tile(np.broadcast_to(np.asarray(u_max, dtype=float), (m,)), N)
    bounds = [(-b_, b_) for b_ in box] + [(None, 1.0)]
    if u0 is not None:
        for c, value in enumerate(np.atleast_1d(u0)):
            bounds[c] = (float(value), float(value))
    res = linprog(cost, A_ub=A, b_ub=np.concatenate(b), bounds=bounds, method="highs")
    assert res.status in (0, 2), res.message
    return float(res.x[-1]) if res.status == 0 else -math.inf


def _slack(rows: Rows, N: int, u: np.ndarray) -> float:
    """Smallest slack of the plan ``u`` (N m,) on the rows (each terminal side braked)."""
    y = rows.free + rows.impulse @ u
    j = np.arange(1, rows.free.size)
    plan, term = j[j <= N], j[j > N]
    up = y[term] + rows.brake[term]
    lo = y[term] - rows.brake[term]
    return float(
        min(
            np.min(rows.band[plan] - np.abs(y[plan])),
            np.min(rows.band[term] - up),
            np.min(lo + rows.band[term]),
        )
    )


# -- closed-loop runs ----------------------------------------------------------------------------


class Run(NamedTuple):
    x: np.ndarray  # (K + 1, n)
    u: np.ndarray  # (K,)
    feasible: np.ndarray
    intervened: np.ndarray
    d: np.ndarray  # (K + 1, l) at the instants
    slack: np.ndarray  # the recursive-feasibility candidate's slack at step k + 1 (NaN: none)


def _experiment(seed: int, duration: float) -> tuple[LaneKeepingExperiment, float]:
    """A generated arc or S-curve whose curve begins within a second, a speed and a bound."""
    rng = np.random.default_rng(seed)
    v0 = float(rng.uniform(16.0, 26.0))
    u_max = float(rng.choice(U_MAX_VALUES))
    radius, transition = float(rng.uniform(50.0, 200.0)), float(rng.uniform(15.0, 40.0))
    params = {
        "radius": radius,
        "angle": transition / radius + float(rng.uniform(0.2, 0.8)),
        "transition_length": transition,
        "lead_in": float(rng.uniform(5.0, 20.0)),
        "lead_out": 20.0,
    }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # curves beyond the input bound warn; they are meant
        exp = LaneKeepingExperiment(
            road=("arc", "s-curve")[seed % 2],
            road_params=params,
            v0=v0,
            u_max_values=(u_max,),
            filters=("prev",),
            duration=duration,
        )
    return exp, u_max


def _run(exp, flt, check_candidate: int = 0, x0=None, legacy: bool = True) -> Run:
    """The closed loop of ``flt`` on ``exp`` from ``x0`` (default: the centre line) with the
    experiment's LQR as the legacy controller (``legacy=False``: a zero legacy input); with
    ``check_candidate = c > 0`` the recursive-feasibility candidate is checked every ``c``
    steps."""
    cfg = exp.config()
    stepper = ExactStepper(exp.system, cfg.dt)
    schedule = PreviewSchedule(exp.disturbance, cfg.grid, 0.0, cfg.dt, cfg.n_steps)
    K, N = cfg.n_steps, flt.horizon_steps
    x = np.zeros((K + 1, 4))
    if x0 is not None:
        x[0] = x0
    u, feasible, intervened = np.zeros(K), np.zeros(K, bool), np.zeros(K, bool)
    slack = np.full(K, math.nan)
    M = round(cfg.preview_horizon / cfg.dt) - N
    plan_rows = PlanRows(stepper, N, M, flt.u_max[0]) if check_candidate else None
    for k in range(K):
        preview = schedule.preview(k)
        u_legacy = exp.legacy(schedule.step_times[k], x[k], preview) if legacy else 0.0
        res = flt.step(x[k], preview, u_legacy)
        u[k], feasible[k], intervened[k] = res.u[0], res.feasible, res.intervened
        x[k + 1] = stepper.step(x[k], res.u, schedule.at_steps[k], schedule.at_steps[k + 1])
        if check_candidate and res.feasible and k + 1 < K and k % check_candidate == 0:
            rows = plan_rows.at(x[k + 1], schedule.preview(k + 1))
            tail = flt.last_plan.u[1:, 0]
            # the candidate: the plan shifted by one period, then either braking input
            slack[k] = max(_slack(rows, N, np.r_[tail, s * flt.u_max[0]]) for s in (1, -1))
    return Run(x, u, feasible, intervened, schedule.at_steps, slack)


def _excess_beyond_the_hold_bound(system, run: Run, sub: int = 20) -> float:
    """The largest ``max |y| - y_max - a dt^2 / 8`` over the holds near the bound, with ``|y|``
    and ``a = max |yddot|`` on a grid ``sub`` times finer than the period, propagated exactly
    from the recorded states and held inputs.

    Between two instants inside the band the output exceeds the bound by at most
    ``sup |yddot| dt^2 / 8`` (its gap to the chord between the instants vanishes at both ends
    and has second derivative ``yddot``): the bound of the module docstring, which a filter
    that turns the output around at the bound inside a hold attains."""
    fine = ExactStepper(system, DT / sub)
    c, A, B, Bd = system.C[0], system.A, system.B, system.Bd
    worst = -math.inf
    for k in np.flatnonzero(np.abs(run.x[:-1, 0]) > Y_MAX - 1e-2):
        x, d0, d1, u = run.x[k], run.d[k], run.d[k + 1], run.u[k : k + 1]
        peak, accel = 0.0, 0.0
        for j in range(sub + 1):
            d = d0 + (d1 - d0) * j / sub
            accel = max(accel, abs(float(c @ A @ (A @ x + B @ u + Bd @ d))))
            peak = max(peak, abs(float(c @ x)))
            if j < sub:
                x = fine.step(x, u, d, d0 + (d1 - d0) * (j + 1) / sub)
        worst = max(worst, peak - Y_MAX - accel * DT**2 / 8.0)
    return worst


def _check_episodes(seeds, duration, every):
    held = 0
    for seed in seeds:
        exp, u_max = _experiment(seed, duration)
        run = _run(exp, MpcSafetyFilter(exp.system, Y_MAX, u_max, DT), check_candidate=every)
        y = np.abs(run.x[:, 0])
        if run.feasible.all():
            assert y.max() <= Y_MAX + AT_INSTANTS_TOL, (seed, y.max() - Y_MAX)
            assert _excess_beyond_the_hold_bound(exp.system, run) <= 0.0, seed
        else:  # a departure must be flagged before it happens
            outside = np.flatnonzero(y > Y_MAX + AT_INSTANTS_TOL)
            if outside.size:
                assert np.flatnonzero(~run.feasible)[0] < outside[0], seed
        if exp.steering_demand < u_max:  # within the actuator's capacity, where (R1) is expected
            assert run.feasible.all(), seed
            candidate = run.slack[np.isfinite(run.slack)]
            assert candidate.size and candidate.min() >= 0.0, (seed, candidate.min())
        held += bool(np.any(y > Y_MAX - 1e-3))
    assert held >= len(seeds) // 2  # most episodes ride the bound: a real check


def test_never_violates_where_feasible_and_stays_feasible():
    _check_episodes(range(5), duration=2.5, every=3)


@pytest.mark.slow
def test_never_violates_where_feasible_many_roads():
    _check_episodes(range(100, 140), duration=6.0, every=1)


def _approach(terminal: str) -> tuple[Run, MpcSafetyFilter, LaneKeepingExperiment]:
    """A plan of 30 periods (0.3 s, shorter than the braking manoeuvre) on a straight road,
    the car at the right edge heading left at 3.6 m/s, the legacy input zero."""
    exp = LaneKeepingExperiment(road="straight", duration=1.0)
    flt = MpcSafetyFilter(exp.system, Y_MAX, 0.1, DT, horizon_steps=30, terminal=terminal)
    return _run(exp, flt, x0=np.array([-0.59, 0.0, 0.18, 0.0]), legacy=False), flt, exp


def test_the_terminal_set_keeps_a_short_plan_recursively_feasible():
    run, _, _ = _approach("prev-cbf")
    assert run.feasible.all()
    assert np.abs(run.x[:, 0]).max() <= Y_MAX + AT_INSTANTS_TOL


def test_without_the_terminal_set_a_short_plan_runs_out_of_room():
    """The first step without a plan follows a solved one, and the LP confirms that no plan
    exists there: feasibility is lost, not a solver failure; then the car leaves the band."""
    run, flt, exp = _approach("none")
    first = int(np.flatnonzero(~run.feasible)[0])
    assert first > 0 and run.feasible[:first].all()
    cfg = exp.config()
    schedule = PreviewSchedule(exp.disturbance, cfg.grid, 0.0, DT, cfg.n_steps)
    rows = PlanRows(ExactStepper(exp.system, DT), 30, 0, 0.1)
    assert _margin(rows.at(run.x[first], schedule.preview(first)), 30, 0.1) < 0.0
    assert _margin(rows.at(run.x[first - 1], schedule.preview(first - 1)), 30, 0.1) > 0.0
    assert np.abs(run.x[:, 0]).max() > Y_MAX + 1e-3


def test_input_is_the_legacy_input_exactly_when_the_legacy_input_has_a_plan():
    exp = LaneKeepingExperiment(duration=5.0)
    cfg = exp.config()
    stepper = ExactStepper(exp.system, DT)
    schedule = PreviewSchedule(exp.disturbance, cfg.grid, 0.0, DT, cfg.n_steps)
    u_max = 0.18
    flt = MpcSafetyFilter(exp.system, Y_MAX, u_max, DT)
    N = flt.horizon_steps
    M = round(cfg.preview_horizon / DT) - N
    x = np.zeros(4)
    counts = {"safe": 0, "unsafe": 0}
    for k in range(cfg.n_steps):
        preview = schedule.preview(k)
        k_legacy = float(exp.legacy(schedule.step_times[k], x, preview)[0])
        res = flt.step(x, preview, k_legacy)
        if k % 15 == 0 or (res.intervened and k % 4 == 0):
            legacy = float(np.clip(k_legacy, -u_max, u_max))
            margin = _margin(_rows(stepper, x, preview, N, M, u_max), N, u_max, u0=legacy)
            if margin > MARGIN_TOL:
                counts["safe"] += 1
                assert not res.intervened and abs(res.u[0] - legacy) <= 1e-6, (k, margin)
            elif margin < -MARGIN_TOL:
                counts["unsafe"] += 1
                assert res.intervened, (k, margin)
        x = stepper.step(x, res.u, schedule.at_steps[k], schedule.at_steps[k + 1])
    assert counts["safe"] > 20 and counts["unsafe"] > 10, counts


def test_projection_against_brute_force_over_the_first_input():
    """N = 3: the filter's input is the admissible u_0 nearest the legacy input, found on a
    grid of u_0 with an LP for the rest of the plan at each point."""
    system = bicycle.lateral_system()
    stepper = ExactStepper(system, DT)
    grid = PreviewGrid.uniform(0.5, DT)
    preview = Preview(grid, np.full(grid.n_samples, 0.2))  # a left curve, 20 m/s, R = 100 m
    u_max, N = 0.1, 3
    M = round(0.5 / DT) - N
    flt = MpcSafetyFilter(system, Y_MAX, u_max, DT, horizon_steps=N)
    x0 = np.array([0.5, 0.0, 0.065, 0.2])  # near the left edge, heading out at 1.3 m/s
    rows = _rows(stepper, x0, preview, N, M, u_max)
    grid_u = np.linspace(-u_max, u_max, 201)
    ok = np.array([_margin(rows, N, u_max, u0=u) >= 0.0 for u in grid_u])
    assert ok.any() and not ok.all()
    spacing = grid_u[1] - grid_u[0]
    for legacy in (u_max, 0.0, -0.09, -u_max):
        res = flt.step(x0, preview, legacy)
        nearest = grid_u[ok][np.argmin(np.abs(grid_u[ok] - legacy))]
        assert res.feasible and res.status is FilterStatus.OK
        assert abs(res.u[0] - nearest) <= spacing, (legacy, res.u[0], nearest)
        assert _margin(rows, N, u_max, u0=float(res.u[0])) >= -1e-9
        assert res.intervened == (_margin(rows, N, u_max, u0=legacy) < 0.0)


def _two_input_joint():
    p = exoskeleton.ExoskeletonParams()
    B = np.array([[0.0, 0.0], [1.0, 0.5]]) / p.I_j  # a second torque at half the gain
    return LinearSystem(p.A, B, p.Bd, p.C), p.y_max


EXO_U_MAX = np.array([0.6, 0.6])  # together 0.9 N m: enough to hold the joint at the bound
EXO_CONFIG = SimulationConfig(dt=DT, duration=4.0, preview_horizon=1.5, preview_step=DT)


def test_two_inputs_keep_the_exoskeleton_inside():
    """No legacy torque, the interaction torque previewed: the uncontrolled joint leaves
    |e| <= 0.2 after about 3 s; the filter holds it inside, feasible at every step."""
    system, y_max = _two_input_joint()
    flt = MpcSafetyFilter(system, y_max, EXO_U_MAX, DT, horizon_steps=50)
    free = simulate(
        system,
        np.zeros(2),
        exoskeleton.interaction_torque,
        lambda t, x, pv: np.zeros(2),
        EXO_CONFIG,
    )
    assert np.abs(free.y).max() > y_max
    traj = simulate(
        system,
        np.zeros(2),
        exoskeleton.interaction_torque,
        lambda t, x, pv: np.zeros(2),
        EXO_CONFIG,
        safety_filter=flt,
    )
    assert traj.feasible.all() and traj.intervened.any()
    assert np.abs(traj.y).max() <= y_max + AT_INSTANTS_TOL
    assert np.all(np.abs(traj.u) <= EXO_U_MAX + 1e-12)
    assert np.all(np.isnan(traj.stopping_time))


def test_a_thin_feasible_set_is_not_reported_empty():
    """Where the filter brakes the joint to the bound at the last moment the plans that remain
    form a slab as thin as the tightening; OSQP's default infeasibility tolerance took that for
    an empty set. At each of those states a fresh filter (no plan to shift) must not report
    EMPTY_SET where the LP finds a plan."""
    system, y_max = _two_input_joint()
    flt = MpcSafetyFilter(system, y_max, EXO_U_MAX, DT, horizon_steps=50)
    traj = simulate(
        system,
        np.zeros(2),
        exoskeleton.interaction_torque,
        lambda t, x, pv: np.zeros(2),
        EXO_CONFIG,
        safety_filter=flt,
    )
    schedule = PreviewSchedule(
        as_signal(exoskeleton.interaction_torque), EXO_CONFIG.grid, 0.0, DT, EXO_CONFIG.n_steps
    )
    M = round(EXO_CONFIG.preview_horizon / DT) - 50
    rows = PlanRows(ExactStepper(system, DT), 50, M, EXO_U_MAX, y_max)
    # where the filter brakes the joint to the bound
    braking = np.flatnonzero(traj.intervened & (np.abs(traj.y) > y_max - 1e-3))
    assert braking.size >= 3
    for k in braking:
        preview = schedule.preview(int(k))
        res = MpcSafetyFilter(system, y_max, EXO_U_MAX, DT, horizon_steps=50).step(
            traj.x[k], preview, np.zeros(2)
        )
        assert _margin(rows.at(traj.x[k], preview), 50, EXO_U_MAX) >= 0.0, k
        assert res.status is not FilterStatus.EMPTY_SET, k


def test_result_fields_and_the_default_horizon():
    system = bicycle.lateral_system()
    flt = MpcSafetyFilter(system, Y_MAX, 0.18, DT)
    assert flt.horizon_steps == round(DEFAULT_HORIZON / DT)
    grid = PreviewGrid.uniform(2.0, DT)
    preview = Preview(grid, np.zeros(grid.n_samples))
    x = np.array([0.1, 0.0, 0.0, 0.0])
    res = flt.step(x, preview, 0.01)
    ev = SampledPreviewCBF(system, Y_MAX, 0.18, period=DT).evaluate(x, preview, 0.01)
    assert res.status is FilterStatus.OK and res.feasible and not res.intervened
    assert (res.h_up, res.h_lo) == (ev.h_up, ev.h_lo)
    assert math.isnan(res.stopping_time) and res.solve_time > 0.0
    assert res.u.shape == (1,) and res.u_legacy.tolist() == [0.01]
    assert flt.last_plan.u.shape == (flt.horizon_steps, 1)
    assert flt.last_plan.y[0] == pytest.approx(0.1)


def test_outside_the_band_it_flags_empty_set_and_recovers():
    system = bicycle.lateral_system()
    flt = MpcSafetyFilter(system, Y_MAX, 0.1, DT)
    grid = PreviewGrid.uniform(2.0, DT)
    preview = Preview(grid, np.zeros(grid.n_samples))
    x = np.array([0.7, 1.0, 0.05, 0.0])  # outside, moving out
    res = flt.step(x, preview, 0.1)  # the legacy input steers further out
    assert not res.feasible and res.status is FilterStatus.EMPTY_SET
    assert res.u.tolist() == [-0.1] and res.intervened  # full input back toward the centre
    assert flt.last_plan is None


def test_a_solve_that_stops_early_is_flagged_solver_failed(monkeypatch):
    monkeypatch.setattr(mpc_module, "MAX_ITER", 1)  # OSQP stops after one iteration
    system = bicycle.lateral_system()
    flt = MpcSafetyFilter(system, Y_MAX, 0.1, DT)
    grid = PreviewGrid.uniform(2.0, DT)
    preview = Preview(grid, np.full(grid.n_samples, 0.3))
    x = np.array([0.5, 0.5, 0.02, 0.3])
    res = flt.step(x, preview, 0.1)
    assert res.status is FilterStatus.SOLVER_FAILED and not res.feasible
    recovery = SampledPreviewCBF(system, Y_MAX, 0.1, period=DT).recovery_input(x, preview)
    assert res.u.tolist() == recovery.tolist() == [-0.1] and res.intervened


# -- bad input ----------------------------------------------------------------------------------


SYSTEM = bicycle.lateral_system()


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"system": "bicycle"}, "system"),
        ({"y_max": -0.6}, "y_max"),
        ({"y_max": True}, "y_max"),
        ({"y_max": float("nan")}, "y_max"),
        ({"u_max": 0.0}, "u_max"),
        ({"u_max": "0.1"}, "u_max"),
        ({"period": 0}, "period"),
        ({"period": None}, "period"),
        ({"horizon_steps": 0}, "horizon_steps"),
        ({"horizon_steps": 2.5}, "horizon_steps"),
        ({"horizon_steps": True}, "horizon_steps"),
        ({"terminal": "prev"}, "terminal"),
        ({"intervention_tol": -1.0}, "intervention_tol"),
    ],
)
def test_bad_parameters_give_one_line_errors_naming_them(kwargs, name):
    args = {"system": SYSTEM, "y_max": Y_MAX, "u_max": 0.1, "period": DT, **kwargs}
    with pytest.raises(ConfigurationError) as info:
        MpcSafetyFilter(**args)
    message = str(info.value)
    assert message.startswith(name) and "\n" not in message, message


def test_numpy_numbers_are_accepted():
    flt = MpcSafetyFilter(
        SYSTEM, np.float32(0.6), np.int64(1), np.float64(DT), horizon_steps=np.int64(20)
    )
    assert flt.horizon_steps == 20 and flt.period == DT and flt.u_max.tolist() == [1.0]


def test_bad_step_inputs_and_a_short_preview():
    flt = MpcSafetyFilter(SYSTEM, Y_MAX, 0.1, DT, horizon_steps=50)
    grid = PreviewGrid.uniform(2.0, DT)
    preview = Preview(grid, np.zeros(grid.n_samples))
    x = np.zeros(4)
    for bad, error, name in [
        ((x, preview, [0.1, 0.2]), ShapeError, "u_legacy"),
        ((x, preview, float("inf")), NonFiniteError, "u_legacy"),
        ((x, preview, "left"), ShapeError, "u_legacy"),
        ((np.zeros(3), preview, 0.0), ShapeError, "x"),
        ((np.full(4, np.nan), preview, 0.0), NonFiniteError, "x"),
    ]:
        with pytest.raises(error) as info:
            flt.step(*bad)
        assert str(info.value).startswith(name) and "\n" not in str(info.value)
    short = PreviewGrid.uniform(0.5, DT)
    with pytest.raises(PreviewTooShortError, match=r"^preview horizon is 0.5 s; .* 0.51 s"):
        flt.step(x, Preview(short, np.zeros(short.n_samples)), 0.0)


# -- mpc everywhere the others run: the exoskeleton, sweeps, the render command -------------------


def test_the_exoskeleton_experiment_runs_the_mpc_filter_beside_the_others():
    from prevlane.experiments.exo_figures import STYLE
    from prevlane.experiments.exoskeleton import DEFAULT_FILTERS, FILTERS, ExoskeletonExperiment
    from prevlane.experiments.tables import exoskeleton_table

    assert "mpc" in FILTERS and "mpc" not in DEFAULT_FILTERS and "mpc" in STYLE
    exp = ExoskeletonExperiment(
        u_max_values=(3.0,),
        filters=("none", "mpc"),
        duration=1.0,
        dt=0.01,
        interaction=lambda t: 2.0 * np.ones_like(np.asarray(t, dtype=float)),
    )
    records, trajectories = exp.run()
    by_name = {r["filter"]: r for r in records}
    assert by_name["none"]["first_violation_time"] is not None  # the torque pushes it out
    mpc = by_name["mpc"]
    assert mpc["feasible"] is True and mpc["first_violation_time"] is None
    assert mpc["max_abs_y"] <= exp.params.y_max * (1.0 + 1e-6)
    assert mpc["first_intervention_time"] is not None
    assert isinstance(exp.make_filter("mpc", 3.0), MpcSafetyFilter)
    assert ("mpc", 3.0) in trajectories
    assert "mpc" in exoskeleton_table(records)


def test_a_sweep_accepts_mpc_in_its_filters_axis_and_runs_it(tmp_path):
    from prevlane.experiments.sweep import parse_spec, read_results, run_sweep

    base = {
        "name": "mpc",
        "plant": "lane-keeping",
        "duration": 0.3,
        "road": {"generator": "s-curve"},
        "grid": {"u_max": [0.18], "filters": ["prev", "mpc"]},
    }
    spec = parse_spec(base)
    assert spec.filters == ("prev", "mpc")
    result = run_sweep(spec, tmp_path / "out", progress=False)
    assert result.failed == 0
    frame = read_results(tmp_path / "out")
    assert sorted(frame["filter"]) == ["mpc", "prev"]
    row = frame[frame["filter"] == "mpc"].iloc[0]
    assert row["status"] == "ok" and row["safe"]
    exo = parse_spec(
        {"name": "exo", "plant": "exoskeleton", "duration": 0.1, "grid": {"filters": "mpc"}}
    )
    assert exo.filters == ("mpc",)


def test_the_render_command_takes_mpc(tmp_path, capsys):
    import imageio_ffmpeg
    from prevlane.experiments import cli

    out = tmp_path / "mpc.mp4"
    status = cli.main(
        [
            "render",
            "--filters",
            "mpc",
            "--duration",
            "0.2",
            "--fps",
            "10",
            "--size",
            "160x96",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert status == 0
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = next(reader)
    assert meta["size"] == (160, 96) and sum(1 for _ in reader) == 2
    assert "mpc" in capsys.readouterr().out
