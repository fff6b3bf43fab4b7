"""The CommonRoad plant: integration tolerances, agreement with the linear bicycle at small
inputs, the sensor, the speed loop, the servo and the stateful-stepper contract."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from prevlane.roads import make_road
from scipy.integrate import solve_ivp

from prevlane.errors import PrevlaneRuntimeError
from prevlane.plants.steering import SteeringServo
from prevlane.plants.vehicle import VehicleModel, VehiclePlant

DT = 0.01
V0 = 20.0


def _command(t: float) -> float:
    """A small steering command (rad): well inside the linear range and the servo's rate limit."""
    return 0.002 * math.sin(2 * math.pi * 0.4 * t) + 0.001 * math.sin(2 * math.pi * 1.1 * t)


def _drive(plant: VehiclePlant, seconds: float, gain: float = 1.0) -> np.ndarray:
    """Measurements (K+1, 4) under ``gain`` times :func:`_command` held over each period."""
    x = plant.measurement
    out = [x]
    for k in range(round(seconds / DT)):
        x = plant.step(x, np.array([gain * _command(k * DT)]), None, None)
        out.append(x)
    return np.array(out)


def _linear_with_servo(plant: VehiclePlant, seconds: float, kappa: float = 0.0) -> np.ndarray:
    """The linear bicycle (plant.params) with the servo lag ``delta' = (c - delta) / T``, the
    command held over each period, integrated by solve_ivp (DOP853, 1e-11) on a road of constant
    curvature ``kappa`` (disturbance ``r_d = v0 kappa``)."""
    p = plant.params
    T = plant.vehicle.servo_time_constant
    A, B, Bd = p.A, p.B[:, 0], p.Bd[:, 0]
    z = np.zeros(5)
    out = [z[:4].copy()]
    for k in range(round(seconds / DT)):
        c = _command(k * DT)

        def rhs(_t, s, c=c):
            return np.concatenate((A @ s[:4] + B * s[4] + Bd * V0 * kappa, [(c - s[4]) / T]))

        z = solve_ivp(rhs, (0.0, DT), z, method="DOP853", rtol=1e-11, atol=1e-12).y[:, -1]
        out.append(z[:4].copy())
    return np.array(out)


def test_small_inputs_agree_with_the_linear_bicycle_over_5_s() -> None:
    road = make_road("straight", length=400.0)
    plant = VehiclePlant(VehicleModel(), road, V0, DT)
    true = _drive(plant, 5.0)
    lin = _linear_with_servo(plant, 5.0)
    scale = np.max(np.abs(lin), axis=0)
    assert scale[0] > 0.1  # the run moves the car sideways by decimetres
    # stated tolerance: 1e-4 of each state's peak (only the kinematics of st are nonlinear)
    np.testing.assert_array_less(np.max(np.abs(true - lin), axis=0), 1e-4 * scale)


def test_std_agrees_after_removing_its_tyre_pull() -> None:
    """std's Pacejka tyres carry a lateral force at zero slip angle (the combined-slip offset at
    the free-rolling longitudinal slip), a pull the linear model lacks: with the steering
    centred the car drifts by centimetres in 5 s. The response to a small command, the run
    minus the centred run, agrees with the linear bicycle to 0.5 % of each state's peak."""
    road = make_road("straight", length=400.0)
    model = VehicleModel(model="std")
    pull = _drive(VehiclePlant(model, road, V0, DT), 5.0, gain=0.0)
    assert abs(pull[-1, 0]) > 0.01
    plant = VehiclePlant(model, road, V0, DT)
    response = _drive(plant, 5.0) - pull
    lin = _linear_with_servo(plant, 5.0)
    scale = np.max(np.abs(lin), axis=0)
    np.testing.assert_array_less(np.max(np.abs(response - lin), axis=0), 0.005 * scale)


def test_small_inputs_agree_on_a_curve() -> None:
    """On an arc the sensor's projection turns the global motion into the road frame: the st
    plant and the linear bicycle with ``r_d = v0 kappa`` agree to 0.5 % of each state's peak
    (the linear model's disturbance assumes the station ``v0 t``)."""
    radius = 1000.0
    road = make_road("arc", radius=radius, angle=0.5)
    plant = VehiclePlant(VehicleModel(), road, V0, DT)
    true = _drive(plant, 5.0)
    lin = _linear_with_servo(plant, 5.0, kappa=1.0 / radius)
    scale = np.max(np.abs(lin), axis=0)
    np.testing.assert_array_less(np.max(np.abs(true - lin), axis=0), 0.005 * scale)


