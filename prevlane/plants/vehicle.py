"""A CommonRoad vehicle model as the true plant of lane keeping, on a road of prevlane.roads.

The plant is one of the CommonRoad vehicle models of the package ``commonroad-vehicle-models``
(import name ``vehiclemodels``, TU Munich; Althoff and Wuersching, "CommonRoad: Vehicle Models",
2020), integrated in the global frame:

- ``st``, single track (default): state ``[s_x, s_y, delta, v, Psi, Psi', beta]`` (m, m, rad,
  m/s, rad, rad/s, rad), linear tyres ``F_y = mu C_S F_z alpha`` with load transfer;
- ``std``, single-track drift model: ``st``'s state plus the front and rear wheel speeds
  (rad/s), Pacejka combined-slip tyres;
- ``mb``, multi-body: 29 states (roll, pitch, suspension, four wheels), Pacejka tyres.

Every model takes the input ``[v_delta, a_x]``: the front-wheel steering rate (rad/s) and the
longitudinal acceleration (m/s^2), limited by the parameter set (``steering``, ``longitudinal``).

Parameter sets (:data:`VEHICLES`): 1 Ford Escort, 2 BMW 320i (default), 3 VW Vanagon.

Friction
--------
``friction`` ``mu`` scales the tyres' peak friction coefficients ``p_dy1`` (lateral) and
``p_dx1`` (longitudinal) of the parameter set, which the Pacejka formula uses as
``D = mu_y F_z``; its cornering stiffness ``K_y = p_ky1 F_z`` is not scaled (the magic formula's
``lambda_mu`` scaling: a wet road lowers the peak force, not the slope at zero slip). In ``std``
and ``mb`` this lowers the force the tyres saturate at. The ``st`` model has no peak: its force
``mu C_S F_z alpha`` with ``mu = p_dy1`` and ``C_S = -p_ky1 / p_dy1`` is ``-p_ky1 F_z alpha`` for
every friction, so on ``st`` friction changes no trajectory. On every model the plant flags
(:attr:`VehicleHistory.friction_limited`) the instants where an axle's linear-range force
``K_y alpha`` exceeds the road's peak ``mu p_dy1 F_z``, i.e. ``|alpha| > mu p_dy1 / |p_ky1|``
(:attr:`VehicleModel.slip_limit`): there the linear tyre of ``st`` and of the filter's model
overstates what the road can carry, and ``std``/``mb`` are past or near their force peak.

Actuators
---------
Steering: the command is the steering angle, turned into the model's steering rate by the
servo of :mod:`prevlane.plants.steering` (first-order lag, then the rate and angle limits).
Speed: held at ``v0`` by a continuous speed loop in the longitudinal input,
``a_x = k_v (v0 - v)`` (``k_v`` = :attr:`VehicleModel.speed_gain`, 1/s; ``v`` the speed at the
centre of mass), clipped by the model's acceleration limits. On ``st`` (``v' = a_x``) it holds
``v = v0`` exactly; on ``std`` and ``mb`` it makes up for the drag of the tyres' slip. With a
``speed_profile`` (:class:`roads.speed.SpeedProfile`, slowing for curves) the loop follows the
profile at the car's own station instead: over each control period it holds the target
``v_ref(s_k)`` and the feedforward ``a_ref(s_k)`` of the station ``s_k`` at the period's start,
``a_x = a_ref(s_k) + k_v (v_ref(s_k) - v)``, and the car starts at ``v_ref(s0)``.

Integration
-----------
:func:`scipy.integrate.solve_ivp` over each control period with the command held, method
:data:`METHOD`, ``rtol`` :data:`RTOL`, ``atol`` :data:`ATOL` (checked against a DOP853 solve
at ``rtol = atol = 1e-12`` by ``tests/test_vehicle_plant.py``).

Sensor
------
The filter and the LQR see the road-frame state ``[y, nu, psi, r]`` of
:mod:`prevlane.plants.bicycle`, computed from the vehicle state as a sensor would give it
(:meth:`VehiclePlant.measure`): ``y`` the signed distance of the centre of mass from the road's
reference line (:meth:`roads.Road.project`, positive to the left, tracked from the previous
station), ``psi = Psi - theta(s)`` the heading relative to the road's tangent at the foot point
(wrapped to ``[-pi, pi]``), ``nu`` the lateral velocity in the body frame (``v sin beta``; ``mb``:
its state ``v_y``) and ``r = Psi'``.

Station
-------
The preview schedule of the loop assumes the car is at station ``s = v0 t``. The true station
(the foot point of the projection) differs: a car off the centre line by ``y`` in a curve of
curvature ``kappa`` advances along it at ``v cos(psi + beta) / (1 - kappa y)``. The plant keeps
the true station (:attr:`VehicleHistory.station`); the schedule keeps ``v0 t`` and the
difference is recorded (part of the model error that the study measures).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from prevlane._validation import did_you_mean, finite_vector, integer, positive_float
from prevlane.errors import ConfigurationError, PrevlaneRuntimeError
from prevlane.plants.bicycle import DEFAULT_Y_MAX, BicycleParams, lateral_system
from prevlane.plants.identify import GRAVITY, identified_params
from prevlane.plants.steering import DEFAULT_SERVO_TIME_CONSTANT, SteeringServo
from prevlane.system import LinearSystem

__all__ = [
    "ATOL",
    "DEFAULT_FRICTION",
    "DEFAULT_MODEL",
    "DEFAULT_SPEED_GAIN",
    "DEFAULT_VEHICLE",
    "MAX_FRICTION",
    "METHOD",
    "MODELS",
    "RTOL",
    "VEHICLES",
    "VehicleHistory",
    "VehicleModel",
    "VehiclePlant",
    "check_friction",
    "check_model",
    "check_vehicle",
    "vehicle_parameters",
]

#: The CommonRoad models the plant can be (see the module docstring).
MODELS = ("st", "std", "mb")
DEFAULT_MODEL = "st"
#: CommonRoad parameter sets by id (set 4, a trailer truck, has no single-track model).
VEHICLES = {1: "Ford Escort", 2: "BMW 320i", 3: "VW Vanagon"}
DEFAULT_VEHICLE = 2
#: Friction scale ``mu`` of the tyres' peak (1: the parameter set's dry road).
DEFAULT_FRICTION = 1.0
#: Largest friction scale accepted (dry asphalt with racing tyres reaches about 1.5).
MAX_FRICTION = 2.0
#: Gain ``k_v`` (1/s) of the speed loop ``a_x = k_v (v0 - v)``.
DEFAULT_SPEED_GAIN = 2.0
#: solve_ivp method and tolerances of each control period.
METHOD = "RK45"
RTOL = 1e-8
ATOL = 1e-9


def check_model(value: Any, field: str = "plant") -> str:
    """``value`` if it names a model of :data:`MODELS`, else a one-line
    :class:`~prevlane.errors.ConfigurationError` naming ``field``."""
    if isinstance(value, str) and value in MODELS:
        return value
    raise ConfigurationError(
        f"{field} must be one of {', '.join(MODELS)}, got {value!r}{did_you_mean(value, MODELS)}",
        field=field,
    )


def check_vehicle(value: Any, field: str = "vehicle") -> int:
    """``value`` if it is a parameter-set id of :data:`VEHICLES`, else a one-line error."""
    number = integer(field, value, minimum=1)
    if number not in VEHICLES:
        known = ", ".join(f"{k} ({v})" for k, v in VEHICLES.items())
        raise ConfigurationError(f"{field} must be one of {known}, got {number}", field=field)
    return number


def check_friction(value: Any, field: str = "friction") -> float:
    """``value`` as a friction scale in ``(0, MAX_FRICTION]``, else a one-line error."""
    mu = positive_float(field, value)
    if mu > MAX_FRICTION:
        raise ConfigurationError(
            f"{field} must be in (0, {MAX_FRICTION:g}] (a scale of the tyres' peak friction), "
            f"got {mu:g}",
            field=field,
        )
    return mu


def vehicle_parameters(vehicle: int = DEFAULT_VEHICLE, friction: float = DEFAULT_FRICTION) -> Any:
    """The CommonRoad parameter set ``vehicle`` with the tyres' peak friction coefficients
    ``p_dy1`` and ``p_dx1`` multiplied by ``friction`` (a new object; the package's own is
    left as it is)."""
    from vehiclemodels.vehicle_parameters import setup_vehicle_parameters

    vehicle = check_vehicle(vehicle)
    friction = check_friction(friction)
    parameters = setup_vehicle_parameters(vehicle_id=vehicle)
    tire = dataclasses.replace(
        parameters.tire,
        p_dy1=parameters.tire.p_dy1 * friction,
        p_dx1=parameters.tire.p_dx1 * friction,
    )
    return dataclasses.replace(parameters, tire=tire)


def _dynamics(model: str) -> Any:
    """The package's right-hand side ``f(x, u, p)`` of ``model``."""
    if model == "st":
        from vehiclemodels.vehicle_dynamics_st import vehicle_dynamics_st

        return vehicle_dynamics_st
    if model == "std":
        from vehiclemodels.vehicle_dynamics_std import vehicle_dynamics_std

        return vehicle_dynamics_std
    from vehiclemodels.vehicle_dynamics_mb import vehicle_dynamics_mb

    return vehicle_dynamics_mb


