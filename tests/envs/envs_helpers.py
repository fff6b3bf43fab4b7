"""Helpers shared by the ``prevlane.envs`` tests (imported by path; not a package)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np


def run_episode(env: Any, policy: Callable[[np.ndarray], Any], **reset: Any) -> dict[str, Any]:
    """Drive ``env`` with ``policy`` to the end; returns observations, rewards, flags, infos."""
    obs, info = env.reset(**reset)
    observations, rewards, infos = [obs], [], [info]
    terminated = truncated = False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        observations.append(obs)
        rewards.append(reward)
        infos.append(info)
    return {
        "obs": np.array(observations),
        "rewards": np.array(rewards),
        "infos": infos,
        "terminated": terminated,
        "truncated": truncated,
    }
