"""Model mismatch: the lane-keeping filters on a CommonRoad vehicle instead of their own model.

Every safety figure of :mod:`experiments.lane_keeping` is measured on the filter's own model.
Here the plant is a CommonRoad vehicle (:mod:`prevlane.plants.vehicle`: ``st`` by default,
``std``, ``mb``; parameter set 2, the BMW 320i, by default) with its steering servo and speed
loop, while the LQR and the filters use the linear bicycle identified from the same parameter set
(:mod:`prevlane.plants.identify`) and see the road-frame state from the road's projection.

One run (:meth:`VehicleScenario.run`) steps :class:`prevlane.loop.ClosedLoop` with a
:class:`~prevlane.plants.vehicle.VehiclePlant` as its stepper. The LQR weights, the class-K gain,
the preview and ``f0_bound = "state-bounds"`` (bounds from the LQR alone on the identified linear
model) are those of :class:`experiments.lane_keeping.LaneKeepingExperiment`; the preview
schedule assumes the station ``v0 t`` (the plant's true station is recorded,
``station_drift``).

A record holds the run's parameters, the metrics of docs/metrics.md
(:func:`experiments.metrics.trajectory_metrics` on the measured ``y``) and: ``violations`` (steps
with ``|y| > y_max``), ``worst_excess`` (``max |y| - y_max``, m, 0 when none),
``max_lateral_acceleration`` (m/s^2, reached), ``road_lateral_acceleration`` (``v0^2 max|kappa|``,
what the centre line needs), ``friction_limit`` (``mu p_dy1 g``), ``friction_exceeded_by_road``
(the road needs more than the tyres carry: flagged, with a :class:`FrictionLimitWarning`),
``friction_limited_steps`` (instants with an axle past the linear range,
:attr:`~prevlane.plants.vehicle.VehicleModel.slip_limit`) and ``station_drift`` (largest
``|s - v0 t|``, m).

Besides the filters of :data:`prevlane.factory.FILTER_NAMES`, a run can use ``prev-servo``
(:class:`prevlane.servo_filter.ServoPreviewFilter`): the Prev-CBF that plans its braking through
the plant's steering servo, reading the wheel angle from the plant (:data:`VEHICLE_FILTERS`).

:func:`study` runs the grid of the issue; ``python -m prevlane.experiments.vehicle_study`` prints
it (``--help`` for the options).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from prevlane.controllers.f0_bound import a_max_from_f0, f0_state_bound
from prevlane.controllers.lqr import LaneKeepingLQR, LqrWeights, lane_keeping_lqr
from prevlane.experiments.lane_keeping import DEPARTURE_TOL, steady_state_on_curve
from prevlane.experiments.metrics import VIOLATION_TOL, first_time, trajectory_metrics
from prevlane.roads import Road, RoadSource
from prevlane.roads.defaults import MAX_DURATION, drive_time
from prevlane.roads.preview import ProfiledCurvatureSignal, RoadCurvatureSignal
from prevlane.roads.speed import SpeedProfile, curve_speed_profile

from prevlane._validation import nonnegative_float, positive_float
from prevlane.classk import DEFAULT_GAMMA
from prevlane.errors import ConfigurationError
from prevlane.factory import FILTER_NAMES, check_filter_name, make_filter
from prevlane.plants.bicycle import DEFAULT_Y_MAX, BicycleParams, LateralState, lateral_system
from prevlane.plants.margin import braking_error_margin
from prevlane.plants.vehicle import (
    DEFAULT_FRICTION,
    DEFAULT_VEHICLE,
    MAX_FRICTION,
    MODELS,
    VEHICLES,
    VehicleHistory,
    VehicleModel,
    VehiclePlant,
    check_friction,
    check_model,
    check_vehicle,
)
from prevlane.preview import DEFAULT_PREVIEW_HORIZON, DEFAULT_PREVIEW_STEP
from prevlane.scheduled import DEFAULT_SPEED_STEP, ScheduledFilter, ScheduledLegacy, SpeedGrid
from prevlane.servo_filter import SERVO_FILTER, ServoPreviewFilter
from prevlane.sim import DEFAULT_DT, SimulationConfig, Trajectory, simulate

__all__ = [
    "STUDY_FILTERS",
    "VEHICLE_FILTERS",
    "STUDY_FRICTION",
    "STUDY_SEEDS",
    "STUDY_U_MAX",
    "STUDY_V0",
    "PLANTS",
    "FrictionLimitWarning",
    "VehicleScenario",
    "add_vehicle_arguments",
    "breakdown",
    "calibrate_margin",
    "parse_model_margin",
    "run_vehicle_experiment",
    "study",
    "summarize",
    "vehicle_options",
    "vehicle_scenario",
]

#: The grid of the issue's measurement (its 200 random roads cut to 20 by default).
STUDY_SEEDS = tuple(range(20))
STUDY_V0 = (20.0, 30.0)
STUDY_U_MAX = (0.18, 0.5)
STUDY_FRICTION = (1.0, 0.6)
STUDY_FILTERS = ("prev", "standard")
#: The filters of a vehicle run: those of :data:`prevlane.factory.FILTER_NAMES` and
#: ``prev-servo``, the Prev-CBF that plans through the steering servo
#: (:class:`prevlane.servo_filter.ServoPreviewFilter`; it reads the plant's wheel angle).
VEHICLE_FILTERS = (*FILTER_NAMES, SERVO_FILTER)


class FrictionLimitWarning(UserWarning):
    """The road's curves need more lateral acceleration than the tyres' friction carries."""


@dataclass(frozen=True)
class VehicleScenario:
    """One road, speed and vehicle; :meth:`run` runs one filter at one steering bound on it.

    ``road``: a :class:`roads.Road`; ``road_label``: its name in the records; ``v0`` (m/s);
    ``vehicle``: the :class:`~prevlane.plants.vehicle.VehicleModel`; ``dt``, ``preview_horizon``,
    ``preview_step`` (s); ``alpha`` (1/s); ``lqr``: the LQR weights; ``y_max`` (m);
    ``duration`` (s; None: the time to drive the road, at most ``MAX_DURATION``);
    ``curve_lateral_acceleration`` (m/s^2): None drives at the constant speed ``v0``; a number
    slows for curves to that lateral acceleration (:func:`roads.speed.curve_speed_profile`, cruise
    speed ``v0``), and the LQR and the filter are then scheduled over the speed
    (:mod:`prevlane.scheduled`: the linear model identified at the grid speed nearest the
    measured one, grid step ``speed_step`` m/s).
    """

    road: Road
    road_label: str
    v0: float
    vehicle: VehicleModel = field(default_factory=VehicleModel)
    dt: float = DEFAULT_DT
    preview_horizon: float = DEFAULT_PREVIEW_HORIZON
    preview_step: float = DEFAULT_PREVIEW_STEP
    alpha: float = DEFAULT_GAMMA
    lqr: LqrWeights = field(default_factory=LqrWeights)
    y_max: float = DEFAULT_Y_MAX
    duration: float | None = None
    curve_lateral_acceleration: float | None = None
    speed_step: float = DEFAULT_SPEED_STEP

    def __post_init__(self) -> None:
        object.__setattr__(self, "v0", positive_float("v0", self.v0))
        if self.curve_lateral_acceleration is not None:
            a_lat = positive_float(
                "curve_lateral_acceleration", self.curve_lateral_acceleration, unit="m/s^2"
            )
            object.__setattr__(self, "curve_lateral_acceleration", a_lat)
        object.__setattr__(self, "speed_step", positive_float("speed_step", self.speed_step))

    @cached_property
    def speed_profile(self) -> SpeedProfile | None:
        """The reference speed of a run that slows for curves, None at constant speed."""
        if self.curve_lateral_acceleration is None:
            return None
        return curve_speed_profile(self.road, self.v0, self.curve_lateral_acceleration)

    def at_speed(self, v: float) -> VehicleScenario:
        """This scenario at the constant speed ``v`` (m/s): the source of the scheduled
        members' models, LQR gains and ``a_max`` (kept, one per speed)."""
        if v == self.v0 and self.speed_profile is None:
            return self
        if v not in self._constant_speed:
            self._constant_speed[v] = dataclasses.replace(
                self, v0=v, curve_lateral_acceleration=None
            )
        return self._constant_speed[v]

    @cached_property
    def _constant_speed(self) -> dict[float, VehicleScenario]:
        return {}

    @cached_property
    def params(self) -> BicycleParams:
        """The filter's model: the linear bicycle identified from the vehicle's parameter set."""
        return self.vehicle.linear_params(self.v0, self.y_max)

    @cached_property
    def timing(self) -> SimulationConfig:
        """The run's timing; ``duration`` None: the time to drive the road at ``v0`` (at the
        speed profile's pace when it slows for curves)."""
        duration = self.duration
        if duration is None and self.speed_profile is not None:
            duration = min(self.speed_profile.duration, MAX_DURATION)
        elif duration is None:
            duration = drive_time(self.road.length, self.v0)
        return SimulationConfig(self.dt, duration, self.preview_horizon, self.preview_step)

    @cached_property
    def signal(self) -> RoadCurvatureSignal | ProfiledCurvatureSignal:
        """The preview ``v kappa`` along the road at ``v0``, or along the speed profile."""
        if self.speed_profile is not None:
            return ProfiledCurvatureSignal(self.road, self.speed_profile)
        return RoadCurvatureSignal(self.road, self.v0)

    @cached_property
    def gain(self) -> np.ndarray:
        return lane_keeping_lqr(self.params, self.lqr)

    @cached_property
    def reference(self) -> Trajectory:
        """The LQR alone on the identified linear model (source of the F0 state bounds)."""
        system = lateral_system(self.params)
        legacy = LaneKeepingLQR(self.gain)
        return simulate(system, np.zeros(len(LateralState)), self.signal, legacy, self.timing)

    @property
    def road_lateral_acceleration(self) -> float:
        """``v0^2 max |kappa|`` (m/s^2): what the centre line of the sharpest curve needs; with
        a speed profile ``max v_ref(s)^2 |kappa(s)|``, at the speed the car slows to."""
        profile = self.speed_profile
        if profile is None:
            return self.v0**2 * self.road.profile.max_abs_curvature
        kappa = np.abs(np.asarray(self.road.curvature(profile.stations), dtype=float))
        return float(np.max(profile.speeds**2 * kappa))

    def a_max(self, u_max: float) -> float:
        """The standard CBF's ``a_max`` (m/s^2) from the ``"state-bounds"`` F0 bound (of the LQR
        alone at ``v0``; slowing for curves, that of the scheduled member at ``v0``)."""
        if self.speed_profile is not None:
            return self.at_speed(self.v0).a_max(u_max)
        x = self.reference.x
        nu = float(np.max(np.abs(x[:, LateralState.NU])))
        r = float(np.max(np.abs(x[:, LateralState.R])))
        r_d_max = self.v0 * self.road.profile.max_abs_curvature
        return a_max_from_f0(u_max, f0_state_bound(self.params, nu, r, r_d_max), self.params)

    def run(
        self, name: str, u_max: float, margin: float = 0.0
    ) -> tuple[dict[str, Any], Trajectory | None, VehicleHistory | None]:
        """The record, measured trajectory and vehicle history of the filter ``name`` (``none``,
        ``standard``, ``prev``, ...) at the steering bound ``u_max`` (rad), the filter built for
        the band ``y_max - margin`` (m; :mod:`prevlane.plants.margin`) and the violations
        counted against ``y_max``. A standard CBF without authority (``a_max <= 0``) and a
        margin of at least ``y_max`` are not run (``reason``, metrics None). Warns
        (:class:`FrictionLimitWarning`) when the road needs more than the tyres carry."""
        name = check_filter_name(name, VEHICLE_FILTERS)
        u_max = positive_float("u_max", u_max)
        margin = nonnegative_float("model_margin", margin, unit="m")
        record = self.base_record(name, u_max)
        record["model_margin"] = margin
        if record["friction_exceeded_by_road"]:
            warnings.warn(
                f"road {self.road_label} needs a lateral acceleration of "
                f"{record['road_lateral_acceleration']:.3g} m/s^2 at v0 = {self.v0:g} m/s, more "
                f"than friction {self.vehicle.friction:g} carries "
                f"({record['friction_limit']:.3g} m/s^2): the run is marked "
                f"friction_exceeded_by_road",
                FrictionLimitWarning,
                stacklevel=2,
            )
        a_max = self.a_max(u_max) if name == "standard" else None
        record["a_max"] = a_max
        if a_max is not None and a_max <= 0.0:
            record.update(reason="a_max <= 0", violations=None, worst_excess=None)
            return record, None, None
        if margin >= self.y_max:
            record.update(reason="model_margin >= y_max", violations=None, worst_excess=None)
            return record, None, None
        plant = VehiclePlant(
            self.vehicle,
            self.road,
            self.v0,
            self.dt,
            self.y_max,
            speed_profile=self.speed_profile,
        )
        system = plant.system
        safety_filter, legacy = self.controllers(name, system, u_max, margin, a_max, lambda: plant)
        traj = simulate(
            system,
            plant.measurement,
            self.signal,
            legacy,
            self.timing,
            safety_filter,
            u_max=u_max if safety_filter is None else None,
            stepper=plant,
        )
        history = plant.history()
        record.update(reason=None, **self.vehicle_metrics(traj, history))
        if isinstance(safety_filter, ScheduledFilter):
            record["scheduled_speeds"] = len(safety_filter.speeds)
        return record, traj, history

    def controllers(
        self,
        name: str,
        system: Any,
        u_max: float,
        margin: float = 0.0,
        a_max: float | None = None,
        vehicle_plant: Callable[[], VehiclePlant] | None = None,
    ) -> tuple[Any, Any]:
        """The filter (None for ``none``) and the legacy controller of a run whose identified
        model is ``system``: :meth:`safety_filter` and :attr:`legacy`; with a speed profile
        both scheduled over the measured speed (:mod:`prevlane.scheduled`), each member the one
        of :meth:`at_speed`. ``vehicle_plant()`` gives the
        :class:`~prevlane.plants.vehicle.VehiclePlant` being stepped (an environment makes a
        new one at each reset), whose speed and wheel angle the members read; None: neither
        can be read (no ``prev-servo``, no speed profile)."""
        actuator = None
        if vehicle_plant is not None:

            def actuator() -> float:
                return vehicle_plant().steering_angle

        if self.speed_profile is None:
            return self.safety_filter(name, system, u_max, margin, a_max, actuator), self.legacy
        if vehicle_plant is None:
            raise ConfigurationError(
                "a run that slows for curves schedules its LQR and filter over the measured "
                "speed: give vehicle_plant, the plant being stepped",
                field="vehicle_plant",
            )
        grid = SpeedGrid(self.v0, self.speed_step)

        def speed() -> float:
            return vehicle_plant().speed

        def member(v: float) -> Any:
            at_v = self.at_speed(v)
            model = system if v == self.v0 else lateral_system(at_v.params)
            a_max_v = at_v.a_max(u_max) if name == "standard" else None
            return at_v.safety_filter(name, model, u_max, margin, a_max_v, actuator)

        safety_filter = None if name == "none" else ScheduledFilter(member, grid, speed)
        return safety_filter, ScheduledLegacy(lambda v: self.at_speed(v).legacy, grid, speed)

    def safety_filter(
        self,
        name: str,
        system: Any,
        u_max: float,
        margin: float = 0.0,
        a_max: float | None = None,
        actuator: Callable[[], float] | None = None,
    ) -> Any:
        """The filter ``name`` of a run (None for ``none``) on ``system`` (the identified linear
        model, :attr:`VehiclePlant.system`) for the band ``y_max - margin`` (m) at ``u_max``
        (rad); ``a_max`` (m/s^2) of ``standard``, None: :meth:`a_max`; ``actuator() ->`` the
        plant's wheel angle (rad), which ``prev-servo`` (:mod:`prevlane.servo_filter`) reads.
        The same filter whether the run is :meth:`run` or an environment episode
        (:func:`experiments.run_videos.experiment_panel`; ``prev-servo`` only in :meth:`run`)."""
        if name == SERVO_FILTER:
            if actuator is None:
                raise ConfigurationError(
                    "filter 'prev-servo' reads the plant's wheel angle: run it with "
                    "VehicleScenario.run (the environment does not provide the angle)",
                    field="filter",
                )
            return ServoPreviewFilter(
                system,
                self.y_max - margin,
                u_max,
                self.dt,
                self.vehicle.servo,
                actuator,
                alpha=self.alpha,
            )
        if name == "standard" and a_max is None:
            a_max = self.a_max(u_max)
        return make_filter(
            name,
            system,
            self.y_max - margin,
            u_max,
            alpha=self.alpha,
            period=self.dt,
            a_max=a_max if name == "standard" else None,
        )

    @property
    def legacy(self) -> LaneKeepingLQR:
        """The legacy driver of a run: the LQR of :attr:`gain` (memoryless)."""
        return LaneKeepingLQR(self.gain)

    def margin(self, choice: str | float, u_max: float, name: str = "prev") -> float:
        """The band margin (m) of a :func:`parse_model_margin` ``choice`` at ``u_max`` for the
        filter ``name``: 0 for ``none``, :func:`calibrate_margin` for ``auto`` (calibrated once
        per ``u_max`` and kind of prediction, kept), else the number."""
        if choice == "none":
            return 0.0
        if choice == "auto":
            key = (u_max, name == SERVO_FILTER)
            if key not in self._auto_margins:
                self._auto_margins[key] = calibrate_margin(self, u_max, servo=key[1])
            return self._auto_margins[key]
        return float(choice)

    @cached_property
    def _auto_margins(self) -> dict[tuple[float, bool], float]:
        return {}

    def base_record(self, name: str, u_max: float) -> dict[str, Any]:
        """The parameters of one run (no metrics)."""
        demand = abs(steady_state_on_curve(self.params, self.road.profile.max_abs_curvature)[1])
        vehicle = self.vehicle
        return {
            "plant": "lane-keeping",
            "plant_model": vehicle.model,
            "vehicle": vehicle.vehicle,
            "friction": vehicle.friction,
            "servo_time_constant": vehicle.servo_time_constant,
            "steering_rate_limit": vehicle.parameters.steering.v_max,
            "filter": name,
            "road": self.road_label,
            "road_length": self.road.length,
            "v0": self.v0,
            "u_max": u_max,
            "y_max": self.y_max,
            "dt": self.dt,
            "steering_demand": demand,
            "beyond_input_bound": demand > u_max,
            "road_lateral_acceleration": self.road_lateral_acceleration,
            "friction_limit": vehicle.friction_limit,
            "friction_exceeded_by_road": self.road_lateral_acceleration > vehicle.friction_limit,
            "curve_lateral_acceleration": self.curve_lateral_acceleration,
            "min_reference_speed": (
                self.v0 if self.speed_profile is None else self.speed_profile.min_speed
            ),
        }

    def reference_station(self, t: np.ndarray) -> np.ndarray:
        """Where the preview schedule assumes the car is at the times ``t`` (s): ``v0 t``, or
        the speed profile's station."""
        if self.speed_profile is None:
            return self.v0 * t
        return self.speed_profile.station_at(t)

    def vehicle_metrics(self, traj: Trajectory, history: VehicleHistory) -> dict[str, Any]:
        """The metrics of docs/metrics.md on the measured ``y`` and the vehicle's own."""
        metrics = trajectory_metrics(traj, self.y_max)
        abs_y = np.abs(history.measured[:, LateralState.Y])
        over = abs_y > self.y_max + VIOLATION_TOL
        metrics.update(
            violations=int(np.count_nonzero(over)),
            worst_excess=float(max(abs_y.max() - self.y_max, 0.0)),
            departure_time=first_time(history.t, abs_y > self.y_max + DEPARTURE_TOL),
            max_lateral_acceleration=float(np.max(np.abs(history.lateral_acceleration))),
            friction_limited_steps=int(np.count_nonzero(history.friction_limited)),
            max_slip=float(np.max(np.abs(history.slip))),
            station_drift=float(
                np.max(np.abs(history.station - self.reference_station(history.t)))
            ),
            min_speed=float(history.speed.min()),
        )
        return metrics