def _wrap(angle: float) -> float:
    """``angle`` (rad) wrapped to ``[-pi, pi]``."""
    return math.remainder(angle, 2.0 * math.pi)


@dataclass(frozen=True)
class VehicleModel:
    """Which CommonRoad model, parameter set and tyre friction, and the actuators' constants.

    ``model``: :data:`MODELS`; ``vehicle``: :data:`VEHICLES` id; ``friction``: peak-friction
    scale in ``(0, MAX_FRICTION]``; ``servo_time_constant``: ``T`` (s) of the steering servo;
    ``speed_gain``: ``k_v`` (1/s) of the speed loop; ``steering_rate_limit``: the steering-rate
    limit ``|v_delta| <= v_max`` (rad/s) of the servo and the model, None: the parameter set's
    ``steering.v_min``/``v_max`` (0.4 rad/s for all three sets). Bad values raise
    :class:`~prevlane.errors.ConfigurationError` naming the field (``plant``, ``vehicle``,
    ``friction``, ``servo_time_constant``, ``speed_gain``, ``steering_rate_limit``).
    """

    model: str = DEFAULT_MODEL
    vehicle: int = DEFAULT_VEHICLE
    friction: float = DEFAULT_FRICTION
    servo_time_constant: float = DEFAULT_SERVO_TIME_CONSTANT
    speed_gain: float = DEFAULT_SPEED_GAIN
    steering_rate_limit: float | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "model", check_model(self.model))
        set_(self, "vehicle", check_vehicle(self.vehicle))
        set_(self, "friction", check_friction(self.friction))
        set_(self, "speed_gain", positive_float("speed_gain", self.speed_gain))
        if self.steering_rate_limit is not None:
            limit = positive_float("steering_rate_limit", self.steering_rate_limit, unit="rad/s")
            set_(self, "steering_rate_limit", limit)
        set_(self, "servo_time_constant", self.servo.time_constant)

    @cached_property
    def parameters(self) -> Any:
        """The parameter set with the friction applied (:func:`vehicle_parameters`) and the
        steering-rate limit, if given."""
        parameters = vehicle_parameters(self.vehicle, self.friction)
        limit = self.steering_rate_limit
        if limit is None:
            return parameters
        steering = dataclasses.replace(parameters.steering, v_min=-limit, v_max=limit)
        return dataclasses.replace(parameters, steering=steering)

    @cached_property
    def servo(self) -> SteeringServo:
        """The steering servo (S1) with the parameter set's limits."""
        return SteeringServo.from_parameters(self.parameters.steering, self.servo_time_constant)

    @cached_property
    def dynamics(self) -> Any:
        """The package's right-hand side ``f(x, u, p)``."""
        return _dynamics(self.model)

    @property
    def slip_limit(self) -> float:
        """``mu p_dy1 / |p_ky1|`` (rad): the slip angle at which the linear-range tyre force
        reaches the road's peak force."""
        tire = self.parameters.tire
        return tire.p_dy1 / abs(tire.p_ky1)

    @property
    def friction_limit(self) -> float:
        """``mu p_dy1 g`` (m/s^2): the largest steady lateral acceleration the tyres carry."""
        return self.parameters.tire.p_dy1 * GRAVITY

    def linear_params(self, v0: float, y_max: float = DEFAULT_Y_MAX) -> BicycleParams:
        """The filter's linear bicycle identified from the parameter set at ``v0`` (m/s)
        (:func:`prevlane.plants.identify.identified_params`)."""
        return identified_params(self.parameters, v0, y_max)

    def initial_state(self, x: float, y: float, heading: float, v0: float) -> np.ndarray:
        """The model's state driving straight at ``v0`` (m/s) from ``(x, y)`` (m) with yaw
        ``heading`` (rad), steering, yaw rate and sideslip zero (the package's ``init_*``)."""
        core = [float(x), float(y), 0.0, float(v0), float(heading), 0.0, 0.0]
        if self.model == "st":
            return np.array(core)
        if self.model == "std":
            from vehiclemodels.init_std import init_std

            return np.array(init_std(core, self.parameters), dtype=float)
        from vehiclemodels.init_mb import init_mb

        return np.array(init_mb(core, self.parameters), dtype=float)

    def speed(self, x: np.ndarray) -> float:
        """Speed of the centre of mass (m/s)."""
        if self.model == "mb":
            return math.hypot(x[3], x[10])
        return float(x[3])

    def lateral_velocity(self, x: np.ndarray) -> float:
        """Lateral velocity ``nu`` in the body frame (m/s)."""
        if self.model == "mb":
            return float(x[10])
        return float(x[3] * math.sin(x[6]))

    def rhs(
        self, x: np.ndarray, command: float, v0: float, feedforward: float = 0.0
    ) -> list[float]:
        """``dx/dt`` of the model with the servo's steering rate for the held ``command`` (rad)
        and the speed loop's acceleration ``feedforward + k_v (v0 - v)`` towards ``v0`` (m/s;
        ``feedforward`` m/s^2, that of a speed profile)."""
        state = x.tolist()  # the package reads lists and writes to some entries
        rate = self.servo.rate(state[2], command)
        accel = self.speed_gain * (v0 - self.speed(x))
        if feedforward:
            accel += feedforward
        return self.dynamics(state, [rate, accel], self.parameters)

    def lateral_acceleration(self, x: np.ndarray, dx: Any) -> float:
        """Acceleration of the centre of mass along the body's lateral axis (m/s^2), from the
        state ``x`` and its derivative ``dx``: ``v' sin beta + v cos beta (beta' + Psi')``
        (``mb``: ``v_y' + Psi' v_x``)."""
        if self.model == "mb":
            return float(dx[10] + x[5] * x[3])
        v, beta = x[3], x[6]
        return float(dx[3] * math.sin(beta) + v * math.cos(beta) * (dx[6] + x[5]))

    def slip_angles(self, x: np.ndarray) -> tuple[float, float]:
        """Front and rear slip angles (rad) of the single-track equivalent,
        ``delta - atan((v_y + a r) / v_x)`` and ``-atan((v_y - b r) / v_x)``."""
        p = self.parameters
        if self.model == "mb":
            vx, vy = x[3], x[10]
        else:
            vx, vy = x[3] * math.cos(x[6]), x[3] * math.sin(x[6])
        r = x[5]
        return (
            float(x[2] - math.atan2(vy + p.a * r, vx)),
            float(-math.atan2(vy - p.b * r, vx)),
        )


