"""Configuration of :class:`prevlane.envs.LaneKeepingEnv` (validated, frozen).

``gym.make("prevlane/LaneKeeping-v0", config={...})`` takes a mapping of the keys below, and
``gym.make("prevlane/LaneKeeping-v0", u_max=0.1, ...)`` the same keys as keyword arguments; given
both ways, the two are merged and a keyword wins over the same key in ``config``. Unknown keys are
rejected with the list of valid ones (and a "did you mean"), bad values with a message naming the
key. Numbers may be Python or numpy numbers (a numpy float narrower than float64 is taken at the
decimal value it prints as: ``np.float32(0.01)`` is 0.01, not 0.009999999776); bool is not a
number here. All quantities are SI.

Scenario
--------
``road``            generator name (:data:`roads.ROAD_GENERATORS`, default ``"s-curve"``) or a
                    :class:`roads.Road` instance.
``road_seed``       seed of a ``"random"`` road; None: a new road is drawn from the episode
                    seed at every ``reset``.
``road_params``     generator parameters (None: :data:`ROAD_DEFAULTS`, the lane-keeping
                    experiment's defaults).
``road_file``       a JSON road file (then ``road`` must be left at its default and
                    ``road_seed``/``road_params`` unset).
``lanes``           number of lanes (None: the road's); lane 0 is the ego's, others are added
                    to its left.
``v0``              speed (m/s), 20.        ``u_max``  steering bound (rad), 0.18.
``y_max``           half-width of the safe corridor ``|y| <= y_max`` (m), 0.6.
``vehicle``         overrides of :class:`~prevlane.plants.bicycle.BicycleParams` (``M``, ``Iz``,
                    ``a``, ``b``, ``Cf``, ``Cr``), or None.
``dt``              control period = simulation period (s), 0.01.
``duration``        episode length (s); None: ``min(road.length / v0, 120)``.
``preview_horizon`` / ``preview_step``: the preview grid (s), 3 and 0.01.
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
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from types import MappingProxyType
from typing import Any

import numpy as np

from prevlane._validation import reject_unknown_keys
from prevlane.errors import ConfigurationError
from prevlane.plants.bicycle import BicycleParams
from roads import Road
from roads.defaults import DEFAULT_ROAD, ROAD_DEFAULTS

__all__ = ["DEFAULT_ROAD", "MAX_DURATION", "ROAD_DEFAULTS", "LaneKeepingConfig"]


#: Upper limit (s) of the default duration ``road.length / v0``.
MAX_DURATION = 120.0

_VEHICLE_KEYS = ("M", "Iz", "a", "b", "Cf", "Cr")


def _key(name: str) -> str:
    return f"config[{name!r}]"


def real_number(
    label: str, value: Any, *, minimum: float | None = None, strict: bool = True
) -> float:
    """``value`` (a Python or numpy real number, not bool) as a finite float, ``> minimum`` (or
    ``>= minimum`` if not ``strict``); ``label`` names it in the error.

    A numpy float narrower than float64 is taken at the shortest decimal that it prints as, the
    value its author wrote: widened bit for bit, ``np.float32(0.01)`` would be 0.009999999776,
    which no longer divides a 3 s preview horizon, and ``np.float32(0.18)`` would exceed a
    0.18 rad bound.
    """
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ConfigurationError(f"{label} must be a number, got {value!r}")
    if isinstance(value, np.floating) and value.dtype.itemsize < 8:
        number = float(str(value))
    else:
        number = float(value)
    if not math.isfinite(number):
        raise ConfigurationError(f"{label} must be finite, got {number}")
    if minimum is not None and (number <= minimum if strict else number < minimum):
        relation = ">" if strict else ">="
        raise ConfigurationError(f"{label} must be {relation} {minimum:g}, got {number:g}")
    return number


def _number(name: str, value: Any, *, minimum: float | None = None, strict: bool = True) -> float:
    return real_number(_key(name), value, minimum=minimum, strict=strict)


def _integer(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ConfigurationError(f"{_key(name)} must be an integer, got {value!r}")
    if value < minimum:
        raise ConfigurationError(f"{_key(name)} must be >= {minimum}, got {value}")
    return int(value)


def _boolean(name: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ConfigurationError(f"{_key(name)} must be true or false, got {value!r}")
    return value


@dataclass(frozen=True)
class LaneKeepingConfig:
    """Validated configuration (see the module docstring for every key)."""

    road: str | Road = DEFAULT_ROAD
    road_seed: int | None = None
    road_params: Mapping[str, Any] | None = None
    road_file: str | None = None
    lanes: int | None = None
    v0: float = 20.0
    u_max: float = 0.18
    y_max: float = 0.6
    vehicle: Mapping[str, float] | None = None
    dt: float = 0.01
    duration: float | None = None
    preview_horizon: float = 3.0
    preview_step: float = 0.01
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

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        road = self.road
        if isinstance(road, Road):
            if self.road_seed is not None or self.road_params is not None or self.road_file:
                raise ConfigurationError(
                    "config['road'] is a Road instance: leave road_seed, road_params and "
                    "road_file unset"
                )
        elif isinstance(road, str):
            from roads import ROAD_GENERATORS

            key = road.strip().lower().replace("_", "-")
            if key not in ROAD_GENERATORS:
                from difflib import get_close_matches

                close = get_close_matches(key, list(ROAD_GENERATORS), n=1, cutoff=0.5)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ConfigurationError(
                    f"{_key('road')} must be one of {sorted(ROAD_GENERATORS)} or a roads.Road, "
                    f"got {road!r}{hint}"
                )
            set_(self, "road", key)
        else:
            raise ConfigurationError(
                f"{_key('road')} must be a generator name or a roads.Road, got {road!r}"
            )
        if self.road_file is not None:
            if not isinstance(self.road_file, str | bytes) and not hasattr(
                self.road_file, "__fspath__"
            ):
                raise ConfigurationError(f"{_key('road_file')} must be a path, got "
                                         f"{self.road_file!r}")  # fmt: skip
            if self.road != DEFAULT_ROAD or self.road_seed is not None or self.road_params:
                raise ConfigurationError(
                    "give either config['road_file'] or road/road_seed/road_params, not both"
                )
            set_(self, "road_file", str(self.road_file))
        if self.road_seed is not None:
            set_(self, "road_seed", _integer("road_seed", self.road_seed, 0))
        if self.road_params is not None:
            if not isinstance(self.road_params, Mapping):
                raise ConfigurationError(
                    f"{_key('road_params')} must be a mapping of generator parameters, got "
                    f"{self.road_params!r}"
                )
            set_(self, "road_params", MappingProxyType(dict(self.road_params)))
        if self.lanes is not None:
            set_(self, "lanes", _integer("lanes", self.lanes, 1))
        for name in ("v0", "u_max", "y_max", "dt", "preview_horizon", "preview_step"):
            set_(self, name, _number(name, getattr(self, name), minimum=0.0))
        if self.duration is not None:
            set_(self, "duration", _number("duration", self.duration, minimum=0.0))
        if self.preview_step > self.preview_horizon:
            raise ConfigurationError(
                f"config['preview_step'] ({self.preview_step} s) must not exceed "
                f"config['preview_horizon'] ({self.preview_horizon} s)"
            )
        if self.preview_horizon <= self.dt:
            raise ConfigurationError(
                f"config['preview_horizon'] ({self.preview_horizon} s) must exceed config['dt'] "
                f"({self.dt} s)"
            )
        if self.vehicle is not None:
            if not isinstance(self.vehicle, Mapping):
                raise ConfigurationError(
                    f"{_key('vehicle')} must be a mapping of {list(_VEHICLE_KEYS)}, got "
                    f"{self.vehicle!r}"
                )
            reject_unknown_keys("config['vehicle']", self.vehicle, set(_VEHICLE_KEYS))
            set_(self, "vehicle", MappingProxyType(
                {k: _number(f"vehicle.{k}", v, minimum=0.0) for k, v in self.vehicle.items()}
            ))  # fmt: skip
        if self.initial_state is not None:
            try:
                values = tuple(self.initial_state)
            except TypeError:
                values = ()
            if len(values) != 4:
                raise ConfigurationError(
                    f"{_key('initial_state')} must be 4 numbers [y, nu, psi, r], got "
                    f"{self.initial_state!r}"
                )
            set_(self, "initial_state", tuple(
                _number(f"initial_state[{i}]", v) for i, v in enumerate(values)
            ))  # fmt: skip
        set_(
            self,
            "initial_offset",
            _number("initial_offset", self.initial_offset, minimum=0.0, strict=False),
        )
        set_(
            self,
            "off_road_penalty",
            _number("off_road_penalty", self.off_road_penalty, minimum=0.0, strict=False),
        )
        set_(self, "traffic", _integer("traffic", self.traffic, 0))
        try:
            lo, hi = self.traffic_speed
        except (TypeError, ValueError):
            raise ConfigurationError(
                f"{_key('traffic_speed')} must be two numbers (lo, hi), fractions of v0, got "
                f"{self.traffic_speed!r}"
            ) from None
        lo = _number("traffic_speed", lo, minimum=0.0)
        hi = _number("traffic_speed", hi, minimum=0.0)
        if hi < lo:
            raise ConfigurationError(f"{_key('traffic_speed')} must have lo <= hi, got {(lo, hi)}")
        set_(self, "traffic_speed", (lo, hi))
        for name in ("screen_width", "screen_height"):
            value = _integer(name, getattr(self, name), 16)
            if value % 2:
                raise ConfigurationError(
                    f"{_key(name)} must be even (H.264 video uses 4:2:0 chroma), got {value}"
                )
            set_(self, name, value)
        if self.scaling is not None:
            set_(self, "scaling", _number("scaling", self.scaling, minimum=0.0))
        if self.camera_lead is not None:
            set_(self, "camera_lead", _number("camera_lead", self.camera_lead))
        set_(self, "trail", _number("trail", self.trail, minimum=0.0, strict=False))
        set_(self, "overlays", _boolean("overlays", self.overlays))
        set_(self, "hud", _boolean("hud", self.hud))
        if self.label is not None and not isinstance(self.label, str):
            raise ConfigurationError(f"{_key('label')} must be a string or None, got "
                                     f"{self.label!r}")  # fmt: skip
        # What can fail now should fail now.
        self.params()
        if self.traffic and self.lanes is not None and self.lanes < 2:
            raise ConfigurationError(
                f"config['traffic'] = {self.traffic} needs config['lanes'] >= 2 (traffic drives "
                f"on the other lanes), got lanes = {self.lanes}"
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

    def params(self) -> BicycleParams:
        """The vehicle parameters (:class:`~prevlane.plants.bicycle.BicycleParams`)."""
        extra = dict(self.vehicle) if self.vehicle else {}
        return BicycleParams(v0=self.v0, y_max=self.y_max, **extra)

    @property
    def road_kwargs(self) -> dict[str, Any]:
        """Generator parameters passed to :func:`roads.make_road` (empty for a file or Road)."""
        if isinstance(self.road, Road) or self.road_file is not None:
            return {}
        if self.road_params is not None:
            return dict(self.road_params)
        return dict(ROAD_DEFAULTS.get(self.road, {}))

    @property
    def road_varies(self) -> bool:
        """True if a new road is drawn at each reset (a random road without ``road_seed``)."""
        return self.road == "random" and self.road_seed is None and self.road_file is None
