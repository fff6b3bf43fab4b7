"""Fixtures of the highway-env environment tests (``prevlane.envs``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from prevlane.experiments.lane_keeping import LaneKeepingExperiment

import prevlane.envs  # noqa: F401  (registers prevlane/LaneKeeping-v0)


@pytest.fixture(scope="session")
def experiment() -> LaneKeepingExperiment:
    """The lane-keeping experiment with its defaults (S-curve, v0 = 20 m/s, dt = 10 ms)."""
    return LaneKeepingExperiment()


@pytest.fixture(scope="session")
def lqr_policy(experiment) -> Callable[[Any], Callable[[np.ndarray], np.ndarray]]:
    """``lqr_policy(env)`` -> ``policy(obs)``: the experiment's LQR reading the observation."""

    def make(env: Any) -> Callable[[np.ndarray], np.ndarray]:
        base = env.unwrapped
        legacy = experiment.legacy

        def policy(obs: np.ndarray) -> np.ndarray:
            x, preview = base.decode(obs)
            return legacy(base.t, x, preview)

        return policy

    return make
