"""The sweep axes of the true plant: grid ``plant``, ``vehicle``, ``friction``, ``model_margin``,
``curve_lateral_acceleration``."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from prevlane.experiments.lane_keeping import LaneKeepingExperiment
from prevlane.experiments.sweep import parse_spec, read_results, run_sweep
from prevlane.experiments.sweep.spec import SpecError
from prevlane.experiments.sweep.worker import (
    build_experiment,
    clear_cache,
    run_from_row,
    vehicle_model,
)
from prevlane.experiments.vehicle_study import run_vehicle_experiment

from prevlane.plants.vehicle import VehicleModel

DURATION = 4.0


def _spec(grid: dict, **top) -> dict:
    return {"plant": "lane-keeping", "duration": DURATION, "grid": grid, **top}


BASE_GRID = {"u_max": [0.5], "filters": ["none", "prev"]}


def test_run_ids_are_unchanged_without_the_axes_or_with_the_linear_plant_written() -> None:
    base = parse_spec(_spec(BASE_GRID)).runs()
    written = parse_spec(_spec({**BASE_GRID, "plant": "linear"})).runs()
    mixed = parse_spec(_spec({**BASE_GRID, "plant": ["linear", "st"]})).runs()
    ids = [r.run_id for r in base]
    assert [r.run_id for r in written] == ids
    assert [r.run_id for r in mixed if "plant_model" not in r.params] == ids
    assert all("vehicle" not in r.params for r in base)


def test_the_axes_expand_and_fill_in_their_defaults() -> None:
    grid = {**BASE_GRID, "plant": ["linear", "st"], "friction": [1.0, 0.6]}
    grid["model_margin"] = ["none", 0.05]
    spec = parse_spec(_spec(grid))
    runs = spec.runs()
    # linear once (2 runs) + st x 2 frictions x 2 margins (8 runs)
    assert spec.n_runs == len(runs) == 2 + 8
    vehicle_runs = [r for r in runs if "plant_model" in r.params]
    assert {(r.params["friction"], r.params["model_margin"]) for r in vehicle_runs} == {
        (1.0, "none"),
        (1.0, 0.05),
        (0.6, "none"),
        (0.6, 0.05),
    }
    assert {r.params["vehicle"] for r in vehicle_runs} == {2}
    assert len({r.run_id for r in runs}) == len(runs)
    explicit = dict(grid, vehicle=2)
    assert [r.run_id for r in parse_spec(_spec(explicit)).runs()] == [r.run_id for r in runs]
    assert vehicle_model(vehicle_runs[0]) == VehicleModel(model="st", friction=1.0)


@pytest.mark.parametrize(
    ("grid", "options", "start", "text"),
    [
        ({"plant": "sx"}, None, "grid.plant", "did you mean 'st'?"),
        ({"plant": ["st", 3]}, None, "grid.plant", "one of linear, st, std, mb"),
        ({"plant": "st", "vehicle": 7}, None, "grid.vehicle", "got 7"),
        ({"plant": "st", "vehicle": 2.0}, None, "grid.vehicle", "integer"),
        ({"plant": "st", "friction": 0}, None, "grid.friction", "got 0"),
        ({"plant": "st", "friction": True}, None, "grid.friction", "bool"),
        ({"plant": "st", "model_margin": "big"}, None, "grid.model_margin", "none, auto"),
        ({"plant": "st", "model_margin": -0.1}, None, "grid.model_margin", ">= 0"),
        ({"friction": 0.6}, None, "grid.friction", "needs a CommonRoad grid.plant"),
        ({"plant": "linear", "vehicle": 2}, None, "grid.vehicle", "needs a CommonRoad"),
        (
            {"plant": "st", "curve_lateral_acceleration": 0},
            None,
            "grid.curve_lateral_acceleration",
            "> 0",
        ),
        (
            {"plant": "st", "curve_lateral_acceleration": "slow"},
            None,
            "grid.curve_lateral_acceleration",
            "lateral acceleration",
        ),
        (
            {"curve_lateral_acceleration": 3.0},
            None,
            "grid.curve_lateral_acceleration",
            "needs a CommonRoad",
        ),
        ({"plant": "st"}, {"curvature_bound": 0.02}, "options[0].curvature_bound", "not available"),
    ],
)
def test_bad_axis_values_give_one_line_naming_the_toml_key(grid, options, start, text) -> None:
    data = _spec({**BASE_GRID, **grid})
    if options is not None:
        data["options"] = options
    with pytest.raises(SpecError) as info:
        parse_spec(data)
    message = str(info.value)
    assert message.startswith(start) and "\n" not in message, message
    assert text in message, message


def test_the_exoskeleton_has_no_plant_axis() -> None:
    with pytest.raises(SpecError, match="grid.plant"):
        parse_spec({"plant": "exoskeleton", "grid": {"plant": "st"}})


def test_a_small_sweep_runs_the_vehicle_in_process(tmp_path: Path) -> None:
    """The rows of the CommonRoad runs are :func:`run_vehicle_experiment`'s records, those of
    the linear plant the experiment's own, and a stored row rebuilds its run."""
    grid = {**BASE_GRID, "plant": ["linear", "st"], "friction": [1.0, 0.6]}
    grid["model_margin"] = ["none", 0.05]
    spec = parse_spec(_spec(grid))
    clear_cache()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = run_sweep(spec, tmp_path / "out", progress=False)
    assert (result.executed, result.ok, result.failed) == (10, 10, 0)
    frame = read_results(tmp_path / "out")
    assert sorted(frame["run_id"]) == sorted(r.run_id for r in spec.runs())
    experiment = LaneKeepingExperiment(
        u_max_values=(0.5,), filters=("none", "prev"), duration=DURATION
    )
    linear = {r["filter"]: r for r in experiment.run()[0]}
    rebuilt_rows = 0
    for row in frame.to_dict("records"):
        if row["plant_model"] is None or row["plant_model"] != row["plant_model"]:  # NaN
            assert row["max_abs_y"] == linear[row["filter"]]["max_abs_y"]
            continue
        choice = row["model_margin_choice"]
        margin = "none" if choice == "none" else float(choice)
        vehicle = VehicleModel(model=row["plant_model"], friction=row["friction"])
        (record,), _ = run_vehicle_experiment(
            experiment, vehicle, margin, pairs=[(row["filter"], 0.5)]
        )
        for key in ("max_abs_y", "violations", "max_lateral_acceleration", "model_margin"):
            assert row[key] == record[key], key
        assert int(row["vehicle"]) == 2
        run = run_from_row(row)
        assert vehicle_model(run) == vehicle
        assert run.params["model_margin"] == margin
        if row["filter"] == "prev" and margin != "none":  # a stored row rebuilds its run
            rebuilt = build_experiment(run)
            pairs = [(row["filter"], 0.5)]
            (again,), _ = run_vehicle_experiment(rebuilt, vehicle, margin, pairs=pairs)
            assert again["max_abs_y"] == row["max_abs_y"]
            rebuilt_rows += 1
    assert rebuilt_rows == 2
    # friction changes no trajectory of the st model (its tyre has no peak): recorded as given
    st = frame[frame["plant_model"] == "st"]
    assert np.allclose(sorted(set(st["friction"])), [0.6, 1.0])


