"""Same inputs, same outputs (bit for bit), and braking plans cached per preview grid."""

from __future__ import annotations

import numpy as np
import pytest

from prevlane import Preview, PreviewCBF, PreviewGrid, SafetyFilter, StandardCBF
from tests.core.core_oracles import EXO_U_MAX, EXO_Y_MAX, LK_U_MAX, LK_Y_MAX, exo_torque

pytestmark = pytest.mark.filterwarnings(
    "ignore:The default value of raise_error:PendingDeprecationWarning"
)


def _cases(rng: np.random.Generator, n: int):
    grid = PreviewGrid.uniform(3.0, 0.01)
    for _ in range(n):
        x = np.array([rng.uniform(-0.22, 0.22), rng.uniform(-0.5, 0.5)])
        pv = Preview(grid, exo_torque(rng.uniform(0, 10) + grid.times))
        yield x, pv, rng.uniform(-2.4, 2.4)


def _fingerprint(result) -> bytes:
    ev = result.evaluation
    parts = [
        result.u,
        np.array([result.h_up, result.h_lo, result.stopping_time]),
        ev.G,
        ev.b,
        np.array(ev.hdot_offset),
        ev.u_brake,
        np.array([ev.y_stop, ev.ydot]),
    ]
    return b"".join(np.ascontiguousarray(p, dtype=float).tobytes() for p in parts) + (
        f"{result.status}{result.feasible}{result.intervened}".encode()
    )


@pytest.mark.parametrize("solver", ["exact", "osqp"])
def test_fresh_filters_replay_bit_identically(solver, exo_system) -> None:
    """Two independently built barriers and filters fed the same sequence agree bit for bit."""
    runs = []
    for _ in range(2):
        flt = SafetyFilter(PreviewCBF(exo_system, EXO_Y_MAX, EXO_U_MAX), solver=solver)
        runs.append(
            [_fingerprint(flt.step(x, pv, k)) for x, pv, k in _cases(np.random.default_rng(4), 200)]
        )
    assert runs[0] == runs[1]


def test_exact_filter_is_a_pure_function(exo_system) -> None:
    """The exact path has no state: repeating inputs on one filter repeats the outputs."""
    flt = SafetyFilter(PreviewCBF(exo_system, EXO_Y_MAX, EXO_U_MAX), solver="exact")
    cases = list(_cases(np.random.default_rng(5), 100))
    first = [_fingerprint(flt.step(x, pv, k)) for x, pv, k in cases]
    second = [_fingerprint(flt.step(x, pv, k)) for x, pv, k in cases]
    assert first == second


def test_osqp_warm_start_history_stays_within_tolerance(exo_system) -> None:
    """The OSQP path warm-starts from the previous solve, so one filter fed the same input
    twice may differ in the last bits (measured ~1e-11); it must stay well inside 1e-8."""
    flt = SafetyFilter(PreviewCBF(exo_system, EXO_Y_MAX, EXO_U_MAX), solver="osqp")
    cases = list(_cases(np.random.default_rng(6), 100))
    first = np.array([flt.step(x, pv, k).u[0] for x, pv, k in cases])
    second = np.array([flt.step(x, pv, k).u[0] for x, pv, k in cases])
    assert np.max(np.abs(first - second)) <= 1e-8


def test_standard_cbf_is_deterministic(lane_system) -> None:
    grid = PreviewGrid.uniform(3.0, 0.01)
    pv = Preview(grid, 0.1 * np.ones(grid.n_samples))
    x = np.array([0.5, 0.2, 0.01, 0.0])
    a = SafetyFilter(StandardCBF(lane_system, LK_Y_MAX, LK_U_MAX, 3.0)).step(x, pv, 0.3)
    b = SafetyFilter(StandardCBF(lane_system, LK_Y_MAX, LK_U_MAX, 3.0)).step(x, pv, 0.3)
    assert _fingerprint(a) == _fingerprint(b)


def test_plans_are_cached_per_grid(exo_system) -> None:
    cbf = PreviewCBF(exo_system, EXO_Y_MAX, EXO_U_MAX)
    g1 = PreviewGrid.uniform(3.0, 0.01)
    g2 = PreviewGrid.uniform(3.0, 0.01)  # a different object with the same times
    p1 = cbf.plan(Preview(g1, np.zeros(301)))
    assert cbf.plan(Preview(g1, np.ones(301))) is p1
    assert cbf.plan(Preview(g2, np.zeros(301))) is p1
    assert cbf.plan(Preview(PreviewGrid(np.array(g1.times)), np.zeros(301))) is p1
    p3 = cbf.plan(Preview(PreviewGrid.uniform(3.0, 0.02), np.zeros(151)))
    assert p3 is not p1
    # evaluating uses the cached plan: same object after evaluations with new values
    cbf.evaluate(np.array([0.1, 0.1]), Preview(g2, np.full(301, 0.2)))
    assert cbf.plan(Preview(g1, np.zeros(301))) is p1
    # plans are per barrier (u_max is part of the plan)
    other = PreviewCBF(exo_system, EXO_Y_MAX, 2.0)
    assert other.plan(Preview(g1, np.zeros(301))) is not p1


def test_plan_cache_is_least_recently_used(exo_system) -> None:
    cbf = PreviewCBF(exo_system, EXO_Y_MAX, EXO_U_MAX)
    hot = Preview(PreviewGrid.uniform(0.2, 0.01), np.zeros(21))
    p_hot = cbf.plan(hot)
    for i in range(16):
        grid = PreviewGrid(np.linspace(0.0, 0.2 + 0.01 * (i + 1), 5))
        cbf.plan(Preview(grid, np.zeros(5)))
        assert cbf.plan(hot) is p_hot  # used again after every other grid
