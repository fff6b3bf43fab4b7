"""The model-error margin: the braking-prediction error (M1) against an independent oracle, and
the tightened band in the closed loop."""

from __future__ import annotations

import numpy as np
import pytest
from prevlane.experiments.vehicle_study import (
    VehicleScenario,
    _road,
    calibrate_margin,
    parse_model_margin,
)
from prevlane.roads import make_road
from scipy.integrate import solve_ivp

from prevlane.errors import ConfigurationError
from prevlane.plants.bicycle import DEFAULT_Y_MAX
from prevlane.plants.margin import braking_error, braking_error_margin
from prevlane.plants.vehicle import VehicleModel, VehiclePlant
from prevlane.sim import ExactStepper

DT = 0.01
V0 = 20.0


def test_braking_error_is_the_servo_lag_on_a_straight_road() -> None:
    """From straight driving with a small bound (servo below its rate limit) the st plant is
    the linear bicycle with the servo lag (tests/test_vehicle_plant.py), so (M1) is the gap
    between the lagged and the instant responses to the braking input, computed here with
    solve_ivp and the exact discretisation."""
    road = make_road("straight", length=400.0)
    model = VehicleModel()
    u_max = 0.004
    start = VehiclePlant(model, road, V0, DT)
    x0 = np.array([0.0, 0.05, 0.002, 0.0])  # drifting left: the braking input steers right
    # put the plant in the road-frame state x0: y = 0, beta = nu / v0, yaw = psi
    state = start.state
    state[4], state[6] = x0[2], np.arcsin(x0[1] / V0)
    error = braking_error(model, road, V0, DT, u_max, state, 0.0)
    p = start.params
    T = model.servo_time_constant
    system = start.system
    stepper = ExactStepper(system, DT)
    c_a = (system.C @ system.A)[0]
    instant, lagged = x0.copy(), np.concatenate((x0, [0.0]))
    worst = 0.0
    while c_a @ instant > 0.0:
        instant = stepper.step(instant, np.array([-u_max]), np.zeros(1), np.zeros(1))

        def rhs(_t, z):
            return np.concatenate((p.A @ z[:4] + p.B[:, 0] * z[4], [(-u_max - z[4]) / T]))

        lagged = solve_ivp(rhs, (0.0, DT), lagged, method="DOP853", rtol=1e-11, atol=1e-12).y[:, -1]
        worst = max(worst, abs(lagged[0] - instant[0]))
    assert worst > 1e-4
    assert error == pytest.approx(worst, rel=0.02)


def test_margin_is_the_largest_error_over_the_samples() -> None:
    road = make_road("straight", length=400.0)
    model = VehicleModel()
    state = VehiclePlant(model, road, V0, DT).state
    drifting = state.copy()
    drifting[6] = 0.002
    samples = [(state, 0.0), (drifting, 0.0)]
    errors = [braking_error(model, road, V0, DT, 0.1, s, st) for s, st in samples]
    assert braking_error_margin(model, road, V0, DT, 0.1, samples) == max(errors)
    assert braking_error_margin(model, road, V0, DT, 0.1, []) == 0.0
    with pytest.raises(ConfigurationError, match="^u_max must be > 0, got -0.1"):
        braking_error_margin(model, road, V0, DT, -0.1, samples)


def test_a_margin_tightens_the_band_of_the_filter() -> None:
    """With a fast steering actuator (1.6 rad/s; at the parameter set's 0.4 rad/s the filter's
    late, full interventions make the loop oscillate, tests/test_vehicle_loop.py) the filter
    holds the car at its band, and a margin moves that band inwards."""
    road, label = _road(None)
    fast = VehicleModel(steering_rate_limit=1.6)
    scenario = VehicleScenario(road, label, V0, fast, y_max=0.3)
    record = scenario.run("prev", 0.5)[0]
    assert record["max_abs_y"] > 0.29  # the filter holds the car at its band
    tight = scenario.run("prev", 0.5, margin=0.1)[0]
    assert tight["model_margin"] == 0.1
    assert tight["max_abs_y"] < record["max_abs_y"] - 0.05
    assert tight["intervention_l2"] > record["intervention_l2"]
    skipped = scenario.run("prev", 0.5, margin=0.3)[0]
    assert skipped["reason"] == "model_margin >= y_max" and skipped["violations"] is None
    with pytest.raises(ConfigurationError, match="^model_margin must be >= 0"):
        scenario.run("prev", 0.5, margin=-0.1)


