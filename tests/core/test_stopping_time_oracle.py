"""Stopping time ``T_s`` and braked extreme ``y_stop`` against an ODE oracle.

Oracle: ``scipy.integrate.solve_ivp`` (DOP853, rtol 1e-12, atol 1e-14), integrated cell by cell
across the preview knots (the piecewise-linear ``d`` has no kink inside a step), with a terminal
event on ``s ydot = s (C A x + C Bd d)`` decreasing through 0, under the held braking input
``u_b = -sgn(ydot) sgn(C A B) u_max``.

Tolerances: ``|T_s error| <= 1e-8 s``; ``|y_stop error| <= 1e-9 * max(1, |y|, |y_stop|)``.
The oracle's own error is about rtol times the state scale divided by ``|yddot|`` at the stop,
so cases with a nearly tangential stop (``|yddot| < 1e-2`` of the input's authority) are
excluded from the random test: there neither side can locate the root to 1e-8 s.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from prevlane import LinearSystem, Preview, PreviewCBF, PreviewGrid, StopStatus
from tests.core.core_oracles import (
    EXO_A,
    EXO_B,
    EXO_BD,
    EXO_C,
    EXO_U_MAX,
    EXO_Y_MAX,
    LK,
    LK_U_MAX,
    LK_Y_MAX,
    exo_torque,
    lane_matrices,
    ode_stop,
    random_stopping_case,
)

T_TOL = 1e-8
Y_TOL = 1e-9

MEASURED: dict[str, float] = {"T_s": 0.0, "y_stop": 0.0, "random_found": 0, "random_none": 0}


@pytest.fixture(scope="module", autouse=True)
def _report_measured():
    """Prints (with ``pytest -s``) the largest errors seen in this module."""
    yield
    print(
        f"\n[stopping-time oracle] max |T_s error| = {MEASURED['T_s']:.3e} s, "
        f"max |y_stop error| (relative to scale) = {MEASURED['y_stop']:.3e}; random cases: "
        f"{MEASURED['random_found']} stops, {MEASURED['random_none']} not in preview"
    )


def _braking_input(system: LinearSystem, x: np.ndarray, d0: np.ndarray, u_max) -> np.ndarray:
    ydot = float(system.CA[0] @ x + system.C[0] @ system.Bd @ d0)
    return -np.sign(ydot) * np.sign(system.CAB[0]) * np.broadcast_to(u_max, system.CAB[0].shape)


def _check_against_oracle(cbf: PreviewCBF, x: np.ndarray, pv: Preview) -> tuple[float, float]:
    """Compare one prediction with the ODE oracle; returns (T_s error, y_stop error)."""
    system = cbf.system
    pred = cbf.predict_braking(x, pv)
    u_b = _braking_input(system, x, pv.values[0], cbf.u_max)
    np.testing.assert_array_equal(pred.u_brake, u_b)
    oracle = ode_stop(system.A, system.B, system.Bd, system.C, x, pv.times, pv.values, u_b)
    assert oracle.t_stop is not None, "test case must stop inside the preview"
    assert pred.status is StopStatus.FOUND
    err_t = abs(pred.stopping_time - oracle.t_stop)
    scale = max(1.0, abs(pred.y), abs(oracle.y_stop))
    err_y = abs(pred.y_stop - oracle.y_stop) / scale
    assert err_t <= T_TOL, (x, pred.stopping_time, oracle.t_stop)
    assert err_y <= Y_TOL, (x, pred.y_stop, oracle.y_stop)
    # c_T = C expm(A T_s) B at the predicted stop (independent expm)
    from scipy.linalg import expm

    c_t = (system.C @ expm(system.A * pred.stopping_time) @ system.B)[0]
    np.testing.assert_allclose(pred.c_T, c_t, rtol=1e-9, atol=1e-12 * np.abs(system.CAB).max())
    MEASURED["T_s"] = max(MEASURED["T_s"], err_t)
    MEASURED["y_stop"] = max(MEASURED["y_stop"], err_y)
    return err_t, err_y


# ------------------------------------------------------------------------- (a) exoskeleton


@pytest.fixture(scope="module")
def exo_cbf() -> PreviewCBF:
    return PreviewCBF(LinearSystem(EXO_A, EXO_B, EXO_BD, EXO_C), EXO_Y_MAX, EXO_U_MAX)


@pytest.mark.parametrize("t_start", [0.0, 1.3, 2.7, 6.1])
def test_exoskeleton_stopping_time_matches_ode(exo_cbf: PreviewCBF, t_start: float) -> None:
    grid = PreviewGrid.uniform(horizon=3.0, step=0.01)
    pv = Preview.from_function(exo_torque, grid, start=t_start)
    worst = [0.0, 0.0]
    for e in (-0.18, 0.0, 0.15):
        for edot in (-0.45, -0.05, 0.03, 0.3):
            errs = _check_against_oracle(exo_cbf, np.array([e, edot]), pv)
            worst = [max(a, b) for a, b in zip(worst, errs, strict=True)]
    print(f"exo t0={t_start}: max |dT_s| = {worst[0]:.2e} s, max |dy_stop| = {worst[1]:.2e}")


def test_exoskeleton_small_input_long_stop(exo_cbf: PreviewCBF) -> None:
    """u_max close to the disturbance amplitude: long stops over many preview cells."""
    cbf = PreviewCBF(exo_cbf.system, EXO_Y_MAX, 0.6)
    grid = PreviewGrid.uniform(horizon=4.0, step=0.02)
    for t_start in (0.5, 3.0):
        pv = Preview.from_function(exo_torque, grid, start=t_start)
        for x in ([0.05, 0.4], [-0.1, -0.35]):
            _check_against_oracle(cbf, np.array(x), pv)
            assert cbf.predict_braking(np.array(x), pv).stopping_time > 0.2


# ------------------------------------------------------------------------ (b) lane keeping


def _curvature_profile(kind: str, radius: float, sign: float, onset: float):
    """kappa(tau) (1/m) over the preview: a constant arc, or a clothoid ramp into an arc."""
    k = sign / radius
    if kind == "arc":
        return lambda tau: k
    if kind == "ramp":
        return lambda tau: k * float(np.clip((tau - onset) / 0.8, 0.0, 1.0))
    if kind == "step":  # piecewise constant: straight, then an arc
        return lambda tau: k if tau >= onset else 0.0
    raise ValueError(kind)


@pytest.fixture(scope="module")
def lane_cbf() -> PreviewCBF:
    return PreviewCBF(LinearSystem(*lane_matrices()), LK_Y_MAX, LK_U_MAX)


@pytest.mark.parametrize(
    ("kind", "radius", "sign"),
    [("arc", 100.0, 1.0), ("ramp", 250.0, -1.0), ("step", 500.0, 1.0), ("ramp", 120.0, 1.0)],
)
def test_lane_keeping_stopping_time_matches_ode(
    lane_cbf: PreviewCBF, kind: str, radius: float, sign: float
) -> None:
    grid = PreviewGrid.uniform(horizon=3.0, step=0.01)
    kappa = _curvature_profile(kind, radius, sign, onset=0.105)
    pv = Preview.from_function(lambda tau: LK["v0"] * kappa(tau), grid)
    rng = np.random.default_rng(int(radius))
    for _ in range(6):
        side = rng.choice([-1.0, 1.0])
        x = np.array(
            [
                side * rng.uniform(0.3, 0.6),
                side * rng.uniform(-0.1, 0.3),
                side * rng.uniform(-0.005, 0.03),
                rng.normal(0.0, 0.05),
            ]
        )
        _check_against_oracle(lane_cbf, x, pv)


# ------------------------------------------------------------- (c) random RD-2 systems


RANDOM_CASES = dict(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(2, 5),
    n_dist=st.integers(1, 2),
    uniform=st.booleans(),
)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(**RANDOM_CASES)
def test_random_systems_match_ode(seed: int, n: int, n_dist: int, uniform: bool) -> None:
    _check_random_system(seed, n, n_dist, uniform)


@pytest.mark.slow
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(**RANDOM_CASES)
def test_many_random_systems_match_ode(seed: int, n: int, n_dist: int, uniform: bool) -> None:
    _check_random_system(seed, n, n_dist, uniform)


def _check_random_system(seed: int, n: int, n_dist: int, uniform: bool) -> None:
    # braking deceleration |CAB| u_max log-uniform in [0.1, 20]: small values often cannot stop
    # the output inside the preview (NOT_IN_PREVIEW), large ones stop it quickly
    system, u_max, pv, states = random_stopping_case(seed, n, n_dist, uniform)
    A, B, Bd, C = system.A, system.B, system.Bd, system.C
    cbf = PreviewCBF(system, 1.0, u_max)
    grid = pv.grid
    checked = 0
    for x in states:
        pred = cbf.predict_braking(x, pv)
        u_b = _braking_input(system, x, pv.values[0], u_max)
        oracle = ode_stop(A, B, Bd, C, x, pv.times, pv.values, u_b)
        if oracle.t_stop is None:
            if abs(oracle.s_ydot_end) > 1e-6:  # clearly not stopped at the end of the preview
                assert pred.status is StopStatus.NOT_IN_PREVIEW, (pred, oracle)
                assert math.isnan(pred.stopping_time) and math.isnan(pred.y_stop)
                assert np.all(np.isnan(pred.c_T))
                MEASURED["random_none"] += 1
            continue
        # Exclude near-tangential stops and stops at the very end of the preview (see module
        # docstring): there the root is ill-conditioned for any method.
        if oracle.yddot_stop > -1e-2 or oracle.t_stop > grid.horizon - 1e-6:
            continue
        assert pred.status is StopStatus.FOUND, (pred, oracle)
        err_t = abs(pred.stopping_time - oracle.t_stop)
        scale = max(1.0, abs(pred.y), abs(oracle.y_stop))
        err_y = abs(pred.y_stop - oracle.y_stop) / scale
        MEASURED["T_s"] = max(MEASURED["T_s"], err_t)
        MEASURED["y_stop"] = max(MEASURED["y_stop"], err_y)
        assert err_t <= T_TOL, (pred.stopping_time, oracle.t_stop)
        assert err_y <= Y_TOL, (pred.y_stop, oracle.y_stop)
        checked += 1
        MEASURED["random_found"] += 1
    assume(checked > 0)


# ------------------------------------------------------------- NOT_IN_PREVIEW and AT_REST


def test_not_in_preview_is_reported_not_invented(exo_cbf: PreviewCBF) -> None:
    """A 0.2 s preview and 0.5 N m of braking cannot stop e' = 1 rad/s: the oracle finds no
    zero crossing, and the prediction says NOT_IN_PREVIEW with NaN (never a number)."""
    cbf = PreviewCBF(exo_cbf.system, EXO_Y_MAX, 0.5)
    grid = PreviewGrid.uniform(horizon=0.2, step=0.01)
    pv = Preview.from_function(exo_torque, grid, start=0.0)
    for x in ([0.0, 1.0], [0.1, -0.9]):
        x = np.array(x)
        u_b = _braking_input(cbf.system, x, pv.values[0], 0.5)
        oracle = ode_stop(EXO_A, EXO_B, EXO_BD, EXO_C, x, pv.times, pv.values, u_b)
        assert oracle.t_stop is None and oracle.s_ydot_end > 0.1
        pred = cbf.predict_braking(x, pv)
        assert pred.status is StopStatus.NOT_IN_PREVIEW
        assert math.isnan(pred.stopping_time)
        assert math.isnan(pred.y_stop)
        assert np.all(np.isnan(pred.c_T))
        np.testing.assert_array_equal(pred.u_brake, u_b)
        ev = cbf.evaluate(x, pv)
        assert math.isnan(ev.stopping_time) and ev.stop_status is StopStatus.NOT_IN_PREVIEW


def test_not_in_preview_when_the_disturbance_wins(lane_cbf: PreviewCBF) -> None:
    """Lane keeping: a yaw-rate demand far beyond what the steering bound can follow keeps
    the car drifting outward for the whole (short) preview."""
    grid = PreviewGrid.uniform(horizon=0.5, step=0.01)
    pv = Preview(grid, np.full(grid.n_samples, -3.0))  # |r_d| = 3 rad/s: beyond the tyres
    x = np.array([0.0, 0.5, 0.1, 0.0])
    system = lane_cbf.system
    u_b = _braking_input(system, x, pv.values[0], LK_U_MAX)
    oracle = ode_stop(system.A, system.B, system.Bd, system.C, x, pv.times, pv.values, u_b)
    assert oracle.t_stop is None and oracle.s_ydot_end > 0.1
    pred = lane_cbf.predict_braking(x, pv)
    assert pred.status is StopStatus.NOT_IN_PREVIEW and math.isnan(pred.stopping_time)


@pytest.mark.parametrize("t_start", [0.0, 2.5])
def test_at_rest_exoskeleton(exo_cbf: PreviewCBF, t_start: float) -> None:
    """``e' = 0`` exactly (``C Bd = 0`` for the exoskeleton): T_s = 0, y_stop = y, no input."""
    pv = Preview.from_function(exo_torque, PreviewGrid.uniform(3.0, 0.01), start=t_start)
    x = np.array([0.07, 0.0])
    pred = exo_cbf.predict_braking(x, pv)
    assert pred.status is StopStatus.AT_REST
    assert pred.stopping_time == 0.0
    assert pred.y_stop == 0.07 and pred.y == 0.07 and pred.ydot == 0.0
    assert pred.direction == 0
    np.testing.assert_array_equal(pred.c_T, [0.0])


