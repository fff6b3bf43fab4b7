"""The vehicle flags (--plant, --vehicle, --friction, --model-margin) and the lane-keeping
experiment run on a CommonRoad plant."""

from __future__ import annotations

import argparse

import pytest
from prevlane.experiments.lane_keeping import LaneKeepingExperiment
from prevlane.experiments.vehicle_study import (
    add_vehicle_arguments,
    run_vehicle_experiment,
    vehicle_options,
)

from prevlane.errors import ConfigurationError
from prevlane.plants.vehicle import VehicleModel


def _parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_vehicle_arguments(parser)
    return parser.parse_args(list(argv))


def test_defaults_are_the_linear_plant() -> None:
    assert vehicle_options(_parse()) == (None, "none", None)
    assert vehicle_options(_parse("--plant", "linear")) == (None, "none", None)


def test_flags_build_the_vehicle() -> None:
    vehicle, margin, curve = vehicle_options(
        _parse("--plant", "std", "--vehicle", "3", "--friction", "0.6", "--model-margin", "auto")
    )
    assert vehicle == VehicleModel(model="std", vehicle=3, friction=0.6)
    assert margin == "auto" and curve is None
    assert vehicle_options(_parse("--plant", "st", "--model-margin", "0.05"))[1] == 0.05
    argv = ("--plant", "st", "--curve-lateral-acceleration", "3.5", "--model-margin", "0.01")
    assert vehicle_options(_parse(*argv))[1:] == (0.01, 3.5)


@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        (("--plant", "bicycle"), "--plant"),
        (("--plant", "st", "--vehicle", "4"), "--vehicle"),
        (("--plant", "st", "--vehicle", "two"), "--vehicle"),
        (("--plant", "st", "--vehicle", "2.0"), "--vehicle"),
        (("--plant", "st", "--friction", "0"), "--friction"),
        (("--plant", "st", "--friction", "wet"), "--friction"),
        (("--plant", "st", "--friction", "nan"), "--friction"),
        (("--plant", "st", "--model-margin", "big"), "--model-margin"),
        (("--plant", "st", "--model-margin", "-1"), "--model-margin"),
        (("--friction", "0.6"), "--friction"),
        (("--model-margin", "auto"), "--model-margin"),
        (("--plant", "st", "--curve-lateral-acceleration", "0"), "--curve-lateral-acceleration"),
        (("--plant", "st", "--curve-lateral-acceleration", "fast"), "--curve-lateral-acceleration"),
        (("--plant", "st", "--curve-lateral-acceleration", "inf"), "--curve-lateral-acceleration"),
        (("--curve-lateral-acceleration", "3"), "--curve-lateral-acceleration"),
    ],
)
def test_bad_flags_give_one_line_naming_the_flag(argv: tuple[str, ...], flag: str) -> None:
    with pytest.raises(ConfigurationError) as info:
        vehicle_options(_parse(*argv))
    message = str(info.value)
    assert message.startswith(flag) and "\n" not in message
    assert info.value.field == flag


def test_the_experiment_runs_on_the_vehicle() -> None:
    experiment = LaneKeepingExperiment(u_max_values=(0.5,), filters=("none", "prev"))
    records, trajectories = run_vehicle_experiment(experiment, VehicleModel())
    assert [r["filter"] for r in records] == ["none", "prev"]
    assert set(trajectories) == {("none", 0.5), ("prev", 0.5)}
    for record in records:
        assert record["plant_model"] == "st" and record["model_margin"] == 0.0
        assert record["road"] == experiment.road_label and record["v0"] == experiment.v0
        assert record["max_lateral_acceleration"] > 4.0


def test_options_the_vehicle_does_not_take_are_refused() -> None:
    experiment = LaneKeepingExperiment(
        u_max_values=(0.5,), filters=("prev",), input_delay=0.05, curvature_bound=0.02
    )
    with pytest.raises(ConfigurationError, match="^input_delay = 0.05 is not available"):
        run_vehicle_experiment(experiment, VehicleModel())


def test_prevlane_lane_keeping_runs_on_a_commonroad_plant(tmp_path, capsys) -> None:
    """``prevlane lane-keeping --plant st`` writes the vehicle records (as they finish, and at
    the end) with the plant, the vehicle, the friction and the lateral acceleration reached,
    and its figures, from the same trajectories as the library's vehicle experiment."""
    import json
    import warnings

    from prevlane.experiments import cli

    argv = ["lane-keeping", "--plant", "st", "--vehicle", "2", "--u-max", "0.5"]
    argv += ["--filters", "none", "prev", "--duration", "4", "--out", str(tmp_path), "--json"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert cli.main(argv) == 0
    printed = json.loads(capsys.readouterr().out)
    stored = json.loads((tmp_path / "records.json").read_text())
    streamed = [json.loads(line) for line in (tmp_path / "records.jsonl").read_text().splitlines()]
    assert printed == stored == streamed
    assert [r["filter"] for r in stored] == ["none", "prev"]
    for record in stored:
        assert record["plant_model"] == "st" and record["vehicle"] == 2
        assert record["friction"] == 1.0 and record["max_lateral_acceleration"] > 0.0
    assert stored[1]["feasible"] is (stored[1]["infeasible_steps"] == 0)
    experiment = LaneKeepingExperiment(u_max_values=(0.5,), filters=("none", "prev"), duration=4)
    library, _ = run_vehicle_experiment(experiment, VehicleModel())
    assert [r["max_abs_y"] for r in library] == [r["max_abs_y"] for r in stored]
    assert (tmp_path / "lane_lateral.png").stat().st_size > 1000


def test_an_unknown_plant_names_every_choice() -> None:
    with pytest.raises(ConfigurationError, match=r"^--plant must be one of linear, st, std, mb"):
        vehicle_options(_parse("--plant", "bicycle"))
