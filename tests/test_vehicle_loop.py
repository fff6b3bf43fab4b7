"""The closed loop with a CommonRoad plant: the filter on the identified model, the records, the
friction flag."""

from __future__ import annotations

import numpy as np
import pytest
from prevlane.experiments.vehicle_study import (
    FrictionLimitWarning,
    VehicleScenario,
    _road,
    study,
    summarize,
)
from prevlane.roads import make_road

from prevlane.errors import ConfigurationError
from prevlane.factory import UnknownFilterError
from prevlane.plants.vehicle import VehicleModel, VehiclePlant


@pytest.fixture(scope="module")
def default_road():
    return _road(None)


def test_prev_keeps_the_st_car_in_the_band_at_20_m_s(default_road) -> None:
    road, label = default_road
    record, traj, history = VehicleScenario(road, label, 20.0).run("prev", 0.5)
    assert record["plant"] == "lane-keeping" and record["plant_model"] == "st"
    assert record["vehicle"] == 2 and record["friction"] == 1.0
    assert record["violations"] == 0 and record["worst_excess"] == 0.0
    assert record["infeasible_steps"] == 0
    # the filter saw the plant's measurements, and the record's y is the measured one
    np.testing.assert_array_equal(traj.x, history.measured)
    assert record["max_abs_y"] == pytest.approx(np.max(np.abs(history.measured[:-1, 0])))
    # lateral acceleration reached is about v0^2 / R = 5 m/s^2 on the 80 m arcs
    assert 4.5 < record["max_lateral_acceleration"] < 6.5
    assert record["road_lateral_acceleration"] == pytest.approx(400.0 / 80.0)


@pytest.mark.filterwarnings("ignore::prevlane.experiments.vehicle_study.FrictionLimitWarning")
def test_the_rate_limit_breaks_the_guarantee_at_30_m_s(default_road) -> None:
    """The steering-rate limit (0.4 rad/s for the BMW 320i) is model error the filter does not
    know: at 30 m/s on the default road prev leaves the band; with the limit lifted the same
    run stays in it (st has no friction limit, so the road's 11 m/s^2 is not the cause)."""
    road, label = default_road
    record, _, history = VehicleScenario(road, label, 30.0).run("prev", 0.5)
    assert record["violations"] > 0 and record["worst_excess"] > 0.1
    assert np.max(np.abs(np.diff(history.steering))) <= 0.4 * 0.01 * (1 + 1e-9)
    fast = VehicleModel(steering_rate_limit=100.0)
    record, _, _ = VehicleScenario(road, label, 30.0, fast).run("prev", 0.5)
    assert record["violations"] == 0


def test_too_little_friction_is_flagged(default_road) -> None:
    road, label = default_road
    scenario = VehicleScenario(road, label, 20.0, VehicleModel(model="std", friction=0.45))
    with pytest.warns(FrictionLimitWarning, match="friction 0.45"):
        record, _, _ = scenario.run("prev", 0.5)
    # 5 m/s^2 needed, 0.45 * 1.0489 * 9.81 = 4.63 m/s^2 carried
    assert record["friction_exceeded_by_road"] is True
    assert record["friction_limit"] == pytest.approx(0.45 * 1.0489 * 9.81)
    assert record["friction_limited_steps"] > 0
    dry = VehicleScenario(road, label, 20.0, VehicleModel(model="std"))
    assert dry.base_record("prev", 0.5)["friction_exceeded_by_road"] is False


def test_standard_without_authority_is_not_run() -> None:
    road = make_road("arc", radius=60.0, angle=1.0, transition_length=30.0, lead_in=20.0)
    scenario = VehicleScenario(road, "arc", 20.0)
    record, traj, history = scenario.run("standard", 0.02)
    assert record["reason"] == "a_max <= 0" and traj is None and history is None
    rows = summarize([record])
    assert rows[0]["runs"] == 0 and rows[0]["not_run"] == 1