def parse_model_margin(value: Any, field: str = "model_margin") -> str | float:
    """``"none"`` (no margin), ``"auto"`` (:func:`calibrate_margin`) or a margin ``M >= 0`` (m,
    a number or a numeric string); anything else is a one-line
    :class:`~prevlane.errors.ConfigurationError` naming ``field``."""
    if isinstance(value, str):
        text = value.strip().lower()
        if text in ("none", "auto"):
            return text
        try:
            value = float(text)
        except ValueError:
            raise ConfigurationError(
                f"{field} must be none, auto or a margin >= 0 (m), got {value!r}", field=field
            ) from None
    return nonnegative_float(field, value, unit="m")


def calibrate_margin(
    scenario: VehicleScenario, u_max: float, stride: int = 10, *, servo: bool = False
) -> float:
    """The ``auto`` margin ``M`` (m) of (M2) (:mod:`prevlane.plants.margin`) for ``u_max``
    (rad): the envelope ``X`` is every ``stride``-th instant inside the band ``|y| <= y_max`` of
    the LQR alone and of ``prev`` without margin on ``scenario`` (its road, speed and vehicle).
    ``servo``: the margin of ``prev-servo``, whose prediction includes the steering servo: the
    envelope from the LQR alone and ``prev-servo``, the braking error of the model behind the
    servo. A margin of at least ``y_max`` means no band is left: the runs with it are not made
    (``reason = "model_margin >= y_max"``)."""
    samples = []
    for name in ("none", SERVO_FILTER if servo else "prev"):
        _, _, history = scenario.run(name, u_max)
        inside = np.abs(history.measured[:, LateralState.Y]) <= scenario.y_max
        for i in np.flatnonzero(inside)[::stride]:
            samples.append((history.state[i], float(history.station[i])))
    return braking_error_margin(
        scenario.vehicle,
        scenario.road,
        scenario.v0,
        scenario.dt,
        u_max,
        samples,
        y_max=scenario.y_max,
        speed_profile=scenario.speed_profile,
        speed_step=scenario.speed_step,
        servo=scenario.vehicle.servo if servo else None,
    )


