"""Declarative sweep specifications (TOML) and their expansion into runs.

A spec is a TOML file (read with :mod:`tomllib`)::

    name = "example"            # optional; default: the file name without .toml
    plant = "lane-keeping"      # or "exoskeleton"
    duration = 10.0             # s; lane keeping: omit for road length / v0 (capped)
    preview_step = 0.01         # s, sampling step of the preview

    [[road]]                    # one or more road sources ([road] or [[road]]; lane keeping)
    generator = "random"        # roads.ROAD_GENERATORS: straight, arc, s-curve, random
    seeds = {start = 0, count = 1000}   # or a list [0, 1, 7]; random generators only
    params = {length = 400.0, design_speed = 14.0}   # generator parameters (optional)

    [[road]]
    files = ["roads/*.json"]    # road files (globs), relative to the spec's folder

    [grid]                      # every entry: a value or a list of values
    v0 = [15.0, 20.0]           # m/s (lane keeping only)
    u_max = [0.1, 0.18, 0.5]    # rad (lane keeping) or N m (exoskeleton)
    filters = ["none", "standard", "prev", "prev-ct"]
    alpha = [10.0]              # gain of alpha(h) = alpha h (1/s)
    dt = [0.01]                 # control period (s)
    preview_horizon = [3.0]     # s
    plant = ["linear", "st"]    # lane keeping, the true plant: linear (default) or a CommonRoad
    vehicle = [2]               # model st, std, mb with its parameter set 1, 2, 3 (default 2),
    friction = [1.0, 0.6]       # tyre peak-friction scale (default 1) and band margin for model
    model_margin = ["none", "auto"]   # error: none (default), auto or metres (vehicle_study)
    curve_lateral_acceleration = ["none", 3.0]   # CommonRoad: constant speed (none, default)
                                # or slowing for curves to this lateral acceleration (m/s^2)

    [options]                   # plant options ([[options]] to sweep several configurations)
    f0_bound = "state-bounds"   # lane keeping: f0_bound, lqr = {q = [...], r = ...}, nu_max,
                                # r_max; exoskeleton: edot_max (number or "derived"),
                                # tau_amplitude
    rescue_time = true          # lane keeping: false skips the latest rescue time and the
                                # warning lead (feasibility LPs), null in the records
    curvature_bound = 0.0125    # lane keeping, what the filter knows (controllers.knowledge):
    preview_error = [0.001, 0.001]   # |kappa| <= K (1/m); preview error E0 + E1 sigma (1/m,
    preview_error_seed = 0      # 1/m per s) and its seed; input delay (s); each optional,
    input_delay = 0.1           # omitted: not given (null in the records)

One *run* is one options table x road x v0 x dt x preview_horizon x alpha x plant x u_max x
filter, where a CommonRoad plant is one (plant, vehicle, friction, model_margin) of the grid and
the linear plant is one run whatever those three axes list. A CommonRoad run's parameters carry
``plant_model``, ``vehicle``, ``friction`` and ``model_margin`` (defaults filled in), and
``curve_lateral_acceleration`` only when it slows for curves; a linear run's carry none of them,
so a spec without these axes keeps its run ids. Its
:attr:`Run.params` (a JSON-able dict of every parameter, defaults filled in, so that writing a
default explicitly gives the same run) identifies it: :attr:`Run.run_id` is the first 16 hex
digits of the SHA-256 of its canonical JSON (sorted keys, no spaces). A road file enters the id by
its name as written in the spec and the SHA-256 of its content, not by its absolute path.

Everything is checked when the spec is loaded, before any run starts. Keys that are not
recognised raise :class:`UnknownSpecKeyError` naming the key path, the closest valid key and the
valid ones; the structure and the types of the values are checked here (a number only as far as
the run ids need it: finite). Then the experiment of every group of runs (one road, speed,
period, horizon, alpha and options table with all its ``u_max`` and filters) is built, not run,
by :func:`~.worker.build_experiment`, the function the workers execute the runs with: every
parameter of every run (its range, road generator parameters, the preview grid, ...) is checked
by the experiment itself, and a rejected one raises :class:`SpecError` naming its TOML key(s)
and value(s), with the experiment's message saying what is allowed. Numbers may be any real
number type (numpy integer and floating scalars too, through :func:`parse_spec`, read as
:mod:`prevlane._validation` reads them), not ``bool``.
"""

