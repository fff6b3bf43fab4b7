"""The CommonRoad vehicle in the environment (config keys ``plant``, ``vehicle``, ``friction``)
and in ``prevlane render`` (``--plant``, ``--vehicle``, ``--friction``, ``--model-margin``)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from prevlane.experiments.lane_keeping import LaneKeepingExperiment
from prevlane.experiments.vehicle_study import run_vehicle_experiment, vehicle_scenario

import prevlane.envs as penvs
from prevlane.envs import LaneKeepingEnv
from prevlane.envs.config import LaneKeepingConfig
from prevlane.errors import ConfigurationError
from prevlane.plants.bicycle import lateral_system
from prevlane.plants.vehicle import VehicleModel, VehiclePlant
from prevlane.sim import ExactStepper

#: Largest difference (m) allowed between the environment's y(t) and the library run's: both
#: step the same ClosedLoop with the same VehiclePlant, filter and LQR, so only rounding may
#: differ.
SAME_RUN_TOL = 1e-12


def test_the_default_environment_keeps_the_linear_plant() -> None:
    env = LaneKeepingEnv(duration=0.1)
    assert env.config.plant == "linear" and env.config.friction is None
    assert env.config.vehicle_model is None and env.plant is None
    assert isinstance(env.stepper, ExactStepper)
    env.close()
    assert LaneKeepingConfig(plant="linear") == LaneKeepingConfig()
    with_mapping = LaneKeepingConfig(plant="linear", vehicle={"M": 1500.0})
    assert with_mapping.params().M == 1500.0 and with_mapping.vehicle_model is None


@pytest.mark.parametrize(
    ("keys", "field", "text"),
    [
        ({"plant": "sx"}, "plant", "did you mean 'st'?"),
        ({"plant": 1}, "plant", "one of linear, st, std, mb"),
        ({"plant": "st", "vehicle": 4}, "vehicle", "got 4"),
        ({"plant": "st", "vehicle": True}, "vehicle", "bool"),
        ({"plant": "st", "vehicle": {"M": 1500.0}}, "vehicle", "CommonRoad parameter set"),
        ({"vehicle": 2}, "vehicle", "linear plant"),
        ({"friction": 0.6}, "friction", "needs a CommonRoad plant"),
        ({"plant": "std", "friction": 0.0}, "friction", "got 0"),
        ({"plant": "std", "friction": 2.5}, "friction", "(0, 2]"),
        ({"plant": "std", "friction": "wet"}, "friction", "'wet'"),
        ({"plant": "st", "input_delay": 0.02}, "input_delay", "only with the linear plant"),
        (
            {"plant": "mb", "curvature_bound": 0.02, "preview_error": 0.001},
            "preview_error",
            "linear",
        ),
        ({"plant": "st", "initial_state": (0.1, 1.0, 0.0, 0.0)}, "initial_state", "[y, 0, psi"),
    ],
)
def test_bad_plant_keys_give_one_line_naming_the_key(keys, field, text) -> None:
    with pytest.raises(ConfigurationError) as info:
        LaneKeepingConfig.from_mapping(keys)
    message = str(info.value)
    assert message.startswith(f"config[{field!r}]") and "\n" not in message, message
    assert info.value.field == f"config[{field!r}]"
    assert text in message, message


def test_a_misspelt_plant_key_is_named() -> None:
    with pytest.raises(ConfigurationError, match=r"'plnt' \(did you mean 'plant'\?\)"):
        LaneKeepingConfig.from_mapping({"plnt": "st"})


def test_the_vehicle_keys_are_filled_in_and_round_trip() -> None:
    config = LaneKeepingConfig.from_mapping({"plant": "std", "friction": np.float32(0.6)})
    assert (config.vehicle, config.friction) == (2, 0.6)
    assert config.vehicle_model == VehicleModel(model="std", vehicle=2, friction=0.6)
    assert config.params() == VehicleModel(model="std").linear_params(config.v0, config.y_max)
    assert LaneKeepingConfig.from_mapping(config.to_dict()) == config
    assert LaneKeepingConfig.from_mapping({"plant": "st", "vehicle": np.int64(3)}).vehicle == 3


def test_the_env_steps_the_vehicle_and_draws_it_at_its_own_pose() -> None:
    """The observation is the plant's measured road-frame state, the model the identified
    bicycle, the ego the vehicle's global pose (highway-env's frame: y down, so (X, -Y, -Psi)),
    and ``s`` the vehicle's true station."""
    env = LaneKeepingEnv(plant="st", vehicle=1, duration=3.0, road="arc")
    obs, _ = env.reset(seed=0)
    plant = env.plant
    assert isinstance(plant, VehiclePlant) and env.stepper is plant
    identified = lateral_system(VehicleModel(vehicle=1).linear_params(env.v0, env.y_max))
    assert np.array_equal(env.system.A, identified.A)
    assert np.array_equal(env.system.B, identified.B)
    for _ in range(100):
        obs, _, terminated, _, info = env.step(np.array([0.003]))
        assert not terminated
    assert np.array_equal(obs[:4], plant.measurement)
    assert info["y"] == plant.measurement[0] and info["s"] == plant.station
    pose = plant.state
    assert np.array_equal(env.vehicle.position, [pose[0], -pose[1]])
    assert env.vehicle.heading == -pose[4]
    # the pose is the vehicle's, not the road-frame placement (they differ by the station drift)
    drift = abs(plant.station - env.v0 * env.t)
    assert drift > 1e-6
    env.reset(seed=1)
    assert env.plant is not plant and env.t == 0.0  # one plant per episode
    env.close()


