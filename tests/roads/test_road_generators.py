"""Road generators: design rules, determinism, registry."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from prevlane.roads import (
    ROAD_GENERATORS,
    Road,
    RoadError,
    RoadParameterError,
    UnknownGeneratorError,
    UnknownParameterError,
    arc,
    make_road,
    max_curvature_rate,
    min_radius,
    random_road,
    s_curve,
    straight,
)


def _curves(profile):
    """(sign, peak |kappa|, start, end) of each run of non-zero curvature."""
    runs, start = [], None
    for i in range(profile.n_segments):
        flat_zero = profile.kappa[i] == 0.0 and profile.kappa[i + 1] == 0.0
        if not flat_zero and start is None:
            start = i
        if flat_zero and start is not None:
            runs.append((start, i))
            start = None
    if start is not None:
        runs.append((start, profile.n_segments))
    out = []
    for a, b in runs:
        k = profile.kappa[a : b + 1]
        peak = k[np.argmax(np.abs(k))]
        out.append((np.sign(peak), abs(peak), profile.s[a], profile.s[b]))
    return out


def test_design_rules():
    # AASHTO point mass: v = 20 m/s, e = 0.08, f = 0.14 -> 400 / (9.80665 * 0.22) = 185.40 m
    assert min_radius(20.0) == pytest.approx(185.40, abs=0.01)
    assert min_radius(30.0, e_max=0.06, f_max=0.12) == pytest.approx(900 / (9.80665 * 0.18))
    assert max_curvature_rate(20.0) == pytest.approx(0.6 / 8000.0)
    assert max_curvature_rate(10.0, j_max=0.3) == pytest.approx(0.3 / 1000.0)
    with pytest.raises(RoadParameterError, match="design_speed"):
        min_radius(0.0)
    with pytest.raises(RoadParameterError, match="j_max"):
        max_curvature_rate(10.0, j_max=-1.0)


def test_straight():
    road = straight(150.0, heading0=0.5, x0=1.0)
    x, y = road.position(np.array([0.0, 150.0]))
    np.testing.assert_allclose(x, [1.0, 1.0 + 150 * np.cos(0.5)], atol=1e-12)
    np.testing.assert_allclose(y, [0.0, 150 * np.sin(0.5)], atol=1e-12)
    assert road.length == 150.0
    with pytest.raises(RoadParameterError, match="length must be > 0"):
        straight(0.0)


@pytest.mark.parametrize("transition", [0.0, 40.0])
@pytest.mark.parametrize("direction", ["left", "right"])
def test_arc_turns_by_angle(transition, direction):
    sign = 1.0 if direction == "left" else -1.0
    road = arc(150.0, 1.2, direction=direction, transition_length=transition)
    p = road.profile
    assert p.total_heading_change == pytest.approx(sign * 1.2, abs=1e-12)
    assert p.max_abs_curvature == pytest.approx(1 / 150.0)
    assert road.length == pytest.approx(1.2 * 150.0 + transition, abs=1e-9)
    if transition:
        assert p.kappa[0] == p.kappa[-1] == 0.0
        assert p.max_abs_curvature_rate == pytest.approx(1 / (150.0 * transition))


def test_arc_by_length_with_lead_in_and_out():
    road = arc(100.0, length=200.0, transition_length=50.0, lead_in=30.0, lead_out=20.0)
    np.testing.assert_allclose(road.profile.s, [0, 30, 80, 180, 230, 250])
    np.testing.assert_allclose(road.profile.kappa, [0, 0, 0.01, 0.01, 0, 0])
    assert road.profile.total_heading_change == pytest.approx(1.5)


def test_arc_default_is_a_quarter_turn():
    assert arc().profile.total_heading_change == pytest.approx(math.pi / 2)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"radius": 0.0}, "radius"),
        ({"angle": 1.0, "length": 10.0}, "angle"),
        ({"angle": 0.1, "transition_length": 50.0}, "angle"),
        ({"length": 50.0, "transition_length": 30.0}, "length"),
        ({"lead_in": 10.0}, "lead_in"),
        ({"direction": "up"}, "direction"),
        ({"angle": -1.0}, "angle"),
        ({"transition_length": -1.0}, "transition_length"),
    ],
)
def test_arc_rejects_bad_parameters(kwargs, field):
    with pytest.raises(RoadParameterError) as info:
        arc(**kwargs)
    assert info.value.field == field
    assert field in str(info.value)


@pytest.mark.parametrize("between", [0.0, 35.0])
def test_s_curve_returns_to_the_start_heading(between):
    road = s_curve(radius=120.0, angle=0.4, transition_length=30.0, between=between, first="right")
    p = road.profile
    assert p.total_heading_change == pytest.approx(0.0, abs=1e-12)
    assert p.max_abs_curvature == pytest.approx(1 / 120.0)
    assert p.max_abs_curvature_rate == pytest.approx(1 / (120.0 * 30.0))
    # each curve turns by angle, its half of the reversal included: the extreme heading is -0.4
    s_flat = p.s[2] + 30.0 if between == 0.0 else p.s[3]  # where the curvature passes 0
    assert p.curvature(s_flat) == pytest.approx(0.0, abs=1e-15)
    assert p.heading_change(s_flat) == pytest.approx(-0.4, abs=1e-12)
    assert np.min(p.heading_change(np.linspace(0, p.length, 5001))) >= -0.4 - 1e-12
    assert road.end_pose[1] < -10.0  # first curve to the right: shifted to the right
    curves = _curves(p)
    if between:
        assert [c[0] for c in curves] == [-1.0, 1.0]
        assert curves[1][2] - curves[0][3] == pytest.approx(between)
    else:
        assert len(curves) == 1  # one continuous run of curvature through the reversal
    assert s_curve().profile.max_abs_curvature_rate <= max_curvature_rate(20.0)


def test_s_curve_needs_a_transition():
    with pytest.raises(RoadParameterError, match="transition_length must be > 0"):
        s_curve(transition_length=0.0)


# -- random roads ------------------------------------------------------------------------------


def test_random_road_is_deterministic():
    a = random_road(3000.0, seed=42)
    assert a == random_road(3000.0, seed=42)
    assert a.profile.s.tobytes() == random_road(3000.0, seed=42).profile.s.tobytes()
    assert a != random_road(3000.0, seed=43)
    assert random_road(3000.0, np.random.default_rng(7)) == random_road(3000.0, seed=7)
    rng = np.random.default_rng(7)
    first, second = random_road(3000.0, rng), random_road(3000.0, rng)
    assert first != second  # a Generator is advanced, not reseeded
    seq = np.random.SeedSequence(9)
    assert random_road(3000.0, seq) == random_road(3000.0, np.random.SeedSequence(9))


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    speed=st.floats(5.0, 40.0),
    length=st.floats(50.0, 6000.0),
    j_max=st.floats(0.3, 1.0),
)
def test_random_road_respects_the_design_rules(seed, speed, length, j_max):
    road = random_road(length, seed, speed, j_max=j_max)
    p = road.profile
    r_min = min_radius(speed)
    rate_max = max_curvature_rate(speed, j_max)
    assert road.length == length
    assert p.kappa[0] == 0.0
    assert p.kappa[-1] == 0.0
    assert p.max_abs_curvature <= (1.0 + 1e-12) / r_min
    assert p.max_abs_curvature_rate <= rate_max * (1.0 + 1e-9)
    curves = _curves(p)
    for sign, peak, start, end in curves:
        assert r_min * (1 - 1e-12) <= 1.0 / peak <= 4.0 * r_min * (1 + 1e-12)
        rates = p.curvature_rate[(p.s[:-1] >= start) & (p.s[:-1] < end)]
        ramps = rates[rates != 0.0]
        assert len(ramps) == 2  # clothoid in, clothoid out
        assert np.all(np.abs(ramps) >= rate_max / 1.5 * (1 - 1e-9))
        assert sign * ramps[0] > 0 > sign * ramps[1]
    # straights of at least straight_length[0] = 30 m before, between and after the curves
    edges = [0.0] + [e for c in curves for e in (c[2], c[3])] + [length]
    gaps = np.diff(edges)[::2]
    if curves:
        assert np.all(gaps >= 30.0 - 1e-9)


def test_random_road_turns_both_ways():
    signs = [c[0] for c in _curves(random_road(30_000.0, seed=0).profile)]
    assert len(signs) > 30
    assert signs.count(1.0) > 5
    assert signs.count(-1.0) > 5


def test_random_road_parameters_change_the_road():
    slow = random_road(5000.0, seed=1, design_speed=10.0)
    fast = random_road(5000.0, seed=1, design_speed=35.0)
    assert slow.profile.max_abs_curvature > 1.0 / min_radius(35.0)
    assert fast.profile.max_abs_curvature <= 1.0 / min_radius(35.0)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"seed": -1}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"seed": True}, "seed"),
        ({"seed": "abc"}, "seed"),
        ({"length": -5.0}, "length"),
        ({"design_speed": 0.0}, "design_speed"),
        ({"straight_length": (0.0, 10.0)}, "straight_length"),
        ({"straight_length": (20.0, 10.0)}, "straight_length"),
        ({"straight_length": 10.0}, "straight_length"),
        ({"deflection": (0.1, 4.0)}, "deflection"),
        ({"radius_factor": (0.5, 2.0)}, "radius_factor"),
        ({"transition_factor": (0.9, 2.0)}, "transition_factor"),
        ({"f_max": 0.0}, "f_max"),
    ],
)
def test_random_road_rejects_bad_parameters(kwargs, field):
    args = {"length": 1000.0, "seed": 0, **kwargs}
    with pytest.raises(RoadParameterError) as info:
        random_road(**args)
    assert info.value.field == field
    assert field in str(info.value)


# -- registry ----------------------------------------------------------------------------------


def test_registry_builds_every_road():
    assert set(ROAD_GENERATORS) == {"straight", "arc", "s-curve", "random"}
    for name in ROAD_GENERATORS:
        road = make_road(name, seed=3, **({"length": 800.0} if name == "random" else {}))
        assert isinstance(road, Road)
    assert make_road("random", seed=3, length=800.0) == random_road(800.0, seed=3)
    assert make_road("S_Curve", radius=250.0) == s_curve(radius=250.0)
    assert make_road("arc", seed=1, radius=90.0) == make_road("arc", seed=2, radius=90.0)
    with pytest.raises(TypeError):
        ROAD_GENERATORS["mine"] = straight  # type: ignore[index]


@pytest.mark.parametrize("generator", sorted(ROAD_GENERATORS))
def test_make_road_passes_the_road_name_to_every_generator(generator):
    """``name`` is a road option of every generator; make_road's generator argument is
    positional-only, so it does not take it."""
    params = {"length": 300.0} if generator == "random" else {}
    road = make_road(generator, seed=5, name="my road", **params)
    assert road.name == "my road"
    assert road == dataclasses.replace(make_road(generator, seed=5, **params), name="my road")


def test_unknown_generator_suggests_close_names():
    with pytest.raises(UnknownGeneratorError) as info:
        make_road("randon", seed=1)
    message = str(info.value)
    assert "'randon'" in message
    assert "did you mean 'random'" in message
    assert "['arc', 'random', 's-curve', 'straight']" in message
    assert isinstance(info.value, RoadError)


def test_unknown_parameters_list_the_valid_ones():
    with pytest.raises(UnknownParameterError) as info:
        make_road("arc", radius=100.0, raduis=3.0)
    message = str(info.value)
    assert "'raduis'" in message
    assert "did you mean 'radius'" in message
    assert "'transition_length'" in message
    assert info.value.field == "raduis"


@pytest.mark.parametrize(
    ("generator", "build"),
    [("straight", straight), ("arc", arc), ("s-curve", s_curve), ("random", random_road)],
)
def test_road_options_have_one_default_and_reject_typos(generator, build):
    # the generators take the road options through to Road: its defaults, its checks
    args = {"length": 300.0, "seed": 2} if generator == "random" else {}
    road = build(**args)
    defaults = Road(road.profile)
    for option in ("x0", "y0", "heading0", "lane_width", "n_lanes", "name"):
        assert getattr(road, option) == getattr(defaults, option), option
    assert build(**args, lane_width=3.25, n_lanes=2).lane_width == 3.25
    with pytest.raises(RoadParameterError, match="lane_width"):
        build(**args, lane_width=-1.0)
    with pytest.raises(UnknownParameterError) as info:
        build(**args, lane_widht=3.0)
    message = str(info.value)
    assert f"road generator {generator!r}" in message
    assert "did you mean 'lane_width'" in message
    assert info.value.field == "lane_widht"


def test_random_generator_needs_seed_and_length():
    with pytest.raises(RoadParameterError, match="needs seed"):
        make_road("random", length=100.0)
    with pytest.raises(RoadParameterError, match=r"needs parameter\(s\) \['length'\]"):
        make_road("random", seed=1)
