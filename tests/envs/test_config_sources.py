"""The environment's configuration checks each key once, with the experiment's own checks: the
road keys by the same :class:`roads.RoadSource`, the timing by :class:`prevlane.sim.
SimulationConfig`, the vehicle by :class:`~prevlane.plants.bicycle.BicycleParams`, and its
defaults are the library's."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from prevlane.experiments.lane_keeping import LaneKeepingExperiment
from prevlane.roads import RoadSource

import prevlane.envs as penvs
from prevlane.envs.config import LaneKeepingConfig
from prevlane.errors import ConfigurationError
from prevlane.plants.bicycle import DEFAULT_U_MAX, DEFAULT_V0, DEFAULT_Y_MAX, BicycleParams
from prevlane.preview import DEFAULT_PREVIEW_HORIZON, DEFAULT_PREVIEW_STEP
from prevlane.sim import DEFAULT_DT, SimulationConfig


def _message(build) -> str:
    with pytest.raises(ConfigurationError) as info:
        build()
    return str(info.value)


def test_the_road_comes_from_the_experiments_road_source() -> None:
    keys = {"road": "Arc", "road_params": {"radius": 90.0, "angle": 0.5}}
    config = LaneKeepingConfig(**keys)
    experiment = LaneKeepingExperiment(**keys)
    assert config.road_source == experiment.road_source == RoadSource(**keys)
    assert config.road == experiment.road == "arc"
    assert config.road_source.build() == experiment.road_geometry


@pytest.mark.parametrize(
    "keys",
    [
        {"road": "scurve"},
        {"road_params": [1, 2]},
        {"road_file": "x.json", "road_seed": 3},
        {"road_seed": -1},
        {"road_seed": 2.0},
    ],
    ids=["generator", "params", "file and seed", "negative seed", "float seed"],
)
def test_bad_road_keys_get_the_experiments_message(keys) -> None:
    assert _message(lambda: LaneKeepingConfig(**keys)) == _message(
        lambda: LaneKeepingExperiment(**keys)
    )


@pytest.mark.parametrize(
    "timing",
    [{"preview_step": 0.07}, {"dt": 5.0}, {"dt": 0.5, "duration": 0.2}, {"dt": "0.01"}],
    ids=["step not dividing", "horizon below dt", "duration below dt", "dt a string"],
)
def test_the_timing_is_checked_as_a_simulation_config(timing) -> None:
    """At construction of the configuration (before any environment is built), with the message
    of :class:`~prevlane.sim.SimulationConfig`."""
    full = {
        "dt": DEFAULT_DT,
        "duration": 1.0,
        "preview_horizon": DEFAULT_PREVIEW_HORIZON,
        "preview_step": DEFAULT_PREVIEW_STEP,
        **timing,
    }
    expected = _message(lambda: SimulationConfig(**full))
    assert _message(lambda: LaneKeepingConfig(**full)) == expected


def test_the_vehicle_is_checked_by_its_parameters() -> None:
    assert _message(lambda: LaneKeepingConfig(vehicle={"M": -1.0})) == _message(
        lambda: BicycleParams(M=-1.0)
    )
    assert _message(lambda: LaneKeepingConfig(v0="fast")) == _message(
        lambda: BicycleParams(v0="fast")
    )
    config = LaneKeepingConfig(v0=np.float32(15.0), vehicle={"Cf": np.float32(80000.0)})
    assert config.params() == BicycleParams(v0=15.0, Cf=80000.0)


def test_the_defaults_are_the_librarys() -> None:
    config, experiment = LaneKeepingConfig(), LaneKeepingExperiment()
    assert (config.v0, config.y_max, config.u_max) == (DEFAULT_V0, DEFAULT_Y_MAX, DEFAULT_U_MAX)
    for name in ("v0", "dt", "preview_horizon", "preview_step", "road", "road_kwargs"):
        assert getattr(config, name) == getattr(experiment, name), name
    env = gym.make(penvs.ENV_ID).unwrapped
    assert env.n_steps == experiment.config().n_steps
