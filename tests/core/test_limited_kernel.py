"""The compiled evaluation of the limited-preview Prev-CBF (``prevlane._limited_kernel``) against
its pure-Python reference (``prevlane._limited_step._Step``).

Both run the same algorithm on the same plan; they differ only in the order of floating-point
sums (numpy products over whole chunks against C loops column by column). Expected agreement on
every random state, preview, nominal input and set of inputs in flight: the same status, the
same recovery input, and every number of the evaluation (barriers, rows, bounds, offsets, the
stop and its time, ``y``, ``ydot``) to 1e-12 relative (absolute below 1).
"""

from __future__ import annotations

import math
import os
import pickle
import subprocess
import sys
from copy import deepcopy

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from prevlane import Preview, PreviewGrid, prediction
from prevlane import limited as limited_module
from prevlane._limited_step import (
    CERTIFIED,
    EMPTY,
    NO_STOP_AFTER_HOLD,
    NO_STOP_NOW,
    _Step,
)
from prevlane.errors import NonFiniteError
from prevlane.limited import LimitedPreviewCBF
from prevlane.plants import bicycle, exoskeleton

compiled = pytest.mark.skipif(
    limited_module.LIMITED_KERNEL != "compiled",
    reason="compiled kernels disabled (PREVLANE_PURE_PYTHON) or not built",
)

DT = 0.01
V0 = 20.0
KAPPA_MAX = 0.01
LANE = bicycle.lateral_system(bicycle.BicycleParams(v0=V0))
EXO = exoskeleton.joint_system()
LANE_BOUNDS = (-V0 * KAPPA_MAX, V0 * KAPPA_MAX)
EXO_BOUNDS = (-exoskeleton.TAU_AMPLITUDE, exoskeleton.TAU_AMPLITUDE)
#: agreement required, relative to max(1, |value|)
TOL = 1e-12

MEASURED = {"worst": 0.0, "cases": 0}


@pytest.fixture(scope="module", autouse=True)
def _report():
    yield
    print(
        f"\n[limited kernel vs python] {MEASURED['cases']} evaluations: largest difference "
        f"{MEASURED['worst']:.2e} (relative to max(1, |value|))"
    )


def test_limited_kernel_is_built() -> None:
    """The limited kernel is in use whenever the prediction kernel is (both are built by
    setup.py, both are switched off by PREVLANE_PURE_PYTHON)."""
    if prediction.KERNEL == "compiled":
        assert limited_module.LIMITED_KERNEL == "compiled", (
            "prevlane._limited_kernel did not build or import: rebuild with "
            "`python setup.py build_ext --inplace`"
        )
    else:
        assert limited_module.LIMITED_KERNEL == "python"


