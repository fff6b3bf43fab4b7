"""The compiled prediction kernel against the pure-Python reference (``_predict_python``).

Both run the same algorithm on the same precomputed matrices; they differ only in the order of
floating-point sums (BLAS products against lazy C loops). Expected agreement: the same status,
direction and bracketing outcome, ``T_s`` to 1e-12 s, ``y``, ``y_stop`` and ``c_T`` to 1e-12
relative. The ODE oracle tests (test_stopping_time_oracle.py) check whichever path
:data:`prevlane.prediction.KERNEL` selects; this file checks that the other one agrees.
"""

from __future__ import annotations

import importlib.util
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from prevlane import LinearSystem, Preview, PreviewCBF, PreviewGrid, StopStatus, prediction
from prevlane._kernel_types import PredictionCode, ProjectionCode
from prevlane.errors import NonFiniteError
from prevlane.prediction import BrakingPlan
from prevlane.sampled import SampledPreviewCBF
from tests.core.core_oracles import random_rd2_system, random_stopping_case

compiled = pytest.mark.skipif(
    prediction.KERNEL != "compiled", reason="compiled kernel disabled (PREVLANE_PURE_PYTHON)"
)

MEASURED = {"t": 0.0, "y": 0.0, "c": 0.0, "cases": 0}


@pytest.fixture(scope="module", autouse=True)
def _report():
    yield
    print(
        f"\n[kernel vs python] {MEASURED['cases']} predictions: "
        f"max |dT_s| = {MEASURED['t']:.2e} s, max rel |dy_stop| = {MEASURED['y']:.2e}, "
        f"max rel |dc_T| = {MEASURED['c']:.2e}"
    )


def test_kernel_is_built() -> None:
    """The package is installed with the compiled kernel unless it was switched off: a build
    that silently fell back to pure Python (setup.py marks the extension optional) shows here."""
    if prediction.pure_python_requested():
        assert prediction.KERNEL == "python"
    else:
        assert prediction.KERNEL == "compiled", (
            "prevlane._kernel did not build or import (no C compiler at install time?): "
            "install gcc and reinstall, or set PREVLANE_PURE_PYTHON=1 to test the reference"
        )


KERNEL_BUILT = importlib.util.find_spec("prevlane._kernel") is not None


def _python(code: str, value: str | None) -> subprocess.CompletedProcess[str]:
    """Run ``code`` in a fresh interpreter with ``PREVLANE_PURE_PYTHON=value`` (None: unset)."""
    env = {k: v for k, v in os.environ.items() if k != "PREVLANE_PURE_PYTHON"}
    if value is not None:
        env["PREVLANE_PURE_PYTHON"] = value
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120
    )


@pytest.mark.parametrize(
    ("value", "kernel"),
    [
        ("1", "python"),
        ("TRUE", "python"),
        ("Yes", "python"),
        ("0", "compiled"),
        ("false", "compiled"),
        ("NO", "compiled"),
        ("", "compiled"),
        (None, "compiled"),
    ],
)
def test_pure_python_variable(value: str | None, kernel: str) -> None:
    """Only 1/true/yes (any case) force the pure-Python path; 0/false/no/empty do not."""
    if kernel == "compiled" and not KERNEL_BUILT:
        pytest.skip("prevlane._kernel is not built")
    proc = _python("from prevlane import prediction; print(prediction.KERNEL)", value)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == [kernel]


def test_pure_python_variable_rejects_other_values() -> None:
    """Importing prevlane works (a command line reports the value as one line); the first
    braking plan refuses it."""
    assert _python("import prevlane", "maybe").returncode == 0
    proc = _python(
        "import prevlane; from prevlane.plants import exoskeleton as exo\n"
        "prevlane.PreviewCBF(exo.joint_system(), 0.2, 1.1).evaluate([0.0, 0.1], prevlane.Preview("
        "prevlane.PreviewGrid.uniform(1.0, 0.1), [0.0] * 11))",
        "maybe",
    )
    assert proc.returncode != 0
    last = proc.stderr.strip().splitlines()[-1]
    assert "PREVLANE_PURE_PYTHON" in last and "'maybe'" in last, proc.stderr


