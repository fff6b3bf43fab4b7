"""Barrier values and their time derivative against independent oracles.

1. ``h_up``/``h_lo`` against brute-force prediction: the ODE oracle's output at its stop.
2. ``hdot`` from ``BarrierEvaluation.hdot(u)`` against central finite differences of ``h``
   along trajectories integrated exactly (matrix exponential of a first-order-hold augmented
   matrix built in ``core_oracles``) under constant, non-braking inputs ``u``, with the preview
   sliding with time. The disturbance is globally piecewise linear on a known knot set and the
   preview at time ``t`` is sampled on a non-uniform grid that contains every knot inside
   ``(t, t + T_p)`` plus uniform points, so the preview is exact at every ``t`` and ``h(t)`` is
   exactly the barrier of the true future.

   The knots repeat with period ``PERIOD`` and the evaluation times are ``t = j PERIOD + phi``:
   the relative grids at ``t - delta``, ``t`` and ``t + delta`` then depend on ``phi`` only, so a
   handful of braking plans serves every point (each plan costs ~0.1 s to build).

   Step ``delta = 2^-17 ~ 7.6e-6`` s: rounding contributes ~1e-16 / delta ~ 1e-11 to the
   difference quotient and truncation ``delta^2 h''' / 6`` less; tolerance 1e-6 relative.
   Points with ``|hdot| < 1e-3`` are skipped (a relative error is meaningless there), and so
   are stencils across which ``sgn(ydot)`` changes (the braking side switches). No point is
   skipped for being near a knot of ``d``: with ``C Bd = 0`` (both plants) ``dT_s/dt`` is
   continuous in ``t`` even when ``t`` or ``t + T_s`` crosses a knot, so ``h`` is C^2 and the
   central difference keeps its O(delta^2) accuracy there (``PHI_KNOT`` puts a knot inside the
   stencil on purpose).
3. The paper's printed Proposition 1 (eq. 15) is implemented literally (with ``dT_s/dt`` from a
   central difference of ``T_s``, since Lemma 2's eq. 14 is itself correct (docs/mathematics.md,
   section 4)) and shown to deviate from the finite difference by more than 10 %, while the same
   formula with the missing factor ``(1 + dT_s/dt)`` restored matches it.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from prevlane import (
    BarrierStatus,
    Preview,
    PreviewCBF,
    PreviewGrid,
    StopStatus,
)
from tests.core.core_oracles import (
    EXO_U_MAX,
    EXO_Y_MAX,
    LK,
    LK_U_MAX,
    LK_Y_MAX,
    PiecewiseLinear,
    exo_torque,
    forced_response_integral,
    ode_stop,
)

GAMMA = 10.0
H_TOL = 1e-9
HDOT_RTOL = 1e-6
DELTA = 2.0**-17  # ~7.6e-6 s, dyadic: t +- DELTA is exact
PERIOD = 0.5
# knot pattern inside one period (s); dyadic rationals, so that knot - t is computed exactly and
# the relative grids at t = j PERIOD + phi are bitwise identical for every j
OFFSETS = np.array([0.0, 9.0, 24.0, 42.0, 53.0]) / 128.0
PHI_A, PHI_B, PHI_C, PHI_D = 5.0 / 128, 65.0 / 256, 3.0 / 256, 79.0 / 256
# a knot (9/128) lies inside [t - DELTA, t + DELTA]: the stencil straddles a kink of d(t)
PHI_KNOT = 9.0 / 128 - 2.0**-18
HORIZON = 3.0
STEP = 0.05

MEASURED = {"h": 0.0, "hdot": 0.0, "points": 0, "paper_rel": []}


@pytest.fixture(scope="module", autouse=True)
def _report_measured():
    yield
    paper = ", ".join(f"{v:.1%}" for v in MEASURED["paper_rel"])
    print(
        f"\n[barrier oracles] max |h error| = {MEASURED['h']:.2e}, max hdot relative error = "
        f"{MEASURED['hdot']:.2e} over {MEASURED['points']} finite-difference points; "
        f"paper Prop. 1 relative deviation: {paper}"
    )


def _knots(t_end: float) -> np.ndarray:
    periods = np.arange(0.0, t_end + HORIZON + 1.0, PERIOD)
    return (periods[:, None] + OFFSETS[None, :]).ravel()


def exo_disturbance(seed: int) -> PiecewiseLinear:
    """0.43 sin(0.2 pi t) interpolated on the knots, plus a random ripple (N m)."""
    knots = _knots(12.0)
    rng = np.random.default_rng(seed)
    return PiecewiseLinear(knots, exo_torque(knots) + 0.05 * rng.normal(size=knots.size))


def lane_disturbance(seed: int) -> PiecewiseLinear:
    """``d = v0 kappa`` with kappa piecewise linear on the knots, radii 150-500 m, both signs,
    held constant on some knot intervals (arcs) and ramping on others (clothoids)."""
    knots = _knots(12.0)
    rng = np.random.default_rng(seed)
    kappa = np.zeros(knots.size)
    current = 0.0
    for i in range(1, knots.size):
        if rng.random() < 0.4:
            current = rng.choice([-1.0, 1.0]) / rng.uniform(150.0, 500.0)
        kappa[i] = current
    return PiecewiseLinear(knots, LK["v0"] * kappa)


def _preview(d: PiecewiseLinear, t: float) -> Preview:
    grid = PreviewGrid(d.exact_grid(t, HORIZON, STEP))
    return Preview(grid, d(t + grid.times))


# ------------------------------------------------------------------- 1. h vs brute force


@pytest.mark.parametrize("plant", ["exo", "lane"])
def test_barrier_values_match_brute_force(plant: str, exo_system, lane_system) -> None:
    rng = np.random.default_rng(11)
    if plant == "exo":
        system, y_max, u_max = exo_system, EXO_Y_MAX, EXO_U_MAX
        d = exo_disturbance(1)
    else:
        system, y_max, u_max = lane_system, LK_Y_MAX, LK_U_MAX
        d = lane_disturbance(2)
    cbf = PreviewCBF(system, y_max, u_max, alpha=GAMMA)
    n_certified = 0
    for _ in range(12):
        t = int(rng.integers(0, 16)) * PERIOD + float(rng.choice([PHI_A, PHI_B]))
        pv = _preview(d, t)  # two relative grids only: two braking plans
        if plant == "exo":
            x = np.array([rng.uniform(-0.25, 0.25), rng.uniform(-0.5, 0.5)])
        else:
            side = rng.choice([-1.0, 1.0])
            x = np.array(
                [
                    side * rng.uniform(0.0, 0.7),
                    rng.normal(0, 0.2),
                    rng.normal(0, 0.02),
                    rng.normal(0, 0.05),
                ]
            )
        ev = cbf.evaluate(x, pv)
        y = float(system.C[0] @ x)
        ydot = float(system.CA[0] @ x)
        s = 1.0 if ydot > 0 else -1.0
        u_b = -s * np.sign(system.CAB[0]) * u_max
        oracle = ode_stop(system.A, system.B, system.Bd, system.C, x, pv.times, pv.values, u_b)
        assert oracle.t_stop is not None
        assert ev.status is BarrierStatus.CERTIFIED and ev.stop_status is StopStatus.FOUND
        if s > 0:
            h_up, h_lo = y_max - oracle.y_stop, y_max + y
        else:
            h_up, h_lo = y_max - y, y_max + oracle.y_stop
        err = max(abs(ev.h_up - h_up), abs(ev.h_lo - h_lo))
        MEASURED["h"] = max(MEASURED["h"], err)
        assert err <= H_TOL, (x, ev, oracle)
        assert ev.h == min(ev.h_up, ev.h_lo)
        # constraint rows: braking side s c_T with independently computed c_T, other side 0
        c_t = float((system.C @ expm(system.A * ev.stopping_time) @ system.B)[0, 0])
        brake_row, free_row = (0, 1) if s > 0 else (1, 0)
        assert ev.G[brake_row, 0] == pytest.approx(s * c_t, rel=1e-9)
        assert ev.G[free_row, 0] == 0.0
        h_free = h_lo if s > 0 else h_up
        assert ev.b[free_row] == pytest.approx(GAMMA * h_free + abs(ydot), rel=1e-12, abs=1e-14)
        # the braking input makes hdot vanish on the braking side (envelope result)
        assert abs(ev.hdot(u_b)[brake_row]) <= 1e-14 * max(1.0, abs(c_t * u_max))
        n_certified += 1
    assert n_certified == 12


def test_barriers_are_continuous_through_ydot_zero(exo_system) -> None:
    """The two barriers meet ``y_max -+ y`` as ``ydot -> 0`` (``T_s -> 0``), unlike the paper's
    single ``h``, which jumps by ``2 y`` there: ``|h_up - (y_max - y)|`` is O(ydot^2)."""
    cbf = PreviewCBF(exo_system, EXO_Y_MAX, EXO_U_MAX)
    pv = Preview.from_function(exo_torque, PreviewGrid.uniform(3.0, 0.01), start=1.0)
    y = 0.12
    gaps = []
    for eps in (1e-2, 1e-3, 1e-4):
        up = cbf.evaluate(np.array([y, eps]), pv)
        lo = cbf.evaluate(np.array([y, -eps]), pv)
        gaps.append(abs(up.h_up - (EXO_Y_MAX - y)))
        assert abs(lo.h_lo - (EXO_Y_MAX + y)) <= 10 * eps * eps
        assert up.h_lo == EXO_Y_MAX + y and lo.h_up == EXO_Y_MAX - y
        # the paper's single h = y_max - s y_stop jumps from y_max - y to y_max + y
        paper_jump = abs((EXO_Y_MAX - up.y_stop) - (EXO_Y_MAX + lo.y_stop))
        assert paper_jump == pytest.approx(2 * y, rel=0.1)
    assert gaps[0] > 0 and gaps[1] <= gaps[0] / 50 and gaps[2] <= gaps[1] / 50


# ----------------------------------------------------------------- 2. hdot vs differences


def _stencil(cbf: PreviewCBF, d: PiecewiseLinear, t: float, x_m: np.ndarray, u: np.ndarray):
    """Evaluations at ``t - DELTA``, ``t``, ``t + DELTA`` from ``x(t - DELTA) = x_m``."""
    A, B, Bd = cbf.system.A, cbf.system.B, cbf.system.Bd
    x_t = d.propagate(A, B, Bd, x_m, u, t - DELTA, t)
    x_p = d.propagate(A, B, Bd, x_t, u, t, t + DELTA)
    ev_m = cbf.evaluate(x_m, _preview(d, t - DELTA))
    ev = cbf.evaluate(x_t, _preview(d, t))
    ev_p = cbf.evaluate(x_p, _preview(d, t + DELTA))
    fd = np.array([ev_p.h_up - ev_m.h_up, ev_p.h_lo - ev_m.h_lo]) / (2 * DELTA)
    return x_t, ev_m, ev, ev_p, fd


def _finite_difference_points(system, y_max, u_max, d, seed, x_draw, n_traj, phis, js):
    """Yield ``(t, x, u, ev, fd, ev_minus, ev_plus)`` along exactly integrated trajectories."""
    rng = np.random.default_rng(seed)
    A, B, Bd = system.A, system.B, system.Bd
    cbf = PreviewCBF(system, y_max, u_max, alpha=GAMMA)
    for _ in range(n_traj):
        x0 = x_draw(rng)
        u = np.array([rng.uniform(-u_max, u_max)])
        for phi in phis:
            for j in js:
                t = j * PERIOD + phi
                x_m = d.propagate(A, B, Bd, x0, u, 0.0, t - DELTA)
                x_t, ev_m, ev, ev_p, fd = _stencil(cbf, d, t, x_m, u)
                if not (ev_m.certified and ev.certified and ev_p.certified):
                    continue
                if not (np.sign(ev_m.ydot) == np.sign(ev.ydot) == np.sign(ev_p.ydot) != 0):
                    continue  # the braking side switches inside the difference stencil
                yield t, x_t, u, ev, fd, ev_m, ev_p


def _check_hdot(points, min_points: int) -> None:
    checked = 0
    for _t, _x, u, ev, fd, _m, _p in points:
        assert abs(u[0] - ev.u_brake[0]) > 1e-3  # non-braking input
        analytic = np.array(ev.hdot(u))
        for i in range(2):
            if abs(analytic[i]) < 1e-3:
                continue
            rel = abs(fd[i] - analytic[i]) / abs(analytic[i])
            MEASURED["hdot"] = max(MEASURED["hdot"], rel)
            assert rel <= HDOT_RTOL, (ev, u, fd, analytic)
            checked += 1
    MEASURED["points"] += checked
    assert checked >= min_points


def test_hdot_matches_finite_differences_exoskeleton(exo_system) -> None:
    def x_draw(rng):
        return np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.4, 0.4)])

    d = exo_disturbance(3)
    points = _finite_difference_points(
        exo_system,
        EXO_Y_MAX,
        EXO_U_MAX,
        d,
        5,
        x_draw,
        n_traj=6,
        phis=(PHI_A, PHI_B, PHI_KNOT),
        js=(1, 2, 5),
    )
    _check_hdot(points, min_points=40)


def test_hdot_matches_finite_differences_lane_keeping(lane_system) -> None:
    def x_draw(rng):
        return np.array(
            [rng.uniform(-0.6, 0.6), rng.normal(0, 0.3), rng.normal(0, 0.02), rng.normal(0, 0.05)]
        )

    d = lane_disturbance(4)
    points = _finite_difference_points(
        lane_system,
        LK_Y_MAX,
        LK_U_MAX,
        d,
        6,
        x_draw,
        n_traj=6,
        phis=(PHI_C, PHI_D, PHI_KNOT),
        js=(0, 1, 2),
    )
    _check_hdot(points, min_points=40)


# ------------------------------------------------------- 3. the paper's printed Prop. 1


def _paper_and_corrected_hdot(system, u_max, d, t, x, u, ev, ev_m, ev_p):
    """Paper eq. (15) literally, and the same with the factor (1 + dT_s/dt) restored.

    ``hdot = Ddot u_m - s C epsdot`` with ``D = int_0^{T_s} C e^{A sigma} B dsigma
    diag(sgn CAB)`` (so ``Ddot = c_T dT_s/dt diag(sgn CAB)``) and the printed
    ``epsdot = A e^{A T_s} x + Bd d(t+T_s) + e^{A T_s} B u
    + (1 + dT_s/dt) int_t^{t+T_s} A e^{A(t+T_s-tau)} Bd d(tau) dtau``.
    """
    A, B, Bd, C = system.A, system.B, system.Bd, system.C
    s = float(np.sign(ev.ydot))
    T = ev.stopping_time
    dT = (ev_p.stopping_time - ev_m.stopping_time) / (2 * DELTA)
    E = expm(A * T)
    c_t = (C @ E @ B)[0]
    d_dot_um = dT * float(c_t @ (np.sign(system.CAB[0]) * u_max))
    forced = forced_response_integral(A, Bd, d, t, T)
    free = float((C @ A @ E @ x)[0] + (C @ Bd)[0] @ np.atleast_1d(d(t + T)))
    integral = float((C @ A @ forced)[0])
    c_eps_dot_paper = free + float(c_t @ u) + (1.0 + dT) * integral
    c_eps_dot_true = (1.0 + dT) * free + float(c_t @ u) + (1.0 + dT) * integral
    return d_dot_um - s * c_eps_dot_paper, d_dot_um - s * c_eps_dot_true, dT


@pytest.mark.parametrize(
    ("plant", "t", "x_m", "u"),
    [
        ("exo", 0.5 + PHI_A, [0.091, -0.134], -0.683),
        ("lane", 0.5 + PHI_A, [-0.588, 0.142, -0.146, -0.316], -0.072),
        ("lane", 1.0 + PHI_A, [0.542, 0.023, -0.034, -0.05], -0.012),
    ],
)
def test_paper_proposition_1_is_wrong(plant, t, x_m, u, exo_system, lane_system) -> None:
    """At chosen states (found by scanning trajectories for a large ``dT_s/dt``) the printed
    eq. (15) misses the finite difference of ``h`` by 15-40 %, the verified forms do not."""
    if plant == "exo":
        system, y_max, u_max, d = exo_system, EXO_Y_MAX, EXO_U_MAX, exo_disturbance(3)
    else:
        system, y_max, u_max, d = lane_system, LK_Y_MAX, LK_U_MAX, lane_disturbance(4)
    cbf = PreviewCBF(system, y_max, u_max, alpha=GAMMA)
    u = np.array([u])
    x, ev_m, ev, ev_p, fd = _stencil(cbf, d, t, np.array(x_m), u)
    assert ev.certified and np.sign(ev_m.ydot) == np.sign(ev_p.ydot) == np.sign(ev.ydot)
    brake = 0 if ev.ydot > 0 else 1
    paper, corrected, dT = _paper_and_corrected_hdot(system, u_max, d, t, x, u, ev, ev_m, ev_p)
    true = fd[brake]
    # the envelope form and the corrected Prop. 1 both match the finite difference ...
    assert ev.hdot(u)[brake] == pytest.approx(true, rel=HDOT_RTOL)
    assert corrected == pytest.approx(true, rel=1e-5)
    # ... the printed one does not: it is off by s dT_s/dt (C A e^{A T_s} x + C Bd d)
    rel = abs(paper - true) / abs(true)
    MEASURED["paper_rel"].append(rel)
    assert rel > 0.10, (paper, true, dT)
