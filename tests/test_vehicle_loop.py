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

from prevlane.plants.vehicle import VehicleModel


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