def test_the_report_renders_a_vehicle_row_on_its_vehicle(tmp_path: Path) -> None:
    """``render_run_videos`` of a CommonRoad row draws that run: its frames are those of
    ``prevlane render``'s panel of the same vehicle, not of the linear plant's run."""
    import imageio.v3 as iio
    from prevlane.experiments.cmd_render import render_videos
    from prevlane.experiments.sweep.report import _render_defaults, render_run_videos

    grid = {"u_max": [0.5], "filters": ["prev"], "plant": ["st"]}
    spec = parse_spec(_spec(grid, duration=2.0))
    clear_cache()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run_sweep(spec, tmp_path / "out", progress=False)
        (path,) = render_run_videos(tmp_path / "out", [spec.runs()[0].run_id], size=(320, 96))
        run = spec.runs()[0]
        args = _render_defaults()
        args.__dict__.update(size=(320, 96), lanes=None, traffic=0, seed=run.params["road_seed"])
        args.__dict__.update(side_by_side=False, fps=25.0, no_progress=True)
        frames = {}
        for name, vehicle in (("vehicle", vehicle_model(run)), ("linear", None)):
            args.out = tmp_path / f"{name}.mp4"
            render_videos(build_experiment(run), ["prev"], args, vehicle=vehicle)
            frames[name] = iio.imread(args.out, index=40)
    shown = iio.imread(path, index=40)
    assert np.array_equal(shown, frames["vehicle"])
    assert not np.array_equal(shown, frames["linear"])


