"""JSON road files.

A road file holds one JSON object::

    {
      "s": [0.0, 50.0, 120.0, ...],          # knots (m), required
      "kappa": [0.0, 0.0, 0.005, ...],       # curvature at the knots (1/m), required
      "start": {"x": 0.0, "y": 0.0, "heading": 0.0},   # optional: m, m, rad (all three keys)
      "lane_width": 3.5,                      # optional (m)
      "n_lanes": 1,                           # optional
      "name": "my road"                       # optional
    }

Floats are written with ``repr`` precision, so ``road_from_dict(road_to_dict(road)) == road``
and :func:`load_road` of :func:`save_road` give back an equal road. Errors are
:class:`~roads.errors.RoadFileError` naming the field (``error.field``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from prevlane.roads._checks import describe
from prevlane.roads.errors import RoadError, RoadFileError
from prevlane.roads.geometry import Road
from prevlane.roads.profile import CurvatureProfile

from prevlane._validation import finite_float, reject_unknown_keys

__all__ = ["ROAD_FILE_KEYS", "load_road", "road_from_dict", "road_to_dict", "save_road"]

#: Keys allowed at the top level of a road file.
ROAD_FILE_KEYS = ("s", "kappa", "start", "lane_width", "n_lanes", "name")
_START_KEYS = ("x", "y", "heading")
_FILE_FIELD = {"x0": "start.x", "y0": "start.y", "heading0": "start.heading"}


def road_to_dict(road: Road) -> dict[str, Any]:
    """The JSON-ready mapping of ``road`` (``name`` only when it is set)."""
    if not isinstance(road, Road):
        raise RoadFileError(f"road must be a Road, got {type(road).__name__}")
    data: dict[str, Any] = {
        "s": road.profile.s.tolist(),
        "kappa": road.profile.kappa.tolist(),
        "start": {"x": road.x0, "y": road.y0, "heading": road.heading0},
        "lane_width": road.lane_width,
        "n_lanes": road.n_lanes,
    }
    if road.name is not None:
        data["name"] = road.name
    return data


#: An entry of the knots or curvatures (the profile takes arrays, which may hold bools).
_number = partial(finite_float, error=RoadFileError)


def _numbers(field: str, value: Any) -> list[float]:
    if not isinstance(value, list | tuple) and not (
        isinstance(value, np.ndarray) and value.ndim == 1
    ):
        raise RoadFileError(
            f"{field} must be a list of numbers, got {describe(value)}", field=field
        )
    return [_number(f"{field}[{i}]", v) for i, v in enumerate(value)]


def road_from_dict(data: Mapping[str, Any]) -> Road:
    """Build a :class:`Road` from a mapping in the road-file format (see the module docstring)."""
    if not isinstance(data, Mapping):
        raise RoadFileError(
            f"a road must be a JSON object (mapping) with keys {list(ROAD_FILE_KEYS)}, "
            f"got {type(data).__name__}"
        )
    reject_unknown_keys("a road", data, ROAD_FILE_KEYS, error=RoadFileError)
    for key in ("s", "kappa"):
        if key not in data:
            raise RoadFileError(f"road is missing the required field {key!r}", field=key)
    s = _numbers("s", data["s"])
    kappa = _numbers("kappa", data["kappa"])
    if len(s) != len(kappa):
        raise RoadFileError(
            f"kappa must have one value per knot of s, got len(s) = {len(s)} and "
            f"len(kappa) = {len(kappa)}",
            field="kappa",
        )
    options: dict[str, Any] = {}
    if "start" in data:
        start = data["start"]
        if not isinstance(start, Mapping):
            raise RoadFileError(
                f"start must be an object with keys {list(_START_KEYS)}, got {describe(start)}",
                field="start",
            )
        reject_unknown_keys("start", start, _START_KEYS, prefix="start.", error=RoadFileError)
        for key, option in zip(_START_KEYS, ("x0", "y0", "heading0"), strict=True):
            if key not in start:
                raise RoadFileError(
                    f"start is missing the field 'start.{key}' (start needs {list(_START_KEYS)})",
                    field=f"start.{key}",
                )
            options[option] = start[key]
    # lane_width, n_lanes and name as they are: the Road checks them (errors name the field)
    options.update({key: data[key] for key in ("lane_width", "n_lanes", "name") if key in data})
    try:
        return Road(CurvatureProfile(s, kappa), **options)
    except RoadError as exc:
        field = _FILE_FIELD.get(exc.field or "", exc.field)
        raise RoadFileError(f"invalid road field {field!r}: {exc}", field=field) from exc


def _reject_constant(token: str) -> float:
    raise RoadFileError(f"road files must not contain {token} (not valid JSON)", field=None)


def load_road(path: str | os.PathLike[str]) -> Road:
    """Read a road file (JSON, see the module docstring). Errors name the path and the field."""
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    try:
        data = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise RoadFileError(
            f"{path}: not a valid JSON road file: {exc.msg} at line {exc.lineno}, "
            f"column {exc.colno}"
        ) from exc
    except RoadFileError as exc:
        raise RoadFileError(f"{path}: {exc}", field=exc.field) from exc
    try:
        return road_from_dict(data)
    except RoadFileError as exc:
        raise RoadFileError(f"{path}: {exc}", field=exc.field) from exc


def save_road(road: Road, path: str | os.PathLike[str]) -> Path:
    """Write ``road`` as a JSON road file at ``path`` (overwritten); returns the path."""
    path = Path(path)
    text = json.dumps(road_to_dict(road), indent=2, allow_nan=False)
    path.write_text(text + "\n", encoding="utf-8")
    return path