from __future__ import annotations

import glob
import hashlib
import json
import math
import numbers
import re
import tomllib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields
from functools import cached_property
from itertools import product
from pathlib import Path
from typing import Any

from prevlane.roads.defaults import DEFAULT_ROAD

from prevlane._validation import did_you_mean, finite_float, integer, reject_unknown_keys
from prevlane.errors import ConfigurationError, UnknownKeyError

__all__ = [
    "PLANTS",
    "RoadTable",
    "Run",
    "SpecError",
    "SweepSpec",
    "UnknownSpecKeyError",
    "canonical_json",
    "load_spec",
    "parse_spec",
    "run_id_of",
]

#: Plant names of a spec.
PLANTS = ("lane-keeping", "exoskeleton")

TOP_KEYS = ("name", "description", "plant", "duration", "preview_step", "road", "grid", "options")
ROAD_KEYS = ("generator", "seeds", "params", "files")
#: The lane-keeping grid keys of the true plant (a CommonRoad vehicle), run-id bearing only for
#: a CommonRoad plant.
VEHICLE_AXES = ("plant", "vehicle", "friction", "model_margin", "curve_lateral_acceleration")
GRID_KEYS = {
    "lane-keeping": ("v0", "u_max", "filters", "alpha", "dt", "preview_horizon", *VEHICLE_AXES),
    "exoskeleton": ("u_max", "filters", "alpha", "dt", "preview_horizon"),
}
#: The lane-keeping options of what the filter knows, in the run ids only when given.
KNOWLEDGE_OPTIONS = ("curvature_bound", "preview_error", "preview_error_seed", "input_delay")
OPTION_KEYS = {
    "lane-keeping": ("f0_bound", "lqr", "nu_max", "r_max", "rescue_time", *KNOWLEDGE_OPTIONS),
    "exoskeleton": ("edot_max", "tau_amplitude"),
}
#: The experiment's field of each grid key whose name differs.
_GRID_FIELDS = {"u_max": "u_max_values"}
SEED_RANGE_KEYS = ("start", "count")
LQR_KEYS = ("q", "r")
#: Upper limit of runs in one spec (a guard against a typo such as count = 1e9).
MAX_RUNS = 10_000_000


class SpecError(ConfigurationError):
    """A sweep spec is malformed: the message names the key, the value and what is allowed."""


class UnknownSpecKeyError(SpecError, UnknownKeyError):
    """A sweep spec contains a key that is not recognised."""


# -- small validators ----------------------------------------------------------------------------


def _check_keys(where: str, data: Mapping[str, Any], valid: Sequence[str]) -> None:
    place = f"table [{where}] of the sweep spec" if where else "the sweep spec"
    reject_unknown_keys(
        place, data, valid, prefix=f"{where}." if where else "", error=UnknownSpecKeyError
    )


def _path(where: str, key: str) -> str:
    return f"{where}.{key}" if where else str(key)


def _number(where: str, value: Any) -> float:
    """``value`` as the finite float of the run ids (the experiment checks what is allowed)."""
    return finite_float(where, value, error=SpecError)


def _values(where: str, value: Any) -> list[Any]:
    """A grid entry: a value or a non-empty list of distinct values."""
    values = list(value) if isinstance(value, list) else [value]
    if not values:
        raise SpecError(f"{where} must be a value or a non-empty list, got []")
    seen = set()
    for v in values:
        key = json.dumps(_plain(v), sort_keys=True, default=repr)
        if key in seen:
            raise SpecError(f"{where} lists {v!r} twice (each value gives distinct runs)")
        seen.add(key)
    return values


def _table(where: str, value: Any) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise SpecError(f"{where} must be a table, got {value!r}")
    return value