@pytest.mark.parametrize("model", ["st", "std", "mb"])
def test_default_tolerances_against_a_tighter_solve(model: str) -> None:
    road = make_road("s-curve", radius=80, angle=1.0, transition_length=40, lead_in=40)
    seconds = 5.0 if model != "mb" else 2.0
    runs = []
    for options in ({}, {"method": "DOP853", "rtol": 1e-12, "atol": 1e-12}):
        plant = VehiclePlant(VehicleModel(model=model), road, V0, DT, **options)
        x = plant.measurement
        for k in range(round(seconds / DT)):
            u = 0.05 * math.sin(2 * math.pi * 0.3 * k * DT)  # large enough to hit the rate limit
            x = plant.step(x, np.array([u]), None, None)
        runs.append(plant.history())
    default, tight = runs
    np.testing.assert_allclose(default.measured, tight.measured, rtol=0.0, atol=1e-6)
    np.testing.assert_allclose(default.station, tight.station, rtol=0.0, atol=1e-6)


def test_speed_loop_holds_v0() -> None:
    road = make_road("s-curve", radius=80, angle=1.0, transition_length=40, lead_in=40)
    # st: v' = a_x, held exactly; std: the P loop leaves the steady error drag / k_v
    for model, tol in (("st", 1e-9), ("std", 0.1)):
        plant = VehiclePlant(VehicleModel(model=model), road, V0, DT)
        x = plant.measurement
        for _ in range(300):
            x = plant.step(x, np.array([0.03]), None, None)
        assert np.max(np.abs(plant.history().speed - V0)) < tol


def test_servo_lag_and_rate_limit() -> None:
    servo = SteeringServo(time_constant=0.05)
    assert servo.rate(0.0, 0.01) == pytest.approx(0.2)  # (c - delta) / T, under the limit
    assert servo.rate(0.0, 0.5) == 0.4  # clipped to v_max
    assert servo.rate(0.0, -0.5) == -0.4
    assert servo.rate(1.05, 5.0) == pytest.approx((1.066 - 1.05) / 0.05)  # target clipped
    # in the plant a command step of 0.2 rad takes 0.2 / 0.4 = 0.5 s at the rate limit
    plant = VehiclePlant(VehicleModel(), make_road("straight", length=200.0), V0, DT)
    x = plant.measurement
    for _ in range(40):
        x = plant.step(x, np.array([0.2]), None, None)
    assert plant.history().steering[-1] == pytest.approx(0.4 * 0.4, rel=1e-6)


def test_sensor_on_the_start_pose() -> None:
    road = make_road("arc", radius=200.0, angle=1.0, heading0=0.7, x0=5.0, y0=-3.0)
    plant = VehiclePlant(VehicleModel(), road, V0, DT, s0=30.0)
    np.testing.assert_allclose(plant.measurement, np.zeros(4), atol=1e-9)
    assert plant.station == pytest.approx(30.0, abs=1e-9)


def test_the_plant_must_get_back_its_own_state() -> None:
    plant = VehiclePlant(VehicleModel(), make_road("straight", length=200.0), V0, DT)
    x = plant.step(plant.measurement, np.array([0.01]), None, None)
    with pytest.raises(PrevlaneRuntimeError, match="not the state it returned last"):
        plant.step(x + 1e-3, np.array([0.01]), None, None)
    plant.step(x.copy(), np.array([0.01]), None, None)  # an equal copy is the same state


@given(
    angle=st.floats(-1.066, 1.066),
    command=st.floats(-3.0, 3.0),
    tau=st.floats(1e-3, 1.0),
)
def test_servo_rate_is_bounded_and_moves_towards_the_command(angle, command, tau) -> None:
    servo = SteeringServo(time_constant=tau)
    rate = servo.rate(angle, command)
    assert servo.rate_min <= rate <= servo.rate_max
    target = min(max(command, servo.angle_min), servo.angle_max)
    assert rate * (target - angle) >= 0.0  # never away from the (clipped) command
    if abs(target - angle) / tau <= servo.rate_max:
        assert rate == pytest.approx((target - angle) / tau)
