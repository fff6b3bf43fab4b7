"""Slowing for curves and the servo-aware filter everywhere: the environment (config key,
observation, decode), an episode through the scheduled LQR and filter equal to the library run,
``prevlane render`` and ``prevlane lane-keeping`` with ``--curve-lateral-acceleration`` and
``--filters prev-servo``."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from prevlane.experiments.lane_keeping import LaneKeepingExperiment
from prevlane.experiments.vehicle_study import run_vehicle_experiment, vehicle_scenario

from prevlane.envs import LaneKeepingEnv
from prevlane.errors import ConfigurationError
from prevlane.plants.vehicle import VehicleModel

SAME_RUN_TOL = 1e-12
#: Cruise speed and curves' lateral acceleration at which the filters act on the s-curve road.
V0, A_LAT, U_MAX = 30.0, 8.0, 0.18


def test_the_observation_carries_the_profile_speeds() -> None:
    env = LaneKeepingEnv(plant="st", v0=V0, curve_lateral_acceleration=3.0, duration=2.0)
    obs, info = env.reset(seed=0)
    n = env.grid.n_samples
    assert obs.shape == env.observation_space.shape == (4 + 2 * n,)
    profile = env.speed_profile
    assert profile is not None and profile.min_speed < V0
    np.testing.assert_array_equal(obs[4 + n :], profile.speed_at(env.grid.times))
    x, preview = env.decode(obs)
    np.testing.assert_array_equal(preview.values, env.preview.values)  # bit for bit
    assert env.plant.speed == pytest.approx(profile.speed(0.0), abs=1e-12)
    for _ in range(50):
        obs, _, _, _, info = env.step(np.array([0.0]))
    np.testing.assert_array_equal(env.decode(obs)[1].values, env.preview.values)
    assert info["s"] == pytest.approx(float(profile.station_at(0.5)), abs=0.05)
    env.close()


@pytest.mark.parametrize(
    ("config", "key"),
    [
        ({"curve_lateral_acceleration": 3.0}, "curve_lateral_acceleration"),
        ({"plant": "st", "curve_lateral_acceleration": 0.0}, "curve_lateral_acceleration"),
        ({"plant": "st", "curve_lateral_acceleration": "3"}, "curve_lateral_acceleration"),
    ],
)
def test_bad_curve_lateral_acceleration_in_the_env_config(config, key) -> None:
    with pytest.raises(ConfigurationError) as info:
        LaneKeepingEnv(**config)
    message = str(info.value)
    assert message.startswith(f"config[{key!r}]") and "\n" not in message


def _env_run(experiment, name: str) -> tuple[np.ndarray, int]:
    """y(t) and the intervening steps of one episode of the panel ``prevlane render`` draws."""
    from prevlane.experiments.run_videos import experiment_panel

    panel = experiment_panel(
        experiment, name, U_MAX, 64, 48, vehicle=VehicleModel(), curve_lateral_acceleration=A_LAT
    )
    env = panel.env
    obs, info = env.reset(seed=0)
    ys, acted = [info["y"]], 0
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(panel.policy(obs))
        ys.append(info["y"])
        acted += bool(info.get("intervened"))
        done = terminated or truncated
    env.close()
    return np.array(ys), acted


@pytest.mark.parametrize("name", ["prev", "prev-servo", "standard"])
def test_an_env_episode_slowing_for_curves_is_the_library_run(name: str) -> None:
    """Through the scheduled LQR and filter (prev-servo reading the environment plant's wheel
    angle) an environment episode gives the library run's measured y(t) to rounding."""
    experiment = LaneKeepingExperiment(road="s-curve", u_max_values=(U_MAX,), v0=V0)
    vehicle = VehicleModel()
    scenario = vehicle_scenario(experiment, vehicle, A_LAT)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        (record,), trajectories = run_vehicle_experiment(
            experiment, vehicle, scenario=scenario, pairs=[(name, U_MAX)]
        )
        ys, acted = _env_run(experiment, name)
    library = trajectories[(name, U_MAX)].x[:, 0]
    assert record["intervention_l1"] > 0.0 and acted > 0  # the filter acted
    assert record["scheduled_speeds"] > 1
    assert ys.shape == library.shape
    assert np.max(np.abs(ys - library)) <= SAME_RUN_TOL


def test_the_wrapper_takes_the_servo_aware_filter() -> None:
    import prevlane.envs as penvs

    env = LaneKeepingEnv(plant="st", duration=1.0)
    experiment = LaneKeepingExperiment(u_max_values=(0.18,), filters=("prev",), duration=1.0)
    scenario = vehicle_scenario(experiment, VehicleModel())
    servo, _ = scenario.controllers("prev-servo", env.system, 0.18, vehicle_plant=lambda: env.plant)
    wrapped = penvs.SafetyFilterWrapper(env, servo)
    _, info = wrapped.reset(seed=0)
    assert info["filter"] == "prev-servo"
    _, _, _, _, info = wrapped.step(np.array([0.18]))
    assert "intervened" in info and info["filter"] == "prev-servo"
    wrapped.close()
    with pytest.raises(ConfigurationError, match="barrier and step"):
        LaneKeepingEnv(plant="st", duration=1.0).check_filter(object())


def test_lane_keeping_cli_slows_for_curves_with_prev_servo(tmp_path, capsys) -> None:
    from prevlane.experiments import cli

    out = tmp_path / "run"
    argv = ["lane-keeping", "--plant", "st", "--v0", str(V0), "--u-max", str(U_MAX)]
    argv += ["--curve-lateral-acceleration", str(A_LAT), "--filters", "none", "prev-servo"]
    argv += ["--out", str(out), "--no-figures"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert cli.main(argv) == 0
    records = json.loads((out / "records.json").read_text())
    assert [r["filter"] for r in records] == ["none", "prev-servo"]
    for r in records:
        assert r["curve_lateral_acceleration"] == A_LAT and r["min_speed"] < V0
    assert records[1]["intervention_l1"] > 0.0
    assert "prev-servo" in capsys.readouterr().out


@pytest.mark.parametrize("command", ["lane-keeping", "render"])
def test_prev_servo_without_a_vehicle_is_one_line(command, tmp_path, capsys) -> None:
    from prevlane.experiments import cli

    out = tmp_path / ("run" if command == "lane-keeping" else "v.mp4")
    assert cli.main([command, "--filters", "prev-servo", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--filters prev-servo needs a CommonRoad plant" in err[0]