@pytest.mark.parametrize(
    ("value", "expected"),
    [("none", "none"), ("AUTO", "auto"), ("0.05", 0.05), (0, 0.0), (np.float32(0.1), 0.1)],
)
def test_model_margin_values(value, expected) -> None:
    assert parse_model_margin(value) == expected


@pytest.mark.parametrize("value", ["automatic", "-0.1", -0.1, True, None, "nan"])
def test_bad_model_margin_names_the_flag(value) -> None:
    with pytest.raises(ConfigurationError) as info:
        parse_model_margin(value, "--model-margin")
    assert str(info.value).startswith("--model-margin must be")
    assert "\n" not in str(info.value)


def test_auto_margin_covers_the_calibration_envelope() -> None:
    """At 20 m/s on the default road (the filter idle, the LQR inside the band) the auto margin
    is the braking-prediction error of the envelope's states: positive (servo lag, kinematics)
    and far below the band."""
    road, label = _road(None)
    scenario = VehicleScenario(road, label, V0)
    margin = calibrate_margin(scenario, 0.18, stride=50)
    assert 0.0 < margin < 0.1
    record = scenario.run("prev", 0.18, margin=margin)[0]
    assert record["violations"] == 0


def _margin_study(seeds, v0: float, y_max: float, u_max_values=(0.18,), filters=("prev",)):
    from prevlane.experiments.vehicle_study import study

    return study(
        seeds=seeds,
        v0_values=(v0,),
        u_max_values=u_max_values,
        frictions=(1.0,),
        filters=filters,
        model_margin="auto",
        y_max=y_max,
    )


def _assert_auto_keeps_the_band(records, min_acting: int) -> None:
    """Every run of the auto margin stays in the band, and enough of them needed the filter
    (with the band at 0.6 m the LQR alone never leaves it at 20 m/s: no test at all)."""
    assert all(r["model_margin_choice"] == "auto" and r["model_margin"] > 0.0 for r in records)
    assert [(r["road"], r["filter"]) for r in records if r["violations"]] == []
    assert all(r["worst_excess"] == 0.0 for r in records)
    acting = {r["road"] for r in records if r["intervention_l1"] > 0.0}
    assert len(acting) >= min_acting, sorted(acting)


@pytest.mark.filterwarnings("ignore::prevlane.experiments.vehicle_study.FrictionLimitWarning")
def test_auto_margin_keeps_20_random_roads_in_the_band_at_20_m_s() -> None:
    """st, set 2, mu 1.0, v0 20 m/s, u_max 0.18 rad, band 0.4 m (so that the filter acts): the
    default and 20 random roads, prev with the auto margin calibrated on the default road."""
    records = _margin_study(range(20), 20.0, 0.4)
    assert len(records) == 21
    _assert_auto_keeps_the_band(records, min_acting=2)


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::prevlane.experiments.vehicle_study.FrictionLimitWarning")
def test_auto_margin_keeps_200_random_roads_in_the_band_at_20_m_s() -> None:
    """As the 20-road test, on the default and 200 random roads, u_max 0.18 and 0.5 rad, for
    prev and the standard CBF."""
    records = _margin_study(range(200), 20.0, 0.4, (0.18, 0.5), ("prev", "standard"))
    assert len(records) == 201 * 2 * 2
    _assert_auto_keeps_the_band(records, min_acting=15)


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::prevlane.experiments.vehicle_study.FrictionLimitWarning")
def test_auto_margin_at_30_m_s_refuses_rather_than_runs_unsafe() -> None:
    """At 30 m/s the steering-rate limit makes the calibration diverge (the margin exceeds the
    band): every run is then refused and flagged, none is run with a margin that does not hold.
    Default and 200 random roads, band 0.6 m, u_max 0.18 and 0.5 rad, prev and standard."""
    records = _margin_study(range(200), 30.0, DEFAULT_Y_MAX, (0.18, 0.5), ("prev", "standard"))
    assert len(records) == 201 * 2 * 2
    for r in records:
        refused = r.get("reason") == "model_margin >= y_max"
        assert refused == (r["model_margin"] >= DEFAULT_Y_MAX), r
        assert refused or r["violations"] == 0, r
    assert all(r["violations"] is None for r in records if r.get("reason"))


