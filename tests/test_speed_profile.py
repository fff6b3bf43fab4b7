"""Slowing for curves: the speed profile's rule against a brute-force oracle and its time law
against solve_ivp, its preview, the CommonRoad plant following it, and the filter and LQR
scheduled over the measured speed."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from prevlane.controllers.lqr import LaneKeepingLQR, lane_keeping_lqr
from prevlane.experiments.vehicle_study import (
    FrictionLimitWarning,
    VehicleScenario,
    calibrate_margin,
    study,
)
from prevlane.roads import CurvatureProfile, RoadCurvatureSignal, RoadSource, make_road
from prevlane.roads.errors import RoadParameterError
from prevlane.roads.preview import ProfiledCurvatureSignal
from prevlane.roads.speed import curve_speed_profile
from scipy.integrate import solve_ivp

from prevlane.errors import ConfigurationError
from prevlane.factory import make_filter
from prevlane.plants.bicycle import lateral_system
from prevlane.plants.vehicle import VehicleModel, VehiclePlant
from prevlane.preview import Preview, PreviewGrid
from prevlane.scheduled import MIN_GRID_SPEED, ScheduledFilter, ScheduledLegacy, SpeedGrid

DT = 0.01


def _profile_road(kappas: list[float], lengths: list[float]) -> CurvatureProfile:
    """A curvature profile of constant-curvature pieces (1/m, m), joined by 5 m ramps."""
    s, k = [0.0], [kappas[0]]
    for kappa, length in zip(kappas, lengths, strict=True):
        if kappa != k[-1]:
            s.append(s[-1] + 5.0)
            k.append(kappa)
        s.append(s[-1] + length)
        k.append(kappa)
    return CurvatureProfile(np.array(s), np.array(k))


def _brute_force_v2(cap: np.ndarray, a_dec: float, a_acc: float, ds: float) -> np.ndarray:
    """The greatest ``v^2`` under the caps and the braking/speeding-up limits, as shortest
    paths: ``v_i^2 = min_j cap_j + 2 a (|i - j|) ds`` with ``a_dec`` for a cap ahead (``j > i``)
    and ``a_acc`` for one behind (O(n^2), independent of the two passes)."""
    n = cap.size
    i = np.arange(n)[:, None]
    j = np.arange(n)[None, :]
    ahead = np.where(j >= i, cap[None, :] + 2.0 * a_dec * (j - i) * ds, np.inf)
    behind = np.where(j <= i, cap[None, :] + 2.0 * a_acc * (i - j) * ds, np.inf)
    return np.minimum(ahead.min(axis=1), behind.min(axis=1))


@settings(max_examples=40, deadline=None)
@given(
    kappas=st.lists(st.floats(-0.03, 0.03), min_size=1, max_size=5),
    lengths=st.lists(st.floats(5.0, 120.0), min_size=5, max_size=5),
    v_max=st.floats(5.0, 40.0),
    a_lat=st.floats(0.5, 8.0),
    a_dec=st.floats(0.5, 5.0),
    a_acc=st.floats(0.3, 3.0),
)
def test_the_rule_is_the_greatest_speed_within_its_limits(
    kappas, lengths, v_max, a_lat, a_dec, a_acc
) -> None:
    road = _profile_road(kappas, lengths[: len(kappas)])
    ds = 0.5
    profile = curve_speed_profile(road, v_max, a_lat, a_dec, a_acc, ds)
    kappa = np.abs(road.curvature(profile.stations))
    cap = np.minimum(v_max**2, np.where(kappa > 0, a_lat / np.maximum(kappa, 1e-300), np.inf))
    oracle = _brute_force_v2(cap, a_dec, a_acc, ds)
    np.testing.assert_allclose(profile.speeds**2, oracle, rtol=1e-12, atol=1e-9)
    # the limits themselves, on the stations and between them
    v2 = profile.speeds**2
    assert np.all(v2 * kappa <= a_lat * (1 + 1e-12))
    assert np.all(profile.speeds <= v_max * (1 + 1e-12))
    accel = np.diff(v2) / (2 * ds)
    assert np.all(accel <= a_acc * (1 + 1e-9)) and np.all(accel >= -a_dec * (1 + 1e-9))


def test_station_and_speed_over_time_against_solve_ivp() -> None:
    road = RoadSource("random", 3).build()
    profile = curve_speed_profile(road, 30.0)
    assert profile.min_speed < 20.0  # the road's curves slow the car
    sol = solve_ivp(
        lambda _t, s: [profile.speed(s[0])],
        (0.0, profile.duration + 2.0),
        [0.0],
        method="DOP853",
        rtol=1e-12,
        atol=1e-10,
        dense_output=True,
    )
    t = np.linspace(0.0, profile.duration + 2.0, 3001)
    s_ode = sol.sol(t)[0]
    np.testing.assert_allclose(profile.station_at(t), s_ode, atol=1e-5)
    np.testing.assert_allclose(profile.speed_at(t), profile.speed(s_ode), atol=1e-6)
    # the feedforward is dv/dt: a finite difference of speed_at
    h = 1e-4
    inner = t[(t > h) & (t < profile.duration - h)]
    fd = (profile.speed_at(inner + h) - profile.speed_at(inner - h)) / (2 * h)
    acc = profile.acceleration(profile.station_at(inner))
    assert np.mean(np.abs(fd - acc) < 1e-6) > 0.99  # away from the segments' kinks


def test_a_straight_road_keeps_the_cruise_speed_and_the_constant_speed_preview() -> None:
    road = make_road("straight", length=300.0)
    profile = curve_speed_profile(road, 25.0)
    assert profile.min_speed == profile.cruise_speed == 25.0
    arc = make_road("arc", radius=400.0)
    fast = curve_speed_profile(arc, 20.0, lateral_acceleration=50.0)  # never binds
    assert np.all(fast.speeds == 20.0)
    t = np.linspace(0.0, 20.0, 401)
    np.testing.assert_allclose(
        ProfiledCurvatureSignal(arc, fast).sample(t),
        RoadCurvatureSignal(arc, 20.0).sample(t),
        rtol=1e-12,
        atol=1e-15,
    )


def test_the_preview_is_speed_times_curvature_along_the_profile() -> None:
    road = RoadSource().build()
    profile = curve_speed_profile(road, 30.0)
    signal = ProfiledCurvatureSignal(road, profile)
    t = np.linspace(0.0, profile.duration, 777)
    s = profile.station_at(t)
    np.testing.assert_array_equal(signal.arc_length(t), s)
    np.testing.assert_allclose(signal(t), profile.speed_at(t) * road.curvature(s), rtol=1e-15)
    np.testing.assert_array_equal(
        ProfiledCurvatureSignal(road, profile, yaw_rate=False)(t), road.curvature(s)
    )
    # where the car is in the sharpest curve it is at the rule's lateral acceleration
    assert np.max(profile.speed_at(t) ** 2 * np.abs(road.curvature(s))) <= 3.0 * (1 + 1e-9)


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("v_max", 0.0),
        ("lateral_acceleration", -1.0),
        ("deceleration", float("nan")),
        ("acceleration", float("inf")),
        ("station_step", 0.0),
    ],
)
def test_bad_profile_parameters_give_one_line_naming_them(name: str, value: float) -> None:
    args = {"v_max": 20.0, name: value} if name != "v_max" else {"v_max": value}
    with pytest.raises(RoadParameterError) as info:
        curve_speed_profile(RoadSource().build(), **args)
    assert str(info.value).startswith(name) and "\n" not in str(info.value)


def test_the_plant_follows_the_profile_at_its_own_station() -> None:
    road = RoadSource().build()
    profile = curve_speed_profile(road, 30.0)
    plant = VehiclePlant(VehicleModel(), road, 30.0, DT, speed_profile=profile)
    assert plant.speed == pytest.approx(profile.speed(0.0), abs=1e-12)  # starts at v_ref(0)
    lqr = LaneKeepingLQR(lane_keeping_lqr(plant.params))  # steering: the LQR at v0, on its own
    signal = ProfiledCurvatureSignal(road, profile)
    grid = PreviewGrid.uniform(1.0, 0.1)
    x = plant.measurement
    for k in range(round(profile.duration / DT)):
        preview = Preview(grid, signal.sample(k * DT + grid.times))
        x = plant.step(x, lqr(k * DT, x, preview), None, None)
    history = plant.history()
    v_ref = profile.speed(history.station)
    assert np.max(np.abs(history.speed - v_ref)) < 0.05  # m/s, the speed loop's lag
    assert history.speed.min() == pytest.approx(profile.min_speed, abs=0.05)
    assert np.max(np.abs(history.station - profile.station_at(history.t))) < 2.0  # m


def test_a_profile_that_never_slows_is_the_constant_speed_loop() -> None:
    """On a straight road the profile holds the cruise speed with no feedforward: the plant
    following it is, bit for bit, the plant holding ``v0``."""
    road = make_road("straight", length=300.0)
    profile = curve_speed_profile(road, 20.0)
    a = VehiclePlant(VehicleModel(), road, 20.0, DT)
    b = VehiclePlant(VehicleModel(), road, 20.0, DT, speed_profile=profile)
    for k in range(50):
        a.advance(0.01 * np.sin(k / 7))
        b.advance(0.01 * np.sin(k / 7))
    np.testing.assert_array_equal(a.history().state, b.history().state)
    np.testing.assert_array_equal(
        a.history().lateral_acceleration, b.history().lateral_acceleration
    )
    with pytest.raises(ConfigurationError, match="speed_profile"):
        VehiclePlant(VehicleModel(), road, 20.0, DT, speed_profile=25.0)


@given(reference=st.floats(2.0, 40.0), step=st.floats(0.1, 3.0), speed=st.floats(0.0, 50.0))
@example(reference=2.999999999999993, step=1.0, speed=0.0)  # the lowest grid speed by rounding
def test_the_grid_speed_is_the_nearest(reference: float, step: float, speed: float) -> None:
    grid = SpeedGrid(reference, step)
    k = grid.index(speed)
    candidates = [
        reference - i * step for i in range(-40, 400) if reference - i * step >= MIN_GRID_SPEED
    ]
    best = min(abs(c - speed) for c in candidates)
    assert grid.speed(k) >= MIN_GRID_SPEED
    assert abs(grid.speed(k) - speed) <= best + 1e-9


def test_the_scheduled_filter_is_the_filter_at_the_nearest_grid_speed() -> None:
    vehicle = VehicleModel()
    measured = [30.0]

    def build(v: float):
        return make_filter("prev", lateral_system(vehicle.linear_params(v)), 0.6, 0.18, period=DT)

    scheduled = ScheduledFilter(build, SpeedGrid(30.0, 0.5), lambda: measured[0])
    assert scheduled.speeds == (30.0,)  # the nominal member, built at once
    x = np.array([0.55, 0.2, 0.03, 0.0])
    preview = Preview(PreviewGrid.uniform(2.0, 0.1), np.full((21, 1), 0.05))
    acted = []
    for v, grid_v in ((25.2, 25.0), (17.76, 18.0), (30.1, 30.0)):
        measured[0] = v
        got = scheduled.step(x, preview, np.array([0.01]))
        want = build(grid_v).step(x, preview, np.array([0.01]))
        np.testing.assert_array_equal(got.u, want.u)
        acted.append(float(got.u[0]))
    assert max(acted) < 0.0 and len(set(acted)) == 3  # it acted, differently at each speed
    assert scheduled.speeds == (18.0, 25.0, 30.0)
    legacy = ScheduledLegacy(
        lambda v: LaneKeepingLQR(lane_keeping_lqr(vehicle.linear_params(v))),
        SpeedGrid(30.0, 0.5),
        lambda: measured[0],
    )
    measured[0] = 21.1
    expected = LaneKeepingLQR(lane_keeping_lqr(vehicle.linear_params(21.0)))(0.0, x, preview)
    np.testing.assert_array_equal(legacy(0.0, x, preview), expected)
    measured[0] = float("nan")
    with pytest.raises(Exception, match="measured speed"):
        scheduled.step(x, preview, np.array([0.0]))


def test_a_run_that_slows_for_curves_follows_its_profile_with_the_scheduled_models() -> None:
    """At 30 m/s the default road needs 11.3 m/s^2 (more than the tyres' 10.3: the constant-speed
    run is flagged); slowing for its curves to 3 m/s^2 the car stays in the band (the LQR alone
    does here: the filter's action is tested with the narrow band below), follows the profile
    and the filter steps through the models of ten speeds or more."""
    scenario = VehicleScenario(
        RoadSource().build(), "default", 30.0, curve_lateral_acceleration=3.0
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FrictionLimitWarning)
        record, _, history = scenario.run("prev", 0.18)
    assert record["curve_lateral_acceleration"] == 3.0
    assert record["violations"] == 0 and record["infeasible_steps"] == 0
    assert record["min_speed"] == pytest.approx(record["min_reference_speed"], abs=0.05)
    assert record["max_lateral_acceleration"] < 3.5
    assert record["scheduled_speeds"] >= 10  # the filter used the models of 10 speeds or more
    assert record["station_drift"] < 2.0


def test_the_narrow_band_exercises_the_scheduled_filters() -> None:
    """With the band narrowed to 0.25 m and the rate limit lifted (so that the actuator is not
    what fails), the LQR alone leaves the band and the scheduled standard CBF keeps it; the
    scheduled Prev-CBF leaves it by less than 0.2 mm (the braking prediction holds the speed,
    which changes by up to 2 m/s^2 over it: model error, as docs/plants.md says)."""
    scenario = VehicleScenario(
        RoadSource().build(),
        "default",
        30.0,
        VehicleModel(steering_rate_limit=3.0),
        y_max=0.25,
        curve_lateral_acceleration=3.0,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FrictionLimitWarning)
        none = scenario.run("none", 0.18)[0]
        standard = scenario.run("standard", 0.18)[0]
        prev = scenario.run("prev", 0.18)[0]
    assert none["worst_excess"] > 0.1
    assert standard["violations"] == 0 and standard["intervention_l1"] > 0
    assert prev["intervention_l1"] > 0 and prev["worst_excess"] < 2e-4
    assert prev["infeasible_steps"] == 0


def test_auto_margin_removes_the_violations_of_slowing_for_curves() -> None:
    """Band 0.3 m, cruise 30 m/s, slowing to 3 m/s^2: without a margin the scheduled Prev-CBF
    leaves the band by a fraction of a millimetre on the default road and on random road 5;
    ``auto`` (calibrated on the default road, with the scheduled model's braking error) keeps
    both inside, the filter still acting."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FrictionLimitWarning)
        base = VehicleScenario(
            RoadSource().build(), "default", 30.0, y_max=0.3, curve_lateral_acceleration=3.0
        )
        margin = calibrate_margin(base, 0.18)
        assert 1e-4 < margin < 0.05  # m
        for road, label in ((base.road, "default"), (RoadSource("random", 5).build(), "5")):
            scenario = VehicleScenario(road, label, 30.0, y_max=0.3, curve_lateral_acceleration=3.0)
            bare = scenario.run("prev", 0.18)[0]
            kept = scenario.run("prev", 0.18, margin)[0]
            assert bare["violations"] > 0 and bare["worst_excess"] < 1e-3
            assert kept["violations"] == 0 and kept["intervention_l1"] > 0
            assert kept["model_margin"] == margin


def test_bad_curve_lateral_acceleration_is_refused() -> None:
    with pytest.raises(ConfigurationError, match="curve_lateral_acceleration") as info:
        VehicleScenario(RoadSource().build(), "default", 20.0, curve_lateral_acceleration=0.0)
    assert "\n" not in str(info.value)
    with pytest.raises(ConfigurationError, match="curve_lateral_acceleration"):
        study([], curve_lateral_acceleration="fast")
