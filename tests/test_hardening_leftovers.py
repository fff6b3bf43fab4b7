"""Input checks that span modules: the step limit of a simulation, and sweep specs whose roads
take a ``name`` or need more steering than a bound allows."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from prevlane.experiments.lane_keeping import BeyondInputBoundWarning
from prevlane.experiments.sweep.spec import parse_spec
from prevlane.experiments.sweep.worker import build_experiment

from prevlane import sim
from prevlane.errors import ConfigurationError
from prevlane.sim import SimulationConfig


def test_simulation_config_refuses_more_steps_than_it_can_record():
    at_limit = SimulationConfig(dt=np.float32(0.5), duration=np.int64(sim.MAX_STEPS // 2))
    assert at_limit.n_steps == sim.MAX_STEPS
    with pytest.raises(ConfigurationError) as info:
        SimulationConfig(dt=0.01, duration=1e9)
    message = str(info.value)
    assert message.startswith("duration (1e+09 s) / dt (0.01 s) = 1e+11 steps")
    assert f"at most MAX_STEPS = {sim.MAX_STEPS:.0e} steps" in message and "\n" not in message
    overflow = r"^duration \(1e\+300 s\) / dt \(1e-300 s\) = inf "
    with pytest.raises(ConfigurationError, match=overflow):
        SimulationConfig(dt=1e-300, duration=1e300)


def _lane_spec(road):
    return {
        "plant": "lane-keeping",
        "duration": 1.0,
        "road": road,
        "grid": {"u_max": [0.5, 3.0], "filters": ["none"]},
    }


def test_a_sweep_road_may_be_named():
    spec = parse_spec(_lane_spec({"generator": "arc", "params": {"radius": 90.0, "name": "bend"}}))
    names = {build_experiment(run).road_geometry.name for run in spec.runs()}
    assert names == {"bend"}


def test_loading_a_sweep_of_roads_beyond_the_bound_does_not_warn():
    """Loading builds the experiment of every road; only running one warns."""
    road = {
        "generator": "arc",
        "params": {"radius": 2.0, "angle": 1.0, "transition_length": 1.0, "lead_in": 5.0},
    }
    with warnings.catch_warnings():
        warnings.simplefilter("error", BeyondInputBoundWarning)
        spec = parse_spec(_lane_spec(road))
    run = next(r for r in spec.runs() if r.params["u_max"] == 0.5)
    with pytest.warns(BeyondInputBoundWarning, match="more than u_max = 0.5 rad"):
        record, _ = build_experiment(run).run_one("none", 0.5)
    assert record["beyond_input_bound"] is True
