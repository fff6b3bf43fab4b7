"""The servo-aware Prev-CBF (prevlane.servo_filter) against independent oracles: the servo's
closed form against solve_ivp of (S1), the barrier (V1) against the braked plant integrated by
solve_ivp, and the closed loop on the linear bicycle behind the rate-limited servo (solve_ivp)
where the plain Prev-CBF leaves the band."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from prevlane.controllers.lqr import LaneKeepingLQR, LqrWeights, lane_keeping_lqr
from prevlane.roads import RoadSource
from prevlane.roads.defaults import drive_time
from prevlane.roads.preview import RoadCurvatureSignal
from scipy.integrate import solve_ivp

from prevlane.errors import ConfigurationError, PreviewError
from prevlane.factory import make_filter
from prevlane.filter import FilterStatus
from prevlane.plants.bicycle import BicycleParams, lateral_system
from prevlane.plants.steering import SteeringServo
from prevlane.plants.vehicle import VehicleModel
from prevlane.preview import Preview
from prevlane.servo_filter import ServoPreviewFilter, servo_angle
from prevlane.sim import SimulationConfig, simulate

DT = 0.01
Y_MAX = 0.6
SERVO = SteeringServo()  # T = 0.05 s, 0.4 rad/s: the BMW 320i's rate limit
RTOL, ATOL = 1e-10, 1e-12


class ServoBicycle:
    """The linear bicycle behind the servo (S1), integrated by solve_ivp: the plant of the
    filter's own model, with the stepper interface of prevlane.sim.ExactStepper."""

    def __init__(self, system, servo: SteeringServo, dt: float, delta0: float = 0.0) -> None:
        self.system, self.servo, self.dt = system, servo, dt
        self.delta = delta0
        self.angles = [delta0]

    @property
    def steering_angle(self) -> float:
        return self.delta

    def step(self, x, u, d_now, d_next):
        A, B, Bd = self.system.A, self.system.B[:, 0], self.system.Bd
        command = float(np.asarray(u).reshape(-1)[0])
        slope = (np.asarray(d_next) - np.asarray(d_now)) / self.dt

        def rhs(t, z):
            d = d_now + slope * t
            return np.concatenate(
                (A @ z[:-1] + B * z[-1] + Bd @ d, [self.servo.rate(z[-1], command)])
            )

        z0 = np.concatenate((x, [self.delta]))
        sol = solve_ivp(rhs, (0.0, self.dt), z0, rtol=RTOL, atol=ATOL)
        self.delta = float(sol.y[-1, -1])
        self.angles.append(self.delta)
        return sol.y[:-1, -1]


def _setting(v0: float, seed=None, duration=None, params=None):
    """System, signal, LQR and timing on the default road (``seed`` None) or a random one;
    ``params`` None: the BMW 320i identified from CommonRoad set 2 (prevlane.plants.identify)."""
    road = RoadSource().build() if seed is None else RoadSource("random", seed).build()
    params = VehicleModel().linear_params(v0, Y_MAX) if params is None else params
    system = lateral_system(params)
    legacy = LaneKeepingLQR(lane_keeping_lqr(params, LqrWeights()))
    time = drive_time(road.length, v0) if duration is None else duration
    timing = SimulationConfig(DT, time, 3.0, DT)
    return system, RoadCurvatureSignal(road, v0), legacy, timing


def _run(v0: float, u_max: float, name: str, seed=None, duration=None, params=None):
    system, signal, legacy, timing = _setting(v0, seed, duration, params)
    plant = ServoBicycle(system, SERVO, DT)
    if name == "servo":
        safety_filter = ServoPreviewFilter(
            system, Y_MAX, u_max, DT, SERVO, lambda: plant.steering_angle
        )
    else:
        safety_filter = make_filter(name, system, Y_MAX, u_max, period=DT)
    x0 = np.zeros(system.n_states)
    traj = simulate(system, x0, signal, legacy, timing, safety_filter, stepper=plant)
    return traj, plant


