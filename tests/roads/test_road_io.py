"""JSON road files: exact round trips and errors that name the field."""

from __future__ import annotations

import json

import numpy as np
import pytest
from prevlane.roads import (
    ROAD_FILE_KEYS,
    CurvatureProfile,
    Road,
    RoadFileError,
    load_road,
    random_road,
    road_from_dict,
    road_to_dict,
    save_road,
)

ROAD = random_road(
    2500.0, seed=123, x0=1 / 3, y0=-2e-7, heading0=-2.1, lane_width=3.25, n_lanes=3, name="t ü"
)


def test_dict_round_trip_is_exact():
    data = road_to_dict(ROAD)
    assert list(data) == ["s", "kappa", "start", "lane_width", "n_lanes", "name"]
    back = road_from_dict(json.loads(json.dumps(data)))
    assert back == ROAD
    assert back.profile.kappa.tobytes() == ROAD.profile.kappa.tobytes()
    assert back.position(1000.0, 1.0) == ROAD.position(1000.0, 1.0)


def test_file_round_trip_is_exact(tmp_path):
    path = save_road(ROAD, tmp_path / "road.json")
    back = load_road(path)
    assert back == ROAD
    assert back.profile.s.tobytes() == ROAD.profile.s.tobytes()
    assert (back.x0, back.y0, back.heading0) == (ROAD.x0, ROAD.y0, ROAD.heading0)
    assert json.loads(path.read_text(encoding="utf-8"))["start"]["x"] == 1 / 3


def test_minimal_file_uses_defaults(tmp_path):
    path = tmp_path / "minimal.json"
    path.write_text('{"s": [0, 10.5], "kappa": [0, 0.01]}', encoding="utf-8")
    road = load_road(str(path))
    assert road == Road(CurvatureProfile([0.0, 10.5], [0.0, 0.01]))
    assert "name" not in road_to_dict(road)


BASE = {"s": [0.0, 10.0, 20.0], "kappa": [0.0, 0.01, 0.0]}


def _without(key):
    return {k: v for k, v in BASE.items() if k != key}


@pytest.mark.parametrize(
    ("data", "field", "fragment"),
    [
        (_without("kappa"), "kappa", "missing"),
        (_without("s"), "s", "missing"),
        ({**BASE, "kappa": [0.0, 0.01]}, "kappa", "len(kappa) = 2"),
        ({**BASE, "s": [0.0, 10.0, 10.0]}, "s", "strictly increasing"),
        ({**BASE, "s": [1.0, 10.0, 20.0]}, "s", "start at 0"),
        ({**BASE, "s": [0.0, "10", 20.0]}, "s[1]", "number"),
        ({**BASE, "kappa": 0.01}, "kappa", "list"),
        ({**BASE, "kapa": [0.0]}, "kapa", "did you mean 'kappa'"),
        ({**BASE, "start": {"x": 0.0, "y": 0.0}}, "start.heading", "missing"),
        ({**BASE, "start": {"x": 0, "y": 0, "heading": 0, "z": 1}}, "start.z", "valid keys"),
        ({**BASE, "start": [0.0, 0.0, 0.0]}, "start", "object"),
        ({**BASE, "start": {"x": "a", "y": 0, "heading": 0}}, "start.x", "number"),
        ({**BASE, "lane_width": -3.5}, "lane_width", "> 0"),
        ({**BASE, "lane_width": True}, "lane_width", "number"),
        ({**BASE, "n_lanes": 1.5}, "n_lanes", "integer"),
        ({**BASE, "n_lanes": 0}, "n_lanes", "integer >= 1"),
        ({**BASE, "name": 5}, "name", "string"),
    ],
)
def test_malformed_road_files_name_the_field(tmp_path, data, field, fragment):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data), encoding="utf-8")
    with pytest.raises(RoadFileError) as info:
        load_road(path)
    message = str(info.value)
    assert info.value.field == field
    assert repr(field) in message or f"{field} " in message
    assert fragment in message
    assert str(path) in message
    with pytest.raises(RoadFileError) as direct:
        road_from_dict(data)
    assert direct.value.field == field


def test_unknown_keys_list_the_valid_ones():
    with pytest.raises(RoadFileError) as info:
        road_from_dict({**BASE, "colour": "red"})
    assert "'colour'" in str(info.value)
    assert str(list(ROAD_FILE_KEYS)) in str(info.value)


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("{not json", "not a valid JSON road file"),
        ("", "not a valid JSON road file"),
        ('{"s": [0, 1], "kappa": [0, NaN]}', "NaN"),
        ("[1, 2]", "JSON object"),
    ],
)
def test_files_that_are_not_road_json(tmp_path, text, fragment):
    path = tmp_path / "bad.json"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(RoadFileError, match=fragment) as info:
        load_road(path)
    assert str(path) in str(info.value)


def test_missing_file_and_wrong_type():
    with pytest.raises(FileNotFoundError):
        load_road("/nonexistent/road.json")
    with pytest.raises(RoadFileError, match="must be a Road"):
        road_to_dict({"s": [0, 1]})  # type: ignore[arg-type]
    np.testing.assert_array_equal(road_from_dict(BASE).profile.kappa, BASE["kappa"])
