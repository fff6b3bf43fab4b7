"""The safety filter (Prop. 2's QP): exact scalar path vs OSQP vs brute force, constraint
satisfaction, defined behaviour when infeasible, multi-input, the standard CBF's rows.

Tolerances: exact vs OSQP ``|du| <= 1e-6``; filtered inputs satisfy ``G u <= b`` within
``1e-9 max(1, |b_i|)`` (exact path) and within ``1e-9 (||G_i|| (1 + |u|) + |b_i|)`` after OSQP
(ten times its stopping criterion: eps 1e-10 on the unit-normalised rows it solves with);
``|u| <= u_max`` exactly. Brute-force QP
(active-set enumeration, ``core_oracles.brute_force_qp``) vs filter: ``1e-6``.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy.linalg import expm

import prevlane.filter as filter_module
from prevlane import (
    BarrierStatus,
    FilterStatus,
    LinearSystem,
    Preview,
    PreviewCBF,
    PreviewGrid,
    SafetyFilter,
    StandardCBF,
)
from prevlane.errors import NonFiniteError
from prevlane.qp import OsqpProjection
from tests.core.core_oracles import (
    EXO_U_MAX,
    EXO_Y_MAX,
    LK,
    LK_U_MAX,
    LK_Y_MAX,
    brute_force_qp,
    exo_torque,
    expected_recovery,
    ode_stop,
    random_rd2_system,
    sat,
)

DU_TOL = 1e-6

# prevlane.qp calls OSQP.solve() without raise_error (see the xfail test at the end)
pytestmark = pytest.mark.filterwarnings(
    "ignore:The default value of raise_error:PendingDeprecationWarning"
)
MEASURED = {"du": 0.0, "states": 0, "intervened": 0, "infeasible": 0, "du_m2": 0.0}


@pytest.fixture(scope="module", autouse=True)
def _report_measured():
    yield
    print(
        f"\n[filter] exact vs OSQP: max |du| = {MEASURED['du']:.2e} over {MEASURED['states']} "
        f"states ({MEASURED['intervened']} intervened, {MEASURED['infeasible']} infeasible); "
        f"m = 2 OSQP vs brute force max |du| = {MEASURED['du_m2']:.2e}"
    )


GRID = PreviewGrid.uniform(horizon=3.0, step=0.01)


def _exo_case(rng: np.random.Generator):
    if rng.random() < 0.3:  # anywhere
        x = np.array([rng.uniform(-0.26, 0.26), rng.uniform(-0.6, 0.6)])
    else:  # near an edge, mostly moving outward
        side = rng.choice([-1.0, 1.0])
        x = side * np.array([rng.uniform(0.1, 0.21), rng.uniform(-0.1, 0.45)])
    amp = rng.uniform(0.0, 0.6)
    start = rng.uniform(0.0, 10.0)
    pv = Preview(GRID, amp / 0.43 * exo_torque(start + GRID.times))
    return x, pv


def _lane_case(rng: np.random.Generator):
    side = rng.choice([-1.0, 1.0])
    if rng.random() < 0.3:  # anywhere in (or slightly beyond) the lane
        x = np.array(
            [
                side * rng.uniform(0.0, 0.7),
                side * rng.normal(0.0, 0.2),
                side * rng.normal(0.005, 0.02),
                rng.normal(0.0, 0.05),
            ]
        )
    else:  # near an edge, mostly moving outward
        x = np.array(
            [
                side * rng.uniform(0.4, 0.62),
                side * rng.uniform(-0.2, 0.8),
                side * rng.uniform(-0.01, 0.03),
                rng.normal(0.0, 0.05),
            ]
        )
    kappa = rng.choice([-1.0, 1.0]) / rng.uniform(100.0, 500.0)
    onset, ramp = rng.uniform(0.0, 2.5), rng.uniform(0.01, 1.0)
    profile = kappa * np.clip((GRID.times - onset) / ramp, 0.0, 1.0)
    return x, Preview(GRID, LK["v0"] * profile)


def _check_constraints(ev, u, u_max, osqp: bool) -> None:
    assert np.all(np.abs(u) <= u_max)
    viol = ev.G @ u - ev.b
    if osqp:
        # OSQP (eps_abs = eps_rel = 1e-10 on unit rows) stops at a primal residual of
        # 1e-10 (1 + max(|A u|, |z|)) in unit-row units: allow 10x that, in the original units
        norms = np.linalg.norm(ev.G, axis=1)
        allowed = 1e-9 * (norms * (1.0 + np.max(np.abs(u))) + np.abs(ev.b))
    else:
        allowed = 1e-9 * np.maximum(1.0, np.abs(ev.b))
    assert np.all(viol <= allowed), (viol, ev)


@pytest.mark.parametrize(
    ("plant", "n_states"),
    [("exo", 1500), ("lane", 1500)],
)
def test_exact_matches_osqp_on_random_states(plant, n_states, exo_system, lane_system) -> None:
    rng = np.random.default_rng(2024 if plant == "exo" else 2025)
    if plant == "exo":
        system, y_max, u_max, draw = exo_system, EXO_Y_MAX, EXO_U_MAX, _exo_case
    else:
        system, y_max, u_max, draw = lane_system, LK_Y_MAX, LK_U_MAX, _lane_case
    cbf = PreviewCBF(system, y_max, u_max)
    exact = SafetyFilter(cbf, solver="exact")
    osqp = SafetyFilter(cbf, solver="osqp")
    assert SafetyFilter(cbf, solver="auto").solver == "exact"
    counts = {"intervened": 0, "infeasible": 0}
    for _ in range(n_states):
        x, pv = draw(rng)
        k = np.array([rng.uniform(-2 * u_max, 2 * u_max)])
        r_e = exact.step(x, pv, k)
        r_o = osqp.step(x, pv, k)
        assert r_e.feasible == r_o.feasible, (x, r_e, r_o)
        assert r_e.status is r_o.status
        du = float(np.max(np.abs(r_e.u - r_o.u)))
        MEASURED["du"] = max(MEASURED["du"], du)
        assert du <= DU_TOL, (x, k, r_e, r_o)
        ev = r_e.evaluation
        np.testing.assert_array_equal(r_e.u_legacy, k)
        if r_e.feasible:
            assert r_e.status is FilterStatus.OK
            _check_constraints(ev, r_e.u, u_max, osqp=False)
            _check_constraints(r_o.evaluation, r_o.u, u_max, osqp=True)
            # the exact path is the QP minimiser (independent active-set enumeration)
            ref = brute_force_qp(k, ev.G, ev.b, cbf.u_max)
            assert ref is not None
            assert abs(float(r_e.u[0] - ref[0])) <= 1e-9 * max(1.0, abs(ref[0]))
            assert r_e.intervened == (abs(float(r_e.u[0] - sat(k, u_max)[0])) > 1e-6)
            counts["intervened"] += r_e.intervened
        else:
            counts["infeasible"] += 1
            assert r_e.status in (FilterStatus.H_NEGATIVE, FilterStatus.NO_STOPPING_TIME)
            for r in (r_e, r_o):
                np.testing.assert_array_equal(
                    r.u, expected_recovery(r.evaluation, cbf.system.CAB, cbf.u_max)
                )
                assert not np.array_equal(r.u, k)
            if r_e.status is FilterStatus.H_NEGATIVE:
                # u_b meets both rows whenever h >= 0 (hdot(u_b) = 0): empty implies h < 0
                assert ev.h < 0
            else:
                assert ev.status is BarrierStatus.NO_STOPPING_TIME
                assert math.isnan(r_e.stopping_time)
    MEASURED["states"] += n_states
    MEASURED["intervened"] += counts["intervened"]
    MEASURED["infeasible"] += counts["infeasible"]
    # the sample must exercise all three regimes
    assert counts["intervened"] >= n_states // 20
    assert counts["infeasible"] >= 10
    assert n_states - counts["intervened"] - counts["infeasible"] >= n_states // 20


# ------------------------------------------------------------- infeasible, constructed


@pytest.mark.parametrize("solver", ["exact", "osqp"])
def test_beyond_the_edge_moving_out_is_h_negative(solver, exo_system, lane_system) -> None:
    cases = [
        (exo_system, EXO_Y_MAX, EXO_U_MAX, np.array([0.25, 0.3]), exo_torque(GRID.times)),
        (lane_system, LK_Y_MAX, LK_U_MAX, np.array([0.65, 1.0, 0.02, 0.0]), np.zeros(301)),
        (lane_system, LK_Y_MAX, LK_U_MAX, np.array([-0.62, -1.5, -0.01, 0.0]), np.zeros(301)),
    ]
    for system, y_max, u_max, x, values in cases:
        flt = SafetyFilter(PreviewCBF(system, y_max, u_max), solver=solver)
        pv = Preview(GRID, values)
        for k in (0.0, -0.5 * u_max, 0.5 * u_max):
            r = flt.step(x, pv, k)
            assert not r.feasible and r.status is FilterStatus.H_NEGATIVE
            assert r.evaluation.certified and r.h_up * r.h_lo < 0 and min(r.h_up, r.h_lo) < 0
            s = np.sign(r.evaluation.ydot)
            np.testing.assert_array_equal(r.u, -s * u_max * np.sign(system.CAB[0]))
            assert r.u[0] != k
            assert r.intervened


@pytest.mark.parametrize("solver", ["exact", "osqp"])
def test_preview_too_short_to_stop_is_no_stopping_time(solver, exo_system) -> None:
    cbf = PreviewCBF(exo_system, EXO_Y_MAX, 0.5)
    flt = SafetyFilter(cbf, solver=solver)
    pv = Preview.from_function(exo_torque, PreviewGrid.uniform(0.2, 0.01))
    for x, k in (([0.0, 1.0], 0.3), ([0.05, -1.0], -0.2)):
        r = flt.step(np.array(x), pv, k)
        assert not r.feasible and r.status is FilterStatus.NO_STOPPING_TIME
        assert math.isnan(r.stopping_time)
        np.testing.assert_array_equal(r.u, [-np.sign(x[1]) * 0.5])
        assert r.u[0] != k


@pytest.mark.parametrize("solver", ["exact", "osqp"])
def test_at_rest_outside_is_infeasible_and_pushes_inward(solver, exo_system) -> None:
    """``|y| > y_max`` with ``ydot = 0``: both rows are ``0 u <= alpha(h)`` with ``h < 0``; the
    braking input is 0 there, the recovery input pushes back inside (here: down)."""
    flt = SafetyFilter(PreviewCBF(exo_system, EXO_Y_MAX, EXO_U_MAX), solver=solver)
    r = flt.step(np.array([0.21, 0.0]), Preview(GRID, exo_torque(GRID.times)), 0.7)
    assert not r.feasible and r.status is FilterStatus.H_NEGATIVE
    np.testing.assert_array_equal(r.evaluation.u_brake, [0.0])
    np.testing.assert_array_equal(r.u, [-EXO_U_MAX])


# ----------------------------------------------------------------- inactive constraint


@pytest.mark.parametrize("solver", ["exact", "osqp"])
def test_inactive_constraint_returns_saturated_legacy(solver, exo_system, lane_system) -> None:
    rng = np.random.default_rng(5)
    cases = [
        (exo_system, EXO_Y_MAX, EXO_U_MAX, np.array([0.0, 0.01]), exo_torque(GRID.times)),
        (lane_system, LK_Y_MAX, LK_U_MAX, np.array([0.0, 0.02, 0.0, 0.0]), np.zeros(301)),
    ]
    for system, y_max, u_max, x, values in cases:
        flt = SafetyFilter(PreviewCBF(system, y_max, u_max), solver=solver)
        pv = Preview(GRID, values)
        for k in np.concatenate([rng.uniform(-0.3, 0.3, 10) * u_max, [-3 * u_max, 3 * u_max]]):
            r = flt.step(x, pv, k)
            ev = r.evaluation
            assert np.all(ev.G @ sat(np.array([k]), u_max) < ev.b)  # really inactive
            assert r.feasible and r.status is FilterStatus.OK
            assert not r.intervened
            assert r.u[0] == float(np.clip(k, -u_max, u_max))


# --------------------------------------------------------------------- multi-input (m = 2)


def _two_input_systems():
    rng = np.random.default_rng(77)
    yield "exo-2", LinearSystem([[0, 1], [-2, -2]], [[0, 0], [1, 0.6]], [[0], [1]], [[1, 0]])
    yield "exo-mixed", LinearSystem([[0, 1], [-2, -2]], [[0, 0], [1, -0.4]], [[0], [1]], [[1, 0]])
    for i in range(3):
        A, B, Bd, C = random_rd2_system(rng, n=3 + i, m=2, re_max=0.5)
        yield f"random-{i}", LinearSystem(A, B, Bd, C)


def _check_empty_status(r, prev_cbf: bool) -> None:
    """Empty constraint set: H_NEGATIVE when h < 0, EMPTY_SET otherwise. For the continuous-time
    Prev-CBF an empty set with h >= 0 is impossible (u_b meets every row), so it must be
    H_NEGATIVE; for the standard CBF the acceleration rows can empty the set with h >= 0."""
    assert not r.feasible
    if prev_cbf:
        assert r.status is FilterStatus.H_NEGATIVE and r.evaluation.h < 0
    elif r.evaluation.h < 0:
        assert r.status is FilterStatus.H_NEGATIVE
    else:
        assert r.status is FilterStatus.EMPTY_SET


def _near_edge_state(rng: np.random.Generator, system: LinearSystem, y_max: float):
    """A random state with ``y`` near an edge (70 %: moving outward) or anywhere (30 %)."""
    c = system.C[0]
    x = rng.normal(0.0, 0.3, size=system.n_states)
    if rng.random() < 0.3:
        return x
    side = rng.choice([-1.0, 1.0])
    x += (side * rng.uniform(0.5, 1.1) * y_max - c @ x) * c / (c @ c)
    v = system.CA[0] - (system.CA[0] @ c) * c / (c @ c)  # changes ydot, keeps y
    x += (side * rng.uniform(-0.2, 1.0) - system.CA[0] @ x) * v / (v @ system.CA[0])
    return x


@pytest.mark.parametrize("barrier_kind", ["prev", "standard"])
def test_two_inputs_osqp_matches_brute_force(barrier_kind: str) -> None:
    rng = np.random.default_rng(8)
    n_checked = n_active = 0
    for _name, system in _two_input_systems():
        u_max = np.array([1.0, 0.7]) / np.abs(system.CAB[0]).max() * 3.0
        if barrier_kind == "prev":
            barrier = PreviewCBF(system, 0.5, u_max)
        else:
            barrier = StandardCBF(system, 0.5, u_max, a_max=1.5)
        flt = SafetyFilter(barrier, solver="auto")
        assert flt.solver == "osqp"
        grid = PreviewGrid.uniform(2.0, 0.02)
        for _ in range(60):
            x = _near_edge_state(rng, system, 0.5)
            pv = Preview(grid, 0.3 * np.sin(rng.uniform(0, 3) * grid.times + rng.uniform(0, 6)))
            k = rng.uniform(-2.0, 2.0, size=2) * u_max
            r = flt.step(x, pv, k)
            ev = r.evaluation
            if not ev.certified:
                assert not r.feasible
                np.testing.assert_array_equal(r.u, expected_recovery(ev, system.CAB, barrier.u_max))
                continue
            ref = brute_force_qp(k, ev.G, ev.b, barrier.u_max)
            assert r.feasible == (ref is not None), (x, k, r, ref)
            if ref is None:
                np.testing.assert_array_equal(r.u, expected_recovery(ev, system.CAB, barrier.u_max))
                _check_empty_status(r, barrier_kind == "prev")
                continue
            du = float(np.max(np.abs(r.u - ref)))
            MEASURED["du_m2"] = max(MEASURED["du_m2"], du)
            assert du <= DU_TOL, (x, k, r.u, ref)
            _check_constraints(ev, r.u, barrier.u_max, osqp=True)
            n_checked += 1
            n_active += r.intervened
    assert n_checked >= 100 and n_active >= 20


def test_two_input_braking_direction(exo_system) -> None:
    """``u_b = -s diag(sgn(C A B)) u_max`` per input, and ``hdot(u_b) = 0`` (envelope)."""
    system = LinearSystem([[0, 1], [-2, -2]], [[0, 0], [1, -0.4]], [[0], [1]], [[1, 0]])
    cbf = PreviewCBF(system, 0.2, [1.0, 2.0])
    pv = Preview(GRID, exo_torque(GRID.times))
    ev = cbf.evaluate(np.array([0.1, 0.3]), pv)
    np.testing.assert_array_equal(ev.u_brake, [-1.0, 2.0])
    assert abs(ev.hdot(ev.u_brake)[0]) <= 1e-15
    ev = cbf.evaluate(np.array([0.1, -0.3]), pv)
    np.testing.assert_array_equal(ev.u_brake, [1.0, -2.0])
    assert abs(ev.hdot(ev.u_brake)[1]) <= 1e-15
    # stopping time, braked extreme and the row s c_T (1 x 2) against independent oracles
    for x in ([0.1, 0.3], [0.1, -0.3], [-0.05, 0.6]):
        x = np.array(x)
        ev = cbf.evaluate(x, pv)
        oracle = ode_stop(
            system.A, system.B, system.Bd, system.C, x, pv.times, pv.values, ev.u_brake
        )
        assert abs(ev.stopping_time - oracle.t_stop) <= 1e-8
        assert abs(ev.y_stop - oracle.y_stop) <= 1e-9
        s = np.sign(ev.ydot)
        c_t = (system.C @ expm(system.A * ev.stopping_time) @ system.B)[0]
        np.testing.assert_allclose(ev.G[0 if s > 0 else 1], s * c_t, rtol=1e-9, atol=1e-15)
        np.testing.assert_array_equal(ev.G[1 if s > 0 else 0], [0.0, 0.0])


# ---------------------------------------------------------------------- standard CBF


def test_standard_cbf_rows_match_paper_eq_19_to_21(exo_system) -> None:
    """Exoskeleton: rows 2-3 say ``u in [-I a_max + F0, I a_max + F0]``,
    ``F0 = B_j e' + K_j e - tau``; rows 0-1 are eq. (20)'s condition with ``yddot`` from eq. 17."""
    I_j, B_j, K_j = 1.0, 2.0, 2.0
    a_max = 0.8
    std = StandardCBF(exo_system, EXO_Y_MAX, EXO_U_MAX, a_max, alpha=10.0)
    assert std.feasible
    rng = np.random.default_rng(3)
    for _ in range(50):
        e, edot = rng.uniform(-0.2, 0.2), rng.uniform(-0.3, 0.3)
        start = rng.uniform(0, 10)
        pv = Preview.from_function(exo_torque, GRID, start=start)
        tau = float(exo_torque(start))
        ev = std.evaluate(np.array([e, edot]), pv)
        assert ev.G.shape == (4, 1) and ev.b.shape == (4,)
        F0 = B_j * edot + K_j * e - tau
        hi = ev.b[2] / ev.G[2, 0]
        lo = ev.b[3] / ev.G[3, 0]
        assert ev.G[2, 0] > 0 > ev.G[3, 0]
        assert hi == pytest.approx(I_j * a_max + F0, abs=1e-12)
        assert lo == pytest.approx(-I_j * a_max + F0, abs=1e-12)
        # barrier (eq. 20, split into the two C^1 barriers) and its derivative
        h_up = EXO_Y_MAX - e - max(edot, 0.0) ** 2 / (2 * a_max)
        h_lo = EXO_Y_MAX + e - min(edot, 0.0) ** 2 / (2 * a_max)
        assert (ev.h_up, ev.h_lo) == pytest.approx((h_up, h_lo), abs=1e-15)
        for u in (-1.0, 0.0, 0.4):
            yddot = (u + tau - B_j * edot - K_j * e) / I_j
            hdot_up = -edot - max(edot, 0.0) * yddot / a_max
            hdot_lo = edot - min(edot, 0.0) * yddot / a_max
            assert ev.hdot(np.array([u])) == pytest.approx((hdot_up, hdot_lo), abs=1e-13)
        assert ev.stopping_time == pytest.approx(abs(edot) / a_max)


@pytest.mark.parametrize("solver", ["exact", "osqp"])
def test_standard_cbf_exact_matches_osqp(solver, exo_system, lane_system) -> None:
    rng = np.random.default_rng(21)
    for system, y_max, u_max, a_max, draw in (
        (exo_system, EXO_Y_MAX, EXO_U_MAX, 0.4, _exo_case),
        (lane_system, LK_Y_MAX, LK_U_MAX, 3.0, _lane_case),
    ):
        std = StandardCBF(system, y_max, u_max, a_max)
        flt = SafetyFilter(std, solver=solver)
        for _ in range(300):
            x, pv = draw(rng)
            k = np.array([rng.uniform(-2 * u_max, 2 * u_max)])
            r = flt.step(x, pv, k)
            ev = r.evaluation
            ref = brute_force_qp(k, ev.G, ev.b, std.u_max)
            assert r.feasible == (ref is not None)
            if ref is None:
                _check_empty_status(r, prev_cbf=False)
                np.testing.assert_array_equal(r.u, expected_recovery(ev, system.CAB, std.u_max))
            else:
                assert abs(float(r.u[0] - ref[0])) <= DU_TOL
                _check_constraints(ev, r.u, u_max, osqp=solver == "osqp")


@pytest.mark.parametrize("a_max", [0.0, -0.0954, -5.0])
@pytest.mark.parametrize("solver", ["exact", "osqp"])
def test_standard_cbf_without_authority(a_max, solver, exo_system) -> None:
    std = StandardCBF(exo_system, EXO_Y_MAX, EXO_U_MAX, a_max)
    assert std.feasible is False
    flt = SafetyFilter(std, solver=solver)
    pv = Preview(GRID, exo_torque(GRID.times))
    for x, k in (([0.1, 0.2], 0.5), ([-0.05, -0.1], -0.3)):
        r = flt.step(np.array(x), pv, k)
        assert r.evaluation.status is BarrierStatus.NO_AUTHORITY
        assert r.status is FilterStatus.NO_AUTHORITY and not r.feasible
        np.testing.assert_array_equal(r.u, [-np.sign(x[1]) * EXO_U_MAX])
        assert r.u[0] != k


def test_standard_cbf_a_max_from_paper_eq_18(exo_system) -> None:
    """eq. (18): ``a_max = u_max - B_j edot_max - K_j e_max - tau_max`` (I_j = 1): positive
    for u_max = 1.1 (0.0046), not for 1.0; the filter is usable only in the first case."""
    for u_max, expect in ((1.1, True), (1.0, False), (3.0, True)):
        a_max = u_max - 2.0 * 0.1327 - 2.0 * 0.2 - 0.43
        assert StandardCBF(exo_system, EXO_Y_MAX, u_max, a_max).feasible is expect


# ------------------------------------------------------------------ doubtful behaviour


def test_osqp_failure_is_reported_as_solver_failed(exo_system, monkeypatch) -> None:
    class OneIteration(OsqpProjection):
        def __init__(self, *args, **kwargs):
            kwargs["max_iter"] = 1
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(filter_module, "OsqpProjection", OneIteration)
    flt = SafetyFilter(PreviewCBF(exo_system, EXO_Y_MAX, EXO_U_MAX), solver="osqp")
    r = flt.step(np.array([0.15, 0.3]), Preview(GRID, exo_torque(GRID.times)), 1.0)
    assert r.status is FilterStatus.SOLVER_FAILED and not r.feasible
    np.testing.assert_array_equal(
        r.u, expected_recovery(r.evaluation, exo_system.CAB, np.array([EXO_U_MAX]))
    )


@pytest.mark.parametrize("solver", ["exact", "osqp"])
def test_standard_cbf_nan_state_is_rejected(solver, exo_system) -> None:
    flt = SafetyFilter(StandardCBF(exo_system, EXO_Y_MAX, EXO_U_MAX, 0.5), solver=solver)
    with pytest.raises(NonFiniteError, match="x"):
        flt.step(np.array([np.nan, 0.3]), Preview(GRID, exo_torque(GRID.times)), 0.5)


def test_prevcbf_nan_state_is_rejected(exo_system) -> None:
    cbf = PreviewCBF(exo_system, EXO_Y_MAX, EXO_U_MAX)
    with pytest.raises(NonFiniteError, match="x"):
        cbf.evaluate(np.array([0.1, np.nan]), Preview(GRID, exo_torque(GRID.times)))


def test_osqp_solve_emits_no_deprecation_warning(exo_system) -> None:
    flt = SafetyFilter(PreviewCBF(exo_system, EXO_Y_MAX, EXO_U_MAX), solver="osqp")
    pv = Preview(GRID, exo_torque(GRID.times))
    with warnings.catch_warnings():
        warnings.simplefilter("error", PendingDeprecationWarning)
        r = flt.step(np.array([0.15, 0.3]), pv, 1.0)  # active constraint: OSQP is called
    assert r.intervened


@pytest.mark.parametrize("solver", ["exact", "osqp"])
@pytest.mark.parametrize("plant", ["exo", "lane"])
def test_fallback_does_not_push_outward(plant, solver, exo_system, lane_system) -> None:
    if plant == "exo":  # e = 0.205 > 0.2, e' = -0.01: h_up = -0.005, row 0 u <= -0.04
        system, y_max, u_max, x = exo_system, EXO_Y_MAX, EXO_U_MAX, np.array([0.205, -0.01])
        values = exo_torque(GRID.times)
    else:  # y = 0.605 > 0.6, ydot = -0.001 m/s: row 0 u <= -0.049
        system, y_max, u_max = lane_system, LK_Y_MAX, LK_U_MAX
        x, values = np.array([0.605, -0.001, 0.0, 0.0]), np.zeros(301)
    r = SafetyFilter(PreviewCBF(system, y_max, u_max), solver=solver).step(
        x, Preview(GRID, values), 0.0
    )
    assert not r.feasible and r.status is FilterStatus.H_NEGATIVE and r.h_up < 0
    # the output is past the upper edge: the fallback must not steer it further up
    assert float(system.CAB[0] @ r.u) <= 0.0, r.u