def _tables(where: str, value: Any) -> list[Mapping[str, Any]]:
    """``[where]`` (one table) or ``[[where]]`` (an array of tables)."""
    if isinstance(value, Mapping):
        return [value]
    if isinstance(value, list) and value and all(isinstance(v, Mapping) for v in value):
        return list(value)
    raise SpecError(
        f"{where} must be a table [{where}] or an array of tables [[{where}]], got {value!r}"
    )


def _plain(value: Any) -> Any:
    """TOML value -> plain JSON-able dicts, lists and Python scalars (numpy scalars too)."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if not isinstance(value, str) and getattr(value, "ndim", None) == 0:
        return value.item()  # a numpy scalar or 0-d array
    return value


def _check_finite(where: str, value: Any) -> None:
    """No NaN or infinity in ``value`` (run ids hash its JSON text, which has neither)."""
    if isinstance(value, Mapping):
        for key, v in value.items():
            _check_finite(_path(where, key), v)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _check_finite(f"{where}[{i}]", v)
    elif isinstance(value, float) and not math.isfinite(value):
        raise SpecError(f"{where} must be finite, got {value}")


def canonical_json(params: Mapping[str, Any]) -> str:
    """The canonical JSON text of ``params`` (sorted keys, no spaces) hashed into run ids."""
    return json.dumps(params, sort_keys=True, separators=(",", ":"), allow_nan=False)


def run_id_of(params: Mapping[str, Any]) -> str:
    """First 16 hex digits of the SHA-256 of :func:`canonical_json` of ``params``."""
    return hashlib.sha256(canonical_json(params).encode()).hexdigest()[:16]


# -- the spec ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RoadTable:
    """One ``[[road]]`` table: a generator with seeds and parameters, or road files.

    ``seeds``: the seeds of a random generator (``(None,)`` for a deterministic one).
    ``params``: generator parameters (None: :data:`experiments.lane_keeping.ROAD_DEFAULTS`).
    ``files``: ``(name as written / matched, absolute path, sha256)`` of each road file.
    """

    generator: str | None = None
    seeds: tuple[int | None, ...] = (None,)
    params: Mapping[str, Any] | None = None
    files: tuple[tuple[str, str, str], ...] = ()

    def roads(self) -> Iterator[tuple[dict[str, Any], str | None]]:
        """``(id-bearing road parameters, absolute road file or None)`` of each road."""
        if self.files:
            for name, path, sha in self.files:
                yield (
                    {
                        "road": None,
                        "road_seed": None,
                        "road_params": None,
                        "road_file": name,
                        "road_file_sha256": sha,
                    },
                    path,
                )
            return
        for seed in self.seeds:
            yield (
                {
                    "road": self.generator,
                    "road_seed": seed,
                    "road_params": None if self.params is None else dict(self.params),
                    "road_file": None,
                    "road_file_sha256": None,
                },
                None,
            )

    @property
    def n_roads(self) -> int:
        return len(self.files) if self.files else len(self.seeds)


#: The parameters of a run that say which road it drives.
RUN_ROAD_PARAMS = ("road", "road_seed", "road_params", "road_file", "road_file_sha256")


@dataclass(frozen=True, eq=False)
class Run:
    """One run of a sweep: its parameters (JSON-able, id-bearing) and where its road file is.

    ``params`` keys (lane keeping): ``plant, road, road_seed, road_params, road_file,
    road_file_sha256, v0, u_max, filter, alpha, dt, duration, preview_horizon, preview_step,
    options``; exoskeleton: ``plant, u_max, filter, alpha, dt, duration, preview_horizon,
    preview_step, options``. ``road_path``: absolute path of the road file (not in the id).
    """

    run_id: str
    params: dict[str, Any]
    road_path: str | None = None
    sweep: str = ""

    def __hash__(self) -> int:
        return hash(self.run_id)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Run) and other.run_id == self.run_id

    @cached_property
    def group_key(self) -> str:
        """Runs with the same key share one experiment object (road, reference run, LQR)."""
        rest = {k: v for k, v in self.params.items() if k not in ("u_max", "filter")}
        return canonical_json(rest)

    @cached_property
    def batch_key(self) -> str:
        """Runs with the same key can be stepped in one batch: every parameter but the road,
        the filter and ``u_max`` is the same (plant, speed, timing, alpha, options)."""
        rest = {
            k: v for k, v in self.params.items() if k not in ("u_max", "filter", *RUN_ROAD_PARAMS)
        }
        return canonical_json(rest)


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep: plant, road sources, grid axes and plant options (SI units).

    Build it with :func:`load_spec` (a TOML file) or :func:`parse_spec` (a mapping); the
    constructor takes already-validated values. ``runs()`` expands it.
    """

    name: str
    plant: str
    roads: tuple[RoadTable, ...]
    v0: tuple[float, ...]
    u_max: tuple[float, ...]
    filters: tuple[str, ...]
    alpha: tuple[float, ...]
    dt: tuple[float, ...]
    preview_horizon: tuple[float, ...]
    duration: float | None
    preview_step: float
    options: tuple[dict[str, Any], ...]
    description: str = ""
    source: str = field(default="", compare=False, repr=False)
    #: The true plants: ``{}`` the linear one, else ``{"plant_model", "vehicle", "friction",
    #: "model_margin"}`` of a CommonRoad vehicle (:func:`_vehicle_axes`).
    plants: tuple[dict[str, Any], ...] = ({},)

    @property
    def n_runs(self) -> int:
        roads = sum(r.n_roads for r in self.roads) if self.roads else 1
        axes = (self.v0, self.u_max, self.filters, self.alpha, self.dt, self.preview_horizon)
        return (
            roads * len(self.options) * len(self.plants) * math.prod(max(1, len(a)) for a in axes)
        )

    def runs(self) -> list[Run]:
        """Every run, in a stable order (options, road, v0, dt, horizon, alpha, u_max, filter)."""
        return [run for _, _, group in self.groups() for run in group]

    def groups(self) -> Iterator[tuple[int, int | None, list[Run]]]:
        """The runs of :meth:`runs` in groups sharing one :attr:`Run.group_key` (every
        ``u_max`` x filter of one options table, road, v0, dt, horizon, alpha and plant), each as
        ``(index of its options table, index of its road source or None, runs)``."""
        roads = [
            (i, road, path) for i, source in enumerate(self.roads) for road, path in source.roads()
        ] or [(None, {}, None)]
        for k, options in enumerate(self.options):
            for i, road, path in roads:
                for v0, dt, horizon, alpha, vehicle in product(
                    self.v0 or (None,), self.dt, self.preview_horizon, self.alpha, self.plants
                ):
                    group = []
                    for u_max, name in product(self.u_max, self.filters):
                        params: dict[str, Any] = {"plant": self.plant, **road}
                        if self.plant == "lane-keeping":
                            params["v0"] = v0
                        params.update(
                            u_max=u_max,
                            filter=name,
                            alpha=alpha,
                            dt=dt,
                            duration=self.duration,
                            preview_horizon=horizon,
                            preview_step=self.preview_step,
                            options=dict(options),
                            **vehicle,
                        )
                        group.append(Run(run_id_of(params), params, path, self.name))
                    yield k, i, group


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a TOML sweep spec; road files are relative to its folder."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise SpecError(f"cannot read sweep spec {str(path)!r}: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"sweep spec {str(path)!r} is not valid TOML: {exc}") from None
    return parse_spec(data, base_dir=path.parent, default_name=path.stem, source=text)


