"""Forward invariance of ``|y| <= y_max`` in closed loop with the Prev-CBF filter.

Closed loop: a random legacy input (piecewise constant, uniform in ``[-2 u_max, 2 u_max]``,
redrawn every 50 ms) filtered by ``SafetyFilter(PreviewCBF(...), solver="exact")`` and applied
as a zero-order hold for one control period. The plant is simulated exactly: the matrix
exponential of the augmented ``[[A, B, Bd, 0], [0, 0, 0, 0], [0, 0, 0, I], [0, 0, 0, 0]]``
(first-order hold on ``d`` over each period, built in ``core_oracles`` independently of
prevlane), with ``|y|`` also checked at 1 ms sub-steps inside longer periods. At each step the
preview is the true ``d`` sampled on a 3 s grid (10 ms).

Tolerance: the theory is continuous-time; a sampled-data filter can creep past ``y_max`` while it
holds the output at the edge (docs/mathematics.md, section 6). Measured here with the random
legacy input (seeds 1-5; max |y| - y_max):
exoskeleton 1 ms: -1.6e-3 .. -3.6e-4 rad; lane keeping 10 ms: -1.8e-3 .. -7.2e-4 m for seeds
1, 2, 3, 5 and +3.2e-3 m (21 infeasible steps) for seed 4; lane keeping 1 ms: -2.3e-3 ..
-6.9e-4 m. The random legacy input reverses every 50 ms on average, so it rarely holds the output
at the edge long enough to creep: the measured margin is negative and the bound is therefore
``y_max`` itself (tolerance 0; rounding the measurement up cannot give anything looser without
exceeding 2x it). Seed 4 at 10 ms and a legacy input that pushes outward all the time (holding at
the edge) do creep; they are xfail tests below, with the measured figures in their reasons.
"""

from __future__ import annotations

import numpy as np
import pytest

from prevlane import FilterStatus, LinearSystem, Preview, PreviewCBF, PreviewGrid, SafetyFilter
from prevlane.sampled import SampledPreviewCBF
from tests.core.core_oracles import (
    EXO_A,
    EXO_B,
    EXO_BD,
    EXO_C,
    EXO_U_MAX,
    EXO_Y_MAX,
    LK,
    LK_U_MAX,
    LK_Y_MAX,
    exo_torque,
    foh_matrix,
    lane_matrices,
)

GRID = PreviewGrid.uniform(horizon=3.0, step=0.01)
LEGACY_PERIOD = 0.05

#: Allowed ``max |y| - y_max`` for the random-legacy runs (see the module docstring).
CREEP_BOUND = 0.0
#: Allowed creep while a legacy input holds the output at the edge, 1 ms, for a straightforward
#: filter (1 mm); a filter whose fallback brakes the violated
#: side measured 0.3 mm here (test-local experiment), prevlane as is 32 mm.
HOLD_CREEP_BOUND_1MS = 1e-3


def _road_curvature(seed: int, duration: float):
    """A random road as a function of time at ``v0``: straights, clothoid ramps and arcs with
    radii 150-300 m of alternating sign; piecewise linear curvature (1/m) in time."""
    rng = np.random.default_rng(seed)
    knots, kappas = [0.0], [0.0]
    t, sign = 0.0, rng.choice([-1.0, 1.0])
    while t < duration + GRID.horizon + 1.0:
        target = sign / rng.uniform(150.0, 300.0) if rng.random() < 0.8 else 0.0
        t += rng.uniform(0.5, 1.5)  # clothoid ramp
        knots.append(t)
        kappas.append(target)
        t += rng.uniform(1.0, 4.0)  # arc (or straight)
        knots.append(t)
        kappas.append(target)
        sign = -sign
    knots, kappas = np.array(knots), np.array(kappas)
    return lambda tt: np.interp(tt, knots, kappas)


def closed_loop(system, y_max, u_max, d, dt, duration, seed, substeps, legacy=None, sampled=False):
    """Simulate; returns (max |y| over all sub-steps, infeasible steps, statuses, active
    fraction). ``legacy(t, rng)`` overrides the random piecewise-constant legacy input."""
    A, B, Bd, C = system.A, system.B, system.Bd, system.C
    barrier = (
        SampledPreviewCBF(system, y_max, u_max, period=dt)
        if sampled
        else PreviewCBF(system, y_max, u_max)
    )
    flt = SafetyFilter(barrier, solver="exact")
    rng = np.random.default_rng(seed)
    h = dt / substeps
    step = foh_matrix(A, B, Bd, h)
    n_steps = round(duration / dt)
    every = round(LEGACY_PERIOD / dt)
    x = np.zeros(A.shape[0])
    max_y = 0.0
    infeasible = 0
    statuses: dict[FilterStatus, int] = {}
    interventions = 0
    k = 0.0
    for i in range(n_steps):
        t = i * dt
        if legacy is not None:
            k = legacy(t)
        elif i % every == 0:
            k = rng.uniform(-2 * u_max, 2 * u_max)
        pv = Preview(GRID, d(t + GRID.times))
        r = flt.step(x, pv, k)
        statuses[r.status] = statuses.get(r.status, 0) + 1
        infeasible += not r.feasible
        interventions += r.intervened
        assert abs(r.u[0]) <= u_max
        slope = (d(t + dt) - d(t)) / dt
        for j in range(substeps):
            tj = t + j * h
            z = np.concatenate([x, r.u, [d(tj)], [slope]])
            x = step @ z
            max_y = max(max_y, abs(float(C[0] @ x)))
    return max_y, infeasible, statuses, interventions / n_steps