#: Runs in a fresh interpreter where ``prevlane._kernel`` cannot be imported (as after a build
#: without a C compiler): the CLI and the core import without a warning; the first braking plan
#: warns once, later ones do not.
WITHOUT_KERNEL = """
import sys, warnings
sys.modules["prevlane._kernel"] = None  # makes `from prevlane import _kernel` raise ImportError
warnings.simplefilter("always")
with warnings.catch_warnings(record=True) as at_import:
    from prevlane.experiments.cli import build_parser
    build_parser()
    import numpy as np
    from prevlane import LinearSystem, PreviewGrid, prediction
print("kernel:", prediction.KERNEL_DESCRIPTION)
print("at import:", len(at_import))
system = LinearSystem(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]),
                      np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]]))
with warnings.catch_warnings(record=True) as at_use:
    for step in (0.1, 0.05):
        prediction.BrakingPlan(system, PreviewGrid.uniform(1.0, step), np.array([1.0]))
slow = [w for w in at_use if issubclass(w.category, RuntimeWarning)]
print("at use:", len(slow))
for w in slow:
    print("warning:", w.message)
"""


def test_missing_kernel_is_said_and_warned_once() -> None:
    proc = _python(WITHOUT_KERNEL, None)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("kernel: pure-Python (") and "not built" in lines[0], lines
    assert lines[1:3] == ["at import: 0", "at use: 1"], lines
    assert "pure-Python" in lines[3] and "prevlane._kernel" in lines[3], lines


def test_forced_pure_python_does_not_warn() -> None:
    proc = _python(WITHOUT_KERNEL.replace('sys.modules["prevlane._kernel"] = None', ""), "1")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[:3] == [
        "kernel: pure-Python (PREVLANE_PURE_PYTHON=1)",
        "at import: 0",
        "at use: 0",
    ], lines


@pytest.mark.skipif(not KERNEL_BUILT, reason="prevlane._kernel is not built")
def test_kernel_codes_match_the_enums() -> None:
    """The kernel's C enums have the values of the IntEnums the Python side compares with."""
    from prevlane import _kernel

    assert {code.name: code.value for code in PredictionCode} == _kernel.PREDICTION_CODES
    assert {code.name: code.value for code in ProjectionCode} == _kernel.PROJECTION_CODES


def _assert_same(plan: BrakingPlan, x: np.ndarray, d: np.ndarray) -> None:
    fast = plan.predict(x, d)
    ref = plan._predict_python(x, d)
    assert fast.status is ref.status, (fast, ref)
    assert fast.direction == ref.direction
    np.testing.assert_array_equal(fast.u_brake, ref.u_brake)
    scale = max(1.0, abs(ref.y))
    assert abs(fast.y - ref.y) <= 1e-13 * scale
    assert abs(fast.ydot - ref.ydot) <= 1e-13 * max(1.0, abs(ref.ydot))
    MEASURED["cases"] += 1
    if ref.status is StopStatus.NOT_IN_PREVIEW:
        assert math.isnan(fast.stopping_time) and math.isnan(fast.y_stop)
        assert fast.c_T.shape == ref.c_T.shape and np.all(np.isnan(fast.c_T))
        return
    dt = abs(fast.stopping_time - ref.stopping_time)
    dy = abs(fast.y_stop - ref.y_stop) / max(scale, abs(ref.y_stop))
    c_scale = max(float(np.max(np.abs(ref.c_T))), 1e-12 * float(np.max(np.abs(plan.response))))
    dc = float(np.max(np.abs(fast.c_T - ref.c_T))) / c_scale
    MEASURED["t"] = max(MEASURED["t"], dt)
    MEASURED["y"] = max(MEASURED["y"], dy)
    MEASURED["c"] = max(MEASURED["c"], dc)
    assert dt <= 1e-12, (fast, ref)
    assert dy <= 1e-12, (fast, ref)
    assert fast.c_T.shape == ref.c_T.shape
    assert dc <= 1e-10, (fast.c_T, ref.c_T)