def test_auto_margin_at_30_m_s_is_flagged_on_the_default_road() -> None:
    """The fast variant of the 30 m/s refusal: the default road and one random road."""
    records = _margin_study(range(1), 30.0, DEFAULT_Y_MAX, filters=("prev", "standard"))
    assert len(records) == 4
    for r in records:
        assert r["model_margin"] >= DEFAULT_Y_MAX
        assert r["reason"] == "model_margin >= y_max" and r["violations"] is None


def test_servo_aware_braking_error_against_solve_ivp() -> None:
    """(M1) of ``prev-servo`` at 30 m/s, where the braking command swings the wheel at the
    rate limit: the model behind the servo (S1) integrated by solve_ivp, the plant stepped on
    its own, the stop once the angle has arrived; and far below the plain prediction's error,
    which ignores the servo."""
    road = make_road("straight", length=800.0)
    model = VehicleModel()
    v0, u_max = 30.0, 0.18
    start = VehiclePlant(model, road, v0, DT)
    state = start.state
    state[4], state[6] = 0.004, np.arcsin(0.1 / v0)  # drifting left: braking steers right
    error = braking_error(model, road, v0, DT, u_max, state, 0.0, servo=model.servo)
    plain = braking_error(model, road, v0, DT, u_max, state, 0.0)

    plant = VehiclePlant(model, road, v0, DT, state=state)
    p, servo, c = plant.params, model.servo, -u_max
    T, rate = servo.time_constant, -servo.rate_min
    c_a = (plant.system.C @ plant.system.A)[0]

    def rhs(_t, z):
        return np.concatenate((p.A @ z[:4] + p.B[:, 0] * z[4], [servo.rate(z[4], c)]))

    z = np.concatenate((plant.measurement, [0.0]))
    x = plant.measurement
    worst = 0.0
    for _ in range(500):
        z = solve_ivp(rhs, (0.0, DT), z, method="DOP853", rtol=1e-11, atol=1e-12).y[:, -1]
        x = plant.step(x, np.array([c]), None, None)
        worst = max(worst, abs(x[0] - z[0]))
        if abs(z[4] - c) <= rate * T * (1 + 1e-9) and c_a @ z[:4] <= 0.0:
            break
    assert error == pytest.approx(worst, rel=1e-6)
    assert error < plain  # the servo is what the plain prediction misses


@pytest.mark.filterwarnings("ignore::prevlane.experiments.vehicle_study.FrictionLimitWarning")
def test_auto_margin_of_the_servo_aware_filter_holds_at_30_m_s() -> None:
    """Where the plain Prev-CBF's calibration diverges (30 m/s, band 0.6 m), ``prev-servo``'s
    own (its braking through the servo) stays small; with it ``prev-servo`` leaves the band on
    none of the default and 20 random roads (u_max 0.18 rad), the default road included, which
    it leaves without a margin."""
    records = _margin_study(range(20), 30.0, DEFAULT_Y_MAX, filters=("prev-servo",))
    assert len(records) == 21
    assert all(0.0 < r["model_margin"] < 0.05 for r in records)
    assert all(r["infeasible_steps"] == 0 for r in records)
    _assert_auto_keeps_the_band(records, min_acting=3)
    bare = VehicleScenario(*_road(None), 30.0).run("prev-servo", 0.18)[0]
    assert bare["violations"] > 0  # the margin is what removes them


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::prevlane.experiments.vehicle_study.FrictionLimitWarning")
def test_auto_margin_of_the_servo_aware_filter_on_200_roads_at_30_m_s() -> None:
    """``prev-servo`` with its own ``auto`` margin at 30 m/s, band 0.6 m, on the default and 200
    random roads: at u_max 0.18 rad no run leaves the band (the filter acting on some); at 0.5
    rad the braking plan itself (a full 0.5 rad at 30 m/s) lies far outside the linear model,
    the calibration exceeds the band, and every run is refused and flagged."""
    records = _margin_study(range(200), 30.0, DEFAULT_Y_MAX, (0.18, 0.5), ("prev-servo",))
    assert len(records) == 201 * 2
    small = [r for r in records if r["u_max"] == 0.18]
    _assert_auto_keeps_the_band(small, min_acting=20)
    for r in records:
        if r["u_max"] == 0.5:
            assert r["reason"] == "model_margin >= y_max" and r["violations"] is None
