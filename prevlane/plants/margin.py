"""A robust margin for model error: a tightened band from the plant's braking-prediction error.

The Prev-CBF keeps the *model's* braking prediction inside ``|y| <= y_max``: from the measured
state ``x`` it holds the braking input ``u_b = -s u_max`` (``s = sgn(ydot)``) until the predicted
``ydot`` vanishes at the stopping time ``T_s`` (:mod:`prevlane.prediction`). On a real plant the
same input gives another output; let

    e(x) = max_{0 <= t <= T_s(x)} | y_plant(t; x, u_b) - y_model(t; x, u_b) |          (M1)

be the error of that prediction from ``x``, and ``M`` a bound of ``e`` over the operating
envelope ``X`` (the states the closed loop visits):

    M = max_{x in X} e(x).                                                              (M2)

A filter built for the band ``|y| <= y_max - M`` keeps the model's prediction within
``y_max - M``, so the plant's braking response from any state of ``X`` stays within ``y_max``.
This is the tube argument of robust MPC applied to the filter's own certificate; it is an
estimate, not a proof: ``X`` is sampled (:func:`braking_error_margin` takes its states from
recorded runs) and the filter re-plans every period rather than braking once. The study
(:mod:`prevlane.experiments.vehicle_study`) measures whether it removes the violations on roads
that were not used to estimate it.

Both predictions run at the control period ``dt``: the model with
:class:`prevlane.sim.ExactStepper` (the disturbance ``d = v0 kappa(s0 + v0 t)`` of the
schedule, from the plant's true station ``s0``), the plant with its servo, rate limit and speed
loop (:class:`prevlane.plants.vehicle.VehiclePlant`, command ``u_b`` held). ``T_s`` is the first
period end at which the model's ``s ydot <= 0`` (at most ``max_time``).

With a speed profile (slowing for curves, :class:`roads.speed.SpeedProfile`) the plant's speed
loop follows the profile from the state's own speed, and the model is the one a speed-scheduled
filter uses at that state (:mod:`prevlane.scheduled`): the linear bicycle identified at the grid
speed nearest the state's speed, with the schedule's disturbance ``d = v_ref kappa(s_ref)``
along the profile from the time the profile reaches ``s0``. ``e(x)`` then also holds the error
of predicting at one speed while the car slows down or speeds up.

With a ``servo`` (:class:`prevlane.plants.steering.SteeringServo`) the model's prediction is
that of the servo-aware Prev-CBF (:class:`prevlane.servo_filter.ServoPreviewFilter`): the
braking command ``u_b`` is the servo's command, the model is driven by the servo's angle from
the state's own wheel angle (the closed form, linear between the instants), and ``T_s`` is the
first period end with ``s ydot <= 0`` once the angle has arrived. ``e(x)`` is then the error
of the model behind an exact servo: what the vehicle's dynamics add, not the actuator's lag.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from prevlane._validation import positive_float
from prevlane.plants.bicycle import DEFAULT_Y_MAX, lateral_system
from prevlane.plants.steering import SteeringServo
from prevlane.plants.vehicle import VehicleModel, VehiclePlant
from prevlane.scheduled import DEFAULT_SPEED_STEP, SpeedGrid
from prevlane.servo_filter import servo_angle, servo_arrival
from prevlane.sim import ExactStepper
from prevlane.system import LinearSystem

__all__ = ["DEFAULT_MAX_BRAKING_TIME", "braking_error", "braking_error_margin"]

#: Longest braking prediction (s) compared by (M1).
DEFAULT_MAX_BRAKING_TIME = 5.0


def braking_error(
    vehicle: VehicleModel,
    road: Any,
    v0: float,
    dt: float,
    u_max: float,
    state: Any,
    station: float,
    *,
    y_max: float = DEFAULT_Y_MAX,
    max_time: float = DEFAULT_MAX_BRAKING_TIME,
    speed_profile: Any = None,
    speed_step: float = DEFAULT_SPEED_STEP,
    servo: SteeringServo | None = None,
) -> float:
    """``e(x)`` of (M1) (m) from the model state ``state`` at station ``station`` (m) of
    ``road``, speed ``v0`` (m/s), period ``dt`` (s), bound ``u_max`` (rad); with a
    ``speed_profile`` the scheduled model of grid step ``speed_step`` (m/s); with a ``servo``
    the prediction of the servo-aware Prev-CBF (module docstring)."""
    plant = VehiclePlant(
        vehicle, road, v0, dt, y_max, s0=station, state=state, speed_profile=speed_profile
    )
    system = plant.system
    steps = max(1, round(max_time / dt))
    if speed_profile is None:

        def disturbance(k: int) -> float:
            return v0 * float(road.curvature(station + v0 * k * dt))

    else:
        grid = SpeedGrid(v0, speed_step)
        v_grid = grid.speed(grid.index(plant.speed))
        if v_grid != v0:
            system = lateral_system(vehicle.linear_params(v_grid, y_max))
        t = float(speed_profile.time_at(station)) + dt * np.arange(steps + 1)
        kappa = np.asarray(road.curvature(speed_profile.station_at(t)), dtype=float)
        disturbance = (speed_profile.speed_at(t) * kappa).tolist().__getitem__
    c_a = (system.C @ system.A)[0]
    x_model = plant.measurement
    x_plant = x_model
    sign = 1.0 if float(c_a @ x_model) >= 0.0 else -1.0
    u = np.array([-sign * u_max])
    if servo is None:  # the model's input acts at once
        stepper = ExactStepper(system, dt)
        settle = 0

        def model_step(k: int, x: np.ndarray, d_now: np.ndarray, d_next: np.ndarray) -> Any:
            return stepper.step(x, u, d_now, d_next)

    else:  # the model's input is the servo's angle, linear between the instants
        angles, settle = _servo_plan(servo, plant.steering_angle, float(u[0]), dt, steps)
        both = LinearSystem(system.A, system.B, np.hstack((system.B, system.Bd)), system.C)
        stepper = ExactStepper(both, dt)
        none = np.zeros(1)

        def model_step(k: int, x: np.ndarray, d_now: np.ndarray, d_next: np.ndarray) -> Any:
            now = np.array([angles[k], d_now[0]])
            return stepper.step(x, none, now, np.array([angles[k + 1], d_next[0]]))

    worst = 0.0
    for k in range(steps):
        d_now = np.array([disturbance(k)])
        d_next = np.array([disturbance(k + 1)])
        x_model = model_step(k, x_model, d_now, d_next)
        x_plant = plant.step(x_plant, u, d_now, d_next)
        worst = max(worst, abs(float(x_plant[0] - x_model[0])))
        if k + 1 >= settle and sign * float(c_a @ x_model) <= 0.0:
            break
    return worst


def _servo_plan(
    servo: SteeringServo, delta0: float, command: float, dt: float, steps: int
) -> tuple[list[float], int]:
    """The servo's angles (rad) at the instants ``k dt``, ``k = 0 .. steps``, under the held
    ``command`` from ``delta0`` (:func:`prevlane.servo_filter.servo_angle`), and the instant
    at which the angle has arrived (:func:`prevlane.servo_filter.servo_arrival`, the rule of
    :class:`prevlane.servo_filter.ServoPreviewFilter`)."""
    angles = servo_angle(servo, delta0, command, dt * np.arange(steps + 1))
    return angles.tolist(), servo_arrival(servo, angles, command)


def braking_error_margin(
    vehicle: VehicleModel,
    road: Any,
    v0: float,
    dt: float,
    u_max: float,
    samples: Iterable[tuple[Any, float]],
    *,
    y_max: float = DEFAULT_Y_MAX,
    max_time: float = DEFAULT_MAX_BRAKING_TIME,
    speed_profile: Any = None,
    speed_step: float = DEFAULT_SPEED_STEP,
    servo: SteeringServo | None = None,
) -> float:
    """``M`` of (M2) (m): the largest :func:`braking_error` over ``samples``, pairs
    ``(state, station)`` of the envelope (0 for no samples); ``speed_profile``,
    ``speed_step`` and ``servo``: :func:`braking_error`'s."""
    v0 = positive_float("v0", v0)
    dt = positive_float("dt", dt)
    u_max = positive_float("u_max", u_max)
    max_time = positive_float("max_time", max_time)
    worst = 0.0
    for state, station in samples:
        error = braking_error(
            vehicle,
            road,
            v0,
            dt,
            u_max,
            state,
            station,
            y_max=y_max,
            max_time=max_time,
            speed_profile=speed_profile,
            speed_step=speed_step,
            servo=servo,
        )
        worst = max(worst, error)
    return worst