@settings(max_examples=8, deadline=None)
@given(
    y=st.floats(-1.5, 1.5, allow_nan=False),
    psi=st.floats(-0.2, 0.2, allow_nan=False),
    road=st.sampled_from(["arc", "s-curve", "straight"]),
)
def test_the_initial_state_places_the_car(y: float, psi: float, road: str) -> None:
    """``initial_state = [y, 0, psi, 0]`` starts the car at offset y, relative heading psi:
    the sensor reads them back (projection accuracy)."""
    env = LaneKeepingEnv(plant="st", road=road, duration=0.1, initial_state=(y, 0.0, psi, 0.0))
    obs, _ = env.reset(seed=0)
    assert obs[0] == pytest.approx(y, abs=1e-9)
    assert obs[2] == pytest.approx(psi, abs=1e-12)
    assert obs[1] == 0.0 and obs[3] == 0.0
    env.close()


def _env_run(experiment, vehicle, name: str, u_max: float, margin="none") -> np.ndarray:
    """y(t) of one environment episode driven as :func:`run_vehicle_experiment` drives it."""
    from prevlane.experiments.run_videos import experiment_panel

    panel = experiment_panel(experiment, name, u_max, 64, 48, vehicle=vehicle, model_margin=margin)
    env = panel.env
    obs, info = env.reset(seed=0)
    ys = [info["y"]]
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(panel.policy(obs))
        ys.append(info["y"])
        done = terminated or truncated
    env.close()
    return np.array(ys)


@pytest.mark.parametrize(
    ("model", "friction", "name", "margin"),
    [("st", 1.0, "prev", "none"), ("std", 0.6, "prev", 0.05), ("st", 1.0, "standard", "none")],
)
def test_an_env_episode_is_the_library_vehicle_run(model, friction, name, margin) -> None:
    """The environment on a CommonRoad plant, through the library run's filter and LQR, gives
    the measured y(t) of :func:`run_vehicle_experiment` (to rounding) through the first curve."""
    experiment = LaneKeepingExperiment(u_max_values=(0.5,), filters=(name,), duration=8.0)
    vehicle = VehicleModel(model=model, friction=friction)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        records, trajectories = run_vehicle_experiment(experiment, vehicle, margin)
    library = trajectories[(name, 0.5)].x[:, 0]
    assert np.max(np.abs(library)) > 0.05  # the curve moves the car
    ys = _env_run(experiment, vehicle, name, 0.5, margin)
    assert ys.shape == library.shape
    assert np.max(np.abs(ys - library)) <= SAME_RUN_TOL
    assert records[0]["model_margin"] == (0.0 if margin == "none" else margin)


