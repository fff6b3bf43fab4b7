"""The episodes the batch tests step together: four lane-keeping roads (as disturbances
``d = v0 kappa``, rad/s), their initial states and steering bounds, one of which cannot follow
its road (the filter reports infeasible steps), on one timing."""

from __future__ import annotations

import numpy as np

from prevlane.sim import SimulationConfig
from tests.core.core_oracles import LK

DT = 0.01
CONFIG = SimulationConfig(dt=DT, duration=4.0, preview_horizon=2.0, preview_step=0.01)
V0 = LK["v0"]


def arc(t0, t1, kappa):
    """``d(t) = v0 kappa`` on ``[t0, t1)`` s, 0 elsewhere."""
    return lambda t: V0 * kappa * ((np.asarray(t) >= t0) & (np.asarray(t) < t1))


#: A left arc, a slalom, a right bend, and an arc too sharp for the last bound (0.03 rad).
ROADS = (
    arc(0.5, 3.0, 0.02),
    lambda t: V0 * 0.02 * np.sin(0.9 * np.asarray(t)),
    arc(1.0, 10.0, -0.02),
    arc(0.3, 2.5, 0.04),
)
X0 = np.array(
    [[0.0, 0.0, 0.0, 0.0], [0.1, 0.05, -0.01, 0.0], [-0.2, 0.0, 0.02, 0.01], [0.3, 0.0, 0.0, 0.0]]
)
#: Steering bounds (rad), one per road.
U_MAX = (0.18, 0.12, 0.18, 0.03)
