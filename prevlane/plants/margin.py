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
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from prevlane._validation import positive_float
from prevlane.plants.bicycle import DEFAULT_Y_MAX
from prevlane.plants.vehicle import VehicleModel, VehiclePlant
from prevlane.sim import ExactStepper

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
) -> float:
    """``e(x)`` of (M1) (m) from the model state ``state`` at station ``station`` (m) of
    ``road``, speed ``v0`` (m/s), period ``dt`` (s), bound ``u_max`` (rad)."""
    plant = VehiclePlant(vehicle, road, v0, dt, y_max, s0=station, state=state)
    system = plant.system
    stepper = ExactStepper(system, dt)
    c_a = (system.C @ system.A)[0]
    x_model = plant.measurement
    x_plant = x_model
    sign = 1.0 if float(c_a @ x_model) >= 0.0 else -1.0
    u = np.array([-sign * u_max])
    worst = 0.0
    steps = max(1, round(max_time / dt))
    for k in range(steps):
        d_now = np.array([v0 * float(road.curvature(station + v0 * k * dt))])
        d_next = np.array([v0 * float(road.curvature(station + v0 * (k + 1) * dt))])
        x_model = stepper.step(x_model, u, d_now, d_next)
        x_plant = plant.step(x_plant, u, d_now, d_next)
        worst = max(worst, abs(float(x_plant[0] - x_model[0])))
        if sign * float(c_a @ x_model) <= 0.0:
            break
    return worst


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
) -> float:
    """``M`` of (M2) (m): the largest :func:`braking_error` over ``samples``, pairs
    ``(state, station)`` of the envelope (0 for no samples)."""
    v0 = positive_float("v0", v0)
    dt = positive_float("dt", dt)
    u_max = positive_float("u_max", u_max)
    max_time = positive_float("max_time", max_time)
    worst = 0.0
    for state, station in samples:
        error = braking_error(
            vehicle, road, v0, dt, u_max, state, station, y_max=y_max, max_time=max_time
        )
        worst = max(worst, error)
    return worst
