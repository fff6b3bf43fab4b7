"""highway-env lanes built from a ``roads.Road`` (:mod:`prevlane.envs.lanes`)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from highway_env.road.lane import lane_from_config
from hypothesis import given, settings
from hypothesis import strategies as st
from prevlane.roads import CurvatureProfile, Road, make_road

from prevlane.envs.lanes import (
    END,
    START,
    RoadLane,
    highway_lane_id,
    road_lane_index,
    road_network,
    to_world,
)

S_CURVE = make_road(
    "s-curve",
    radius=80.0,
    angle=1.0,
    transition_length=40.0,
    lead_in=40.0,
    lead_out=100.0,
    n_lanes=3,
)


def hairpin(radius: float = 5.0, straight: float = 40.0) -> Road:
    """Out and back: a straight, a half turn of ``radius`` and a straight back, 2 R apart."""
    arc = math.pi * radius - 4.0  # 2 m clothoids each side turn by 2 m / (2 R)
    s = [
        0.0,
        straight,
        straight + 4.0,
        straight + 4.0 + arc,
        straight + 8.0 + arc,
        2 * straight + 8.0 + arc,
    ]
    k = 1.0 / radius
    return Road(CurvatureProfile(s, [0.0, 0.0, k, k, 0.0, 0.0]), n_lanes=1)


def test_frame_and_sign_conventions() -> None:
    """World = (x, -y); the lane's lateral coordinate is positive to the right of travel."""
    lane = RoadLane(S_CURVE, offset=0.0)
    s = 150.0
    x, y = S_CURVE.position(s, 0.5)  # 0.5 m to the left in the road frame
    np.testing.assert_allclose(lane.position(s, -0.5), to_world(x, y), atol=1e-12)
    assert lane.heading_at(s) == pytest.approx(-S_CURVE.heading(s))
    assert lane.width_at(s) == S_CURVE.lane_width
    long, lat = lane.local_coordinates(np.array(to_world(x, y)))
    assert long == pytest.approx(s, abs=1e-9) and lat == pytest.approx(-0.5, abs=1e-9)
    # moving along the heading increases s
    heading = lane.heading_at(s)
    ahead = lane.position(s, 0.0) + 0.5 * np.array([math.cos(heading), math.sin(heading)])
    assert lane.local_coordinates(ahead)[0] == pytest.approx(s + 0.5, abs=1e-3)


@settings(max_examples=60, deadline=None)
@given(
    s=st.floats(-30.0, 410.0),
    lateral=st.floats(-1.7, 1.7),
    lane_index=st.integers(0, 2),
)
def test_round_trip(s: float, lateral: float, lane_index: int) -> None:
    lane = RoadLane(S_CURVE, offset=S_CURVE.lane_offset(lane_index))
    position = lane.position(s, lateral)
    long, lat = lane.local_coordinates(position)
    assert long == pytest.approx(s, abs=1e-7)
    assert lat == pytest.approx(lateral, abs=1e-7)


def test_lanes_continue_straight_past_both_ends() -> None:
    lane = RoadLane(S_CURVE, offset=0.0)
    L = S_CURVE.length
    for base, sign in ((0.0, -1.0), (L, 1.0)):
        p0 = lane.position(base, 0.0)
        heading = lane.heading_at(base)
        for d in (10.0, 50.0):
            expected = p0 + sign * d * np.array([math.cos(heading), math.sin(heading)])
            np.testing.assert_allclose(lane.position(base + sign * d, 0.0), expected, atol=1e-9)
            assert lane.heading_at(base + sign * d) == pytest.approx(heading)
    assert lane.on_lane(lane.position(L + 2.0, 0.0))


def test_network_lane_ids_and_closest_lane() -> None:
    net = road_network(S_CURVE)
    lanes = net.graph[START][END]
    assert len(lanes) == 3
    # ids increase to the right: id 0 is the leftmost road lane (index 2)
    assert [road_lane_index(S_CURVE, i) for i in range(3)] == [2, 1, 0]
    assert highway_lane_id(S_CURVE, 0) == 2
    for i in range(3):
        lane = net.get_lane((START, END, highway_lane_id(S_CURVE, i)))
        assert lane.offset == pytest.approx(S_CURVE.lane_offset(i))
        point = lane.position(200.0, 0.3)
        assert net.get_closest_lane_index(point, lane.heading_at(200.0))[2] == (
            highway_lane_id(S_CURVE, i)
        )
    # the neighbour to the right of the leftmost lane is lane id 1
    assert net.side_lanes((START, END, 0)) == [(START, END, 1)]


def test_to_config_round_trip() -> None:
    lane = RoadLane(S_CURVE, offset=3.5, speed_limit=25.0)
    config = lane.to_config()
    assert config["class_path"].endswith("RoadLane")
    copy = lane_from_config(config)
    assert isinstance(copy, RoadLane) and copy.road == S_CURVE
    np.testing.assert_allclose(copy.position(123.0, 0.4), lane.position(123.0, 0.4), atol=1e-12)
    assert copy.speed_limit == 25.0 and copy.width == lane.width


def test_hint_keeps_the_branch_on_a_road_that_comes_back() -> None:
    """Hairpin, branches 10 m apart: 6 m left of the outbound branch is closer to the return
    branch; with a hint the foot point stays on the outbound branch."""
    road = hairpin(radius=5.0)
    lane = RoadLane(road)
    s_out = 20.0
    point = lane.position(s_out, -6.0)  # 6 m to the left (lateral is positive to the right)
    s_global, _ = lane.local_coordinates(point.copy())  # new array: global search
    assert s_global > road.length - 40.0  # the return branch
    s_hint, lat_hint = lane.local_coordinates(point, s_hint=s_out + 1.0)
    assert s_hint == pytest.approx(s_out, abs=1e-7) and lat_hint == pytest.approx(-6.0, abs=1e-7)


def test_projection_cache_tracks_a_moving_point() -> None:
    """A vehicle's position array is tracked along the road from its last foot point."""
    road = hairpin(radius=5.0)
    lane = RoadLane(road)
    position = lane.position(5.0, -3.0)  # 3 m left of the outbound branch, 7 m from the return
    long, lat = lane.local_coordinates(position)
    assert long == pytest.approx(5.0, abs=1e-6)
    # drift further left (closer to the return branch), then drive along
    path = [(5.0, -3.0 - 0.25 * i) for i in range(13)] + [(s, -6.0) for s in range(6, 36)]
    for s, offset in path:
        position[:] = lane.position(s, offset)
        long, lat = lane.local_coordinates(position)
        assert long == pytest.approx(s, abs=1e-6) and lat == pytest.approx(offset, abs=1e-6)
    # the same point again is answered from the cache; a fresh array gets the global answer
    assert lane.local_coordinates(position) == (long, lat)
    assert lane.local_coordinates(position.copy())[0] > road.length - 40.0
