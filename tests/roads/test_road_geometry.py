"""Road geometry: positions against closed forms and an ODE oracle, projection round trips."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from prevlane.roads import CurvatureProfile, Road, RoadParameterError, random_road, s_curve
from scipy.integrate import solve_ivp
from scipy.special import fresnel


def _circle(kappa, s, lateral, x0, y0, h0):
    """Closed form of the circle of curvature kappa (any sign) from pose (x0, y0, h0)."""
    cx, cy = x0 - np.sin(h0) / kappa, y0 + np.cos(h0) / kappa
    h = h0 + kappa * s
    r = 1.0 / kappa - lateral
    return cx + r * np.sin(h), cy - r * np.cos(h)


@pytest.mark.parametrize(
    ("radius", "sign", "pose"),
    [(50.0, 1.0, (0.0, 0.0, 0.0)), (12.0, -1.0, (100.0, -30.0, 2.0)), (800.0, 1.0, (5.0, 7.0, -1))],
)
def test_circle_matches_closed_form(radius, sign, pose):
    kappa = sign / radius
    length = 3.0 * 2.0 * np.pi * radius  # three full turns: tests accumulation along the table
    road = Road(CurvatureProfile([0.0, length], [kappa, kappa]), *pose)
    s = np.linspace(0.0, length, 20_001)
    for lateral in (0.0, 3.0, -2.5):
        x, y = road.position(s, lateral)
        xe, ye = _circle(kappa, s, lateral, *pose)
        assert np.max(np.hypot(x - xe, y - ye)) < 1e-6
    np.testing.assert_allclose(road.heading(s), pose[2] + kappa * s, rtol=0, atol=1e-12)
    np.testing.assert_allclose(road.curvature(s), kappa, rtol=0, atol=0)


@pytest.mark.parametrize(
    ("rate", "length", "pose"),
    [(1e-3, 100.0, (0.0, 0.0, 0.0)), (-4e-3, 100.0, (3.0, -4.0, 0.7)), (2e-5, 1500.0, (0, 0, 3))],
)
def test_clothoid_matches_fresnel(rate, length, pose):
    # kappa = rate * s from 0: heading rate * s^2 / 2 (up to 20 rad here), Fresnel integrals.
    road = Road(CurvatureProfile([0.0, length], [0.0, rate * length]), *pose)
    s = np.linspace(0.0, length, 20_001)
    scale = np.sqrt(np.pi / abs(rate))
    fs, fc = fresnel(s / scale)
    u, v = scale * fc, np.sign(rate) * scale * fs  # clothoid in its own frame
    x0, y0, h0 = pose
    xe = x0 + u * np.cos(h0) - v * np.sin(h0)
    ye = y0 + u * np.sin(h0) + v * np.cos(h0)
    x, y = road.position(s)
    assert np.max(np.hypot(x - xe, y - ye)) < 1e-6
    np.testing.assert_allclose(road.heading(s), h0 + 0.5 * rate * s**2, rtol=0, atol=1e-11)


def test_general_profile_matches_ode_oracle():
    profile = CurvatureProfile(
        [0.0, 30.0, 70.0, 150.0, 190.0, 260.0, 300.0], [0.02, 0.0, 0.0, -0.03, -0.03, 0.01, 0.05]
    )
    road = Road(profile, 10.0, -5.0, 0.4)

    def rhs(s, z):
        return [np.cos(z[2]), np.sin(z[2]), np.interp(s, profile.s, profile.kappa)]

    z = [10.0, -5.0, 0.4]
    for a, b in zip(profile.s[:-1], profile.s[1:], strict=True):
        grid = np.linspace(a, b, 11)
        sol = solve_ivp(rhs, (a, b), z, method="DOP853", t_eval=grid, rtol=1e-13, atol=1e-12)
        x, y = road.position(grid)
        assert np.max(np.hypot(x - sol.y[0], y - sol.y[1])) < 1e-8
        np.testing.assert_allclose(road.heading(grid), sol.y[2], rtol=0, atol=1e-10)
        z = sol.y[:, -1]


def test_road_continues_straight_past_both_ends():
    kappa = 1.0 / 40.0
    road = Road(CurvatureProfile([0.0, 100.0], [kappa, kappa]), 1.0, 2.0, 0.5)
    xe, ye = _circle(kappa, 100.0, 0.0, 1.0, 2.0, 0.5)
    h_end = 0.5 + kappa * 100.0
    for d in (1e-9, 1.0, 250.0):
        x, y = road.position(100.0 + d)
        assert np.hypot(x - (xe + d * np.cos(h_end)), y - (ye + d * np.sin(h_end))) < 1e-9
        x, y = road.position(-d)
        assert np.hypot(x - (1.0 - d * np.cos(0.5)), y - (2.0 - d * np.sin(0.5))) < 1e-9
        assert road.heading(100.0 + d) == pytest.approx(h_end, abs=1e-14)
        assert road.heading(-d) == pytest.approx(0.5, abs=1e-14)
        assert road.curvature(100.0 + d) == 0.0
        assert road.curvature(-d) == 0.0
    x, y = road.position(100.0, 2.0)
    xo, yo = road.position(100.0 + 1e-12, 2.0)
    assert np.hypot(x - xo, y - yo) < 1e-9
    assert road.end_pose == pytest.approx((xe, ye, h_end), abs=1e-9)


def test_tangent_is_derivative_of_position():
    road = random_road(3000.0, seed=11, design_speed=10.0)
    s = np.linspace(-10.0, road.length + 10.0, 3001)
    h = 1e-4
    xp, yp = road.position(s + h)
    xm, ym = road.position(s - h)
    heading = road.heading(s)
    np.testing.assert_allclose((xp - xm) / (2 * h), np.cos(heading), atol=1e-6)
    np.testing.assert_allclose((yp - ym) / (2 * h), np.sin(heading), atol=1e-6)


def test_position_shapes_and_scalar_path_agree():
    road = s_curve()
    x, y = road.position(np.linspace(0.0, 300.0, 3)[:, None], np.array([-1.0, 0.0, 1.0, 2.0]))
    assert x.shape == y.shape == (3, 4)
    for i, s in enumerate(np.linspace(0.0, 300.0, 3)):
        for j, lat in enumerate([-1.0, 0.0, 1.0, 2.0]):
            xs, ys = road.position(s, lat)
            assert isinstance(xs, float)
            assert xs == pytest.approx(x[i, j], abs=1e-12)
            assert ys == pytest.approx(y[i, j], abs=1e-12)


# -- projection ----------------------------------------------------------------------------------

ARC = Road(CurvatureProfile([0.0, 120.0], [1 / 60.0, 1 / 60.0]), 2.0, 3.0, 1.0)  # 2 rad, R = 60
CLOTHOID = Road(CurvatureProfile([0.0, 60.0], [0.0, 0.06]), heading0=-0.3)  # R >= 16.7 m
S_CURVE = s_curve(radius=100.0, angle=0.6, transition_length=30.0, lead_in=20.0, lead_out=20.0)
RANDOM = random_road(4000.0, seed=5, design_speed=15.0)
NO_SELF_APPROACH = {"arc": ARC, "clothoid": CLOTHOID, "s-curve": S_CURVE}


def _check_round_trip(road, s, lateral, hint):
    x, y = road.position(s, lateral)
    s_p, lat_p = road.project(x, y, s_hint=hint)
    assert abs(s_p - s) <= 1e-9
    assert abs(lat_p - lateral) <= 1e-9
    xp, yp = road.position(s_p, lat_p)
    assert np.hypot(xp - x, yp - y) <= 1e-9


@pytest.mark.parametrize("name", sorted(NO_SELF_APPROACH))
@settings(max_examples=80, deadline=None)
@given(fraction=st.floats(-0.2, 1.2), lateral=st.floats(-8.0, 8.0))
def test_projection_round_trip_without_hint(name, fraction, lateral):
    road = NO_SELF_APPROACH[name]
    _check_round_trip(road, fraction * road.length, lateral, None)


@pytest.mark.parametrize("name", [*sorted(NO_SELF_APPROACH), "random"])
@settings(max_examples=80, deadline=None)
@given(fraction=st.floats(-0.05, 1.05), lateral=st.floats(-8.0, 8.0), offset=st.floats(-5, 5))
def test_projection_round_trip_with_hint(name, fraction, lateral, offset):
    road = RANDOM if name == "random" else NO_SELF_APPROACH[name]
    s = fraction * road.length
    _check_round_trip(road, s, lateral, s + offset)


@pytest.mark.parametrize("name", sorted(NO_SELF_APPROACH))
def test_projection_round_trip_at_knots_and_curvature_jumps(name):
    # Newton's slope jumps where the curvature rate (or, at the ends, the curvature) jumps; a
    # step across such a kink converges only linearly, so the stopping rule matters here.
    road = NO_SELF_APPROACH[name]
    s = (road.profile.s[:, None] + np.array([0.0, 1e-7, -1e-7, 1e-3, -1e-3])).ravel()
    for lateral in (-8.0, -3.0, 3.0, 8.0):
        x, y = road.position(s, lateral)
        for offset in (-5.0, -1.0, 1.0, 5.0):
            s_p, lat_p = road.project(x, y, s_hint=s + offset)
            assert np.max(np.abs(s_p - s)) <= 1e-9
            assert np.max(np.abs(lat_p - lateral)) <= 1e-9
        for i in range(0, s.size, 3):  # scalar path, no hint
            s_p, lat_p = road.project(float(x[i]), float(y[i]))
            assert abs(s_p - s[i]) <= 1e-9
            assert abs(lat_p - lateral) <= 1e-9


def test_projection_is_vectorised():
    rng = np.random.default_rng(1)
    s = rng.uniform(-50.0, RANDOM.length + 50.0, 2000)
    lateral = rng.uniform(-5.0, 5.0, 2000)
    x, y = RANDOM.position(s, lateral)
    s_p, lat_p = RANDOM.project(x, y, s_hint=s + rng.normal(0.0, 2.0, s.size))
    assert s_p.shape == lat_p.shape == (2000,)
    assert np.max(np.abs(s_p - s)) <= 1e-9
    assert np.max(np.abs(lat_p - lateral)) <= 1e-9
    s_g, lat_g = S_CURVE.project(*S_CURVE.position(s[:50] % S_CURVE.length, lateral[:50]))
    np.testing.assert_allclose(s_g, s[:50] % S_CURVE.length, rtol=0, atol=1e-9)
    np.testing.assert_allclose(lat_g, lateral[:50], rtol=0, atol=1e-9)


def test_hint_selects_the_branch_of_a_road_that_overlaps_itself():
    radius = 30.0
    loop = Road(CurvatureProfile([0.0, 3 * np.pi * radius], [1 / radius, 1 / radius]))
    s_second = 10.0 + 2 * np.pi * radius
    x, y = loop.position(10.0, 1.0)
    assert loop.project(x, y, s_hint=12.0)[0] == pytest.approx(10.0, abs=1e-9)
    assert loop.project(x, y, s_hint=s_second - 3.0)[0] == pytest.approx(s_second, abs=1e-9)
    s_global, lat_global = loop.project(x, y)
    assert min(abs(s_global - 10.0), abs(s_global - s_second)) < 1e-9
    assert lat_global == pytest.approx(1.0, abs=1e-9)


def test_global_projection_finds_the_nearest_branch():
    # A point near the second curve of an S-curve, with a hint stuck on the first one, is found
    # by the hint-free search; the result is closer than a brute-force dense sampling.
    x, y = S_CURVE.position(250.0, -3.0)
    s_p, lat_p = S_CURVE.project(x, y)
    grid = np.linspace(-50.0, S_CURVE.length + 50.0, 200_001)
    gx, gy = S_CURVE.position(grid)
    assert abs(lat_p) <= np.min(np.hypot(gx - x, gy - y)) + 1e-9
    assert s_p == pytest.approx(250.0, abs=1e-9)


BENT = Road(CurvatureProfile([0.0, 96.0, 192.0], [0.0, 0.0007, -0.0214]))
BENT_GRID = np.linspace(-1500.0, BENT.length + 1500.0, 400_001)
BENT_XY = BENT.position(BENT_GRID)


@settings(max_examples=60, deadline=None)
@given(x=st.floats(-300.0, 300.0), y=st.floats(-300.0, 300.0))
def test_global_projection_is_nearest_including_the_straight_continuations(x, y):
    # Far from the road the nearest point often lies on a straight continuation.
    s_p, lat_p = BENT.project(x, y)
    brute = np.min(np.hypot(BENT_XY[0] - x, BENT_XY[1] - y))  # >= the true distance
    assert abs(lat_p) <= brute + 1e-9
    xp, yp = BENT.position(s_p, lat_p)
    assert np.hypot(xp - x, yp - y) <= 1e-9


def test_projection_of_the_centre_of_a_circle_is_finite():
    s, lateral = ARC.project(*_circle(1 / 60.0, 0.0, 60.0, 2.0, 3.0, 1.0))
    assert np.isfinite(s)
    assert lateral == pytest.approx(60.0, abs=1e-6)


# -- construction ----------------------------------------------------------------------------------

PROFILE = CurvatureProfile([0.0, 10.0], [0.0, 0.0])


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"lane_width": 0.0}, "lane_width"),
        ({"lane_width": -3.0}, "lane_width"),
        ({"lane_width": float("nan")}, "lane_width"),
        ({"n_lanes": 0}, "n_lanes"),
        ({"n_lanes": 1.5}, "n_lanes"),
        ({"n_lanes": True}, "n_lanes"),
        ({"x0": float("inf")}, "x0"),
        ({"y0": "north"}, "y0"),
        ({"heading0": None}, "heading0"),
        ({"name": 3}, "name"),
    ],
)
def test_invalid_road_parameters_name_the_field(kwargs, field):
    with pytest.raises(RoadParameterError) as info:
        Road(PROFILE, **kwargs)
    assert info.value.field == field
    assert field in str(info.value)


def test_profile_must_be_a_profile():
    with pytest.raises(RoadParameterError, match="profile must be a CurvatureProfile"):
        Road(([0.0, 1.0], [0.0, 0.0]))  # type: ignore[arg-type]


def test_lanes():
    road = Road(PROFILE, lane_width=3.0, n_lanes=3)
    assert [road.lane_offset(i) for i in range(3)] == [0.0, 3.0, 6.0]
    assert road.edge_offsets == (-1.5, 7.5)
    with pytest.raises(RoadParameterError, match="lane must be in 0..2"):
        road.lane_offset(3)


def test_road_is_frozen_comparable_hashable_and_picklable():
    road = Road(PROFILE, 1.0, 2.0, 0.3, name="r")
    same = Road(CurvatureProfile([0.0, 10.0], [0.0, 0.0]), 1.0, 2.0, 0.3, name="r")
    assert road == same
    assert hash(road) == hash(same)
    assert road != Road(PROFILE, 1.0, 2.0, 0.31, name="r")
    with pytest.raises(dataclasses.FrozenInstanceError):
        road.x0 = 3.0  # type: ignore[misc]
    assert [f.name for f in dataclasses.fields(road)] == [
        "profile",
        "x0",
        "y0",
        "heading0",
        "lane_width",
        "n_lanes",
        "name",
    ]
    clone = pickle.loads(pickle.dumps(RANDOM))
    assert clone == RANDOM
    assert clone.position(1234.5, 1.0) == RANDOM.position(1234.5, 1.0)
