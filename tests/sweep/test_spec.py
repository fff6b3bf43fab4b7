"""Sweep specs: validation (bad keys are named, with the valid ones), expansion and run ids."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from prevlane.experiments.sweep.spec import (
    SpecError,
    UnknownSpecKeyError,
    load_spec,
    parse_spec,
    run_id_of,
)

from prevlane.errors import ConfigurationError

EXAMPLE = Path(__file__).resolve().parents[2] / "experiments" / "sweep_example.toml"


def lane(**extra):
    data = {
        "plant": "lane-keeping",
        "duration": 5.0,
        "road": {"generator": "random", "seeds": [0, 1]},
        "grid": {"u_max": [0.1, 0.2], "filters": ["none", "prev"]},
    }
    data.update(extra)
    return data


def test_example_spec_loads_and_expands() -> None:
    spec = load_spec(EXAMPLE)
    runs = spec.runs()
    assert spec.name == "example" and spec.plant == "lane-keeping"
    assert len(runs) == spec.n_runs == 6 * 3 * 4
    assert len({r.run_id for r in runs}) == len(runs)
    assert {r.params["filter"] for r in runs} == {"none", "standard", "prev", "prev-ct"}


@pytest.mark.parametrize(
    ("data", "bad", "hint"),
    [
        ({**lane(), "durations": 3.0}, "durations", "duration"),
        ({**lane(), "grid": {"u_mx": [0.1]}}, "grid.u_mx", "u_max"),
        ({**lane(), "road": {"generator": "random", "seed": [1]}}, "road[0].seed", "seeds"),
        (
            {**lane(), "road": {"generator": "random", "seeds": [1], "params": {"lenght": 5.0}}},
            "road[0].params.lenght",
            "length",
        ),
        ({**lane(), "options": {"lqr": {"q": [1, 0, 0, 0], "rr": 3.0}}}, "options[0].lqr.rr", "r"),
        (
            {**lane(), "road": {"generator": "random", "seeds": {"start": 0, "cnt": 3}}},
            "road[0].seeds.cnt",
            "count",
        ),
        ({**lane(), "options": {"f0bound": "trajectory"}}, "options[0].f0bound", "f0_bound"),
    ],
)
def test_unknown_key_is_named_with_the_valid_ones(data, bad, hint) -> None:
    with pytest.raises(UnknownSpecKeyError) as info:
        parse_spec(data)
    message = str(info.value)
    assert repr(bad) in message
    assert f"did you mean {hint!r}" in message
    assert "valid keys are" in message
    assert isinstance(info.value, ConfigurationError) and isinstance(info.value, ValueError)


def test_broken_toml_file_names_the_key(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text('plant = "lane-keeping"\n[grid]\nu_max = 0.1\nfilter = ["prev"]\n')
    with pytest.raises(UnknownSpecKeyError, match=r"'grid.filter'.*did you mean 'filters'"):
        load_spec(path)
    path.write_text('plant = "lane-keeping"\n[grid\n')
    with pytest.raises(SpecError, match="not valid TOML"):
        load_spec(path)


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"plant": "lane-kepping"}, r"plant must be one of .*did you mean 'lane-keeping'"),
        ({**lane(), "grid": {"filters": ["prev", "prevv"]}}, r"unknown filter 'prevv'"),
        (
            {**lane(), "grid": {"u_max": [0.1, -0.2]}},
            r"grid.u_max = \[0.1, -0.2\]: u_max must be > 0, got -0.2",
        ),
        ({**lane(), "grid": {"u_max": [0.1, 0.1]}}, r"twice"),
        ({**lane(), "grid": {"v0": "fast"}}, r"grid.v0 must be a finite number"),
        (
            {**lane(), "road": {"generator": "randm", "seeds": [1]}},
            r"unknown road generator 'randm' \(did you mean 'random'\?\)",
        ),
        ({**lane(), "road": {"generator": "random"}}, r"is random and needs seeds"),
        ({**lane(), "road": {"generator": "arc", "seeds": [1]}}, r"deterministic"),
        ({**lane(), "road": {"generator": "random", "seeds": [1, -2]}}, r"integer >= 0"),
        (
            {**lane(), "road": {"generator": "random", "seeds": {"start": 0, "count": 0}}},
            r"count must be an integer >= 1",
        ),
        ({**lane(), "road": {"files": ["missing.json"]}}, r"missing.json.*No such file"),
        ({**lane(), "road": {"files": ["none/*.json"]}}, r"matches no file"),
        ({**lane(), "road": {"files": ["a.json"], "generator": "arc"}}, r"either generator"),
        ({**lane(), "options": {"f0_bound": "tight"}}, r"options\[0\].f0_bound"),
        ({**lane(), "options": {"lqr": {"q": [1, 0, 0]}}}, r"options\[0\].lqr"),
        ({**lane(), "preview_step": 5.0}, r"grid.preview_horizon = 3, preview_step = 5: "),
        ({"plant": "exoskeleton", "road": {"generator": "arc"}}, r"lane-keeping' only"),
        ({"plant": "exoskeleton", "grid": {"v0": 3.0}}, r"'grid.v0'"),
        ({"plant": "exoskeleton", "grid": {"filters": ["prev-ct"]}}, r"unknown filter"),
    ],
)
def test_bad_values_are_named(data, match, tmp_path: Path) -> None:
    with pytest.raises(SpecError, match=match):
        parse_spec(data, base_dir=tmp_path)


def test_seeds_range_and_list_expand_the_same() -> None:
    a = parse_spec(lane(road={"generator": "random", "seeds": {"start": 3, "count": 2}}))
    b = parse_spec(lane(road={"generator": "random", "seeds": [3, 4]}))
    assert [r.run_id for r in a.runs()] == [r.run_id for r in b.runs()]
    assert [r.params["road_seed"] for r in a.runs()][::4] == [3, 4]


def test_run_id_is_a_hash_of_the_canonical_parameters() -> None:
    spec = parse_spec(lane())
    run = spec.runs()[0]
    assert run.run_id == run_id_of(run.params)
    assert run.run_id == run_id_of(json.loads(json.dumps(run.params)))  # JSON round trip
    # ints for floats, defaults written out, other key order: the same runs
    same = parse_spec(
        {
            "grid": {
                "filters": ["none", "prev"],
                "u_max": [0.1, 0.2],
                "v0": 20,
                "dt": 0.01,
                "alpha": 10,
                "preview_horizon": 3,
            },
            "road": {"seeds": [0, 1], "generator": "random"},
            "options": {"f0_bound": "state-bounds", "lqr": {"q": [1, 0, 0.1, 0], "r": 200}},
            "duration": 5,
            "plant": "lane-keeping",
            "name": "other name",
        }
    )
    assert [r.run_id for r in same.runs()] == [r.run_id for r in spec.runs()]
    changed = parse_spec(
        lane(grid={"u_max": [0.1, 0.2], "filters": ["none", "prev"], "alpha": 5.0})
    )
    assert not {r.run_id for r in changed.runs()} & {r.run_id for r in spec.runs()}


def test_axes_multiply(tmp_path: Path) -> None:
    spec = parse_spec(
        lane(
            grid={
                "v0": [15.0, 20.0],
                "u_max": [0.1, 0.2, 0.3],
                "filters": ["none", "prev"],
                "alpha": [5.0, 10.0],
                "dt": [0.01, 0.02],
                "preview_horizon": [2.0, 3.0],
            },
            options=[{"f0_bound": "state-bounds"}, {"f0_bound": "trajectory"}],
        )
    )
    runs = spec.runs()
    assert len(runs) == spec.n_runs == 2 * 2 * 3 * 2 * 2 * 2 * 2 * 2
    assert len({r.run_id for r in runs}) == len(runs)
    groups = {r.group_key for r in runs}
    assert len(groups) == len(runs) // 6  # u_max x filter share an experiment


def test_road_files_enter_the_id_by_name_and_content(tmp_path: Path) -> None:
    from prevlane.roads import make_road, save_road

    folder = tmp_path / "roads"
    folder.mkdir()
    save_road(make_road("arc", radius=100.0, angle=0.5), folder / "a.json")
    save_road(make_road("straight", length=100.0), folder / "b.json")
    data = lane(road={"files": ["roads/*.json"]})
    spec = parse_spec(data, base_dir=tmp_path)
    runs = spec.runs()
    assert spec.n_runs == len(runs) == 2 * 4
    assert {r.params["road_file"] for r in runs} == {"roads/a.json", "roads/b.json"}
    assert all(Path(r.road_path).is_absolute() for r in runs)
    # moving the folder keeps the ids; editing a file changes its runs' ids
    moved = tmp_path / "moved"
    (tmp_path / "roads").rename(tmp_path / "moved_roads")
    moved.mkdir()
    (tmp_path / "moved_roads").rename(moved / "roads")
    assert [r.run_id for r in parse_spec(data, base_dir=moved).runs()] == [r.run_id for r in runs]
    save_road(make_road("arc", radius=90.0, angle=0.5), moved / "roads" / "a.json")
    edited = {r.run_id for r in parse_spec(data, base_dir=moved).runs()}
    assert len(edited & {r.run_id for r in runs}) == 4  # only b.json's runs are the same


def test_exoskeleton_spec() -> None:
    spec = parse_spec(
        {
            "plant": "exoskeleton",
            "duration": 2.0,
            "grid": {"u_max": [1.1, 2.0], "filters": ["none", "prev"]},
            "options": {"edot_max": "derived"},
        }
    )
    runs = spec.runs()
    assert len(runs) == 4 and spec.roads == ()
    assert "v0" not in runs[0].params and "road" not in runs[0].params
    assert runs[0].params["options"] == {"edot_max": None, "tau_amplitude": 0.43}


# -- every run checked by its experiment when the spec loads ------------------------------------

#: Specs with one value that the experiment rejects, with the text naming its TOML key and
#: value. The preview grid, the period and the speed are the experiment's checks
#: (experiments/lane_keeping.py, prevlane/sim.py); the sweep names where the spec gives them.
REJECTED = [
    ({"preview_step": 0.07}, "grid.preview_horizon = 3, preview_step = 0.07: "),
    ({"grid": {"filters": ["prev"], "dt": [0.01, 5.0]}}, "grid.dt = 5, grid.preview_horizon = 3: "),
    ({"grid": {"filters": ["prev"], "v0": 1e-6}}, "grid.v0 = 1e-06: "),
    (
        {
            "road": [
                {"generator": "random", "seeds": [0]},
                {"generator": "arc", "params": {"radius": -5.0}},
            ]
        },
        'road[1].generator = "arc", road[1].params.radius = -5: radius must be > 0',
    ),
    (
        {
            "road": {
                "generator": "random",
                "seeds": [3, 4],
                "params": {"length": 320.0, "straight_length": [40.0, 10.0]},
            }
        },
        'road[0].generator = "random", road[0].seeds (seed 3), '
        "road[0].params.straight_length = [40, 10]: ",
    ),
    (
        {
            "road": {
                "generator": "random",
                "seeds": [0],
                "params": {"length": 320.0, "x0": math.nan},
            }
        },
        "road[0].params.x0 must be finite, got nan",
    ),
]


@pytest.mark.parametrize(("change", "named"), REJECTED)
def test_every_run_is_checked_when_the_spec_loads(change, named) -> None:
    with pytest.raises(SpecError) as info:
        parse_spec({**lane(), **change})
    message = str(info.value)
    assert named in message and "\n" not in message


def test_an_exoskeleton_run_is_checked_when_the_spec_loads() -> None:
    with pytest.raises(SpecError, match=r"^grid.preview_horizon = 2, preview_step = 0.3: "):
        parse_spec(
            {"plant": "exoskeleton", "preview_step": 0.3, "grid": {"preview_horizon": [3.0, 2.0]}}
        )


@pytest.mark.parametrize(
    ("toml", "named"),
    [
        ("preview_step = 0.07", "grid.preview_horizon = 3, preview_step = 0.07: "),
        ("[grid]\ndt = [5.0]", "grid.dt = 5, grid.preview_horizon = 3: "),
        ("[grid]\nv0 = 1e-6", "grid.v0 = 1e-06: "),
        (
            '[[road]]\ngenerator = "arc"\nparams = {radius = -5.0}',
            'road[0].generator = "arc", road[0].params.radius = -5: radius must be > 0',
        ),
    ],
)
def test_dry_run_rejects_a_bad_run_in_one_line(toml, named, tmp_path: Path, capsys) -> None:
    from prevlane.experiments import cli

    spec = tmp_path / "spec.toml"
    spec.write_text(f'plant = "lane-keeping"\nduration = 5.0\n{toml}\n')
    out = tmp_path / "out"
    assert cli.main(["sweep", str(spec), "--out", str(out), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("prevlane sweep: error: ")
    assert named in err and "Traceback" not in err
    assert not out.exists()


def test_numpy_numbers_are_taken_for_floats_and_ints() -> None:
    plain = parse_spec(
        lane(
            duration=5,
            preview_step=0.25,
            road={
                "generator": "random",
                "seeds": {"start": 0, "count": 2},
                "params": {"length": 320.0, "design_speed": 12},
            },
            grid={"u_max": [0.125, 0.25], "filters": ["prev"], "v0": 20, "alpha": 10.0},
            options={"nu_max": 0.5, "lqr": {"q": [1, 0, 0.125, 0], "r": 200}},
        )
    )
    numpy = parse_spec(
        lane(
            duration=np.int64(5),
            preview_step=np.float32(0.25),
            road={
                "generator": "random",
                "seeds": {"start": np.int64(0), "count": np.int32(2)},
                "params": {"length": np.float64(320.0), "design_speed": np.int64(12)},
            },
            grid={
                "u_max": [np.float32(0.125), np.float64(0.25)],
                "filters": ["prev"],
                "v0": np.int64(20),
                "alpha": np.float32(10.0),
            },
            options={
                "nu_max": np.float32(0.5),
                "lqr": {"q": [np.int64(1), 0, np.float32(0.125), 0], "r": np.int64(200)},
            },
        )
    )
    assert [r.run_id for r in numpy.runs()] == [r.run_id for r in plain.runs()]
    for value in (True, "20", None):
        with pytest.raises(SpecError, match=r"^grid.v0 must be a finite number"):
            parse_spec(lane(grid={"v0": value}))
