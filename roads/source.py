"""Where the road of a lane-keeping run comes from: a generator, a road file or a :class:`Road`.

:class:`RoadSource` holds the four road keys of :class:`experiments.lane_keeping.
LaneKeepingExperiment` and :class:`prevlane.envs.LaneKeepingConfig` (``road``, ``road_seed``,
``road_params``, ``road_file``), checks them once, and builds the road.

>>> RoadSource().build().length
380.0
>>> RoadSource("random", road_params={"length": 500.0}).random
True
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

from prevlane.roads.defaults import DEFAULT_ROAD, ROAD_DEFAULTS
from prevlane.roads.generators import ROAD_GENERATORS, generator_name, make_road, takes_seed
from prevlane.roads.geometry import Road
from prevlane.roads.io import load_road

from prevlane._validation import _describe, integer
from prevlane.errors import ConfigurationError

__all__ = ["RoadSource"]


@dataclass(frozen=True)
class RoadSource:
    """A road by generator, file or instance (validated, frozen).

    ``road``: a generator name of :data:`~roads.ROAD_GENERATORS` (matched as
    :func:`~roads.generators.generator_name` does and stored under its registered name; None:
    :data:`~roads.defaults.DEFAULT_ROAD`) or a :class:`~roads.Road`. ``road_seed``: the seed (an
    int >= 0) of a random generator; a deterministic one takes none and ignores it (the
    experiment rejects it), and a random one without it is built from the seed given to
    :meth:`build`. ``road_params``: the generator's parameters (None: its
    :data:`~roads.defaults.ROAD_DEFAULTS`), checked by :func:`~roads.make_road` when the road is
    built. ``road_file``: a JSON road file (:func:`~roads.load_road`); then ``road``,
    ``road_seed`` and ``road_params`` must be unset, as with a Road instance.

    A bad key raises :class:`~prevlane.errors.ConfigurationError` (an unknown generator:
    :class:`~roads.UnknownGeneratorError`) naming it.
    """

    road: str | Road | None = None
    road_seed: int | None = None
    road_params: Mapping[str, Any] | None = None
    road_file: str | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if self.road_seed is not None:
            set_(self, "road_seed", integer("road_seed", self.road_seed, minimum=0))
        if self.road_params is not None:
            if not isinstance(self.road_params, Mapping):
                raise ConfigurationError(
                    f"road_params must be a mapping of generator parameters, got "
                    f"{_describe(self.road_params)}",
                    field="road_params",
                )
            set_(self, "road_params", MappingProxyType(dict(self.road_params)))
        if self.road_file is not None:
            if not isinstance(self.road_file, str | os.PathLike):
                raise ConfigurationError(
                    f"road_file must be a path, got {_describe(self.road_file)}",
                    field="road_file",
                )
            set_(self, "road_file", os.fspath(self.road_file))
            if self.road_seed is not None:
                raise ConfigurationError(
                    f"road_seed ({self.road_seed!r}) does not apply to a road file "
                    f"(road_file={self.road_file!r}): a road file is not random",
                    field="road_seed",
                )
            if self.road is not None or self.road_params:
                raise ConfigurationError(
                    f"give either road_file or road/road_params, not both (got "
                    f"road_file={self.road_file!r}, road={self.road!r}, "
                    f"road_params={self.road_params!r})",
                    field="road_file",
                )
        elif isinstance(self.road, Road):
            if self.road_seed is not None or self.road_params is not None:
                raise ConfigurationError(
                    "road is a roads.Road instance: leave road_seed and road_params unset",
                    field="road",
                )
        elif self.road is None:
            set_(self, "road", DEFAULT_ROAD)
        elif isinstance(self.road, str):
            set_(self, "road", generator_name(self.road))
        else:
            raise ConfigurationError(
                f"road must be a generator name ({sorted(ROAD_GENERATORS)}) or a roads.Road, got "
                f"{_describe(self.road)}",
                field="road",
            )

    @property
    def generator(self) -> str | None:
        """The generator's registered name; None for a road file or a Road instance."""
        return self.road if isinstance(self.road, str) else None

    @property
    def random(self) -> bool:
        """True for a random generator (it takes a seed)."""
        return self.generator is not None and takes_seed(self.generator)

    @property
    def varies(self) -> bool:
        """True for a random generator without ``road_seed``: each :meth:`build` seed gives
        another road."""
        return self.random and self.road_seed is None

    @property
    def kwargs(self) -> dict[str, Any]:
        """The generator parameters passed to :func:`~roads.make_road` (empty for a road file or
        a Road instance)."""
        if self.generator is None:
            return {}
        if self.road_params is not None:
            return dict(self.road_params)
        return dict(ROAD_DEFAULTS.get(self.generator, {}))

    def build(self, seed: int | None = None) -> Road:
        """The road: the Road instance, the loaded file, or the generated road (a random one
        with ``road_seed``, else with ``seed``; a random road with neither raises
        :class:`~roads.RoadParameterError` naming ``seed``)."""
        if isinstance(self.road, Road):
            return self.road
        if self.road_file is not None:
            return load_road(self.road_file)
        if not self.random:
            return make_road(self.road, **self.kwargs)
        return make_road(
            self.road, seed=self.road_seed if self.road_seed is not None else seed, **self.kwargs
        )

    def label(self, road: Road) -> str:
        """A short description of the source of ``road`` (built from it) for headers."""
        if self.road_file is not None:
            return f"file {self.road_file} ({road.name or Path(self.road_file).name})"
        if self.generator is None:
            return f"road {road.name or 'given as a Road'}"
        seed = "" if self.road_seed is None else f", seed {self.road_seed}"
        params = ", ".join(
            f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in self.kwargs.items()
        )
        return f"{self.road}{seed}" + (f" ({params})" if params else "")