def _grid(rng: np.random.Generator, uniform: bool) -> PreviewGrid:
    horizon = float(rng.choice([0.5, 1.0, 3.0]))
    if uniform:
        return PreviewGrid.uniform(horizon, float(rng.choice([0.01, 0.025, 0.1])))
    inner = np.sort(rng.uniform(0.0, horizon, size=int(rng.integers(3, 60))))
    times = np.unique(np.concatenate([[0.0], inner, [horizon]]))
    times = times[np.concatenate([[True], np.diff(times) > 1e-4])]
    times[-1] = horizon
    return PreviewGrid(times)


@compiled
@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(2, 5),
    m=st.integers(1, 2),
    n_dist=st.integers(1, 2),
    uniform=st.booleans(),
)
def test_kernel_matches_python_on_random_systems(
    seed: int, n: int, m: int, n_dist: int, uniform: bool
) -> None:
    """Random relative-degree-2 systems, previews and states (stops found early, late, not at
    all; one- and two-column responses)."""
    rng = np.random.default_rng(seed)
    A, B, Bd, C = random_rd2_system(rng, n, m=m, n_dist=n_dist)
    system = LinearSystem(A, B, Bd, C)
    cab = float(np.max(np.abs(system.CAB)))
    u_max = math.exp(rng.uniform(math.log(0.1), math.log(20.0))) / cab
    grid = _grid(rng, uniform)
    freq = rng.uniform(0.0, 2.0, size=(3, n_dist))
    values = np.sum(
        rng.uniform(0, 1, size=(3, n_dist))
        * np.sin(2 * np.pi * freq * grid.times[:, None, None] + rng.uniform(0, 6.3, (3, n_dist))),
        axis=1,
    )
    plan = BrakingPlan(system, grid, np.full(m, u_max))
    for _ in range(6):
        x = rng.normal(size=n) * math.exp(rng.uniform(math.log(0.01), math.log(10.0)))
        _assert_same(plan, x, values)


@compiled
def test_kernel_matches_python_on_the_lane_keeping_benchmark_cases() -> None:
    from prevlane.experiments.bench_core import DT, HORIZON, make_cases

    from prevlane.plants import bicycle

    cases = make_cases(400, seed=3)
    system = bicycle.lateral_system(cases["params"])
    plan = BrakingPlan(system, PreviewGrid.uniform(HORIZON, DT), np.array([0.18]))
    for x, d in zip(cases["x"], cases["d"], strict=True):
        _assert_same(plan, x, d[:, None])


@compiled
def test_kernel_matches_python_with_a_response_matrix(lane_system: LinearSystem) -> None:
    """The sampled filter's plans report ``c_T = C expm(A T_s) Gamma_u`` (a one-column response
    other than B) and cover all chunks (long stops with a weak input)."""
    from prevlane.sim import ExactStepper

    gamma_u = ExactStepper(lane_system, 0.01).Gu
    grid = PreviewGrid.uniform(3.0, 0.01)
    plan = BrakingPlan(lane_system, grid, np.array([0.02]), response=gamma_u)
    rng = np.random.default_rng(5)
    values = (0.2 * np.sin(grid.times))[:, None]
    for _ in range(200):
        x = rng.normal(0.0, [0.3, 0.3, 0.02, 0.1])
        _assert_same(plan, x, values)


@compiled
def test_kernel_finds_the_crossing_inside_one_cell() -> None:
    """The hypothesis regression of test_stopping_time_oracle (seed 763): both paths find the
    touch at 0.2081 s inside one internal cell."""
    system, u_max, pv, xs = random_stopping_case(763, 5)
    values = pv.values
    plan = BrakingPlan(system, pv.grid, np.array([u_max]))
    fast = plan.predict(xs[1], values)
    assert fast.stopping_time == pytest.approx(0.2081188, abs=1e-6)
    _assert_same(plan, xs[1], values)