def test_at_rest_lane_keeping(lane_cbf: PreviewCBF) -> None:
    """``ydot = nu + v0 psi = 0`` exactly in floating point (powers of two)."""
    pv = Preview(PreviewGrid.uniform(3.0, 0.01), np.full(301, 0.1))
    psi = 2.0**-7
    x = np.array([0.25, -LK["v0"] * psi, psi, 0.03])
    assert x[1] + LK["v0"] * x[2] == 0.0
    pred = lane_cbf.predict_braking(x, pv)
    assert pred.status is StopStatus.AT_REST and pred.stopping_time == 0.0
    assert pred.y_stop == 0.25


def test_at_rest_with_disturbance_in_ydot() -> None:
    """``C Bd != 0``: ``ydot = x2 + d0`` vanishes for x2 = -d0 although x2 != 0."""
    A = np.array([[0.0, 1.0], [-1.0, -0.5]])
    B = np.array([[0.0], [2.0]])
    Bd = np.array([[1.0], [0.0]])
    C = np.array([[1.0, 0.0]])
    cbf = PreviewCBF(LinearSystem(A, B, Bd, C), 1.0, 1.0)
    grid = PreviewGrid.uniform(2.0, 0.05)
    values = 0.25 + 0.1 * np.sin(grid.times)
    pv = Preview(grid, values)
    pred = cbf.predict_braking(np.array([0.3, -0.25]), pv)
    assert pred.status is StopStatus.AT_REST and pred.stopping_time == 0.0
    assert pred.y_stop == 0.3
    # and slightly off rest it is a genuine (short) stop, matching the oracle
    x = np.array([0.3, -0.25 + 1e-3])
    _check_against_oracle(cbf, x, pv)
    assert 0.0 < cbf.predict_braking(x, pv).stopping_time < 0.01