def _run(
    plant, system, y_max, u_max, d, dt, duration, seed, record_property, legacy=None, sampled=False
):
    substeps = max(1, round(dt / 1e-3))
    max_y, infeasible, statuses, active = closed_loop(
        system, y_max, u_max, d, dt, duration, seed, substeps, legacy, sampled
    )
    creep = max_y - y_max
    tag = f"{plant}_dt{dt * 1e3:g}ms_seed{seed}" + ("_hold" if legacy else "")
    tag += "_sampled" if sampled else ""
    record_property(f"{tag}_max_abs_y", max_y)
    record_property(f"{tag}_margin", -creep)
    print(
        f"\n[invariance] {tag}: max|y| = {max_y:.6f} (y_max {y_max}), margin y_max - max|y| = "
        f"{-creep:+.3e}, infeasible steps = {infeasible}, active fraction = {active:.1%}, "
        f"statuses = { {s.value: c for s, c in statuses.items()} }"
    )
    return creep, infeasible, statuses, active


EXO = LinearSystem(EXO_A, EXO_B, EXO_BD, EXO_C)
LANE = LinearSystem(*lane_matrices())


def _lane_d(seed: int):
    kappa = _road_curvature(seed + 6, 20.0)
    return lambda t: LK["v0"] * kappa(t)


@pytest.mark.parametrize(
    "seed", [1, 2, 3] + [pytest.param(seed, marks=pytest.mark.slow) for seed in (4, 5)]
)
def test_exoskeleton_closed_loop_stays_safe(seed, record_property) -> None:
    creep, infeasible, statuses, active = _run(
        "exo", EXO, EXO_Y_MAX, EXO_U_MAX, exo_torque, 1e-3, 10.0, seed, record_property
    )
    assert active > 0.01  # the filter really had to work
    assert creep <= CREEP_BOUND
    assert infeasible == 0, statuses


@pytest.mark.parametrize("seed", [1, 2, 3, 5])
def test_lane_keeping_closed_loop_stays_safe_10ms(seed, record_property) -> None:
    creep, infeasible, statuses, active = _run(
        "lane", LANE, LK_Y_MAX, LK_U_MAX, _lane_d(seed), 1e-2, 20.0, seed, record_property
    )
    assert active > 0.01
    assert creep <= CREEP_BOUND
    assert infeasible == 0, statuses


@pytest.mark.parametrize(
    "seed", [2] + [pytest.param(seed, marks=pytest.mark.slow) for seed in (1, 3, 4, 5)]
)
def test_lane_keeping_closed_loop_stays_safe_1ms(seed, record_property) -> None:
    creep, infeasible, statuses, active = _run(
        "lane", LANE, LK_Y_MAX, LK_U_MAX, _lane_d(seed), 1e-3, 20.0, seed, record_property
    )
    assert active > 0.01
    assert creep <= CREEP_BOUND
    assert infeasible == 0, statuses


@pytest.mark.xfail(
    strict=True,
    reason="sampled-data loss of authority at T_s -> 0 of the continuous-time formulation "
    "(docs/mathematics.md, section 6; treated by prevlane.sampled, see the test at the end): "
    "lane keeping, "
    "10 ms, seed 4: 5 infeasible steps, max|y| - y_max = +1.1e-3 m (3.2e-3 m with 21 infeasible "
    "steps before the recovery input was fixed)",
)
def test_lane_keeping_closed_loop_10ms_seed4(record_property) -> None:
    creep, infeasible, statuses, _ = _run(
        "lane", LANE, LK_Y_MAX, LK_U_MAX, _lane_d(4), 1e-2, 20.0, 4, record_property
    )
    assert infeasible == 0, statuses
    assert creep <= CREEP_BOUND


def test_lane_keeping_holding_at_the_edge_1ms(record_property) -> None:
    def legacy(t: float) -> float:
        return 2 * LK_U_MAX * (1.0 if (t // 5.0) % 2 == 0 else -1.0)

    creep, _, _, _ = _run(
        "lane", LANE, LK_Y_MAX, LK_U_MAX, _lane_d(1), 1e-3, 20.0, 1, record_property, legacy
    )
    assert creep <= HOLD_CREEP_BOUND_1MS


def test_sampled_prev_cbf_treats_the_seed4_loss_of_authority(record_property) -> None:
    """The run above, with the sampled-data Prev-CBF (prevlane.sampled): feasible throughout and
    within y_max on a 1 ms grid between the 10 ms control instants."""
    creep, infeasible, statuses, _ = _run(
        "lane", LANE, LK_Y_MAX, LK_U_MAX, _lane_d(4), 1e-2, 20.0, 4, record_property, sampled=True
    )
    assert infeasible == 0, statuses
    assert creep <= 1e-4


@pytest.mark.slow
def test_sampled_prev_cbf_holds_the_edge_1ms(record_property) -> None:
    def legacy(t: float) -> float:
        return 2 * LK_U_MAX * (1.0 if (t // 5.0) % 2 == 0 else -1.0)

    creep, infeasible, statuses, _ = _run(
        "lane",
        LANE,
        LK_Y_MAX,
        LK_U_MAX,
        _lane_d(1),
        1e-3,
        20.0,
        1,
        record_property,
        legacy,
        sampled=True,
    )
    assert infeasible == 0, statuses
    assert creep <= 1e-6