@settings(max_examples=60, deadline=None)
@given(
    delta0=st.floats(-0.5, 0.5),
    command=st.floats(-1.5, 1.5),
    time_constant=st.floats(0.01, 0.3),
    rate=st.floats(0.1, 2.0),
)
def test_servo_angle_is_the_solution_of_s1(delta0, command, time_constant, rate) -> None:
    servo = SteeringServo(time_constant=time_constant, rate_min=-rate, rate_max=rate)
    t = np.linspace(0.0, 2.0, 81)
    sol = solve_ivp(
        lambda _t, z: [servo.rate(z[0], command)],
        (0.0, 2.0),
        [delta0],
        t_eval=t,
        rtol=1e-11,
        atol=1e-13,
        max_step=0.005,
    )
    np.testing.assert_allclose(servo_angle(servo, delta0, command, t), sol.y[0], atol=2e-9)


def _braked_peak(system, x, delta, signal, t0, s, u_b):
    """Oracle of (V1): the plant (linear model + servo) with u_b held from (x, delta) at t0,
    integrated densely over the 3 s preview; the largest s y up to the first instant, once the
    servo has left its rate limit (|delta - u_b| <= v T), at which s ydot <= 0. Also whether
    the output stopped before that (where the rule of (V1) differs from the first stop)."""
    A, B, Bd, C = system.A, system.B[:, 0], system.Bd, system.C[0]

    def rhs(t, z):
        return np.concatenate(
            (A @ z[:-1] + B * z[-1] + Bd @ np.atleast_1d(signal(t0 + t)), [SERVO.rate(z[-1], u_b)])
        )

    z0 = np.concatenate((x, [delta]))
    sol = solve_ivp(rhs, (0.0, 3.0), z0, rtol=RTOL, atol=ATOL, dense_output=True)
    t = np.linspace(0.0, 3.0, 30001)
    z = sol.sol(t)
    d = np.array([np.atleast_1d(signal(t0 + ti)) for ti in t])
    y = s * (C @ z[:-1])
    ydot = s * (C @ A @ z[:-1] + d @ (C @ Bd))
    rate = SERVO.rate_max if u_b > delta else -SERVO.rate_min
    arrived = np.abs(z[-1] - u_b) <= rate * SERVO.time_constant * (1 + 1e-9)
    stops = np.flatnonzero((ydot <= 0.0) & arrived)
    assert stops.size, "the braked output must stop within the preview"
    early = bool(np.any(ydot[: stops[0]] <= 0.0))
    return float(np.max(y[: stops[0] + 1])), early


def test_barriers_are_the_braked_plants_peaks() -> None:
    """h_up and h_lo of the filter equal y_max minus the braked plant's peaks (solve_ivp), at
    states of a closed-loop run, within the discretisation (sub-millimetre); among them states
    whose braked output stops once before the servo arrives (the peak counted is the later one)."""
    traj, plant = _run(30.0, 0.18, "servo", duration=5.0)
    system, signal, _, timing = _setting(30.0, duration=5.0)
    angle = 0.0
    f = ServoPreviewFilter(system, Y_MAX, 0.18, DT, SERVO, lambda: angle)
    checked = early_stops = 0
    for k in range(0, 500, 25):
        angle = plant.angles[k]
        grid = np.arange(301) * DT
        preview = Preview(grid, np.array([signal(traj.t[k] + g) for g in grid]).reshape(-1, 1))
        result = f.step(traj.x[k], preview, 0.0)
        if not math.isfinite(result.stopping_time):
            continue
        for s, h in ((1.0, result.h_up), (-1.0, result.h_lo)):
            u_b = -s * float(system.braking_direction[0]) * 0.18  # pushes s y down
            peak, early = _braked_peak(system, traj.x[k], angle, signal, traj.t[k], s, u_b)
            assert Y_MAX - h == pytest.approx(peak, abs=2e-4), (k, s)
            early_stops += early
        checked += 1
    assert checked >= 15
    assert early_stops >= 1


def _excess(traj) -> float:
    return float(np.max(np.abs(traj.x[:, 0])) - Y_MAX)