@pytest.mark.parametrize(
    ("seed", "n", "t_stop"),
    [
        # braked ydot touches zero at 0.208 s and is back above it at 0.230 s, inside one
        # internal cell (0.158-0.250 s): the knot values alone miss it; the yddot sign test at
        # the cell ends catches it
        (763, 5, 0.2081188),
        # s ydot dips below zero from 0.2079 s to 0.2383 s inside one preview cell (0.19-0.29 s)
        # and one step of the ODE solver, then crosses again at 0.72 s: solver events compare
        # step ends only and gave 0.72 s; the oracle's dense-output scan finds 0.2079 s
        (477, 2, 0.2078989),
    ],
)
def test_crossings_that_enter_and_leave_inside_one_cell(seed: int, n: int, t_stop: float) -> None:
    """Regressions found by hypothesis in test_random_systems_match_ode (state 2 of 3)."""
    system, u_max, pv, xs = random_stopping_case(seed, n)
    cbf = PreviewCBF(system, 1.0, u_max)
    x = xs[1]
    u_b = _braking_input(system, x, pv.values[0], u_max)
    oracle = ode_stop(system.A, system.B, system.Bd, system.C, x, pv.times, pv.values, u_b)
    pred = cbf.predict_braking(x, pv)
    assert oracle.t_stop == pytest.approx(t_stop, abs=1e-6)
    assert abs(pred.stopping_time - oracle.t_stop) <= T_TOL
    assert abs(pred.y_stop - oracle.y_stop) <= Y_TOL * max(1.0, abs(oracle.y_stop))