def _prediction_case(code: PredictionCode, lane: LinearSystem):
    """``(plan, x, d)`` on the lane-keeping model whose prediction has outcome ``code``."""
    u_max = np.array([0.18])
    if code is PredictionCode.NOT_IN_PREVIEW:  # stops after about 0.09 s; the preview is 0.05 s
        plan = BrakingPlan(lane, PreviewGrid.uniform(0.05, 0.01), u_max)
        return plan, np.array([0.0, 1.5, 0.0, 0.0]), np.zeros((6, 1))
    plan = BrakingPlan(lane, PreviewGrid.uniform(3.0, 0.01), u_max)
    values = np.full((301, 1), 0.1)
    psi = 2.0**-7  # ydot = v_y + v0 psi = 0 exactly (powers of two)
    x = {
        PredictionCode.AT_REST: [0.25, -20.0 * psi, psi, 0.03],
        PredictionCode.FOUND: [0.4, 0.1, 0.02, 0.05],
        PredictionCode.NOT_FINITE: [0.0, math.nan, 0.0, 0.0],
    }[code]
    return plan, np.array(x), values


@pytest.mark.parametrize("code", list(PredictionCode))
def test_reference_gives_every_prediction_code(code: PredictionCode, lane_system) -> None:
    """The pure-Python reference has an outcome for each code: the :class:`StopStatus` of the
    same name, or NonFiniteError for NOT_FINITE."""
    plan, x, d = _prediction_case(code, lane_system)
    if code is PredictionCode.NOT_FINITE:
        with pytest.raises(NonFiniteError, match="x must be finite"):
            plan._predict_python(x, d)
    else:
        assert plan._predict_python(x, d).status is StopStatus[code.name]


@compiled
@pytest.mark.parametrize("code", list(PredictionCode))
def test_kernel_gives_every_prediction_code_as_the_reference(
    code: PredictionCode, lane_system: LinearSystem
) -> None:
    """Each outcome code from the kernel, and what :meth:`BrakingPlan.predict` makes of it,
    against :meth:`BrakingPlan._predict_python`."""
    plan, x, d = _prediction_case(code, lane_system)
    result = plan._kernel.predict(x, d)
    assert result.code is code, result
    if code is PredictionCode.NOT_FINITE:
        with pytest.raises(NonFiniteError, match="x must be finite"):
            plan.predict(x, d)
        for bad in (math.inf, -math.inf):
            assert plan._kernel.predict(np.array([0.0, bad, 0.0, 0.0]), d).code is code
        return
    _assert_same(plan, x, d)
    if code is PredictionCode.AT_REST:
        assert plan.predict(x, d).y_stop == x[0]


@compiled
def test_kernel_accepts_any_layout(lane_system: LinearSystem) -> None:
    """Strided views and a Fortran-ordered preview give the same prediction; arrays of
    another dtype go through the reference path."""
    grid = PreviewGrid.uniform(3.0, 0.01)
    cbf = PreviewCBF(lane_system, 0.6, 0.18)
    pv = Preview(grid, 0.01 * np.sin(grid.times))
    plan = cbf.plan(pv)
    x = np.array([0.4, 0.1, 0.02, 0.05])
    expected = plan._predict_python(x, pv.values)
    strided = np.repeat(x, 2)[::2]
    for xi, di in (
        (strided, pv.values),
        (x, np.asfortranarray(pv.values)),
        (x, np.repeat(pv.values, 2, axis=0)[::2]),
    ):
        got = plan.predict(xi, di)
        assert got.stopping_time == pytest.approx(expected.stopping_time, abs=1e-12)
    x_int = np.array([0, 1, 0, 0])
    got = plan.predict(x_int, pv.values)
    assert got.stopping_time == plan._predict_python(x_int.astype(float), pv.values).stopping_time


