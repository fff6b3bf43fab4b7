"""The sampled-data filter's two safeguards: an input reported ``ok`` meets its own condition
(verified, also where the barrier after the hold is not concave in the input), and the recovery
input protects the bound that is at risk over the coming period."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from prevlane import FilterStatus, Preview, PreviewGrid, SafetyFilter
from prevlane.plants import bicycle, exoskeleton
from prevlane.qp import solve_interval
from prevlane.sampled import SampledPreviewCBF
from prevlane.schedule import PreviewSchedule
from prevlane.sim import ExactStepper

PERIOD = 0.01
LANE = bicycle.lateral_system(bicycle.BicycleParams(v0=20.0))
EXO = exoskeleton.joint_system()
GRID = PreviewGrid.uniform(3.0, 0.01)
#: The compiled filter and the pure-Python reference agree to this (m) on a barrier value.
ROUNDING = 1e-13


def _sampled_margins(cbf: SampledPreviewCBF, x, preview, u: float) -> tuple[float, float]:
    """``H_i(u) - target_i`` of the sampled condition for input ``u`` (>= 0: met; the reference
    recomputes it, so equal to rounding, ROUNDING)."""
    now = cbf._evaluate_python(x, preview, u)
    after = cbf._barriers_after_hold(u, x, preview)
    assert after is not None
    targets = (cbf._target(now.h_up), cbf._target(now.h_lo))
    return after[0][0] - targets[0], after[1][0] - targets[1]


def _assert_ok_means_met(flt: SafetyFilter, x, preview, k: float) -> bool:
    res = flt.step(x, preview, k)
    # the compiled projection (with its bisection) and the reference give the same input
    u_max = float(flt.barrier.u_max[0])
    nominal = min(max(k, -u_max), u_max)
    inputs = []
    for ev in (flt.barrier.evaluate(x, preview, k), flt.barrier._evaluate_python(x, preview, k)):
        inputs.append(solve_interval(nominal, ev.rows, ev.bounds, u_max))
    assert (inputs[0] is None) == (inputs[1] is None)
    if inputs[0] is not None:
        assert inputs[0] == pytest.approx(inputs[1], abs=1e-9)
    if res.status is not FilterStatus.OK:
        return False
    margins = _sampled_margins(flt.barrier, x, preview, float(res.u[0]))
    assert min(margins) >= -ROUNDING, (margins, res.u, k, x.tolist())
    return res.intervened


def test_reliability_sweep_case_b1_ok_inputs_meet_their_condition():
    """Arc road of the reliability sweep (u_max 0.1): holding at the edge with the input near its
    bound, a Newton step landed past the boundary of a non-concave ``H_up``; the tangent row then
    admitted an input with ``H_up`` 9.4e-9 m below its target, reported ``ok``, and ``h`` went
    negative before the first flag."""
    from prevlane.experiments.lane_keeping import LaneKeepingExperiment

    exp = LaneKeepingExperiment(
        road="arc",
        road_params=dict(
            radius=58.613921919154706,
            angle=1.700054899282569,
            transition_length=99.58827120290577,
            direction="right",
            lead_in=16.77636507898093,
            lead_out=159.48746549383398,
        ),
        v0=25.36995073987255,
        u_max_values=(0.1,),
        filters=("prev",),
        duration=4.7,
    )
    comp = exp.composition("prev", 0.1)
    x0 = np.array([-0.49453904760999606, 0.0, 0.010354363270009388, 0.0])
    config = exp.config()
    traj = comp.simulate(x0, exp.disturbance, config)
    schedule = PreviewSchedule(exp.disturbance, config.grid, 0.0, config.dt, config.n_steps)
    cbf = comp.safety_filter.barrier
    checked = 0
    for k in range(400, traj.n_steps):
        if traj.status[k] != "ok":
            continue
        margins = _sampled_margins(cbf, traj.x[k], schedule.preview(k), float(traj.u[k, 0]))
        assert min(margins) >= -ROUNDING, (k, margins)
        checked += 1
    assert checked > 40
    h = np.minimum(traj.h_up, traj.h_lo)
    flagged = np.flatnonzero(~traj.feasible)
    assert flagged.size, "u_max 0.1 cannot hold this arc: the run must end flagged"
    # h stays >= 0 (to the tolerance) at every step before the first flag
    assert np.all(h[: flagged[0]] >= -ROUNDING), h[: flagged[0]].min()
    violations = np.flatnonzero(np.abs(traj.y) > 0.6 + 1e-9)
    assert violations.size == 0 or flagged[0] < violations[0]


def _steady_cornering(system, d: float) -> np.ndarray:
    """State (n,) and input of steady cornering (``xdot = 0`` but for ``y``, ``y = 0``) under a
    constant disturbance ``d``: ``[x; u]`` (n + 1,)."""
    n = system.n_states
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n], M[n, :n] = system.A, system.B[:, 0], system.C[0]
    return np.linalg.solve(M, np.concatenate((-system.Bd[:, 0] * d, [0.0])))


def _turning_point_case(plant: str, data):
    """A state at a bound with ``ydot`` near zero (``T_s -> 0``), a preview that pushes the
    output out, which holding it there takes an input near the input bound to counter."""
    if plant == "lane":
        system, y_max, u_max = LANE, 0.6, data.draw(st.sampled_from([0.1, 0.18, 0.3]))
        side = data.draw(st.sampled_from([-1.0, 1.0]))
        unit = _steady_cornering(system, 1.0)  # per rad/s of desired yaw rate
        demand = data.draw(st.floats(0.8, 1.02)) * u_max  # steady steering (rad) of the curve
        r_d = -side * demand / abs(unit[-1])  # a curve that pushes the car toward `side`
        # the end of a clothoid: the curve tightens for a moment, then stays
        now, ends = data.draw(st.floats(0.9, 1.0)), data.draw(st.floats(0.01, 0.5))
        values = r_d * np.minimum(1.0, now + (1.0 - now) * GRID.times / ends)
        x = unit[:-1] * r_d * now + np.array(
            [
                side * (y_max - data.draw(st.floats(0.0, 1e-3))),
                data.draw(st.floats(-0.02, 0.02)),
                data.draw(st.floats(-2e-3, 2e-3)),
                data.draw(st.floats(-0.01, 0.01)),
            ]
        )
    else:
        system, y_max, u_max = EXO, 0.2, data.draw(st.sampled_from([1.115, 1.5, 2.0]))
        side = data.draw(st.sampled_from([-1.0, 1.0]))
        values = exoskeleton.interaction_torque(data.draw(st.floats(0.0, 10.0)) + GRID.times)
        x = np.array(
            [side * (y_max - data.draw(st.floats(0.0, 1e-3))), data.draw(st.floats(-5e-3, 5e-3))]
        )
    preview = Preview(GRID, values)
    k = data.draw(st.floats(-u_max, u_max))
    cbf = SampledPreviewCBF(system, y_max, u_max, period=PERIOD, alpha=10.0)
    return SafetyFilter(cbf), x, preview, k


@pytest.mark.parametrize("plant", ["lane", "exoskeleton"])
@settings(max_examples=150, deadline=None, derandomize=True)
@given(data=st.data())
def test_ok_input_meets_the_sampled_condition_near_turning_points(plant, data):
    flt, x, preview, k = _turning_point_case(plant, data)
    _assert_ok_means_met(flt, x, preview, k)


# -- the recovery input ------------------------------------------------------------------------


def _ode_recovery_margin(system, x, preview, u, y_max, u_max):
    """Independent oracle of ``SampledPreviewCBF.recovery_margin``: hold ``u`` for one period,
    then brake against the direction the output moves until ``ydot = 0`` or the preview ends;
    ``min(y_max - up, y_max + lo)`` of the braked extreme on that side and the output after the
    hold on the other (solve_ivp, cell by cell)."""
    A, B, Bd, C = system.A, system.B[:, 0], system.Bd, system.C[0]

    def d(t):
        return np.array([np.interp(t, preview.times, col) for col in preview.values.T])

    def ydot(t, z):
        return C @ A @ z + C @ Bd @ d(t)

    tol = dict(method="DOP853", rtol=1e-12, atol=1e-14)
    x1 = solve_ivp(lambda t, z: A @ z + B * u + Bd @ d(t), (0.0, PERIOD), x, **tol).y[:, -1]
    s = np.sign(ydot(PERIOD, x1))
    y1 = C @ x1
    far = y1
    if s != 0:
        u_b = -s * np.sign(system.CAB[0, 0]) * u_max
        stop = lambda t, z: ydot(t, z)  # noqa: E731
        stop.terminal = True
        z, t0 = x1, PERIOD
        for t1 in preview.times[preview.times > PERIOD]:
            seg = solve_ivp(
                lambda t, z: A @ z + B * u_b + Bd @ d(t), (t0, t1), z, events=stop, **tol
            )
            if seg.t_events[0].size:
                z = seg.y_events[0][0]
                break
            z, t0 = seg.y[:, -1], t1
        far = C @ z
    up, lo = (far, y1) if s > 0 else (y1, far)
    return min(y_max - up, y_max + lo)


@pytest.mark.parametrize("ydot", [0.0, 0.01, 0.05])
def test_recovery_steers_into_a_curve_the_car_cannot_follow(ydot):
    """Centre line, a left curve of radius 20 m from now (r_d = 1 rad/s at 20 m/s), u_max 0.18:
    no braked stop after the hold exists. The car drifts to the right (y < 0) whatever ydot is
    now; the recovery input must steer left (+0.18: y(0.3 s) = -0.41 m) rather than follow the
    current sign of ydot (-0.18: y(0.3 s) = -1.39 m)."""
    cbf = SampledPreviewCBF(LANE, 0.6, 0.18, period=PERIOD)
    preview = Preview(GRID, np.ones(GRID.times.size))
    x = np.array([0.0, ydot, 0.0, 0.0])
    res = SafetyFilter(cbf).step(x, preview, 0.0)
    assert res.status is FilterStatus.NO_STOPPING_TIME and not res.feasible
    stepper = ExactStepper(LANE, PERIOD)
    y_after = {}
    for u in (0.18, -0.18):
        z = x.copy()
        for _ in range(30):
            z = stepper.step(z, np.array([u]), np.ones(1), np.ones(1))
        y_after[u] = z[0]
    best = max(y_after, key=lambda u: y_after[u])  # y < 0 for both: larger is closer to safe
    assert res.u[0] == best == 0.18


def _infeasible_case(plant: str, data):
    """A disturbance beyond what the input bound can counter, coming soon, with the output
    anywhere in the band and moving slowly either way."""
    if plant == "lane":
        system, y_max, u_max = LANE, 0.6, data.draw(st.sampled_from([0.05, 0.1, 0.18]))
        unit = _steady_cornering(system, 1.0)
        demand = data.draw(st.floats(1.1, 5.0)) * u_max * data.draw(st.sampled_from([-1, 1]))
        start = data.draw(st.floats(0.0, 0.5))
        values = demand / abs(unit[-1]) * (GRID.times >= start)
        nu = data.draw(st.floats(-0.1, 0.1))
        ydot = data.draw(st.floats(-0.1, 0.1))
        x = np.array(
            [
                data.draw(st.floats(-y_max, y_max)),
                nu,
                (ydot - nu) / 20.0,
                data.draw(st.floats(-0.05, 0.05)),
            ]
        )
    else:
        system, y_max, u_max = EXO, 0.2, data.draw(st.sampled_from([0.3, 0.6, 1.1]))
        scale = data.draw(st.floats(1.0, 4.0)) * data.draw(st.sampled_from([-1, 1]))
        start = data.draw(st.floats(0.0, 0.5))
        values = scale * u_max * (GRID.times >= start)
        x = np.array([data.draw(st.floats(-y_max, y_max)), data.draw(st.floats(-0.1, 0.1))])
    cbf = SampledPreviewCBF(system, y_max, u_max, period=PERIOD)
    return cbf, x, Preview(GRID, values), data.draw(st.floats(-u_max, u_max))


@pytest.mark.parametrize("plant", ["lane", "exoskeleton"])
@settings(max_examples=40, deadline=None, derandomize=True)
@given(data=st.data())
def test_recovery_input_never_does_worse_than_the_opposite_extreme(plant, data):
    cbf, x, preview, k = _infeasible_case(plant, data)
    res = SafetyFilter(cbf).step(x, preview, k)
    if res.feasible:
        return
    u = float(res.u[0])
    assert abs(u) == cbf.u_max[0]
    mine = _ode_recovery_margin(cbf.system, x, preview, u, cbf.y_max, cbf.u_max[0])
    other = _ode_recovery_margin(cbf.system, x, preview, -u, cbf.y_max, cbf.u_max[0])
    assert mine >= other - 1e-8, (mine, other, res.status)
    # the filter's own measure agrees with the oracle
    assert cbf.recovery_margin(u, x, preview) == pytest.approx(mine, abs=1e-8)
