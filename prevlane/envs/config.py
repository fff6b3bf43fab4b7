"""Configuration of :class:`prevlane.envs.LaneKeepingEnv` (validated, frozen).

``gym.make("prevlane/LaneKeeping-v0", config={...})`` takes a mapping of the keys below, and
``gym.make("prevlane/LaneKeeping-v0", u_max=0.1, ...)`` the same keys as keyword arguments; given
both ways, the two are merged and a keyword wins over the same key in ``config``. Unknown keys are
rejected with the list of valid ones (and a "did you mean"), bad values with a message naming the
key. Numbers may be Python or numpy numbers (a numpy float narrower than float64 is taken at the
decimal value it prints as: ``np.float32(0.01)`` is 0.01, not 0.009999999776; the rule of
:mod:`prevlane._validation`); bool is not a number here. All quantities are SI.

Scenario
--------
``road``            generator name (:data:`roads.ROAD_GENERATORS`, default ``"s-curve"``) or a
                    :class:`roads.Road` instance.
``road_seed``       seed of a ``"random"`` road (the other generators ignore it); None: a new
                    road is drawn from the episode seed at every ``reset``.
``road_params``     generator parameters (None: :data:`ROAD_DEFAULTS`, the lane-keeping
                    experiment's defaults).
``road_file``       a JSON road file (then ``road`` must be left at its default and
                    ``road_seed``/``road_params`` unset).
``lanes``           number of lanes (None: the road's); lane 0 is the ego's, others are added
                    to its left.
``v0``              speed (m/s), 20.        ``u_max``  steering bound (rad), 0.18.
``y_max``           half-width of the safe corridor ``|y| <= y_max`` (m), 0.6.
``plant``           the true plant: ``"linear"`` (default; the linear bicycle the filter uses)
                    or a CommonRoad model ``"st"``, ``"std"``, ``"mb"``
                    (:class:`prevlane.plants.vehicle.VehiclePlant`: the model integrated in
                    the global frame, its steering servo and speed loop; the observation is
                    the measured road-frame state, :attr:`LaneKeepingEnv.system` the linear
                    bicycle identified from the parameter set at ``v0``).
``vehicle``         with the linear plant: overrides of
                    :class:`~prevlane.plants.bicycle.BicycleParams` (``M``, ``Iz``, ``a``,
                    ``b``, ``Cf``, ``Cr``), or None; with a CommonRoad plant: the parameter
                    set id of :data:`prevlane.plants.vehicle.VEHICLES` (1 Ford Escort, 2 BMW
                    320i, 3 VW Vanagon; None: 2).
``friction``        with a CommonRoad plant: the tyres' peak-friction scale ``mu`` in
                    ``(0, 2]`` (None: 1, the parameter set's dry road); not with ``"linear"``.
                    A CommonRoad plant does not take ``preview_error`` or ``input_delay``, and
                    its ``initial_state`` is ``[y, 0, psi, 0]`` (the car placed at lateral
                    offset ``y`` with relative heading ``psi``, driving straight at ``v0``).
``curve_lateral_acceleration`` with a CommonRoad plant: slow for curves to this lateral
                    acceleration (m/s^2, > 0; :func:`roads.speed.curve_speed_profile` with the
                    cruise speed ``v0``; the car starts at the profile's speed), None: drive at
                    ``v0``. The preview is then ``v_ref kappa`` along the profile, the
                    observation ends with the profile's speeds at the preview's times
                    (m/s; :meth:`LaneKeepingEnv.decode` multiplies them in), ``duration`` None
                    is the profile's time to drive the road, and
                    :attr:`LaneKeepingEnv.speed_profile` is the profile.
``dt``              control period = simulation period (s), 0.01.
``duration``        episode length (s); None: ``min(road.length / v0, 120)``.
``preview_horizon`` / ``preview_step``: the preview grid (s), 3 and 0.01. The timing is checked
                    as :class:`prevlane.sim.SimulationConfig` checks it (the step dividing the
                    horizon, the horizon exceeding ``dt``, a given duration at least ``dt``).
``curvature_bound`` ``|kappa| <= K`` on the road (1/m), None: not given. Every road of the
                    environment must respect it (checked at each road's construction).
``preview_error``   ``E0`` or ``(E0, E1)``: the observed curvature preview at look-ahead
                    ``sigma`` is off by at most ``E0 + E1 sigma`` (1/m, 1/m per s), one seeded
                    realisation (:class:`prevlane.preview_error.PreviewErrorSchedule`,
                    ``preview_error_seed``, default 0); needs ``curvature_bound`` and
                    ``E0 + E1 preview_horizon <= K``. The observation and :attr:`preview` carry
                    it; the plant drives the true road. None: an exact preview.
``input_delay``     the action acts this long (s, a whole multiple of ``dt``) after it is
                    given (zeros in flight at reset); None: at once. The same meaning as the
                    lane-keeping experiment's keys (:mod:`controllers.knowledge`).
``initial_state``   ``[y, nu, psi, r]`` at reset (None: zeros).
``initial_offset``  if > 0, ``y`` at reset is drawn uniformly from ``[-initial_offset,
                    initial_offset]`` (m) with the episode's seed (added to ``initial_state``).
``off_road_penalty`` subtracted from the reward on the step that leaves the road, 10.
``traffic``         number of highway-env IDM vehicles on the other lanes (0: none; needs
                    ``lanes >= 2``), placed from 40 m behind to 160 m ahead of the ego with the
                    episode's seed, without lane changes; one that falls 80 m behind is moved
                    ahead. ``traffic_speed``: their speeds, uniform in ``[lo, hi] * v0``,
                    default ``(0.7, 1.0)``.

Rendering (``render_mode="rgb_array"``)
---------------------------------------
``screen_width`` / ``screen_height`` (px, even), 1280 x 720; ``scaling`` (px/m; None: the
shorter side spans 40 m); ``camera_lead`` (m): the view is centred on the road this far ahead of
the ego (None: 30 % of the shorter side's span);
``overlays``: corridor, preview window and trail, True; ``hud``: text panel, True;
``trail`` (s of the ego's past path drawn), 4; ``label``: title on the HUD (None: none).

Early departure warning
-----------------------
``departure_warning``  True: every ``info`` has ``departure_warning_time``, the earliest time
                    (s ahead of the current instant) by which the car leaves ``|y| <= y_max``
                    whatever steering ``|u| <= u_max`` is applied, from the state and preview
                    (:class:`prevlane.warning.DepartureWarning`; None when none is foreseen);
                    False (default): the key is None and nothing is computed (it costs up
                    to a feasibility LP per step).
``departure_warning_refresh``  solve that LP every this many steps (an integer >= 1, default
                    1: exact at every step), carrying the last warning forward in between
                    (:mod:`prevlane.warning`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from types import MappingProxyType
from typing import Any

from prevlane._validation import (
    did_you_mean,
    finite_float,
    integer,
    nonnegative_float,
    number_pair,
    positive_float,
    reject_unknown_keys,
)
from prevlane.controllers.knowledge import KNOWLEDGE_KEYS, LaneKnowledge
from prevlane.errors import ConfigurationError
from prevlane.plants.bicycle import DEFAULT_U_MAX, DEFAULT_V0, DEFAULT_Y_MAX, BicycleParams
from prevlane.plants.vehicle import (
    DEFAULT_FRICTION,
    DEFAULT_VEHICLE,
    MODELS,
    VEHICLES,
    VehicleModel,
    check_friction,
    check_vehicle,
)
from prevlane.preview import DEFAULT_PREVIEW_HORIZON, DEFAULT_PREVIEW_STEP
from prevlane.roads import Road, RoadSource
from prevlane.roads.defaults import DEFAULT_ROAD, MAX_DURATION, ROAD_DEFAULTS
from prevlane.sim import DEFAULT_DT, SimulationConfig

__all__ = ["DEFAULT_ROAD", "ENV_PLANTS", "MAX_DURATION", "ROAD_DEFAULTS", "LaneKeepingConfig"]

_VEHICLE_KEYS = ("M", "Iz", "a", "b", "Cf", "Cr")

#: ``plant`` values: the linear bicycle or a CommonRoad model of :mod:`prevlane.plants.vehicle`.
ENV_PLANTS = ("linear", *MODELS)


def _key(name: str) -> str:
    return f"config[{name!r}]"


def _boolean(name: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ConfigurationError(
            f"{_key(name)} must be true or false, got {value!r}", field=_key(name)
        )
    return value


@dataclass(frozen=True)
class LaneKeepingConfig:
    """Validated configuration (see the module docstring for every key).

    Each key is checked once, by what uses it: the road keys by a :class:`roads.RoadSource`,
    ``v0``, ``y_max`` and ``vehicle`` by :class:`~prevlane.plants.bicycle.BicycleParams`, the
    timing by :class:`prevlane.sim.SimulationConfig`, the rest here.
    """

    road: str | Road = DEFAULT_ROAD
    road_seed: int | None = None
    road_params: Mapping[str, Any] | None = None
    road_file: str | None = None
    lanes: int | None = None
    v0: float = DEFAULT_V0
    u_max: float = DEFAULT_U_MAX
    y_max: float = DEFAULT_Y_MAX
    plant: str = "linear"
    vehicle: Mapping[str, float] | int | None = None
    friction: float | None = None
    curve_lateral_acceleration: float | None = None
    dt: float = DEFAULT_DT
    duration: float | None = None
    preview_horizon: float = DEFAULT_PREVIEW_HORIZON
    preview_step: float = DEFAULT_PREVIEW_STEP
    curvature_bound: float | None = None
    preview_error: tuple[float, float] | None = None
    preview_error_seed: int | None = None
    input_delay: float | None = None
    initial_state: tuple[float, float, float, float] | None = None
    initial_offset: float = 0.0
    off_road_penalty: float = 10.0
    traffic: int = 0
    traffic_speed: tuple[float, float] = (0.7, 1.0)
    screen_width: int = 1280
    screen_height: int = 720
    scaling: float | None = None
    camera_lead: float | None = None
    overlays: bool = True
    hud: bool = True
    trail: float = 4.0
    label: str | None = None
    departure_warning: bool = False
    departure_warning_refresh: int = 1

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        # with a road file, road stays at its default (the key cannot be left out of a config)
        road = None if self.road_file is not None and self.road == DEFAULT_ROAD else self.road
        source = RoadSource(road, self.road_seed, self.road_params, self.road_file)
        set_(self, "_road_source", source)
        set_(self, "road", DEFAULT_ROAD if source.road is None else source.road)
        for name in ("road_seed", "road_params", "road_file"):
            set_(self, name, getattr(source, name))
        if self.lanes is not None:
            set_(self, "lanes", integer(_key("lanes"), self.lanes, minimum=1))
        model = self._check_plant()
        if model is None and self.vehicle is not None:
            if not isinstance(self.vehicle, Mapping):
                raise ConfigurationError(
                    f"{_key('vehicle')} must be a mapping of {list(_VEHICLE_KEYS)} with the "
                    f"linear plant (a parameter-set id needs config['plant'] "
                    f"{' or '.join(MODELS)}), got {self.vehicle!r}",
                    field=_key("vehicle"),
                )
            reject_unknown_keys(_key("vehicle"), self.vehicle, _VEHICLE_KEYS)
        overrides = self.vehicle if model is None and self.vehicle is not None else {}
        params = BicycleParams(v0=self.v0, y_max=self.y_max, **overrides)
        set_(self, "v0", params.v0)
        set_(self, "y_max", params.y_max)
        if model is not None:
            # the filter's model: the linear bicycle identified from the parameter set
            params = model.linear_params(params.v0, params.y_max)
        set_(self, "_params", params)
        set_(self, "_vehicle_model", model)
        if model is None and self.vehicle is not None:
            set_(self, "vehicle", MappingProxyType({k: getattr(params, k) for k in self.vehicle}))
        set_(self, "u_max", positive_float(_key("u_max"), self.u_max))
        # the timing of a run; a duration left to the road (None) is its drive time
        timing = SimulationConfig(
            self.dt,
            self.dt if self.duration is None else self.duration,
            self.preview_horizon,
            self.preview_step,
        )
        for name in ("dt", "preview_horizon", "preview_step"):
            set_(self, name, getattr(timing, name))
        if self.duration is not None:
            set_(self, "duration", timing.duration)
        knowledge = LaneKnowledge.checked(
            self.curvature_bound,
            self.preview_error,
            self.preview_error_seed,
            self.input_delay,
            dt=self.dt,
            preview_horizon=self.preview_horizon,
            key=_key,
        )
        set_(self, "_knowledge", knowledge)
        for name in KNOWLEDGE_KEYS:
            set_(self, name, getattr(knowledge, name))
        if self.initial_state is not None:
            try:
                values = tuple(self.initial_state)
            except TypeError:
                values = ()
            if len(values) != 4:
                raise ConfigurationError(
                    f"{_key('initial_state')} must be 4 numbers [y, nu, psi, r], got "
                    f"{self.initial_state!r}",
                    field=_key("initial_state"),
                )
            set_(
                self,
                "initial_state",
                tuple(finite_float(_key(f"initial_state[{i}]"), v) for i, v in enumerate(values)),
            )
        if model is not None:
            self._check_vehicle_plant_keys()
        if self.curve_lateral_acceleration is not None:
            if model is None:
                raise ConfigurationError(
                    f"{_key('curve_lateral_acceleration')} needs a CommonRoad plant "
                    f"(config['plant'] {' or '.join(MODELS)}), got plant 'linear'",
                    field=_key("curve_lateral_acceleration"),
                )
            a_lat = positive_float(
                _key("curve_lateral_acceleration"), self.curve_lateral_acceleration, unit="m/s^2"
            )
            set_(self, "curve_lateral_acceleration", a_lat)
        for name in ("initial_offset", "off_road_penalty", "trail"):
            set_(self, name, nonnegative_float(_key(name), getattr(self, name)))
        set_(self, "traffic", integer(_key("traffic"), self.traffic, minimum=0))
        set_(
            self,
            "traffic_speed",
            number_pair(_key("traffic_speed"), self.traffic_speed, minimum=0.0),
        )
        for name in ("screen_width", "screen_height"):
            value = integer(_key(name), getattr(self, name), minimum=16)
            if value % 2:
                raise ConfigurationError(
                    f"{_key(name)} must be even (H.264 video uses 4:2:0 chroma), got {value}",
                    field=_key(name),
                )
            set_(self, name, value)
        if self.scaling is not None:
            set_(self, "scaling", positive_float(_key("scaling"), self.scaling))
        if self.camera_lead is not None:
            set_(self, "camera_lead", finite_float(_key("camera_lead"), self.camera_lead))
        set_(self, "overlays", _boolean("overlays", self.overlays))
        set_(self, "hud", _boolean("hud", self.hud))
        set_(self, "departure_warning", _boolean("departure_warning", self.departure_warning))
        set_(
            self,
            "departure_warning_refresh",
            integer(_key("departure_warning_refresh"), self.departure_warning_refresh, minimum=1),
        )
        if self.label is not None and not isinstance(self.label, str):
            raise ConfigurationError(
                f"{_key('label')} must be a string or None, got {self.label!r}", field=_key("label")
            )
        if self.traffic and self.lanes is not None and self.lanes < 2:
            raise ConfigurationError(
                f"config['traffic'] = {self.traffic} needs config['lanes'] >= 2 (traffic drives "
                f"on the other lanes), got lanes = {self.lanes}",
                field=_key("traffic"),
            )

    def _check_plant(self) -> VehicleModel | None:
        """``plant``, ``vehicle`` (an id) and ``friction`` as the CommonRoad
        :class:`~prevlane.plants.vehicle.VehicleModel`, or None for the linear plant."""
        set_ = object.__setattr__
        plant = self.plant
        if not isinstance(plant, str) or plant not in ENV_PLANTS:
            raise ConfigurationError(
                f"{_key('plant')} must be one of {', '.join(ENV_PLANTS)}, got {plant!r}"
                f"{did_you_mean(plant, ENV_PLANTS)}",
                field=_key("plant"),
            )
        if plant == "linear":
            if self.friction is not None:
                raise ConfigurationError(
                    f"{_key('friction')} needs a CommonRoad plant (config['plant'] "
                    f"{' or '.join(MODELS)}), got plant 'linear' and friction "
                    f"{self.friction!r}",
                    field=_key("friction"),
                )
            return None
        vehicle = self.vehicle
        if vehicle is None:
            vehicle = DEFAULT_VEHICLE
        elif isinstance(vehicle, Mapping):
            known = ", ".join(f"{k} ({v})" for k, v in VEHICLES.items())
            raise ConfigurationError(
                f"{_key('vehicle')} must be a CommonRoad parameter set ({known}) with plant "
                f"{plant!r} (a mapping of bicycle overrides is for the linear plant), got "
                f"{dict(vehicle)!r}",
                field=_key("vehicle"),
            )
        vehicle = check_vehicle(vehicle, _key("vehicle"))
        friction = DEFAULT_FRICTION if self.friction is None else self.friction
        friction = check_friction(friction, _key("friction"))
        set_(self, "vehicle", vehicle)
        set_(self, "friction", friction)
        return VehicleModel(model=plant, vehicle=vehicle, friction=friction)

    def _check_vehicle_plant_keys(self) -> None:
        """The keys a CommonRoad plant does not take, and its initial state ``[y, 0, psi, 0]``."""
        for name in ("preview_error", "input_delay"):
            if getattr(self, name) is not None:
                raise ConfigurationError(
                    f"{_key(name)} is not available with plant {self.plant!r} (only with the "
                    f"linear plant), got {getattr(self, name)!r}",
                    field=_key(name),
                )
        if self.initial_state is not None and (self.initial_state[1] or self.initial_state[3]):
            raise ConfigurationError(
                f"{_key('initial_state')} must be [y, 0, psi, 0] with plant {self.plant!r} "
                f"(the car starts driving straight), got {list(self.initial_state)}",
                field=_key("initial_state"),
            )

    # -- construction ----------------------------------------------------------------------------

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """Every valid key."""
        return tuple(f.name for f in fields(cls))

    @classmethod
    def from_mapping(
        cls, config: Mapping[str, Any] | LaneKeepingConfig | None = None, **overrides: Any
    ) -> LaneKeepingConfig:
        """Build from a mapping or a configuration (None: the defaults) with the keys given as
        keyword arguments replacing its entries; unknown keys are rejected."""
        if isinstance(config, LaneKeepingConfig):
            if not overrides:
                return config
            entries = config.to_dict()
        elif config is None:
            entries = {}
        elif isinstance(config, Mapping):
            entries = dict(config)
        else:
            raise ConfigurationError(
                f"config must be a mapping of keys {list(cls.keys())}, got {config!r}"
            )
        entries.update(overrides)
        reject_unknown_keys("LaneKeepingEnv config", entries, set(cls.keys()))
        return cls(**entries)

    def to_dict(self) -> dict[str, Any]:
        """The configuration as a plain dict (a Road stays a Road)."""
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, MappingProxyType):
                value = dict(value)
            out[f.name] = value
        return out

    # -- derived ---------------------------------------------------------------------------------

    @property
    def road_source(self) -> RoadSource:
        """The road keys as one :class:`roads.RoadSource` (it builds the road)."""
        return self._road_source  # type: ignore[attr-defined]

    def params(self) -> BicycleParams:
        """The model's parameters (:class:`~prevlane.plants.bicycle.BicycleParams`): the linear
        plant's, or the bicycle identified from a CommonRoad plant's parameter set at ``v0``."""
        return self._params  # type: ignore[attr-defined]

    @property
    def vehicle_model(self) -> VehicleModel | None:
        """The CommonRoad plant (:class:`~prevlane.plants.vehicle.VehicleModel`), None for the
        linear one."""
        return self._vehicle_model  # type: ignore[attr-defined]

    @property
    def knowledge(self) -> LaneKnowledge:
        """``curvature_bound``, ``preview_error``, ``preview_error_seed``, ``input_delay``
        (:class:`controllers.knowledge.LaneKnowledge`)."""
        return self._knowledge  # type: ignore[attr-defined]

    @property
    def road_kwargs(self) -> dict[str, Any]:
        """Generator parameters passed to :func:`roads.make_road` (empty for a file or Road)."""
        return self.road_source.kwargs

    @property
    def road_varies(self) -> bool:
        """True if a new road is drawn at each reset (a random road without ``road_seed``)."""
        return self.road_source.varies