@compiled
def test_float_arrays_take_the_compiled_path(lane_system: LinearSystem, monkeypatch) -> None:
    """No silent fallback: float64 arrays, strided or not, never reach the Python reference
    (a kernel call that failed and fell back would hide that the slower path runs)."""
    grid = PreviewGrid.uniform(3.0, 0.01)
    plan = BrakingPlan(lane_system, grid, np.array([0.18]))
    values = (0.01 * np.sin(grid.times))[:, None]
    x = np.array([0.4, 0.1, 0.02, 0.05])
    expected = plan._predict_python(x, values)

    def refuse(*args, **kwargs):
        raise AssertionError("fell back to the Python path")

    monkeypatch.setattr(plan, "_predict_python", refuse)
    for got in (
        plan.predict(x, values),
        plan.predict(np.repeat(x, 2)[::2], np.repeat(values, 2, axis=0)[::2]),
    ):
        assert got.stopping_time == pytest.approx(expected.stopping_time, abs=1e-12)
        assert got.y_stop == pytest.approx(expected.y_stop, abs=1e-13)


# ------------------------------------------------------------ the sampled filter's kernel


def _assert_same_evaluation(cbf, x, pv, u0) -> None:
    fast = cbf.evaluate(x, pv, np.array([u0]))
    ref = cbf._evaluate_python(x, pv, np.array([u0]))
    assert fast.status is ref.status and fast.stop_status is ref.stop_status, (fast, ref)
    for name in ("h_up", "h_lo", "y", "ydot", "stopping_time", "y_stop"):
        a, b = getattr(fast, name), getattr(ref, name)
        assert (math.isnan(a) and math.isnan(b)) or abs(a - b) <= 1e-12 * max(1.0, abs(b)), name
    np.testing.assert_array_equal(fast.u_brake, ref.u_brake)
    if ref.status.value == "certified":
        np.testing.assert_allclose(fast.G, ref.G, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(fast.b, ref.b, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(fast.hdot_offset, ref.hdot_offset, rtol=1e-7, atol=1e-9)


def _projection_case(code: ProjectionCode, lane: LinearSystem):
    """``(cbf, x, preview, u0)`` whose projection has outcome ``code``."""
    if code is ProjectionCode.NO_STOP_AFTER_HOLD:
        # double integrator braking at 1 m/s^2: it stops after 0.995 s inside the 1 s preview;
        # holding u0 = +1 for 0.01 s makes the stop 1.005 s away, past the 0.99 s left
        system = LinearSystem(
            np.array([[0.0, 1.0], [0.0, 0.0]]),
            np.array([[0.0], [1.0]]),
            np.array([[0.0], [1.0]]),
            np.array([[1.0, 0.0]]),
        )
        grid = PreviewGrid.uniform(1.0, 0.01)
        cbf = SampledPreviewCBF(system, 10.0, 1.0, period=0.01)
        return cbf, np.array([0.0, 0.995]), Preview(grid, np.zeros(grid.n_samples)), 1.0
    if code is ProjectionCode.NOT_FINITE:
        # y'' = 400 y + u: at rest at y = 1e307 (finite barriers and targets), but the hold
        # multiplies y into ydot by about 23 and ydot overflows
        system = LinearSystem(
            np.array([[0.0, 1.0], [400.0, 0.0]]),
            np.array([[0.0], [1.0]]),
            np.array([[0.0], [1.0]]),
            np.array([[1.0, 0.0]]),
        )
        grid = PreviewGrid.uniform(0.1, 0.01)
        cbf = SampledPreviewCBF(system, 1.0, 1.0, period=0.05)
        return cbf, np.array([1e307, 0.0]), Preview(grid, np.zeros(grid.n_samples)), 0.0
    cbf = SampledPreviewCBF(lane, 0.6, 0.18, period=0.01)
    grid = PreviewGrid.uniform(3.0, 0.01)
    x, u0 = {
        # near the upper edge, moving out: +u_max violates the upper condition, a smaller
        # input lies on its boundary
        ProjectionCode.FEASIBLE: ([0.55, 0.3, 0.0, 0.0], 0.18),
        # moving out so fast that even -u_max leaves the upper barrier below its target
        ProjectionCode.EMPTY: ([0.55, 1.5, 0.0, 0.0], 0.0),
    }[code]
    return cbf, np.array(x), Preview(grid, np.zeros(grid.n_samples)), u0


def _reference_projection(cbf: SampledPreviewCBF, x, pv: Preview, u0: float):
    """The reference's projection for this step: targets from :meth:`_evaluate_python`'s
    barriers, the state after the hold from :meth:`_hold_context`."""
    ref = cbf._evaluate_python(x, pv, np.array([u0]))
    targets = (cbf._target(ref.h_up), cbf._target(ref.h_lo))
    context = cbf._hold_context(x, pv)
    return targets, cbf._project_python(u0, targets, context, cbf._u_max_scalar)


@pytest.mark.parametrize("code", list(ProjectionCode))
def test_reference_gives_every_projection_code(code: ProjectionCode, lane_system) -> None:
    """The pure-Python reference has an outcome for each code (NonFiniteError for NOT_FINITE),
    with the evaluation that code stands for."""
    cbf, x, pv, u0 = _projection_case(code, lane_system)
    if code is ProjectionCode.NOT_FINITE:
        with (
            np.errstate(over="ignore", invalid="ignore"),
            pytest.raises(NonFiniteError, match="finite state after holding the input"),
        ):
            cbf._evaluate_python(x, pv, np.array([u0]))
        return
    ev = cbf._evaluate_python(x, pv, np.array([u0]))
    assert ev.stop_status in (StopStatus.AT_REST, StopStatus.FOUND)  # barriers now exist
    _, projection = _reference_projection(cbf, x, pv, u0)
    assert projection.code is code, projection
    if code is ProjectionCode.NO_STOP_AFTER_HOLD:
        assert ev.status.value == "no_stopping_time" and ev.G.shape == (0, 1)
        return
    assert ev.status.value == "certified"
    if code is ProjectionCode.EMPTY:
        assert ev.bounds == (-1.0, -1.0) and ev.rows == ((0.0,), (0.0,))
    else:  # on the upper boundary, strictly between u0 and the lower bound of the input
        assert projection.active == 0 and -0.18 < projection.u < u0


@compiled
@pytest.mark.parametrize("code", list(ProjectionCode))
def test_kernel_gives_every_projection_code_as_the_reference(
    code: ProjectionCode, lane_system: LinearSystem
) -> None:
    """Each projection code from the compiled ``sampled_step``, field by field against the
    reference's :class:`prevlane.sampled.Projection`, and the evaluations of both paths."""
    cbf, x, pv, u0 = _projection_case(code, lane_system)
    cbf._prepare(pv)
    assert cbf._compiled
    step = cbf._kernel_step(x, pv.values, u0)
    assert step.projection.code is code, step
    assert step.prediction.code in (PredictionCode.AT_REST, PredictionCode.FOUND)
    if code is ProjectionCode.NOT_FINITE:
        with pytest.raises(NonFiniteError, match="finite state after holding the input"):
            cbf.evaluate(x, pv, np.array([u0]))
        return  # the reference raises the same error (test_reference_gives_every_projection_code)
    targets, ref = _reference_projection(cbf, x, pv, u0)
    np.testing.assert_allclose((step.target_up, step.target_lo), targets, rtol=1e-12)
    assert (step.projection.code, step.projection.active) == (ref.code, ref.active)
    fields = ("u", "H_up", "dH_up", "H_lo", "dH_lo")
    np.testing.assert_allclose(
        [getattr(step.projection, f) for f in fields],
        [getattr(ref, f) for f in fields],
        rtol=1e-9,
        atol=1e-14,
    )
    _assert_same_evaluation(cbf, x, pv, u0)


@compiled
@pytest.mark.parametrize("period", [0.01, 0.015])
def test_sampled_kernel_matches_python(period: float) -> None:
    """Lane keeping near the edges with curves entering the preview; a period on the preview
    grid (0.01 s) and one between its samples (0.015 s: the shifted preview starts with an
    interpolated sample)."""
    from prevlane.experiments.bench_core import DT, HORIZON, make_cases

    from prevlane.plants import bicycle

    cases = make_cases(300, seed=8)
    system = bicycle.lateral_system(cases["params"])
    cbf = SampledPreviewCBF(system, 0.6, 0.18, period=period, alpha=10.0)
    grid = PreviewGrid.uniform(HORIZON, DT)
    for x, d, k in zip(cases["x"], cases["d"], cases["k"], strict=True):
        pv = Preview(grid, d)
        _assert_same_evaluation(cbf, x, pv, float(np.clip(k, -0.18, 0.18)))
    assert cbf._compiled


@compiled
def test_sampled_kernel_on_the_exoskeleton(exo_system: LinearSystem) -> None:
    from tests.core.core_oracles import exo_torque

    cbf = SampledPreviewCBF(exo_system, 0.2, 1.1, period=1e-3)
    grid = PreviewGrid.uniform(2.0, 0.01)
    rng = np.random.default_rng(2)
    for _ in range(200):
        pv = Preview.from_function(exo_torque, grid, start=float(rng.uniform(0.0, 18.0)))
        x = np.array([rng.uniform(-0.25, 0.25), rng.normal(0.0, 0.5)])
        _assert_same_evaluation(cbf, x, pv, float(rng.uniform(-1.1, 1.1)))


def test_sampled_filter_with_a_nonlinear_alpha_uses_the_reference(lane_system) -> None:

    cbf = SampledPreviewCBF(lane_system, 0.6, 0.18, period=0.01, alpha=lambda h: 5.0 * h**3)
    grid = PreviewGrid.uniform(3.0, 0.01)
    pv = Preview(grid, np.zeros(grid.n_samples))
    x = np.array([0.5, 0.2, 0.0, 0.0])
    ev = cbf.evaluate(x, pv, np.array([0.0]))
    assert not cbf._compiled
    ref = cbf._evaluate_python(x, pv, np.array([0.0]))
    assert ev.bounds == ref.bounds and ev.rows == ref.rows


@compiled
def test_threads_sharing_plans_get_the_sequential_results() -> None:
    """Plans (and their kernels' scratch buffers) are shared process-wide; Dask workers run
    tasks in threads. Four threads filtering the same cases at once give, bit for bit, what one
    thread gives."""
    from concurrent.futures import ThreadPoolExecutor

    from prevlane.experiments.bench_core import DT, HORIZON, make_cases

    from prevlane import SafetyFilter
    from prevlane.plants import bicycle

    cases = make_cases(300, seed=4)
    system = bicycle.lateral_system(cases["params"])
    grid = PreviewGrid.uniform(HORIZON, DT)
    previews = [Preview(grid, d) for d in cases["d"]]

    def run(_: int) -> list[tuple[float, float, float]]:
        filters = (
            SafetyFilter(SampledPreviewCBF(system, 0.6, 0.18, period=0.01)),
            SafetyFilter(PreviewCBF(system, 0.6, 0.18)),
        )
        out = []
        for x, pv, k in zip(cases["x"], previews, cases["k"], strict=True):
            for f in filters:
                r = f.step(x, pv, float(k))
                out.append((float(r.u[0]), r.h_up, r.stopping_time))
        return out

    sequential = run(0)
    with ThreadPoolExecutor(4) as pool:
        parallel = list(pool.map(run, range(4)))
    for result in parallel:
        np.testing.assert_array_equal(np.array(result), np.array(sequential))
