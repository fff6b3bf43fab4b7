"""A barrier written by a user (the README's ``SpeedLimit``) works with the filter and the
simulation loop through the ``prevlane.Barrier`` protocol alone."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from prevlane import ConfigurationError, SafetyFilter
from prevlane.plants import exoskeleton
from prevlane.sim import SimulationConfig, simulate

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


def _readme_speed_limit():
    block = next(
        b for b in re.findall(r"```python\n(.*?)```", README, flags=re.S) if "class SpeedLimit" in b
    )
    namespace: dict = {}
    exec(compile(block.split("\n\nflt = ")[0], "README SpeedLimit", "exec"), namespace)
    return namespace["SpeedLimit"]


def test_user_barrier_keeps_its_bound_in_closed_loop():
    system = exoskeleton.joint_system()
    barrier = _readme_speed_limit()(system, v_max=0.1, u_max=3.0, gamma=20.0)
    config = SimulationConfig(dt=1e-3, duration=5.0, preview_horizon=0.5, preview_step=0.01)
    push = lambda t, x, preview: [3.0 * np.sign(np.sin(2.0 * t))]  # noqa: E731 - bang-bang legacy
    traj = simulate(
        system, np.zeros(2), exoskeleton.interaction_torque, push, config, SafetyFilter(barrier)
    )
    speed = np.abs(traj.x[:, 1])
    assert np.all(traj.feasible)
    assert traj.intervened.mean() > 0.5  # the legacy input alone would exceed the limit
    # the condition holds in continuous time; a 1 ms hold lets |ydot| pass v_max by O(dt)
    assert speed.max() <= 0.1 + 1e-3, speed.max()
    free = simulate(system, np.zeros(2), exoskeleton.interaction_torque, push, config, u_max=3.0)
    assert np.abs(free.x[:, 1]).max() > 0.5


def test_filter_names_what_a_barrier_lacks():
    class Incomplete:
        u_max = np.ones(1)

        def evaluate(self, x, preview):
            raise AssertionError("not reached")

    with pytest.raises(ConfigurationError, match="has no system, y_max, n_constraints"):
        SafetyFilter(Incomplete())
