"""Named scenarios (experiments/scenarios.py) and the lane-keeping command's --legacy/--scenario."""

from __future__ import annotations

import json
import warnings

import pytest
from prevlane.experiments import cli
from prevlane.experiments.scenarios import SCENARIOS, get_scenario

from prevlane.errors import ConfigurationError


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_every_scenario_builds(name: str) -> None:
    scenario = SCENARIOS[name]
    experiment = scenario.experiment()
    assert experiment.v0 == scenario.v0 and experiment.u_max_values == scenario.u_max_values
    assert experiment.legacy_driver == scenario.legacy_driver
    # a road given replaces the scenario's road and its parameters
    other = scenario.experiment(road="straight", duration=1.0)
    assert other.road == "straight" and other.road_params is None


def test_curve_entry_shows_the_claim() -> None:
    """The main job: the Prev-CBF intervenes later and less than the standard CBF, and no later
    than the latest rescue time; the standard CBF has no authority at a slightly smaller bound
    where the Prev-CBF stays feasible."""
    experiment = get_scenario("curve-entry").experiment(
        filters=("none", "standard", "prev"), u_max_values=(0.13, 0.14)
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        records, _ = experiment.run()
    by = {(r["filter"], r["u_max"]): r for r in records}
    prev, standard = by[("prev", 0.14)], by[("standard", 0.14)]
    assert prev["first_intervention_time"] > standard["first_intervention_time"] + 0.5
    assert prev["intervention_l1"] < 0.8 * standard["intervention_l1"]
    assert prev["input_tv"] < standard["input_tv"]
    assert prev["feasible"] and prev["safe"] and prev["rescue_margin"] >= 0.0
    assert by[("none", 0.14)]["departure_time"] is not None
    assert by[("standard", 0.13)]["reason"] == "a_max <= 0" and by[("prev", 0.13)]["feasible"]


def test_unknown_scenario() -> None:
    with pytest.raises(ConfigurationError, match=r"--scenario must be one of curve-entry, .*'x'"):
        get_scenario("x")


def test_cli_scenario_with_overrides(tmp_path, capsys) -> None:
    out = tmp_path / "lk"
    argv = ["lane-keeping", "--scenario", "straight", "--filters", "none", "--u-max", "0.2"]
    argv += ["--duration", "1", "--no-figures", "--out", str(out), "--legacy-seed", "2"]
    assert cli.main(argv) == 0
    text = capsys.readouterr().out
    assert "legacy delayed (DelayedDriver(delay=" in text and "x0 = [0.4, 0, 0, 0]" in text
    (record,) = json.loads((out / "records.json").read_text())
    assert record["legacy"] == "delayed" and record["legacy_seed"] == 2
    assert record["initial_state"] == [0.4, 0.0, 0.0, 0.0] and record["u_max"] == 0.2


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--legacy", "hold", "--legacy-seed", "-1"], "--legacy-seed: legacy_seed must be an"),
        (["--legacy-seed", "1"], "--legacy-seed: legacy_seed (1) applies to the drivers"),
        (
            ["--legacy", "pure-pursuit", "--preview-horizon", "0.3"],
            "--legacy: legacy pure-pursuit looks 8 m ahead",
        ),
        (
            ["--initial-state", "0", "0", "nan", "0"],
            "--initial-state: initial_state[2] must be finite",
        ),
    ],
)
def test_cli_legacy_errors(tmp_path, capsys, argv: list[str], message: str) -> None:
    assert cli.main(["lane-keeping", *argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "records.json").exists()
