"""The reliability sweep: random roads of every generator, speeds, input bounds and safe initial
states, the sampled-data Prev-CBF (``prev``) in the loop.

The claim tested, and the conditions it holds under: the plant is the filter's own linear
bicycle model at constant speed, the preview is exact and covers the braking manoeuvre
(3 s), and the control period equals the filter's period. Then an episode whose filter steps
were all feasible never leaves ``|y| <= y_max`` at the control instants (to 1e-9 m) nor between
them (to 1e-6 m, the sampled-data tolerance of :mod:`prevlane.sampled`); and an episode that
does leave it was flagged (a step with ``feasible`` False) before it left.
"""

from __future__ import annotations

import numpy as np
import pytest
from prevlane.experiments.lane_keeping import LaneKeepingExperiment
from prevlane.roads import make_road

from prevlane import Preview
from prevlane.sim import ExactStepper

U_MAX_VALUES = (0.1, 0.18, 0.3, 0.5)
GENERATORS = ("straight", "arc", "s-curve", "random")
Y_MAX = 0.6
AT_SAMPLES_TOL = 1e-9
BETWEEN_SAMPLES_TOL = 1e-6
MAX_DURATION = 20.0


def _road(name: str, rng: np.random.Generator, v0: float) -> tuple[dict, int | None]:
    if name == "straight":
        return {"length": float(rng.uniform(150.0, 300.0))}, None
    if name == "random":
        return {"length": float(rng.uniform(300.0, 500.0)), "design_speed": v0}, int(
            rng.integers(1_000_000)
        )
    radius, transition = float(rng.uniform(50.0, 400.0)), float(rng.uniform(20.0, 100.0))
    params = {
        "radius": radius,
        "angle": transition / radius + float(rng.uniform(0.1, 1.2)),
        "transition_length": transition,
        "lead_in": float(rng.uniform(10.0, 50.0)),
        "lead_out": float(rng.uniform(50.0, 160.0)),
    }
    params["direction" if name == "arc" else "first"] = str(rng.choice(["left", "right"]))
    return params, None


def _max_between_samples(system, traj, sub: int = 10) -> float:
    """Largest |y| on a grid ``sub`` times finer than the control period, propagated exactly
    from the recorded states and inputs, over the steps near the bound."""
    stepper = ExactStepper(system, traj.dt / sub)
    worst = 0.0
    for k in np.flatnonzero(np.abs(traj.y) > Y_MAX - 1e-2):
        x = traj.x[k]
        d0, d1 = traj.d[k], traj.d[min(k + 1, traj.n_steps - 1)]
        for j in range(sub):
            x = stepper.step(x, traj.u[k], d0 + (d1 - d0) * j / sub, d0 + (d1 - d0) * (j + 1) / sub)
            worst = max(worst, abs(float(system.C[0] @ x)))
    return worst


def _episode(seed: int) -> dict:
    rng = np.random.default_rng(seed)
    name = GENERATORS[seed % len(GENERATORS)]
    v0 = float(rng.uniform(15.0, 30.0))
    u_max = float(rng.choice(U_MAX_VALUES))
    params, road_seed = _road(name, rng, v0)
    length = make_road(name, seed=road_seed, **params).length
    exp = LaneKeepingExperiment(
        road=name,
        road_seed=road_seed,
        road_params=params,
        v0=v0,
        u_max_values=(u_max,),
        filters=("prev",),
        duration=min(length / v0, MAX_DURATION),
    )
    comp = exp.composition("prev", u_max)
    cbf = comp.safety_filter.barrier
    grid = exp.config().grid
    preview0 = Preview(grid, exp.disturbance.sample(grid.times))
    while True:  # a random initial offset and heading inside the certified set
        x0 = np.array([rng.uniform(-0.5, 0.5), 0.0, rng.uniform(-0.02, 0.02), 0.0])
        ev = cbf.evaluate(x0, preview0, 0.0)
        if ev.certified and min(ev.h_up, ev.h_lo) >= 0.0:
            break
    traj = comp.simulate(x0, exp.disturbance, exp.config())
    excess = np.abs(traj.y) - Y_MAX
    violations = np.flatnonzero(excess > AT_SAMPLES_TOL)
    flagged = np.flatnonzero(~traj.feasible)
    return {
        "seed": seed,
        "road": name,
        "v0": v0,
        "u_max": u_max,
        "traj": traj,
        "system": comp.system,
        "violations": violations,
        "flagged": flagged,
    }


def _check(episodes: list[dict]) -> dict:
    feasible = [e for e in episodes if e["flagged"].size == 0]
    for e in feasible:
        assert e["violations"].size == 0, (e["seed"], e["road"], e["v0"], e["u_max"])
        worst = _max_between_samples(e["system"], e["traj"])
        assert worst <= Y_MAX + BETWEEN_SAMPLES_TOL, (e["seed"], worst - Y_MAX)
    for e in episodes:
        if e["violations"].size:
            assert e["flagged"].size and e["flagged"][0] < e["violations"][0], (
                e["seed"],
                e["road"],
                e["v0"],
                e["u_max"],
            )
    return {
        "episodes": len(episodes),
        "feasible": len(feasible),
        "violating": sum(e["violations"].size > 0 for e in episodes),
        "roads": {name: sum(e["road"] == name for e in episodes) for name in GENERATORS},
    }


def test_reliability_sweep_fast():
    summary = _check([_episode(seed) for seed in range(48)])
    assert all(count >= 12 for count in summary["roads"].values())
    assert summary["feasible"] >= 24, summary  # most episodes stay feasible: a real check


@pytest.mark.slow
def test_reliability_sweep_at_scale():
    summary = _check([_episode(seed) for seed in range(1000, 2000)])
    print(summary)
    assert summary["feasible"] >= 500, summary