def test_keeps_the_band_behind_the_rate_limited_servo_at_30_m_s() -> None:
    """The BMW 320i's linear model behind its 0.4 rad/s servo (solve_ivp), 30 m/s, default
    road: the plain Prev-CBF, which takes its command for the wheel angle, leaves the band by
    metres; the servo-aware filter keeps it, every step admissible."""
    traj, plant = _run(30.0, 0.18, "servo")
    assert _excess(traj) <= 1e-5
    assert np.all(traj.feasible == 1)
    assert np.count_nonzero(traj.intervened) > 0
    assert np.max(np.abs(np.diff(plant.angles))) <= 0.4 * DT * (1 + 1e-9)
    prev, _ = _run(30.0, 0.18, "prev")
    assert _excess(prev) > 1.0


@pytest.mark.slow
@pytest.mark.parametrize("seed", [192, 0, 5])
def test_keeps_the_band_behind_the_servo_on_random_roads(seed) -> None:
    """As the default-road test on random roads where the LQR alone leaves the band at 30 m/s
    (192: the one on which the plain Prev-CBF diverges on the CommonRoad car too)."""
    traj, _ = _run(30.0, 0.18, "servo", seed)
    assert _excess(traj) <= 1e-5
    assert np.all(traj.feasible == 1)


@pytest.fixture(scope="module")
def conflict_run():
    """The servo-aware filter on the linear bicycle with the default parameters at 30 m/s."""
    return _run(30.0, 0.18, "servo", params=BicycleParams(v0=30.0))[0]


def test_a_conflict_of_the_bounds_is_flagged_before_the_car_leaves(conflict_run) -> None:
    """Where it fails: the linear bicycle with the default parameters (prevlane.plants.bicycle)
    at 30 m/s behind the same servo. The two bounds' braking plans come into conflict (module
    docstring) and the car leaves the band, but the first flagged step comes before the first
    exit: the run is never silently unsafe."""
    traj = conflict_run
    outside = np.flatnonzero(np.abs(traj.x[:, 0]) > Y_MAX + 1e-5)
    flagged = np.flatnonzero(traj.status != FilterStatus.OK.value)
    assert outside.size > 0 and flagged.size > 0
    assert flagged[0] < outside[0]
    assert traj.status[flagged[0]] in (FilterStatus.EMPTY_SET.value, FilterStatus.H_NEGATIVE.value)


def test_steps_are_flagged_and_never_pass_the_legacy_command_through_unchecked(
    conflict_run,
) -> None:
    """In the run driven into conflicts (default bicycle parameters, 30 m/s), every step that is
    not OK is flagged infeasible and applies a full braking command, never the legacy one."""
    traj = conflict_run
    assert set(traj.status) <= {s.value for s in FilterStatus}
    ok = traj.status == FilterStatus.OK.value
    assert np.count_nonzero(~ok) > 0
    assert np.all(traj.feasible[~ok] == 0)
    assert np.all(np.isclose(np.abs(traj.u[~ok, 0]), 0.18))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"u_max": 2.0}, "^u_max must lie within the servo's angle limits"),
        ({"u_max": -0.1}, "^u_max must be > 0"),
        ({"servo": "fast"}, "^servo must be a SteeringServo"),
        ({"actuator": 0.0}, "^actuator must be a callable"),
        ({"alpha": 0.0}, "^alpha must be > 0"),
        ({"period": 0.0}, "^period must be > 0"),
    ],
)
def test_bad_arguments_give_one_line_errors(kwargs, match) -> None:
    system = lateral_system(BicycleParams(v0=30.0))
    args = {
        "system": system,
        "y_max": Y_MAX,
        "u_max": 0.18,
        "period": DT,
        "servo": SERVO,
        "actuator": lambda: 0.0,
    }
    with pytest.raises(ConfigurationError, match=match) as info:
        ServoPreviewFilter(**{**args, **kwargs})
    assert "\n" not in str(info.value)


def test_a_preview_off_the_control_instants_is_refused() -> None:
    system = lateral_system(BicycleParams(v0=30.0))
    f = ServoPreviewFilter(system, Y_MAX, 0.18, DT, SERVO, lambda: 0.0)
    coarse = Preview(np.arange(31) * 0.1, np.zeros((31, 1)))
    with pytest.raises(PreviewError, match="sampled at the control instants"):
        f.step(np.zeros(4), coarse, 0.0)