def test_the_panel_refuses_a_vehicle_the_env_keys_cannot_carry() -> None:
    from prevlane.experiments.run_videos import experiment_panel

    experiment = LaneKeepingExperiment(u_max_values=(0.5,), filters=("prev",), duration=1.0)
    with pytest.raises(ConfigurationError, match="actuator settings"):
        experiment_panel(experiment, "prev", 0.5, 64, 48, vehicle=VehicleModel(speed_gain=3.0))


def test_the_wrapper_accepts_a_filter_on_the_identified_model() -> None:
    env = LaneKeepingEnv(plant="st", duration=1.0)
    experiment = LaneKeepingExperiment(u_max_values=(0.18,), filters=("prev",), duration=1.0)
    scenario = vehicle_scenario(experiment, VehicleModel())
    wrapped = penvs.SafetyFilterWrapper(env, scenario.safety_filter("prev", env.system, 0.18, 0.0))
    wrapped.reset(seed=0)
    _, _, _, _, info = wrapped.step(np.array([0.18]))
    assert "intervened" in info
    wrapped.close()


def test_prevlane_render_draws_the_vehicle_run(tmp_path, capsys) -> None:
    """``prevlane render --plant st``: a real mp4 whose panels' y(t) are the library vehicle
    runs' (``run_vehicle_experiment``, to rounding), and the printed max|y| theirs."""
    from prevlane.experiments import cli
    from prevlane.experiments.cmd_render import render_videos

    out = tmp_path / "vehicle.mp4"
    argv = ["render", "--plant", "st", "--vehicle", "2", "--friction", "0.8"]
    argv += ["--filters", "none", "prev", "--side-by-side", "--u-max", "0.5", "--duration", "6"]
    argv += ["--fps", "5", "--size", "128x96", "--out", str(out), "--no-progress"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert cli.main(argv) == 0
    printed = capsys.readouterr().out
    assert out.stat().st_size > 1000
    experiment = LaneKeepingExperiment(u_max_values=(0.5,), filters=("none", "prev"), duration=6)
    vehicle = VehicleModel(model="st", vehicle=2, friction=0.8)
    records, trajectories = run_vehicle_experiment(experiment, vehicle)
    for record in records:
        line = next(line for line in printed.splitlines() if line.split()[0] == record["filter"])
        shown = float(line.split("max|y| = ")[1].split()[0])
        assert shown == round(record["max_abs_y"], 3), line
    # the same command's panels, step by step
    args = cli.build_parser().parse_args(argv)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        (result,) = render_videos(experiment, ["none", "prev"], args, vehicle=vehicle)
    for name, infos in zip(result["filters"], result["infos"], strict=True):
        ys = np.array([info["y"] for info in infos])
        library = trajectories[(name, 0.5)].x[:, 0]
        assert ys.shape == library.shape
        assert np.max(np.abs(ys - library)) <= SAME_RUN_TOL, name
    assert result["frames"] == 6 * 5 and result["size"] == (128, 96)


@pytest.mark.parametrize(
    ("flags", "flag"),
    [
        (["--friction", "0.6"], "--friction"),
        (["--plant", "sx"], "--plant"),
        (["--plant", "st", "--vehicle", "9"], "--vehicle"),
        (["--plant", "st", "--input-delay", "0.02"], "input_delay"),
    ],
)
def test_prevlane_render_refuses_bad_vehicle_flags(tmp_path, capsys, flags, flag) -> None:
    from prevlane.experiments import cli

    out = tmp_path / "never.mp4"
    assert cli.main(["render", *flags, "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert flag in err and len(err.splitlines()) == 1, err
    assert not out.exists()