def _road(seed: int | None) -> tuple[Road, str]:
    """The default road (seed None) or the random road of ``seed``."""
    if seed is None:
        source = RoadSource()
        return source.build(), "default"
    source = RoadSource("random", seed)
    return source.build(), f"random:{seed}"


def study(
    seeds: Iterable[int] = STUDY_SEEDS,
    v0_values: Sequence[float] = STUDY_V0,
    u_max_values: Sequence[float] = STUDY_U_MAX,
    frictions: Sequence[float] = STUDY_FRICTION,
    filters: Sequence[str] = STUDY_FILTERS,
    model: str = "st",
    vehicle: int = 2,
    default_road: bool = True,
    on_record: Callable[[dict[str, Any]], None] | None = None,
    model_margin: Any = "none",
    y_max: float = DEFAULT_Y_MAX,
    steering_rate_limit: float | None = None,
    curve_lateral_acceleration: float | None = None,
) -> list[dict[str, Any]]:
    """Records of every (road, v0, friction, u_max, filter): the default road (if
    ``default_road``) and the random roads of ``seeds``, on the CommonRoad ``model`` with
    parameter set ``vehicle``. ``model_margin`` (:func:`parse_model_margin`) applies to the
    filters other than ``none``; ``auto`` is calibrated once per (v0, friction, u_max) on the
    default road (:func:`calibrate_margin`; ``prev-servo`` has its own) and used on every
    road. ``y_max``: the band (m);
    ``steering_rate_limit`` (rad/s): :class:`~prevlane.plants.vehicle.VehicleModel`'s;
    ``curve_lateral_acceleration`` (m/s^2): slow for curves (:class:`VehicleScenario`), None:
    constant speed. ``on_record(record)`` is called after each run."""
    choice = parse_model_margin(model_margin)
    curve = parse_curve_lateral_acceleration(
        curve_lateral_acceleration, "curve_lateral_acceleration"
    )
    filters = tuple(check_filter_name(name, VEHICLE_FILTERS) for name in filters)
    roads = ([_road(None)] if default_road else []) + [_road(s) for s in seeds]
    calibration: dict[tuple[float, float], VehicleScenario] = {}
    records = []
    for road, label in roads:
        for v0 in v0_values:
            for mu in frictions:
                vehicle_model = VehicleModel(
                    model=model,
                    vehicle=vehicle,
                    friction=mu,
                    steering_rate_limit=steering_rate_limit,
                )
                scenario = VehicleScenario(
                    road, label, v0, vehicle_model, y_max=y_max, curve_lateral_acceleration=curve
                )
                # auto: calibrated on the default road, once per (v0, friction), kept by it
                if (v0, mu) not in calibration:
                    calibration[(v0, mu)] = dataclasses.replace(
                        scenario, road=_road(None)[0], road_label="default"
                    )
                base = calibration[(v0, mu)]
                for u_max in u_max_values:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore", FrictionLimitWarning)
                        for name in filters:
                            margin = 0.0 if name == "none" else base.margin(choice, u_max, name)
                            record = scenario.run(name, u_max, margin)[0]
                            record["model_margin_choice"] = choice
                            records.append(record)
                            if on_record is not None:
                                on_record(record)
    return records