def parse_spec(
    data: Mapping[str, Any],
    base_dir: str | Path = ".",
    default_name: str = "sweep",
    source: str = "",
) -> SweepSpec:
    """Validate a spec mapping (the parsed TOML) and build the :class:`SweepSpec`."""
    data = _table("the sweep spec", data)
    _check_keys("", data, TOP_KEYS)
    plant = data.get("plant")
    if plant not in PLANTS:
        raise SpecError(
            f"plant must be one of {list(PLANTS)}, got {plant!r}{did_you_mean(plant, PLANTS)}"
        )
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise SpecError(f"name must be a non-empty string, got {name!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise SpecError(f"description must be a string, got {description!r}")

    if plant == "lane-keeping":
        from prevlane.experiments.lane_keeping import FILTERS
        from prevlane.experiments.lane_keeping import LaneKeepingExperiment as Experiment
    else:
        from prevlane.experiments.exoskeleton import FILTERS
        from prevlane.experiments.exoskeleton import ExoskeletonExperiment as Experiment
    from prevlane.factory import check_filter_name

    # the experiment's defaults, filled in so that a default written out gives the same run
    default = {f.name: f.default for f in fields(Experiment)}

    grid = _table("grid", data.get("grid", {}))
    _check_keys("grid", grid, GRID_KEYS[plant])
    axes: dict[str, tuple[Any, ...]] = {}
    plants = _vehicle_axes(grid) if plant == "lane-keeping" else ({},)
    for key in GRID_KEYS[plant]:
        if key in VEHICLE_AXES:
            continue
        fallback = default[_GRID_FIELDS.get(key, key)]
        fallback = list(fallback) if isinstance(fallback, tuple) else [fallback]
        values = _values(f"grid.{key}", grid.get(key, fallback))
        if key == "filters":
            try:
                axes[key] = tuple(check_filter_name(v, FILTERS) for v in values)
            except ConfigurationError as exc:
                raise SpecError(f"grid.filters: {exc}") from None
        else:
            axes[key] = tuple(_number(f"grid.{key}", v) for v in values)
            if len(set(axes[key])) != len(axes[key]):
                raise SpecError(f"grid.{key} lists a value twice: {values!r}")

    duration = _number("duration", data["duration"]) if "duration" in data else default["duration"]
    preview_step = _number("preview_step", data.get("preview_step", default["preview_step"]))

    if plant == "lane-keeping":
        sources = (
            tuple(
                _road_table(f"road[{i}]", table, Path(base_dir))
                for i, table in enumerate(_tables("road", data["road"]))
            )
            if "road" in data
            else (RoadTable(generator=DEFAULT_ROAD),)
        )
    else:
        if "road" in data:
            raise SpecError(
                "road applies to plant = 'lane-keeping' only (the exoskeleton has no road)"
            )
        sources = ()

    options = (
        tuple(
            _options(plant, f"options[{i}]", table)
            for i, table in enumerate(_tables("options", data["options"]))
        )
        if "options" in data
        else (_options(plant, "options", {}),)
    )
    if len({canonical_json(o) for o in options}) != len(options):
        raise SpecError("[[options]] lists the same plant options twice")

    spec = SweepSpec(
        name=name,
        plant=plant,
        roads=sources,
        v0=axes.get("v0", ()),
        u_max=axes["u_max"],
        filters=axes["filters"],
        alpha=axes["alpha"],
        dt=axes["dt"],
        preview_horizon=axes["preview_horizon"],
        duration=duration,
        preview_step=preview_step,
        options=options,
        description=description,
        source=source,
        plants=plants,
    )
    if spec.n_runs > MAX_RUNS:
        raise SpecError(f"the spec expands to {spec.n_runs} runs (more than {MAX_RUNS})")
    _check_runs(spec)
    return spec


def _vehicle_axes(grid: Mapping[str, Any]) -> tuple[dict[str, Any], ...]:
    """The true plants of ``grid.plant`` x ``grid.vehicle`` x ``grid.friction`` x
    ``grid.model_margin`` x ``grid.curve_lateral_acceleration``: ``{}`` for ``linear`` (once,
    whatever the others list), else the id-bearing ``{"plant_model", "vehicle", "friction",
    "model_margin"}`` with the defaults of :mod:`prevlane.plants.vehicle` filled in, plus
    ``curve_lateral_acceleration`` (m/s^2) when not ``"none"``. A bad value raises
    :class:`SpecError` naming its key; any of those axes without a CommonRoad plant too."""
    from prevlane.experiments.vehicle_study import PLANTS as VEHICLE_PLANTS
    from prevlane.experiments.vehicle_study import (
        parse_curve_lateral_acceleration,
        parse_model_margin,
    )

    from prevlane.plants.vehicle import (
        DEFAULT_FRICTION,
        DEFAULT_VEHICLE,
        MODELS,
        check_friction,
        check_vehicle,
    )

    def checked(key: str, check: Any, fallback: Any) -> list[Any]:
        values = _values(f"grid.{key}", grid.get(key, [fallback]))
        try:
            return [check(v, f"grid.{key}") for v in values]
        except ConfigurationError as exc:
            raise SpecError(str(exc), field=f"grid.{key}") from None

    def model(value: Any, where: str) -> str:
        if isinstance(value, str) and value in VEHICLE_PLANTS:
            return value
        raise SpecError(
            f"{where} must be one of {', '.join(VEHICLE_PLANTS)}, got {_show(value)}"
            f"{did_you_mean(value, VEHICLE_PLANTS)}",
            field=where,
        )

    def curve(value: Any, where: str) -> float | None:
        return None if value == "none" else parse_curve_lateral_acceleration(value, where)

    models = checked("plant", model, "linear")
    vehicles = checked("vehicle", check_vehicle, DEFAULT_VEHICLE)
    frictions = checked("friction", check_friction, DEFAULT_FRICTION)
    margins = checked("model_margin", parse_model_margin, "none")
    curves = checked("curve_lateral_acceleration", curve, "none")
    if all(m == "linear" for m in models):
        given = [key for key in VEHICLE_AXES[1:] if key in grid]
        if given:
            raise SpecError(
                f"grid.{given[0]} needs a CommonRoad grid.plant ({' or '.join(MODELS)}), got "
                f"grid.plant = {_show(models if 'plant' in grid else 'linear')}",
                field=f"grid.{given[0]}",
            )
    out: list[dict[str, Any]] = []
    for name in models:
        if name == "linear":
            out.append({})
            continue
        for vehicle, friction, margin, a_lat in product(vehicles, frictions, margins, curves):
            axes = {
                "plant_model": name,
                "vehicle": vehicle,
                "friction": friction,
                "model_margin": margin,
            }
            if a_lat is not None:  # constant speed keeps the run ids of specs without the axis
                axes["curve_lateral_acceleration"] = a_lat
            out.append(axes)
    return tuple(out)


def _road_table(where: str, table: Mapping[str, Any], base_dir: Path) -> RoadTable:
    from prevlane.roads import UnknownGeneratorError
    from prevlane.roads.generators import generator_name, generator_parameters, takes_seed

    _check_keys(where, table, ROAD_KEYS)
    if ("files" in table) == ("generator" in table):
        raise SpecError(
            f"{where}: give either generator (with seeds/params) or files, got keys {list(table)}"
        )
    if "files" in table:
        extra = [k for k in ("seeds", "params") if k in table]
        if extra:
            raise SpecError(f"{where}: {extra} apply to a generator, not to road files")
        files = table["files"]
        if isinstance(files, str):
            files = [files]
        if not isinstance(files, list) or not files or not all(isinstance(f, str) for f in files):
            raise SpecError(f"{where}.files must be a non-empty list of paths, got {files!r}")
        found: list[tuple[str, str, str]] = []
        for pattern in files:
            full = base_dir / pattern
            matches = sorted(glob.glob(str(full))) if glob.has_magic(pattern) else [str(full)]
            if not matches:
                raise SpecError(
                    f"{where}.files: {pattern!r} matches no file (relative to {str(base_dir)!r})"
                )
            for match in matches:
                p = Path(match)
                try:
                    sha = hashlib.sha256(p.read_bytes()).hexdigest()
                except OSError as exc:
                    raise SpecError(
                        f"{where}.files: cannot read road file {match!r}: {exc.strerror}"
                    ) from None
                try:
                    shown = str(p.resolve().relative_to(base_dir.resolve()))
                except ValueError:
                    shown = str(p)
                found.append((shown, str(p.resolve()), sha))
        if len({f[0] for f in found}) != len(found):
            raise SpecError(f"{where}.files lists the same road file twice")
        return RoadTable(files=tuple(found))

    try:
        key = generator_name(table["generator"])
    except UnknownGeneratorError as exc:
        raise SpecError(f"{where}.generator: {exc}") from None
    random = takes_seed(key)
    params = None
    if "params" in table:
        params = _plain(_table(f"{where}.params", table["params"]))
        _check_keys(f"{where}.params", params, generator_parameters(key))
        _check_finite(f"{where}.params", params)
    if random:
        if "seeds" not in table:
            raise SpecError(
                f"{where}: road generator {key!r} is random and needs seeds "
                "(a list of ints or {start = 0, count = N})"
            )
        seeds: tuple[int | None, ...] = _seeds(f"{where}.seeds", table["seeds"])
    else:
        if "seeds" in table:
            raise SpecError(
                f"{where}.seeds: road generator {key!r} is deterministic and takes no seeds"
            )
        seeds = (None,)
    return RoadTable(generator=key, seeds=seeds, params=params)


def _seeds(where: str, value: Any) -> tuple[int, ...]:
    def seed(v: Any, name: str) -> int:
        return integer(name, v, minimum=0, error=SpecError)

    if isinstance(value, Mapping):
        _check_keys(where, value, SEED_RANGE_KEYS)
        start = seed(value.get("start", 0), f"{where}.start")
        if "count" not in value:
            raise SpecError(f"{where} needs count (number of seeds), got {dict(value)!r}")
        count = integer(f"{where}.count", value["count"], minimum=1, error=SpecError)
        return tuple(range(start, start + count))
    if isinstance(value, numbers.Integral) and not isinstance(value, bool):
        return (seed(value, where),)
    if not isinstance(value, list) or not value:
        raise SpecError(
            f"{where} must be a list of ints >= 0 or {{start = 0, count = N}}, got {value!r}"
        )
    seeds = tuple(seed(v, f"{where}[{i}]") for i, v in enumerate(value))
    if len(set(seeds)) != len(seeds):
        raise SpecError(f"{where} lists a seed twice: {list(value)!r}")
    return seeds


def _options(plant: str, where: str, table: Mapping[str, Any]) -> dict[str, Any]:
    """Plant options with defaults filled in (so the run id ignores how they were written)."""
    _check_keys(where, table, OPTION_KEYS[plant])
    if plant == "lane-keeping":
        from prevlane.controllers.f0_bound import DEFAULT_F0_BOUND, parse_f0_bound
        from prevlane.controllers.lqr import LqrWeights

        try:
            f0_bound = parse_f0_bound(table.get("f0_bound", DEFAULT_F0_BOUND))
        except ConfigurationError as exc:
            raise SpecError(f"{where}.f0_bound: {exc}") from None
        lqr = _table(f"{where}.lqr", table.get("lqr", {}))
        _check_keys(f"{where}.lqr", lqr, LQR_KEYS)
        try:
            weights = LqrWeights(
                **{k: tuple(v) if isinstance(v, list) else v for k, v in lqr.items()}
            )
        except (ConfigurationError, TypeError) as exc:
            raise SpecError(f"{where}.lqr: {exc}") from None
        out: dict[str, Any] = {
            "f0_bound": f0_bound,
            "lqr": {"q": [float(v) for v in weights.q], "r": float(weights.r)},
        }
        for key in ("nu_max", "r_max"):
            out[key] = _number(f"{where}.{key}", table[key]) if key in table else None
        rescue_time = table.get("rescue_time", True)
        if not isinstance(rescue_time, bool):
            raise SpecError(f"{where}.rescue_time must be true or false, got {_show(rescue_time)}")
        if not rescue_time:  # only when off, so the default keeps the run ids as they were
            out["rescue_time"] = False
        out.update(_knowledge(where, table))
        return out
    from prevlane.plants import exoskeleton as exo

    edot = table.get("edot_max", exo.EDOT_MAX)
    edot_max = None if edot == "derived" else _number(f"{where}.edot_max", edot)
    tau = table.get("tau_amplitude", exo.TAU_AMPLITUDE)
    return {"edot_max": edot_max, "tau_amplitude": _number(f"{where}.tau_amplitude", tau)}


def _knowledge(where: str, table: Mapping[str, Any]) -> dict[str, Any]:
    """The options of :data:`KNOWLEDGE_OPTIONS` that are given (finite numbers; the experiment
    checks what is allowed), so that a spec without them keeps its run ids."""
    out: dict[str, Any] = {}
    for key in ("curvature_bound", "input_delay"):
        if key in table:
            out[key] = _number(f"{where}.{key}", table[key])
    if "preview_error" in table:
        value = table["preview_error"]
        values = value if isinstance(value, list) else [value]
        if not 1 <= len(values) <= 2:
            raise SpecError(
                f"{where}.preview_error must be E0 or [E0, E1] (1/m, 1/m per s), got {_show(value)}"
            )
        out["preview_error"] = [_number(f"{where}.preview_error", v) for v in values]
    if "preview_error_seed" in table:
        out["preview_error_seed"] = integer(
            f"{where}.preview_error_seed", table["preview_error_seed"], minimum=0, error=SpecError
        )
    return out


# -- every run checked by its experiment -----------------------------------------------------------


def _check_runs(spec: SweepSpec) -> None:
    """Build (not run) the experiment of every group of runs, as the workers will; a parameter
    the experiment rejects raises :class:`SpecError` naming its TOML key(s)."""
    from prevlane.experiments.sweep.worker import build_experiment

    for k, i, group in spec.groups():
        try:
            build_experiment(group)
        except (TypeError, ValueError) as exc:  # ConfigurationError, or a value of a wrong type
            raise SpecError(_located(spec, k, i, group, exc)) from None


def _show(value: Any) -> str:
    """A parameter value as written in TOML."""
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_show(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{key} = {_show(v)}" for key, v in value.items()) + "}"
    return str(value)


def _located(spec: SweepSpec, k: int, i: int | None, group: list[Run], exc: Exception) -> str:
    """``TOML key = value`` of the parameters that ``exc`` names, then its message (one line).

    The experiment names its parameters (``v0``, ``preview_step``, a road generator's
    ``radius``, ...); each is mapped to where the spec gives it, and an error of the road
    (:class:`roads.RoadError`) names the road too. A message that names none of them gets every
    parameter of the group.
    """
    from prevlane.roads.errors import RoadError

    p = group[0].params
    road: dict[str, str] = {}
    if i is not None and p["road_file"] is not None:
        road["road_file"] = f"road[{i}].files = {_show(p['road_file'])}"
    elif i is not None:
        road["road"] = f"road[{i}].generator = {_show(p['road'])}"
        if p["road_seed"] is not None:
            road["road_seed"] = f"road[{i}].seeds (seed {p['road_seed']})"
    where = dict(road)
    if i is not None:
        for name, value in (p["road_params"] or {}).items():
            where[name] = f"road[{i}].params.{name} = {_show(value)}"
    if "v0" in p:
        where["v0"] = f"grid.v0 = {_show(p['v0'])}"
    where["dt"] = f"grid.dt = {_show(p['dt'])}"
    where["preview_horizon"] = f"grid.preview_horizon = {_show(p['preview_horizon'])}"
    where["alpha"] = f"grid.alpha = {_show(p['alpha'])}"
    where["u_max"] = f"grid.u_max = {_show(list(spec.u_max))}"
    where["filters"] = f"grid.filters = {_show(list(spec.filters))}"
    where["preview_step"] = f"preview_step = {_show(p['preview_step'])}"
    where["duration"] = (
        "duration (omitted: road length / v0)"
        if p["duration"] is None
        else f"duration = {_show(p['duration'])}"
    )
    for name, value in p["options"].items():
        if value is not None:
            where[name] = f"options[{k}].{name} = {_show(value)}"
    message = " ".join(str(exc).split())
    named = [name for name in where if re.search(rf"(?<![\w.]){re.escape(name)}(?!\w)", message)]
    if isinstance(exc, RoadError):
        if exc.field in where and exc.field not in named:
            named.append(exc.field)
        named = list(road) + [name for name in named if name not in road]
    texts = [where[name] for name in named] or list(where.values())
    return f"{', '.join(texts)}: {message}"
