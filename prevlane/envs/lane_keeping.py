"""``prevlane/LaneKeeping-v0``: lane keeping on a :class:`roads.Road` in a highway-env scene.

Dynamics
--------
The ego's lateral state ``x = [y, nu, psi, r]`` (:class:`~prevlane.plants.bicycle.LateralState`;
m, m/s, rad, rad/s) follows the linear bicycle model of :mod:`prevlane.plants.bicycle`, stepped
by :class:`prevlane.loop.ClosedLoop`, the closed loop that :func:`prevlane.sim.simulate` runs,
with the action as its input: the action is held over the period ``dt`` (zero-order hold) and
the disturbance ``d = r_d = v0 kappa`` goes linearly between the control instants
(:class:`prevlane.sim.ExactStepper`). So an episode driven by the same inputs reproduces the
experiment runner's trajectory to rounding (``tests/envs`` checks 1e-12). The arc length
advances at ``v0``: ``s(t) = v0 t``, ``t = k dt``.

With ``config["plant"]`` a CommonRoad model (``"st"``, ``"std"``, ``"mb"``) the loop's stepper is
a :class:`prevlane.plants.vehicle.VehiclePlant` instead (a new one at each ``reset``): the car's
global state is integrated by ``solve_ivp`` with the steering servo and speed loop, and the
state ``x`` observed is the measured road-frame ``[y, nu, psi, r]`` (projection on the road).
:attr:`LaneKeepingEnv.system` is then the linear bicycle identified from the parameter set at
``v0`` (what a safety filter is built on), the disturbance schedule is unchanged (the
station ``v0 t``), and :attr:`LaneKeepingEnv.s` is the car's true station. An episode driven by
the same inputs reproduces :func:`prevlane.experiments.vehicle_study.run_vehicle_experiment`'s
measured trajectory (``tests/test_vehicle_env.py``). With
``config["curve_lateral_acceleration"]`` the car also slows for curves: its speed loop follows
the speed profile :attr:`LaneKeepingEnv.speed_profile` (:mod:`roads.speed`, rebuilt for each
episode's road) at its own station, and the disturbance schedule is ``v_ref kappa`` along the
profile; a filter and an LQR scheduled over the speed (:mod:`prevlane.scheduled`) read the
car's speed from ``env.unwrapped.plant.speed``.

highway-env is used for the scene: the road's lanes (:mod:`prevlane.envs.lanes`), a road network,
vehicles and their drawing. The ego is a highway-env vehicle whose pose is *set* from our state at
every step (position ``road.position(s, y)``, heading ``road.heading(s) + psi``; with a
CommonRoad plant the vehicle's own global position ``(s_x, s_y)`` and yaw ``Psi``), never
integrated by highway-env. Optional traffic (``config["traffic"]``) are highway-env IDM vehicles
on the other lanes, stepped by highway-env at the same period ``dt`` (policy frequency =
simulation frequency).

Spaces
------
Action: the front steering angle (rad), ``Box(-u_max, u_max, shape=(1,), float64)``; an action
outside is clipped to the box.

Observation (``Box(-inf, inf, shape=(4 + N + 1,), float64)``)::

    [y, nu, psi, r, kappa(s + v0 t_0), ..., kappa(s + v0 t_N)]

the road-frame state followed by the curvature preview (1/m) at the preview times
``t_k = k * preview_step``, ``k = 0..N``, ``N = preview_horizon / preview_step`` (301 values by
default: 3 s at 10 ms, 60 m of road at 20 m/s). The disturbance of the model is
``r_d = v0 * kappa``; :meth:`LaneKeepingEnv.preview` is that preview as a
:class:`prevlane.Preview` (what a safety filter needs) and :meth:`LaneKeepingEnv.decode`
splits an observation into ``(x, preview)``. With ``config["curve_lateral_acceleration"]``
the observation has ``4 + 2 (N + 1)`` values: the profile's speeds ``v_ref`` (m/s) at the same
preview times follow the curvatures, and ``r_d = v_ref kappa``.

What is observed and when the action acts
-----------------------------------------
With ``config["preview_error"]`` the curvature preview of the observation (and
:attr:`LaneKeepingEnv.preview`) is one seeded realisation inside the error band
(:class:`prevlane.preview_error.PreviewErrorSchedule`; the same realisation in ``kappa`` and in
``r_d``), while the plant drives the true road. With ``config["input_delay"]`` the action given
at ``t_k`` acts on ``[t_k + tau_d, t_k + tau_d + dt)``; :attr:`LaneKeepingEnv.inputs_in_flight`
are the actions sent and not yet applied (zeros at reset), which a delay-aware filter
(:meth:`LaneKeepingEnv.filter_options`: the ``prev`` filter of this configuration) needs before
each step. ``config["curvature_bound"]`` is checked against every road the environment builds.

Reward, termination, truncation
-------------------------------
Per step ``reward = 1 - (y / y_max)^2`` with ``y`` after the step (1 on the lane centre, 0 at the
corridor edge, negative beyond), minus ``off_road_penalty`` (default 10) on the step that leaves
the road. ``terminated`` when the ego leaves the road: ``y`` below the right edge or above the
left edge (``|y| > lane_width / 2`` on a one-lane road). ``truncated`` after
``round(duration / dt)`` steps (default duration: the time to drive the road,
``min(length / v0, 120 s)``; past the road's end it continues straight).

Rendering
---------
``render_mode="rgb_array"``: :meth:`LaneKeepingEnv.render` returns the frame (offscreen, no
display needed). ``render_mode="human"``: every ``reset`` and ``step`` shows the frame in a
pygame window, paced to ``metadata["render_fps"] = 1 / dt`` frames per second (real time);
``render`` returns None. Where no window can open (no ``DISPLAY`` / ``WAYLAND_DISPLAY``, or
``SDL_VIDEODRIVER`` set to ``dummy`` or ``offscreen``) creating the environment fails with a
:class:`~prevlane.errors.ConfigurationError` that points to ``"rgb_array"``. Closing the window
stops the display; the episode goes on.

Info
----
``t`` (s), ``s`` (m), ``y`` (m) of the new state; ``u`` (rad) the steering applied over the
step (the action of ``input_delay`` earlier); ``r_d`` (rad/s) the current desired yaw rate as
previewed; ``off_road``, ``crashed`` (traffic collision); ``u`` is None in the info of
``reset``. A :class:`prevlane.envs.SafetyFilterWrapper` adds its own fields (what the filter
did at the step just taken) to the ``info`` it returns.
``departure_warning_time`` (s ahead of the new state's instant, or None): with
``config["departure_warning"]`` the early departure warning from the new state and the preview
(:class:`prevlane.warning.DepartureWarning` at the action bound ``u_max``, refreshed every
``config["departure_warning_refresh"]`` steps), the time by which the car leaves ``|y| <=
y_max`` whatever steering is applied; None when none is foreseen, and always None without
that key (NaN if its LP failed). With an ``input_delay`` the actions in flight are applied
first: the steering chosen now acts only after them. With a ``preview_error`` the warning holds
against every error within its bound (:func:`prevlane.rescue.departure_warning_time`: a
conservative warning, earlier than the exact one).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from highway_env.road.road import Road as HighwayRoad
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle

from prevlane._validation import reject_unknown_keys
from prevlane.envs.config import MAX_DURATION, LaneKeepingConfig, _key
from prevlane.envs.lanes import END, START, highway_lane_id, road_network
from prevlane.envs.wrapper import is_safety_filter
from prevlane.errors import ConfigurationError, PrevlaneRuntimeError, ShapeError
from prevlane.filter import SafetyFilter
from prevlane.loop import ClosedLoop, check_filter_delay, check_filter_period, delay_steps
from prevlane.plants.bicycle import LateralState, lateral_system
from prevlane.plants.vehicle import VehiclePlant
from prevlane.preview import Preview, PreviewGrid
from prevlane.roads import Road, RoadCurvatureSignal, load_road, make_road
from prevlane.roads.preview import ProfiledCurvatureSignal, ProfileSpeedSignal
from prevlane.roads.speed import SpeedProfile, curve_speed_profile
from prevlane.schedule import PreviewSchedule
from prevlane.sim import ExactStepper
from prevlane.warning import DepartureWarning

__all__ = ["EgoVehicle", "LaneKeepingEnv", "SceneState"]

_NO_FILTER: dict[str, Any] = {}  # what a frame shows of a filter without one: nothing

_RESET_OPTIONS = {"initial_state"}

#: Codes of the trail points: free, the filter changed the input, outside the corridor.
TRAIL_FREE, TRAIL_FILTER, TRAIL_OUTSIDE = 0, 1, 2


class EgoVehicle(Vehicle):
    """The ego as a highway-env vehicle whose pose is set from outside (no own dynamics)."""

    LENGTH = 4.6
    WIDTH = 1.8
    color = (70, 200, 90)

    def act(self, action: Any = None) -> None:  # the pose comes from the lateral model
        pass

    def step(self, dt: float) -> None:
        self.impact = None  # collisions are reported (crashed), they do not move the ego

    def set_pose(self, X: float, Y: float, heading: float, lane_index: tuple) -> None:
        self.position[0] = X
        self.position[1] = Y
        self.heading = heading
        self.lane_index = lane_index
        self.lane = self.road.network.get_lane(lane_index)


@dataclass
class SceneState:
    """What the renderer draws for one frame (highway-env world frame, see :mod:`.lanes`)."""

    road: Road
    t: float
    s: float
    x: np.ndarray
    u: float
    r_d: float
    kappa_preview: np.ndarray
    preview_times: np.ndarray
    v0: float
    y_max: float
    u_max: float
    filter_info: dict[str, Any]
    trail: list[tuple[float, float, int, float]]  # (X, Y, TRAIL_* code, y)
    trail_capacity: int
    trail_seconds: float
    vehicles: list[Vehicle]
    ego: EgoVehicle
    off_road: bool
    done: bool
    departure_warning_time: float | None = None


class LaneKeepingEnv(gym.Env):
    """Lane keeping with curvature preview on a :class:`roads.Road` (see the module docstring).

    ``config``: mapping of :class:`~prevlane.envs.config.LaneKeepingConfig` keys, or a
    ``LaneKeepingConfig``; ``**keys``: the same keys as keyword arguments, merged into ``config``
    (a keyword wins); unknown keys are rejected. ``render_mode``: None, ``"rgb_array"``
    (offscreen; no display needed) or ``"human"`` (a window; see the module docstring).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 100}

    def __init__(self, config: Any = None, render_mode: str | None = None, **keys: Any) -> None:
        super().__init__()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigurationError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, got "
                f"{render_mode!r}"
            )
        self.config = LaneKeepingConfig.from_mapping(config, **keys)
        if render_mode == "human":
            from prevlane.envs.rendering import no_display_reason

            reason = no_display_reason()
            if reason is not None:
                raise ConfigurationError(
                    f"render_mode='human' opens a window, but there is no display here "
                    f"({reason}); use render_mode='rgb_array' for offscreen frames"
                )
        self.render_mode = render_mode
        cfg = self.config
        self.metadata = {**self.metadata, "render_fps": max(1, round(1.0 / cfg.dt))}
        self.params = cfg.params()
        self.system = lateral_system(self.params)
        self.vehicle_model = cfg.vehicle_model
        self.plant: VehiclePlant | None = None
        self.stepper = ExactStepper(self.system, cfg.dt)
        self.grid = PreviewGrid.uniform(cfg.preview_horizon, cfg.preview_step)
        self.dt = cfg.dt
        self.v0 = cfg.v0
        self.u_max = cfg.u_max
        self.y_max = cfg.y_max
        self.t0 = 0.0
        self.s0 = 0.0
        self._fixed_road = None if cfg.road_varies else self._build_road(cfg.road_seed)
        self.road_geometry: Road = (
            self._fixed_road if self._fixed_road is not None else self._build_road(0)
        )
        self.speed_profile: SpeedProfile | None = None
        n_obs = len(LateralState) + self.grid.n_samples
        if cfg.curve_lateral_acceleration is not None:
            n_obs += self.grid.n_samples  # the profile's speeds at the preview's times
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n_obs,), dtype=np.float64)
        self.action_space = spaces.Box(low=-cfg.u_max, high=cfg.u_max, shape=(1,), dtype=np.float64)
        self._renderer = None
        self._window = None
        self._warning = (
            DepartureWarning(
                self.system,
                cfg.u_max,
                cfg.y_max,
                cfg.dt,
                refresh=cfg.departure_warning_refresh,
                preview_error=cfg.knowledge.filter_options(cfg.v0).get("preview_error"),
            )
            if cfg.departure_warning
            else None
        )
        self._warning_time: float | None = None
        self._filter_source: Callable[[], dict[str, Any] | None] | None = None
        self._x = np.zeros(len(LateralState))
        self._u = math.nan
        self._k = 0
        self._done = True
        self._trail_len = 0
        self._trail: deque[tuple[float, float, int, float]] = deque(maxlen=1)
        self.road: HighwayRoad | None = None
        self.vehicle: EgoVehicle | None = None
        self._setup_scene(self.road_geometry, np.random.RandomState(0))
        self._build_schedules()
        self._start_loop(self._x)

    # -- road and scene --------------------------------------------------------------------------

    def _build_road(self, seed: int | None) -> Road:
        cfg = self.config
        if isinstance(cfg.road, Road):
            road = cfg.road
        elif cfg.road_file is not None:
            road = load_road(cfg.road_file)
        else:
            road = make_road(
                cfg.road, seed=seed if cfg.road == "random" else None, **cfg.road_kwargs
            )
        cfg.knowledge.check_road(road.profile.max_abs_curvature, key=_key)
        if cfg.lanes is not None and cfg.lanes != road.n_lanes:
            road = replace(road, n_lanes=cfg.lanes)
        if cfg.traffic and road.n_lanes < 2:
            raise ConfigurationError(
                f"config['traffic'] = {cfg.traffic} needs a road with >= 2 lanes (set "
                f"config['lanes']); the road has {road.n_lanes}"
            )
        return road

    @property
    def n_steps(self) -> int:
        """Steps per episode: ``max(1, round(duration / dt))``."""
        cfg = self.config
        duration = cfg.duration
        if duration is None and self.speed_profile is not None:
            duration = min(self.speed_profile.duration, MAX_DURATION)
        elif duration is None:
            duration = min(self.road_geometry.length / cfg.v0, MAX_DURATION)
        return max(1, round(duration / cfg.dt))

    def _setup_scene(self, road: Road, rng: np.random.RandomState) -> None:
        net = road_network(road, speed_limit=None)
        self.road = HighwayRoad(network=net, np_random=rng, record_history=False)
        lane = net.get_lane((START, END, highway_lane_id(road, 0)))
        self.vehicle = EgoVehicle(
            self.road, lane.position(self.s0, 0.0), heading=lane.heading_at(self.s0), speed=self.v0
        )
        self.road.vehicles.append(self.vehicle)
        self._traffic: list[IDMVehicle] = []
        if self.config.traffic:
            self._spawn_traffic(rng)

    def _spawn_traffic(self, rng: np.random.RandomState) -> None:
        road = self.road_geometry
        lo, hi = self.config.traffic_speed
        taken: dict[int, list[float]] = {}
        for _ in range(self.config.traffic):
            for _attempt in range(50):
                i = int(rng.randint(1, road.n_lanes))
                s = float(rng.uniform(self.s0 - 40.0, self.s0 + 160.0))
                if all(abs(s - other) > 15.0 for other in taken.get(i, [])):
                    break
            else:
                continue
            taken.setdefault(i, []).append(s)
            speed = float(rng.uniform(lo, hi)) * self.v0
            self._add_idm(i, s, speed)

    def _add_idm(self, lane: int, s: float, speed: float) -> IDMVehicle:
        index = (START, END, highway_lane_id(self.road_geometry, lane))
        hw_lane = self.road.network.get_lane(index)
        vehicle = IDMVehicle(
            self.road,
            hw_lane.position(s, 0.0),
            heading=hw_lane.heading_at(s),
            speed=speed,
            target_lane_index=index,
            target_speed=speed,
            enable_lane_change=False,
        )
        self.road.vehicles.append(vehicle)
        self._traffic.append(vehicle)
        return vehicle

    def _recycle_traffic(self) -> None:
        """Move IDM vehicles that fell far behind to the road ahead (keeps the scene busy)."""
        s_ego = self.s
        for vehicle in self._traffic:
            lane = vehicle.lane
            s_v, _ = lane.local_coordinates(vehicle.position)
            if s_v < s_ego - 80.0:
                s_new = s_ego + 150.0 + float(self.np_random.uniform(0.0, 40.0))
                others = [
                    lane.local_coordinates(v.position)[0]
                    for v in self._traffic
                    if v is not vehicle and v.lane_index == vehicle.lane_index
                ]
                if any(abs(s_new - o) < 15.0 for o in others):
                    continue
                vehicle.position[:] = lane.position(s_new, 0.0)
                vehicle.heading = lane.heading_at(s_new)
                vehicle.crashed = False

    # -- state -----------------------------------------------------------------------------------

    @property
    def state(self) -> np.ndarray:
        """The lateral state ``[y, nu, psi, r]`` (4,), a copy."""
        return self._x.copy()

    @property
    def t(self) -> float:
        """Time of the current state (s): ``t0 + k dt``."""
        return self.t0 + self.dt * self._k

    @property
    def s(self) -> float:
        """Arc length of the ego (m): ``s0 + v0 t``; with a CommonRoad plant its true station
        (the foot point of the projection, :attr:`VehiclePlant.station`)."""
        if self.plant is not None:
            return self.plant.station
        return self.s0 + self.v0 * self.t

    @property
    def preview(self) -> Preview:
        """The disturbance preview ``r_d = v0 kappa`` (rad/s) at the current state, as observed
        (with ``config["preview_error"]``, off by the realised error)."""
        return self._preview

    @property
    def input_delay(self) -> float:
        """The delay (s) between an action and its effect (``config["input_delay"]``, 0 when
        not given)."""
        delay = self.config.input_delay
        return 0.0 if delay is None else delay

    @property
    def inputs_in_flight(self) -> np.ndarray:
        """The actions given and not yet applied, oldest first, (q,) rad (empty without a
        delay): what a delay-aware filter's ``inputs_in_flight`` must be before it filters the
        next action."""
        return self._loop.inputs_in_flight

    def filter_options(self) -> dict[str, Any]:
        """The keyword arguments of :func:`prevlane.factory.make_filter` that make ``prev`` the
        Prev-CBF for this configuration's knowledge (empty without ``curvature_bound``)."""
        return self.config.knowledge.filter_options(self.v0)

    def decode(self, observation: np.ndarray) -> tuple[np.ndarray, Preview]:
        """Split an observation into the state ``x`` (4,) and the preview of ``r_d`` (rad/s):
        ``v0 kappa``, or with a speed profile the observed speeds times the curvatures (the
        loop's own preview, bit for bit)."""
        obs = np.asarray(observation, dtype=float)
        if obs.shape != self.observation_space.shape:
            raise ShapeError(
                f"observation must have shape {self.observation_space.shape}, got {obs.shape}"
            )
        n = len(LateralState)
        if self.config.curve_lateral_acceleration is None:
            return obs[:n].copy(), Preview(self.grid, self.v0 * obs[n:])
        m = n + self.grid.n_samples
        return obs[:n].copy(), Preview(self.grid, obs[m:] * obs[n:m])

    def _build_schedules(self) -> None:
        # The experiment runner's signal and schedule (prevlane.sim.simulate), so that the
        # disturbance samples agree bit for bit: v0 * kappa(s0 + v0 (t0 + i dt)).
        a_lat = self.config.curve_lateral_acceleration
        if a_lat is None:
            signal = RoadCurvatureSignal(self.road_geometry, self.v0, self.s0)
        else:
            self.speed_profile = curve_speed_profile(self.road_geometry, self.v0, a_lat)
            signal = ProfiledCurvatureSignal(self.road_geometry, self.speed_profile, self.s0)
        n_steps = self.n_steps
        self._yaw_rates = PreviewSchedule(signal, self.grid, self.t0, self.dt, n_steps)
        self._curvatures = PreviewSchedule(
            replace(signal, yaw_rate=False), self.grid, self.t0, self.dt, n_steps
        )
        self._speed_schedule = None
        if a_lat is not None:
            self._speed_schedule = PreviewSchedule(
                ProfileSpeedSignal(signal), self.grid, self.t0, self.dt, n_steps
            )
        knowledge = self.config.knowledge
        self._observed_rates = knowledge.observed(self._yaw_rates, self.v0)
        observed_kappa = knowledge.observed(self._curvatures, 1.0)
        self._observed_kappa = self._curvatures if observed_kappa is None else observed_kappa

    def _start_loop(self, x0: np.ndarray) -> None:
        """A closed loop from ``x0`` at step 0 on the yaw-rate schedule just built."""
        # The runner's loop (prevlane.sim.simulate), with the action as its input; a
        # SafetyFilterWrapper filters the action before step, so the loop has no filter.
        delay = self.config.input_delay
        if self.vehicle_model is not None:
            self.plant = self._vehicle_plant(x0)
            self.stepper = self.plant
            x0 = self.plant.measurement
        self._loop = ClosedLoop(
            self.stepper,
            self._yaw_rates,
            x0,
            u_max=self.u_max,
            source="the policy",
            input_delay=0.0 if delay is None else delay,
            observed=self._observed_rates,
        )
        self._follow_loop()

    def _vehicle_plant(self, x0: np.ndarray) -> VehiclePlant:
        """A CommonRoad plant for one episode, placed at station ``s0`` with the offset
        ``y = x0[0]`` and relative heading ``psi = x0[2]`` (``nu`` and ``r`` must be 0: the car
        starts driving straight at ``v0``)."""
        if x0[LateralState.NU] or x0[LateralState.R]:
            raise ConfigurationError(
                f"initial_state must be [y, 0, psi, 0] with plant {self.config.plant!r} (the car "
                f"starts driving straight), got {x0.tolist()}",
                field=_key("initial_state"),
            )
        road, vehicle = self.road_geometry, self.vehicle_model
        state = None
        if x0[LateralState.Y] or x0[LateralState.PSI]:
            px, py = road.position(self.s0, float(x0[LateralState.Y]))
            heading = float(road.heading(self.s0)) + float(x0[LateralState.PSI])
            speed = self.v0 if self.speed_profile is None else self.speed_profile.speed(self.s0)
            state = vehicle.initial_state(px, py, heading, speed)
        return VehiclePlant(
            vehicle,
            road,
            self.v0,
            self.dt,
            self.y_max,
            s0=self.s0,
            state=state,
            speed_profile=self.speed_profile,
        )

    def _follow_loop(self) -> None:
        """The loop's state, step and preview as the environment's, with the curvatures."""
        loop = self._loop
        self._x, self._k, self._preview = loop.x, loop.k, loop.preview
        self._kappa = self._observed_kappa.values(loop.k)[:, 0]
        if self._speed_schedule is not None:
            self._speeds = self._speed_schedule.values(loop.k)[:, 0]

    def _observation(self) -> np.ndarray:
        if self._speed_schedule is not None:
            return np.concatenate((self._x, self._kappa, self._speeds))
        return np.concatenate((self._x, self._kappa))

    def _place_ego(self) -> None:
        road = self.road_geometry
        y = float(self._x[LateralState.Y])
        if self.plant is not None:  # the vehicle's own global pose
            pose = self.plant.state
            x_pos, y_pos, heading = float(pose[0]), float(pose[1]), float(pose[4])
        else:
            s = self.s
            x_pos, y_pos = road.position(s, y)
            heading = float(road.heading(s)) + float(self._x[LateralState.PSI])
        lane = int(min(max(round(y / road.lane_width), 0), road.n_lanes - 1))
        self.vehicle.set_pose(x_pos, -y_pos, -heading, (START, END, highway_lane_id(road, lane)))
        if self._trail_len:
            if self._filter_info().get("intervened"):
                code = TRAIL_FILTER
            elif abs(y) > self.y_max:
                code = TRAIL_OUTSIDE
            else:
                code = TRAIL_FREE
            self._trail.append((x_pos, -y_pos, code, y))

    @property
    def off_road(self) -> bool:
        """True if the ego's centre is outside the road edges."""
        right, left = self.road_geometry.edge_offsets
        y = float(self._x[LateralState.Y])
        return y < right or y > left

    # -- gymnasium API ---------------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at ``s = 0``. ``options``: ``{"initial_state": [y, nu, psi, r]}``
        (overrides ``config["initial_state"]``)."""
        super().reset(seed=seed)
        options = dict(options or {})
        reject_unknown_keys("reset options", options, _RESET_OPTIONS)
        cfg = self.config
        rng = self.np_random
        if self._fixed_road is None:
            self.road_geometry = self._build_road(int(rng.integers(0, 2**31 - 1)))
        x0 = np.zeros(len(LateralState))
        given = options.get("initial_state")
        if given is None:
            given = cfg.initial_state
        if given is not None:
            try:
                x0 = np.array(given, dtype=float).reshape(-1)
            except (TypeError, ValueError):
                x0 = np.zeros(0)
            if x0.shape != (len(LateralState),) or not np.all(np.isfinite(x0)):
                raise ConfigurationError(
                    f"initial_state must be 4 finite numbers [y, nu, psi, r], got {given!r}"
                )
        if cfg.initial_offset > 0.0:
            x0[LateralState.Y] += float(rng.uniform(-cfg.initial_offset, cfg.initial_offset))
        self._u = math.nan
        self._filter_source = None
        self._trail_len = round(cfg.trail / cfg.dt) if cfg.overlays or cfg.hud else 0
        self._trail = deque(maxlen=max(1, self._trail_len))
        scene_seed = int(rng.integers(0, 2**31 - 1))
        self._setup_scene(self.road_geometry, np.random.RandomState(scene_seed))
        self._build_schedules()
        self._start_loop(x0)
        self._update_warning()
        self._place_ego()
        self._done = False
        if self._renderer is not None:
            self._renderer.set_road(self.road_geometry)
        if self.render_mode == "human":
            self.render()
        return self._observation(), self._info()

    def check_filter(self, safety_filter: SafetyFilter) -> None:
        """Raise :class:`~prevlane.errors.ConfigurationError` unless ``safety_filter`` (a
        :class:`prevlane.SafetyFilter`) can filter this environment's actions: its barrier is
        built on this environment's model (equal ``A``, ``B``, ``Bd``, ``C``), its ``u_max`` is
        at most the action bound, and a ``period`` that the filter or its barrier declares (a
        sampled-data :class:`~prevlane.sampled.SampledPreviewCBF`) equals the control period
        ``dt`` (:func:`prevlane.loop.check_filter_period`, the closed loop's check): such a
        barrier predicts one input held for ``period``, so at another period its guarantee does
        not hold at this environment's sampling instants. Likewise an ``input_delay`` the
        barrier declares must be ``config["input_delay"]`` (:func:`prevlane.loop.
        check_filter_delay`)."""
        if not is_safety_filter(safety_filter):
            raise ConfigurationError(
                f"the safety filter must be a prevlane.SafetyFilter, a "
                f"prevlane.mpc.MpcSafetyFilter or an object with their barrier and step, got "
                f"{type(safety_filter).__name__}"
            )
        barrier = safety_filter.barrier
        system = barrier.system
        if system is not self.system and not all(
            np.array_equal(getattr(system, name), getattr(self.system, name))
            for name in ("A", "B", "Bd", "C")
        ):
            raise ConfigurationError(
                "the safety filter's barrier is built on another model than this environment's "
                "(build it on env.unwrapped.system, or lateral_system(env.unwrapped.params))"
            )
        u_max = float(np.max(barrier.u_max))
        if u_max > self.u_max * (1.0 + 1e-12):
            raise ConfigurationError(
                f"the safety filter's u_max = {u_max:g} rad exceeds the environment's action "
                f"bound u_max = {self.u_max:g} rad (config['u_max'])"
            )
        check_filter_period(safety_filter, self.dt)
        check_filter_delay(safety_filter, delay_steps(self.input_delay, self.dt), self.dt)

    def show_filter(self, source: Callable[[], dict[str, Any] | None] | None) -> None:
        """Draw a safety filter's activity (HUD, trail) until the next :meth:`reset`.

        ``source()`` returns the filter's fields for the step being taken (a dict the frame
        reads by key, such as the info fields of a safety-filter wrapper), or
        None; it is read while the step is drawn. Called by
        :class:`~prevlane.envs.SafetyFilterWrapper` after each reset; the wrapper adds the same
        fields to the ``info`` it returns, as gymnasium's wrappers add theirs: this environment's
        own ``info`` knows nothing of them.
        """
        self._filter_source = source

    def _filter_info(self) -> dict[str, Any]:
        """The shown filter's fields (not a copy), or none."""
        fields = None if self._filter_source is None else self._filter_source()
        return _NO_FILTER if fields is None else fields

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._done:
            raise PrevlaneRuntimeError("step() called on a finished episode: call reset() first")
        record = self._loop.step(action)
        self._u = float(record.u_applied[0])
        self._follow_loop()
        self._update_warning()
        self._place_ego()
        if self._traffic:
            self.road.act()
            self.road.step(self.dt)
            self._recycle_traffic()
        y = float(self._x[LateralState.Y])
        terminated = self.off_road
        truncated = (not terminated) and self._k >= self.n_steps
        reward = 1.0 - (y / self.y_max) ** 2
        if terminated:
            reward -= self.config.off_road_penalty
        self._done = terminated or truncated
        if self.render_mode == "human":
            self.render()
        return self._observation(), float(reward), bool(terminated), bool(truncated), self._info()

    def _info(self) -> dict[str, Any]:
        info = {
            "t": self.t,
            "s": self.s,
            "y": float(self._x[LateralState.Y]),
            "u": None if math.isnan(self._u) else self._u,
            "r_d": float(self._preview.values[0, 0]),
            "off_road": self.off_road,
            "crashed": bool(self.vehicle.crashed),
        }
        info["departure_warning_time"] = self._warning_time
        return info

    def _update_warning(self) -> None:
        """The early departure warning at the current state (with ``departure_warning``)."""
        if self._warning is not None:
            if self._k == 0:
                self._warning.reset()
            flight = self._loop.inputs_in_flight if self.input_delay > 0.0 else None
            self._warning_time = self._warning(self._x, self._preview, flight)

    # -- rendering -------------------------------------------------------------------------------

    def scene(self) -> SceneState:
        """The current frame's content (for :class:`prevlane.envs.rendering.SceneRenderer`)."""
        return SceneState(
            road=self.road_geometry,
            t=self.t,
            s=self.s,
            x=self._x.copy(),
            u=self._u,
            r_d=float(self._preview.values[0, 0]),
            kappa_preview=self._kappa,
            preview_times=self.grid.times,
            v0=self.v0 if self._speed_schedule is None else float(self._speeds[0]),
            y_max=self.y_max,
            u_max=self.u_max,
            filter_info=dict(self._filter_info()),
            trail=list(self._trail),
            trail_capacity=self._trail_len,
            trail_seconds=self._trail_len * self.dt,
            vehicles=list(self.road.vehicles),
            ego=self.vehicle,
            off_road=self.off_road,
            done=self._done,
            departure_warning_time=self._warning_time,
        )

    @property
    def renderer(self):
        """The offscreen :class:`~prevlane.envs.rendering.SceneRenderer` (created on first use)."""
        if self._renderer is None:
            from prevlane.envs.rendering import SceneRenderer

            cfg = self.config
            self._renderer = SceneRenderer(
                self.road_geometry,
                cfg.screen_width,
                cfg.screen_height,
                scaling=cfg.scaling,
                camera_lead=cfg.camera_lead,
                overlays=cfg.overlays,
                hud=cfg.hud,
                label=cfg.label,
            )
        return self._renderer

    def render(self) -> np.ndarray | None:
        """An RGB frame (H, W, 3) uint8 in ``rgb_array`` mode; in ``human`` mode the frame goes
        to the window (opened on first use) and the result is None; None without a mode."""
        if self.render_mode is None:
            gym.logger.warn(
                'render() called without a render mode; create the env with render_mode="rgb_array"'
            )
            return None
        if self.render_mode == "human":
            if self._window is None:
                from prevlane.envs.rendering import SceneWindow

                cfg = self.config
                self._window = SceneWindow(
                    (cfg.screen_width, cfg.screen_height), self.metadata["render_fps"], cfg.label
                )
            self._window.show(self.renderer.draw(self.scene()))
            return None
        return self.renderer.render(self.scene())

    def close(self) -> None:
        """Close the window (``human``) and release the renderer's surfaces. Does not call
        ``pygame.quit()`` (which would break the fonts of other live environments)."""
        if self._window is not None:
            self._window.close()
            self._window = None
        self._renderer = None