def breakdown(
    radii: Sequence[float],
    v0: float = 20.0,
    u_max: float = 0.5,
    filter_name: str = "prev",
    model: str = "st",
    friction: float = 1.0,
) -> list[dict[str, Any]]:
    """Where the linear model breaks down: records of ``filter_name`` on arcs of each radius
    (m; the default arc road's transitions and straights), so that the road's lateral
    acceleration ``v0^2 / R`` sweeps the operating range."""
    from prevlane.roads import make_road
    from prevlane.roads.defaults import ROAD_DEFAULTS

    out = []
    for radius in radii:
        params = dict(ROAD_DEFAULTS["arc"], radius=float(radius))
        road = make_road("arc", **params)
        scenario = VehicleScenario(
            road, f"arc:R={radius:g}", v0, VehicleModel(model=model, friction=friction)
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FrictionLimitWarning)
            out.append(scenario.run(filter_name, u_max)[0])
    return out


def summarize(records: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (plant_model, friction, v0, u_max, filter): runs, runs with violations, total
    violating steps, worst excess (m), largest lateral acceleration reached (m/s^2), the
    smallest lateral acceleration of a violating run and runs flagged friction-limited."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in records:
        key = (r["plant_model"], r["friction"], r["v0"], r["u_max"], r["filter"])
        groups.setdefault(key, []).append(r)
    rows = []
    for key, runs in sorted(groups.items()):
        done = [r for r in runs if r["violations"] is not None]
        bad = [r for r in done if r["violations"] > 0]
        rows.append(
            {
                "plant_model": key[0],
                "friction": key[1],
                "v0": key[2],
                "u_max": key[3],
                "filter": key[4],
                "runs": len(done),
                "not_run": len(runs) - len(done),
                "violating_runs": len(bad),
                "violation_steps": sum(r["violations"] for r in done),
                "worst_excess": max((r["worst_excess"] for r in done), default=None),
                "max_lateral_acceleration": max(
                    (r["max_lateral_acceleration"] for r in done), default=None
                ),
                "min_violating_lateral_acceleration": min(
                    (r["max_lateral_acceleration"] for r in bad), default=None
                ),
                "friction_flagged_runs": sum(
                    1 for r in done if r["friction_exceeded_by_road"] or r["friction_limited_steps"]
                ),
            }
        )
    return rows


#: Options of :class:`~experiments.lane_keeping.LaneKeepingExperiment` a vehicle plant does not
#: take yet, with the value each must keep.
_LINEAR_ONLY = {
    "legacy_driver": "lqr",
    "initial_state": None,
    "input_delay": None,
    "preview_error": None,
    "curvature_bound": None,
}

#: ``--plant`` values: the linear bicycle (the experiment's own path) or a CommonRoad model.
PLANTS = ("linear", *MODELS)


def vehicle_scenario(
    experiment: Any, vehicle: VehicleModel, curve_lateral_acceleration: float | None = None
) -> VehicleScenario:
    """The :class:`VehicleScenario` of a lane-keeping experiment's road, speed, timing, preview,
    class-K gain, LQR weights and band, on ``vehicle``, slowing for curves to
    ``curve_lateral_acceleration`` (m/s^2; None: at constant speed). Options the vehicle plant
    does not take yet (:data:`_LINEAR_ONLY`) must be left at their defaults, else a one-line
    :class:`~prevlane.errors.ConfigurationError` naming the first one."""
    for name, default in _LINEAR_ONLY.items():
        value = getattr(experiment, name, default)
        if value != default:
            raise ConfigurationError(
                f"{name} = {value!r} is not available with plant {vehicle.model!r} (only with "
                f"the linear plant); leave it unset",
                field=name,
            )
    return VehicleScenario(
        experiment.road_geometry,
        experiment.road_label,
        experiment.v0,
        vehicle,
        dt=experiment.dt,
        preview_horizon=experiment.preview_horizon,
        preview_step=experiment.preview_step,
        alpha=experiment.alpha,
        lqr=experiment.lqr,
        y_max=experiment.params.y_max,
        duration=experiment.duration,
        curve_lateral_acceleration=curve_lateral_acceleration,
    )


def run_vehicle_experiment(
    experiment: Any,
    vehicle: VehicleModel,
    model_margin: Any = "none",
    *,
    progress: Callable[[int, int], None] | None = None,
    on_record: Callable[[dict[str, Any]], None] | None = None,
    pairs: Sequence[tuple[str, float]] | None = None,
    scenario: VehicleScenario | None = None,
) -> tuple[list[dict[str, Any]], dict[tuple[str, float], Trajectory]]:
    """Every (u_max, filter) pair of ``experiment`` on ``vehicle``: the records and the
    measured trajectories by ``(filter, u_max)``, as :meth:`LaneKeepingExperiment.run` gives
    them (``progress(done, total)`` and ``on_record(record)`` called as each run finishes).
    ``model_margin``: :func:`parse_model_margin`; ``auto`` is calibrated on the experiment's
    own road (:func:`calibrate_margin`), once per ``u_max``. ``pairs``: only these
    ``(filter, u_max)`` runs, in this order (None: every pair, by ``u_max`` then filter);
    ``scenario``: the :func:`vehicle_scenario` of ``experiment`` and ``vehicle`` to reuse (its
    reference run and ``auto`` margins are kept), None: a new one."""
    if scenario is None:
        scenario = vehicle_scenario(experiment, vehicle)
    choice = parse_model_margin(model_margin)
    if pairs is None:
        pairs = [(n, u) for u in experiment.u_max_values for n in experiment.filters]
    records, trajectories = [], {}
    total = len(pairs)
    for name, u_max in pairs:
        margin = 0.0 if name == "none" else scenario.margin(choice, u_max, name)
        record, traj, _ = scenario.run(name, u_max, margin)
        record["model_margin_choice"] = choice
        if "feasible" not in record:  # as the linear plant's records say it
            steps = record.get("infeasible_steps")
            record["feasible"] = None if name == "none" or steps is None else steps == 0
        records.append(record)
        if on_record is not None:
            on_record(record)
        if progress is not None:
            progress(len(records), total)
        if traj is not None:
            trajectories[(name, u_max)] = traj
    return records, trajectories


def add_vehicle_arguments(parser: argparse.ArgumentParser) -> None:
    """``--plant``, ``--vehicle``, ``--friction``, ``--model-margin`` (strings, checked by
    :func:`vehicle_options` so that a bad value gives the project's one-line message)."""
    parser.add_argument(
        "--plant", default=None, help=f"the plant: {', '.join(PLANTS)} (default: linear)"
    )
    parser.add_argument(
        "--vehicle",
        default=None,
        help="CommonRoad parameter set: "
        + ", ".join(f"{k} {v}" for k, v in VEHICLES.items())
        + f" (default: {DEFAULT_VEHICLE})",
    )
    parser.add_argument(
        "--friction",
        default=None,
        help=f"tyre peak-friction scale in (0, {MAX_FRICTION:g}] (default: {DEFAULT_FRICTION:g})",
    )
    parser.add_argument(
        "--model-margin",
        default=None,
        help="band margin for model error (m): none, auto or a number (default: none)",
    )
    parser.add_argument(
        "--curve-lateral-acceleration",
        default=None,
        metavar="A_LAT",
        help="slow for curves to this lateral acceleration (m/s^2; --v0 the cruise speed), the "
        "LQR and filter scheduled over the measured speed (default: constant speed)",
    )


def vehicle_options(
    args: argparse.Namespace,
) -> tuple[VehicleModel | None, str | float, float | None]:
    """The vehicle (None: the linear plant), the model margin and the curves' lateral
    acceleration (m/s^2; None: constant speed) of the parsed flags; one-line
    :class:`~prevlane.errors.ConfigurationError` naming the flag for a bad value, or for
    ``--vehicle``, ``--friction``, ``--model-margin`` or ``--curve-lateral-acceleration``
    without a CommonRoad ``--plant``."""
    curve = getattr(args, "curve_lateral_acceleration", None)
    plant = "linear" if args.plant is None else args.plant
    if plant != "linear":
        if plant not in MODELS:
            raise ConfigurationError(
                f"--plant must be one of linear, {', '.join(MODELS)}, got {plant!r}",
                field="--plant",
            )
        plant = check_model(plant, "--plant")
    extras = [
        flag
        for flag, value in (
            ("--vehicle", args.vehicle),
            ("--friction", args.friction),
            ("--model-margin", args.model_margin),
            ("--curve-lateral-acceleration", curve),
        )
        if value is not None
    ]
    if plant == "linear":
        if extras:
            raise ConfigurationError(
                f"{extras[0]} needs a CommonRoad plant (--plant {' or '.join(MODELS)}), got "
                f"--plant linear",
                field=extras[0],
            )
        return None, "none", None
    vehicle = DEFAULT_VEHICLE
    if args.vehicle is not None:
        text = str(args.vehicle).strip()
        vehicle = int(text) if text.isdigit() else text
        vehicle = check_vehicle(vehicle, "--vehicle")
    friction = DEFAULT_FRICTION
    if args.friction is not None:
        try:
            friction = float(args.friction)
        except ValueError:
            friction = args.friction
        friction = check_friction(friction, "--friction")
    margin = parse_model_margin(
        "none" if args.model_margin is None else args.model_margin, "--model-margin"
    )
    if curve is not None:
        curve = parse_curve_lateral_acceleration(curve, "--curve-lateral-acceleration")
    return VehicleModel(model=plant, vehicle=vehicle, friction=friction), margin, curve


def composition_filters(filters: Sequence[str], vehicle: VehicleModel | None) -> tuple[str, ...]:
    """``filters`` with ``prev-servo`` (a filter of the vehicle runs, not a composition of the
    lane-keeping experiment) left out, ``("none",)`` if nothing is left: what the experiment
    object holds beside it. ``prev-servo`` without a CommonRoad ``vehicle`` is a one-line
    :class:`~prevlane.errors.ConfigurationError` naming ``--filters``."""
    if SERVO_FILTER in filters and vehicle is None:
        raise ConfigurationError(
            f"--filters {SERVO_FILTER} needs a CommonRoad plant (--plant {', '.join(MODELS)}): "
            f"it reads the wheel angle of the vehicle's steering servo",
            field="--filters",
        )
    kept = tuple(dict.fromkeys(name for name in filters if name != SERVO_FILTER))
    return kept or ("none",)


def parse_curve_lateral_acceleration(value: Any, field: str) -> float | None:
    """None (constant speed) or the curves' lateral acceleration (m/s^2, > 0; a number or a
    numeric string), else a one-line :class:`~prevlane.errors.ConfigurationError` naming
    ``field``."""
    if value is None:
        return None
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            raise ConfigurationError(
                f"{field} must be a lateral acceleration > 0 (m/s^2), got {value!r}", field=field
            ) from None
    return positive_float(field, value, unit="m/s^2")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m prevlane.experiments.vehicle_study", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--seeds", type=int, default=len(STUDY_SEEDS), help="random roads")
    parser.add_argument("--plant", default="st", help="st, std or mb")
    parser.add_argument("--vehicle", type=int, default=2)
    parser.add_argument("--friction", type=float, nargs="+", default=list(STUDY_FRICTION))
    parser.add_argument("--v0", type=float, nargs="+", default=list(STUDY_V0))
    parser.add_argument("--u-max", type=float, nargs="+", default=list(STUDY_U_MAX))
    parser.add_argument(
        "--filters",
        nargs="+",
        default=list(STUDY_FILTERS),
        help=f"filters to run, of {', '.join(VEHICLE_FILTERS)}",
    )
    parser.add_argument("--model-margin", default="none", help="none, auto or a margin (m)")
    parser.add_argument("--y-max", type=float, default=DEFAULT_Y_MAX, help="band (m)")
    parser.add_argument("--steering-rate-limit", type=float, default=None, help="rad/s")
    parser.add_argument(
        "--curve-lateral-acceleration",
        type=float,
        default=None,
        metavar="A_LAT",
        help="slow for curves to this lateral acceleration (m/s^2; default: constant speed)",
    )
    parser.add_argument("--records", help="write every record to this JSON-lines file")
    parser.add_argument(
        "--figures",
        metavar="DIR",
        help="write the study's figures to DIR (experiments/vehicle_figures.py)",
    )
    args = parser.parse_args(argv)
    sink = open(args.records, "w") if args.records else None  # noqa: SIM115
    try:
        records = _study_of(args, sink)
    except ConfigurationError as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2
    finally:
        if sink is not None:
            sink.close()
    for row in summarize(records):
        print(json.dumps(row))
    if args.figures:
        from prevlane.experiments.vehicle_figures import vehicle_figures

        scenario = None
        if args.curve_lateral_acceleration is not None:  # the default road's speed profile
            scenario = VehicleScenario(
                *_road(None),
                args.v0[0],
                VehicleModel(model=args.plant, vehicle=args.vehicle),
                curve_lateral_acceleration=args.curve_lateral_acceleration,
            )
        for path in vehicle_figures(records, args.figures, scenario):
            print(f"figure: {path}")
    return 0


def _study_of(args: argparse.Namespace, sink: Any) -> list[dict[str, Any]]:
    """:func:`study` of the command line's ``args``, each record written to ``sink`` (a file
    or None) as it comes."""
    return study(
        range(args.seeds),
        args.v0,
        args.u_max,
        args.friction,
        args.filters,
        model=args.plant,
        vehicle=args.vehicle,
        on_record=None if sink is None else (lambda r: print(json.dumps(r), file=sink, flush=True)),
        model_margin=args.model_margin,
        y_max=args.y_max,
        steering_rate_limit=args.steering_rate_limit,
        curve_lateral_acceleration=args.curve_lateral_acceleration,
    )


if __name__ == "__main__":
    sys.exit(main())
