"""highway-env scenes, the ``prevlane/LaneKeeping-v0`` environment, the safety-filter wrapper
and offscreen rendering.

This is the only part of prevlane that imports gymnasium, highway-env and pygame
(docs/architecture.md). Importing it registers the environment id :data:`ENV_ID` with gymnasium::

    import gymnasium as gym
    import prevlane.envs  # registers prevlane/LaneKeeping-v0

    env = gym.make("prevlane/LaneKeeping-v0", render_mode="rgb_array", u_max=0.18)
    env = prevlane.envs.SafetyFilterWrapper(env, "prev")   # Prev-CBF between policy and env

gymnasium 1.x has no plugin system (the ``gymnasium.envs`` entry points of gym 0.26 and
gymnasium 0.26-0.29 are no longer read), so nothing registers the id before this module is
imported. Without the import, gymnasium's ``"module:id"`` form imports it::

    env = gym.make("prevlane.envs:prevlane/LaneKeeping-v0", u_max=0.18)
"""

from __future__ import annotations

import os

# pygame-ce prints a banner on import unless told not to.
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import gymnasium as gym  # noqa: E402

from prevlane.envs.config import LaneKeepingConfig  # noqa: E402
from prevlane.envs.lane_keeping import LaneKeepingEnv  # noqa: E402
from prevlane.envs.lanes import RoadLane, road_network  # noqa: E402
from prevlane.envs.wrapper import (  # noqa: E402
    FILTER_INFO_KEYS,
    WRAPPER_FILTERS,
    SafetyFilterWrapper,
)

__all__ = [
    "ENV_ID",
    "FILTER_INFO_KEYS",
    "WRAPPER_FILTERS",
    "LaneKeepingConfig",
    "LaneKeepingEnv",
    "RoadLane",
    "SafetyFilterWrapper",
    "register_envs",
    "road_network",
]

#: The gymnasium id of :class:`LaneKeepingEnv`.
ENV_ID = "prevlane/LaneKeeping-v0"


def register_envs() -> None:
    """Register :data:`ENV_ID` with gymnasium (idempotent; done on import)."""
    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="prevlane.envs.lane_keeping:LaneKeepingEnv",
            # gym.make_vec(ENV_ID, num_envs=N): N episodes on one batch loop (no rendering)
            vector_entry_point="prevlane.envs.vector:LaneKeepingVectorEnv",
        )


register_envs()