@dataclass(frozen=True, eq=False)
class VehicleHistory:
    """What a :class:`VehiclePlant` did, one row per instant ``t_k`` (K + 1 rows after K steps).

    ``t`` (K+1,) s; ``state`` (K+1, n_model) the model's global state; ``station`` (K+1,) the
    true station ``s`` (m) of the projection; ``measured`` (K+1, 4) ``[y, nu, psi, r]``;
    ``lateral_acceleration`` (K+1,) m/s^2 (at the instant, with the command then held);
    ``slip`` (K+1, 2) front and rear slip angles (rad); ``friction_limited`` (K+1,) bool: an
    axle beyond :attr:`VehicleModel.slip_limit`; ``speed`` (K+1,) m/s; ``steering`` (K+1,) the
    wheel angle ``delta`` (rad).
    """

    t: np.ndarray
    state: np.ndarray
    station: np.ndarray
    measured: np.ndarray
    lateral_acceleration: np.ndarray
    slip: np.ndarray
    friction_limited: np.ndarray
    speed: np.ndarray
    steering: np.ndarray


class VehiclePlant:
    """A CommonRoad vehicle on a road, stepped like :class:`prevlane.sim.ExactStepper`.

    ``step(x, u, d_now, d_next)`` holds the steering command ``u`` (1,) (rad) over one period
    ``dt`` (s), integrates the model (:data:`METHOD`, ``rtol``, ``atol``) and returns the
    measured road-frame state ``[y, nu, psi, r]`` (4,) at the end. The road acts through its
    geometry, so ``d_now`` and ``d_next`` (the schedule's desired yaw rate) are not used.
    :attr:`system` is the filter's model: the linear bicycle identified from the same parameter
    set at ``v0`` (:meth:`VehicleModel.linear_params`), so a filter built on it passes
    :class:`prevlane.loop.ClosedLoop`'s check.

    The plant is stateful: it holds the model's state, and ``step`` must be given the state it
    returned last (:attr:`measurement` before the first step), else it raises
    :class:`~prevlane.errors.PrevlaneRuntimeError`; one plant serves one episode. A failed
    integration also raises :class:`~prevlane.errors.PrevlaneRuntimeError` naming the time.

    Parameters
    ----------
    vehicle : the :class:`VehicleModel`.
    road : a :class:`roads.Road`; the car starts at station ``s0`` (m) on its reference line,
        heading along it, at ``v0`` (m/s, >= 1).
    dt : control period (s).
    y_max : band half-width (m) of the identified model.
    state : the model's global state to start from instead (for example a row of
        :attr:`VehicleHistory.state`), with ``s0`` its station (the projection's starting
        guess) and ``command`` the steering command held before (rad).
    speed_profile : a :class:`roads.speed.SpeedProfile` for the speed loop to follow at the
        car's station (slowing for curves; the car starts at its speed at ``s0``); None: the
        speed is held at ``v0``. :attr:`system` stays the model at ``v0``.
    """

    def __init__(
        self,
        vehicle: VehicleModel,
        road: Any,
        v0: float,
        dt: float,
        y_max: float = DEFAULT_Y_MAX,
        *,
        s0: float = 0.0,
        state: Any = None,
        command: float = 0.0,
        method: str = METHOD,
        rtol: float = RTOL,
        atol: float = ATOL,
        speed_profile: Any = None,
    ) -> None:
        if not isinstance(vehicle, VehicleModel):
            raise ConfigurationError(
                f"vehicle must be a VehicleModel, got {type(vehicle).__name__}", field="vehicle"
            )
        self.vehicle = vehicle
        self.road = road
        self.v0 = positive_float("v0", v0)
        self.dt = positive_float("dt", dt)
        self.params = vehicle.linear_params(self.v0, y_max)
        self.system: LinearSystem = lateral_system(self.params)
        self.method = method
        self.rtol = positive_float("rtol", rtol)
        self.atol = positive_float("atol", atol)
        if speed_profile is not None and not callable(getattr(speed_profile, "speed", None)):
            raise ConfigurationError(
                f"speed_profile must be a roads.speed.SpeedProfile or None, got "
                f"{type(speed_profile).__name__}",
                field="speed_profile",
            )
        self.speed_profile = speed_profile
        self._target = (self.v0, 0.0)
        if speed_profile is not None:
            self._target = self._profile_target(float(s0))
        if state is None:
            px, py, heading = road.pose(float(s0))
            self._x = vehicle.initial_state(px, py, heading, self._target[0])
        else:
            n = vehicle.initial_state(0.0, 0.0, 0.0, self.v0).size
            self._x = finite_vector("state", state, n, f"the {vehicle.model} model's state")
        self._s = float(s0)
        self._t = 0.0
        self._command = float(command)
        self._rows: list[tuple[Any, ...]] = []
        self._last = self._observe()

    @property
    def measurement(self) -> np.ndarray:
        """The road-frame state ``[y, nu, psi, r]`` (4,) now (a new array each step)."""
        return self._last

    @property
    def state(self) -> np.ndarray:
        """The model's global state now (a copy)."""
        return self._x.copy()

    @property
    def steering_angle(self) -> float:
        """The front-wheel angle ``delta`` (rad) now: the servo's position, a state of every
        CommonRoad model (index 2)."""
        return float(self._x[2])

    @property
    def station(self) -> float:
        """The true station ``s`` (m) now."""
        return self._s

    @property
    def speed(self) -> float:
        """The speed of the centre of mass (m/s) now, as a speedometer gives it."""
        return self.vehicle.speed(self._x)

    def _profile_target(self, s: float) -> tuple[float, float]:
        """The speed loop's target (m/s) and feedforward (m/s^2) of the profile at ``s`` (m)."""
        profile = self.speed_profile
        return float(profile.speed(s)), float(profile.acceleration(s))

    def measure(self) -> np.ndarray:
        """:attr:`measurement` (the sensor reading of the current state)."""
        return self._last

    def _observe(self) -> np.ndarray:
        """Project the current state on the road, log the instant, return ``[y, nu, psi, r]``."""
        vehicle, x = self.vehicle, self._x
        s, lateral = self.road.project(float(x[0]), float(x[1]), s_hint=self._s)
        self._s = float(s)
        if self.speed_profile is not None:  # the speed loop's target over the next period
            self._target = self._profile_target(self._s)
        psi = _wrap(float(x[4]) - float(self.road.heading(self._s)))
        measured = np.array([float(lateral), vehicle.lateral_velocity(x), psi, float(x[5])])
        dx = vehicle.rhs(x, self._command, *self._target)
        slip = vehicle.slip_angles(x)
        self._rows.append(
            (
                self._t,
                x.copy(),
                self._s,
                measured,
                vehicle.lateral_acceleration(x, dx),
                slip,
                max(abs(slip[0]), abs(slip[1])) > vehicle.slip_limit,
                vehicle.speed(x),
                float(x[2]),
            )
        )
        return measured

    def step(
        self, x: np.ndarray, u: np.ndarray, d_now: np.ndarray, d_next: np.ndarray
    ) -> np.ndarray:
        """Advance one period with the command ``u`` (1,) held; return the new measurement."""
        if x is not self._last and not np.array_equal(x, self._last):
            raise PrevlaneRuntimeError(
                f"VehiclePlant.step was given x = {np.asarray(x).tolist()}, not the state it "
                f"returned last ({self._last.tolist()}): the plant holds the vehicle's state "
                f"and steps one episode forward only"
            )
        return self.advance(u)

    def advance(self, u: Any) -> np.ndarray:
        """Hold the steering command ``u`` (rad; one number or (1,)) over one period, integrate
        and return the measurement at its end."""
        command = float(np.asarray(u, dtype=float).reshape(-1)[0])
        vehicle, (target, feedforward) = self.vehicle, self._target
        t0 = self._t

        def rhs(_t: float, x: np.ndarray) -> list[float]:
            return vehicle.rhs(x, command, target, feedforward)

        sol = solve_ivp(
            rhs, (t0, t0 + self.dt), self._x, method=self.method, rtol=self.rtol, atol=self.atol
        )
        end = sol.y[:, -1] if sol.success else None
        if end is None or not np.all(np.isfinite(end)):
            raise PrevlaneRuntimeError(
                f"the {vehicle.model} vehicle model could not be integrated over "
                f"[{t0:.6g}, {t0 + self.dt:.6g}] s: {sol.message}"
            )
        self._x = end
        self._t = t0 + self.dt
        self._command = command
        self._last = self._observe()
        return self._last

    def history(self) -> VehicleHistory:
        """The instants so far as arrays (:class:`VehicleHistory`)."""
        columns = list(zip(*self._rows, strict=True))
        return VehicleHistory(
            t=np.array(columns[0]),
            state=np.array(columns[1]),
            station=np.array(columns[2]),
            measured=np.array(columns[3]),
            lateral_acceleration=np.array(columns[4]),
            slip=np.array(columns[5]),
            friction_limited=np.array(columns[6], dtype=bool),
            speed=np.array(columns[7]),
            steering=np.array(columns[8]),
        )