def test_pure_python_is_forced_by_the_environment() -> None:
    """PREVLANE_PURE_PYTHON=1 selects the reference for the limited-preview barrier too."""
    env = dict(os.environ, PREVLANE_PURE_PYTHON="1")
    out = subprocess.run(
        [sys.executable, "-c", "import prevlane.limited as m; print(m.LIMITED_KERNEL)"],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.strip() == "python"


def _close(a: float, b: float, what: str) -> None:
    if math.isnan(a) or math.isnan(b):
        assert math.isnan(a) and math.isnan(b), (what, a, b)
        return
    if math.isinf(a) or math.isinf(b):
        assert a == b, (what, a, b)
        return
    difference = abs(a - b) / max(1.0, abs(a), abs(b))
    MEASURED["worst"] = max(MEASURED["worst"], difference)
    assert difference <= TOL, (what, a, b)


def _agree(barrier: LimitedPreviewCBF, x, preview, u0, flight) -> tuple:
    """Compare the compiled evaluation (its outcome, the evaluation built from it and the
    recovery input) with the reference; the outcome (code first, the active bound seventh)."""
    plan = barrier._plan_for(preview.grid)
    u0 = barrier._nominal(u0)
    flight = np.asarray(flight, dtype=float)
    outcome = barrier._kernel(plan).evaluate(
        x,
        preview.values.reshape(-1),
        flight,
        u0,
        barrier.y_max,
        barrier.period,
        barrier._gamma,
        barrier._u_max_scalar,
    )
    expected = _Step(barrier, plan, x, preview.values, flight).outcome(u0)
    assert outcome[0] == expected[0] and outcome[6] == expected[6], (outcome, expected)
    for a, b in zip(outcome, expected, strict=True):
        _close(float(a), float(b), "outcome")
    ours = barrier.evaluate(x, preview, u0, flight)
    reference = barrier._evaluate_reference(x, preview, u0, flight)
    assert ours.status is reference.status, (x.tolist(), ours.status, reference.status)
    assert ours.stop_status is reference.stop_status
    for name in ("h_up", "h_lo", "y", "ydot", "stopping_time", "y_stop"):
        _close(getattr(ours, name), getattr(reference, name), name)
    for name in ("rows", "bounds", "hdot_offset", "u_brake"):
        a = np.asarray(getattr(ours, name), dtype=float).ravel()
        b = np.asarray(getattr(reference, name), dtype=float).ravel()
        assert a.shape == b.shape, name
        for ai, bi in zip(a.tolist(), b.tolist(), strict=True):
            _close(ai, bi, name)
    recovered = barrier.recovery_input(x, preview, flight)
    assert np.array_equal(recovered, barrier._recovery_reference(x, preview, flight))
    MEASURED["cases"] += 1
    return outcome


def _lane_case(rng, grid, error):
    """A state near a lane edge (moving toward it or away), a curve entering the preview (within
    the curvature bound, corrupted within the error band), a nominal input of either sign."""
    side = rng.choice([-1.0, 1.0])
    x = np.array(
        [
            side * rng.uniform(0.3, 0.6),
            side * rng.uniform(-0.3, 1.0),
            rng.uniform(-0.03, 0.03),
            rng.normal(0.0, 0.05),
        ]
    )
    s = V0 * grid.times
    kappa = np.clip((s - rng.uniform(0, 30)) / 40, 0, 1) / rng.uniform(100, 400)
    values = V0 * kappa * rng.choice([-1.0, 1.0])
    radius = error[0] + error[1] * grid.times
    values = values + rng.uniform(-1.0, 1.0, values.size) * radius
    return x, Preview(grid, values), float(rng.uniform(-0.27, 0.27))


def _exo_case(rng, grid, error):
    side = rng.choice([-1.0, 1.0])
    x = np.array([side * rng.uniform(0.1, 0.2), side * rng.uniform(-0.2, 0.5)])
    torque = exoskeleton.interaction_torque(rng.uniform(0.0, 10.0) + grid.times)
    torque = torque + rng.uniform(-1.0, 1.0, torque.size) * (error[0] + error[1] * grid.times)
    return x, Preview(grid, torque), float(rng.uniform(-2.0, 2.0))


#: (plant, preview horizon s, preview error (e0, e1), input delay s, u_max)
SETTINGS = [
    ("lane", 1.0, (0.0, 0.0), 0.0, 0.18),
    ("lane", 1.0, (0.0, 0.0), 0.1, 0.18),
    ("lane", 0.5, (0.02, 0.05), 0.0, 0.18),
    ("lane", 2.0, (0.02, 0.05), 0.05, 0.3),
    ("lane", 3.0, (0.0, 0.0), 0.0, 0.18),
    ("lane", 1.0, (0.0, 0.0), 0.0, 0.1),
    ("exoskeleton", 2.0, (0.05, 0.05), 0.0, 1.5),
    ("exoskeleton", 1.0, (0.0, 0.0), 0.03, 1.5),
]


def _barrier(plant, delay, error, u_max):
    system, y_max, bounds = (LANE, 0.6, LANE_BOUNDS) if plant == "lane" else (EXO, 0.2, EXO_BOUNDS)
    return LimitedPreviewCBF(
        system,
        y_max,
        u_max,
        period=DT,
        disturbance_bounds=bounds,
        preview_error=error,
        input_delay=delay,
    )


@compiled
@pytest.mark.parametrize(("plant", "horizon", "error", "delay", "u_max"), SETTINGS)
def test_compiled_evaluation_equals_the_reference(plant, horizon, error, delay, u_max):
    """120 random states per setting: the same status, recovery input and numbers to 1e-12;
    the settings reach certified, intervening and uncertified outcomes."""
    rng = np.random.default_rng(int(horizon * 100 + delay * 1000 + u_max * 10))
    barrier = _barrier(plant, delay, error, u_max)
    grid = PreviewGrid.uniform(horizon, DT)
    make = _lane_case if plant == "lane" else _exo_case
    q = round(delay / DT)
    statuses = []
    for _ in range(120):
        x, preview, u0 = make(rng, grid, error)
        flight = rng.uniform(-u_max, u_max, q)
        statuses.append(_agree(barrier, x, preview, u0, flight)[0])
    assert statuses.count(CERTIFIED) >= 30, statuses


#: settings beyond SETTINGS that reach no finite barrier: a curvature bound of 0.06 1/m (more
#: lateral acceleration than braking gives) and a 50 ms preview with a 20 ms tail
UNBOUNDED = LimitedPreviewCBF(LANE, 0.6, 0.18, period=DT, disturbance_bounds=(-1.2, 1.2))
SHORT_TAIL = LimitedPreviewCBF(
    LANE, 0.6, 0.18, period=DT, disturbance_bounds=LANE_BOUNDS, tail_horizon=0.02
)


@compiled
def test_the_compared_cases_cover_every_outcome():
    """The comparison meets each code of the evaluation: an input admitted as it is, an
    intervention (an active bound), an empty interval, no finite barrier now and none after
    the hold."""
    seen: set[int] = set()
    active = 0
    rng = np.random.default_rng(11)
    cases = [(_barrier(p, d, e, u), h, e, p) for p, h, e, d, u in SETTINGS]
    cases += [(UNBOUNDED, 1.0, (0.0, 0.0), "lane"), (SHORT_TAIL, 0.05, (0.0, 0.0), "lane")]
    for barrier, horizon, error, plant in cases:
        grid = PreviewGrid.uniform(horizon, DT)
        make = _lane_case if plant == "lane" else _exo_case
        for _ in range(40):
            x, preview, u0 = make(rng, grid, error)
            flight = rng.uniform(-1.0, 1.0, barrier._q) * barrier._u_max_scalar
            outcome = _agree(barrier, x, preview, u0, flight)
            seen.add(outcome[0])
            active += outcome[0] == CERTIFIED and outcome[6] >= 0
    # a 20 ms tail after a 50 ms preview, states anywhere in the band at up to 2 m/s: now
    # certified but no input certified after the hold is rare (a few in a thousand)
    grid = PreviewGrid.uniform(0.05, DT)
    for _ in range(1000):
        x = np.array(
            [
                rng.uniform(-0.6, 0.6),
                rng.uniform(-2.0, 2.0),
                rng.uniform(-0.05, 0.05),
                rng.normal(0.0, 0.1),
            ]
        )
        preview = Preview(grid, np.full(grid.n_samples, rng.uniform(*LANE_BOUNDS)))
        seen.add(_agree(SHORT_TAIL, x, preview, rng.uniform(-0.2, 0.2), np.zeros(0))[0])
    assert seen == {CERTIFIED, EMPTY, NO_STOP_NOW, NO_STOP_AFTER_HOLD}, seen
    assert active >= 10, active


@compiled
@settings(max_examples=60, deadline=None)
@given(
    y=st.floats(-0.6, 0.6),
    ydot=st.floats(-1.5, 1.5),
    psi=st.floats(-0.05, 0.05),
    r=st.floats(-0.3, 0.3),
    kappa=st.floats(-KAPPA_MAX, KAPPA_MAX),
    start=st.floats(0.0, 1.0),
    u0=st.floats(-0.3, 0.3),
    delayed=st.booleans(),
    flight=st.floats(-0.18, 0.18),
)
def test_compiled_evaluation_equals_the_reference_on_any_state(
    y, ydot, psi, r, kappa, start, u0, delayed, flight
):
    """Property: for any lane-keeping state, step curve within the bound and nominal input, with
    or without a 20 ms delay, the compiled evaluation is the reference's."""
    delay = 0.02 if delayed else 0.0
    barrier = _HYPOTHESIS_BARRIERS[delayed]
    grid = _HYPOTHESIS_GRID
    x = np.array([y, ydot - V0 * psi, psi, r])
    values = np.where(grid.times >= start, V0 * kappa, 0.0)
    _agree(barrier, x, Preview(grid, values), u0, np.full(round(delay / DT), flight))


_HYPOTHESIS_GRID = PreviewGrid.uniform(1.0, DT)
_HYPOTHESIS_BARRIERS = {False: _barrier("lane", 0.0, (0.0, 0.0), 0.18)}
_HYPOTHESIS_BARRIERS[True] = _barrier("lane", 0.02, (0.0, 0.0), 0.18)


@compiled
def test_a_state_whose_prediction_overflows_is_rejected_on_both_paths():
    """A finite state so large that the predicted state overflows: NonFiniteError naming x on
    the compiled path, as on the reference."""
    barrier = _barrier("lane", 0.0, (0.0, 0.0), 0.18)
    grid = PreviewGrid.uniform(1.0, DT)
    preview = Preview(grid, np.zeros(grid.n_samples))
    x = np.array([0.0, 1e308, 1e308, 1e308])
    with pytest.raises(NonFiniteError, match="x must be finite"), np.errstate(all="ignore"):
        barrier._evaluate_reference(x, preview, 0.0)  # numpy's products overflow on the way
    with pytest.raises(NonFiniteError, match="x must be finite"):
        barrier.evaluate(x, preview, 0.0)


def test_another_class_k_function_runs_the_reference():
    """A class-K function other than gamma h evaluates on the pure-Python path, and it is the
    same barrier: alpha(h) = 10 h given as a plain function gives the kernel's numbers."""
    grid = PreviewGrid.uniform(1.0, DT)
    rng = np.random.default_rng(5)
    linear = _barrier("lane", 0.0, (0.0, 0.0), 0.18)
    plain = LimitedPreviewCBF(
        LANE, 0.6, 0.18, period=DT, disturbance_bounds=LANE_BOUNDS, alpha=lambda h: 10.0 * h
    )
    assert plain._gamma is None
    for _ in range(20):
        x, preview, u0 = _lane_case(rng, grid, (0.0, 0.0))
        a, b = linear.evaluate(x, preview, u0), plain.evaluate(x, preview, u0)
        assert a.status is b.status
        for name in ("h_up", "h_lo", "stopping_time", "y_stop"):
            _close(getattr(a, name), getattr(b, name), name)
        for ra, rb in zip(np.ravel(a.bounds).tolist(), np.ravel(b.bounds).tolist(), strict=True):
            _close(ra, rb, "bounds")


@compiled
def test_a_barrier_that_has_evaluated_can_be_pickled_and_copied():
    """The compiled kernel on the plan is not pickled (it is rebuilt at first use): a copy made
    after an evaluation evaluates to the same numbers."""
    barrier = _barrier("lane", 0.1, (0.0, 0.0), 0.18)
    grid = PreviewGrid.uniform(1.0, DT)
    x, preview, u0 = _lane_case(np.random.default_rng(2), grid, (0.0, 0.0))
    flight = np.linspace(-0.1, 0.1, 10)
    first = barrier.evaluate(x, preview, u0, flight)
    for copy in (pickle.loads(pickle.dumps(barrier)), deepcopy(barrier)):
        again = copy.evaluate(x, preview, u0, flight)
        assert again.status is first.status
        assert np.array_equal(np.ravel(again.bounds), np.ravel(first.bounds))
        assert (again.h_up, again.h_lo) == (first.h_up, first.h_lo)