@pytest.mark.slow
def test_the_html_report_videos_of_a_vehicle_sweep_show_the_vehicle(tmp_path: Path) -> None:
    """The HTML report's video of a CommonRoad sweep (the legacy alone's worst departure) is the
    side-by-side of that vehicle's runs, frame for frame."""
    import imageio.v3 as iio
    from prevlane.experiments.html_report import sweep_videos
    from prevlane.experiments.run_videos import render_comparison

    grid = {"u_max": [0.5], "filters": ["none", "prev"], "plant": ["st"]}
    spec = parse_spec(_spec(grid, duration=2.0))
    clear_cache()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run_sweep(spec, tmp_path / "out", progress=False)
        videos, _ = sweep_videos(tmp_path / "out")
        assert videos, "no video chosen"
        run = spec.runs()[0]
        again = render_comparison(
            build_experiment(run),
            ["none", "prev"],
            0.5,
            tmp_path / "again.mp4",
            vehicle=vehicle_model(run),
        )
    shown = iio.imread(videos[0].path, index=30)
    assert np.array_equal(shown, iio.imread(again["path"], index=30))


def test_the_curve_axis_runs_the_speed_profile_and_keeps_constant_speed_ids(tmp_path) -> None:
    """``curve_lateral_acceleration = ["none", 3.0]``: the constant-speed runs keep the ids of a
    spec without the axis, the others carry the axis and are the library's runs slowing for
    curves, and a stored row rebuilds its run."""
    from prevlane.experiments.vehicle_study import vehicle_scenario

    plain = {"u_max": [0.5], "filters": ["prev"], "plant": ["st"]}
    grid = {**plain, "curve_lateral_acceleration": ["none", 3.0]}
    spec = parse_spec(_spec(grid, duration=3.0))
    runs = spec.runs()
    assert len(runs) == 2
    base_ids = [r.run_id for r in parse_spec(_spec(plain, duration=3.0)).runs()]
    constant = [r for r in runs if "curve_lateral_acceleration" not in r.params]
    assert [r.run_id for r in constant] == base_ids
    clear_cache()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = run_sweep(spec, tmp_path / "out", progress=False)
        assert (result.ok, result.failed) == (2, 0)
        frame = read_results(tmp_path / "out")
        (row,) = frame[frame["curve_lateral_acceleration"] == 3.0].to_dict("records")
        run = run_from_row(row)
        assert run.params["curve_lateral_acceleration"] == 3.0
        assert run.run_id == next(r.run_id for r in runs if r not in constant)
        experiment = build_experiment(run)
        scenario = vehicle_scenario(experiment, vehicle_model(run), 3.0)
        (record,), _ = run_vehicle_experiment(
            experiment, vehicle_model(run), pairs=[("prev", 0.5)], scenario=scenario
        )
    assert row["max_abs_y"] == record["max_abs_y"] and row["min_speed"] == record["min_speed"]