def test_study_reports_every_record() -> None:
    seen = []
    records = study(
        seeds=(),
        v0_values=(20.0,),
        u_max_values=(0.5,),
        frictions=(1.0,),
        filters=("none", "prev"),
        on_record=seen.append,
    )
    assert [r["filter"] for r in records] == ["none", "prev"]
    assert seen == records
    (row,) = [r for r in summarize(records) if r["filter"] == "prev"]
    assert row["runs"] == 1 and row["violating_runs"] == 0


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::prevlane.experiments.vehicle_study.FrictionLimitWarning")
def test_prev_keeps_the_band_on_20_random_roads_with_a_fast_steering_actuator() -> None:
    """At 30 m/s on st, with the steering-rate limit doubled to 0.8 rad/s, prev keeps every one
    of the default and 20 random roads in the band (the fast variant:
    test_the_rate_limit_breaks_the_guarantee_at_30_m_s)."""
    records = study(
        v0_values=(30.0,),
        u_max_values=(0.5,),
        frictions=(1.0,),
        filters=("prev",),
        steering_rate_limit=0.8,
    )
    assert len(records) == 21
    assert [r["road"] for r in records if r["violations"]] == []


@pytest.mark.filterwarnings("ignore::prevlane.experiments.vehicle_study.FrictionLimitWarning")
@pytest.mark.parametrize("seed", [None, 192])
def test_the_servo_aware_filter_keeps_the_car_at_30_m_s(seed) -> None:
    """The rate limit that breaks the Prev-CBF at 30 m/s (st, u_max 0.18: it diverges by tens
    of metres on the default road and on random road 192) is what prev-servo plans with: the
    same runs stay within 0.1 mm of the band (the st model's own mismatch with the identified
    model), every step admissible."""
    road, label = _road(seed)
    scenario = VehicleScenario(road, label, 30.0)
    plain = scenario.run("prev", 0.18)[0]
    assert plain["worst_excess"] > 10.0
    record, _, history = scenario.run("prev-servo", 0.18)
    assert record["filter"] == "prev-servo"
    assert record["worst_excess"] < 1e-4
    assert record["infeasible_steps"] == 0
    assert record["intervention_l1"] < plain["intervention_l1"]
    assert np.max(np.abs(np.diff(history.steering))) <= 0.4 * 0.01 * (1 + 1e-9)


def test_prev_servo_needs_the_wheel_angle() -> None:
    road, label = _road(None)
    scenario = VehicleScenario(road, label, 30.0)
    with pytest.raises(ConfigurationError, match="reads the plant's wheel angle") as info:
        scenario.safety_filter(
            "prev-servo", VehiclePlant(scenario.vehicle, road, 30.0, 0.01).system, 0.18
        )
    assert info.value.field == "filter"
    with pytest.raises(UnknownFilterError, match="did you mean 'prev-servo'"):
        scenario.run("prev-srevo", 0.18)


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::prevlane.experiments.vehicle_study.FrictionLimitWarning")
def test_the_servo_aware_filter_on_200_random_roads_at_30_m_s() -> None:
    """st, set 2, mu 1.0, 30 m/s, u_max 0.18 and 0.5: on the default and 200 random roads,
    wherever the LQR alone leaves the band, prev-servo stays within 0.1 mm of it with every step
    admissible."""
    lqr = study(
        v0_values=(30.0,),
        u_max_values=(0.18,),
        frictions=(1.0,),
        filters=("none",),
        seeds=range(200),
    )
    leaving = [r["road"] for r in lqr if r["violations"]]
    assert len(leaving) >= 20
    seeds = [int(label.split(":")[1]) for label in leaving if label != "default"]
    records = study(
        v0_values=(30.0,),
        u_max_values=(0.18, 0.5),
        frictions=(1.0,),
        filters=("prev-servo",),
        seeds=seeds,
        default_road="default" in leaving,
    )
    assert len(records) == 2 * len(leaving)
    assert max(r["worst_excess"] for r in records) < 1e-4
    assert sum(r["infeasible_steps"] for r in records) == 0


@pytest.mark.parametrize(
    ("argv", "text"),
    [
        (["--filters", "prev-srevo"], "unknown filter 'prev-srevo' (did you mean 'prev-servo'?)"),
        (["--plant", "xx"], "plant must be one of st, std, mb, got 'xx'"),
    ],
)
def test_the_study_command_gives_one_line_errors(argv, text, capsys) -> None:
    from prevlane.experiments.vehicle_study import main

    assert main(["--seeds", "0", "--v0", "30", "--u-max", "0.18", "--friction", "1", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert text in err and "\n" not in err
