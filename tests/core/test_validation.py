"""Malformed constructions raise the specific typed error whose message names the parameter.

Every case uses ``pytest.raises(ErrorType, match=...)`` with a pattern anchored on the parameter
name (and, where docs/metrics.md (conventions) asks for it, the value received). All these
errors are :class:`prevlane.errors.ConfigurationError`, hence ``ValueError``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from prevlane import (
    ConfigurationError,
    LinearSystem,
    Preview,
    PreviewCBF,
    PreviewGrid,
    SafetyFilter,
    StandardCBF,
)
from prevlane.errors import (
    ClassKError,
    NonFiniteError,
    PreviewError,
    PreviewTooShortError,
    RelativeDegreeError,
    ShapeError,
)

A = [[0.0, 1.0], [-2.0, -2.0]]
B = [[0.0], [1.0]]
BD = [[0.0], [1.0]]
C = [[1.0, 0.0]]
GRID = PreviewGrid.uniform(3.0, 0.01)
PV = Preview(GRID, np.zeros(GRID.n_samples))


def _system() -> LinearSystem:
    return LinearSystem(A, B, BD, C)


def _two_input_system() -> LinearSystem:
    return LinearSystem(A, [[0.0, 0.0], [1.0, 0.5]], BD, C)


CASES = [
    # ---- LinearSystem shapes
    (
        "A non-square",
        ShapeError,
        r"^A must have shape \(2, 2\)",
        lambda: LinearSystem(np.zeros((2, 3)), B, BD, C),
    ),
    ("A 1-D", ShapeError, r"^A must be 2-D", lambda: LinearSystem([0.0, 1.0], B, BD, C)),
    (
        "A not numeric",
        ShapeError,
        r"^A must be a numeric array",
        lambda: LinearSystem("A", B, BD, C),
    ),
    (
        "B rows mismatch",
        ShapeError,
        r"^B must have shape \(2, m\)",
        lambda: LinearSystem(A, [[0.0], [1.0], [0.0]], BD, C),
    ),
    (
        "B no columns",
        ShapeError,
        r"^B must have at least one column",
        lambda: LinearSystem(A, np.zeros((2, 0)), BD, C),
    ),
    (
        "Bd rows mismatch",
        ShapeError,
        r"^Bd must have shape \(2, l\)",
        lambda: LinearSystem(A, B, [[1.0]], C),
    ),
    (
        "C two rows",
        ShapeError,
        r"^C must have shape \(1, 2\)",
        lambda: LinearSystem(A, B, BD, np.eye(2)),
    ),
    ("C 1-D", ShapeError, r"^C must be 2-D", lambda: LinearSystem(A, B, BD, [1.0, 0.0])),
    # ---- relative degree
    (
        "relative degree 1",
        RelativeDegreeError,
        r"relative degree 1: C B must be 0",
        lambda: LinearSystem(A, [[1.0], [0.0]], BD, C),
    ),
    (
        "relative degree 3",
        RelativeDegreeError,
        r"C A B must be non-zero",
        lambda: LinearSystem(
            [[0, 1, 0], [0, 0, 1], [0, 0, 0]], [[0], [0], [1]], [[0], [0], [1]], [[1, 0, 0]]
        ),
    ),
    (
        "u does not reach y",
        RelativeDegreeError,
        r"C A B must be non-zero",
        lambda: LinearSystem(np.zeros((2, 2)), B, BD, C),
    ),
    # ---- non-finite matrices
    (
        "NaN in A",
        NonFiniteError,
        r"^A must be finite",
        lambda: LinearSystem([[0.0, 1.0], [math.nan, -2.0]], B, BD, C),
    ),
    (
        "inf in Bd",
        NonFiniteError,
        r"^Bd must be finite",
        lambda: LinearSystem(A, B, [[0], [math.inf]], C),
    ),
    # ---- barrier parameters
    (
        "negative y_max",
        ConfigurationError,
        r"^y_max must be > 0, got -0\.2",
        lambda: PreviewCBF(_system(), -0.2, 1.0),
    ),
    (
        "zero y_max",
        ConfigurationError,
        r"^y_max must be > 0, got 0\.0",
        lambda: PreviewCBF(_system(), 0.0, 1.0),
    ),
    (
        "NaN y_max",
        NonFiniteError,
        r"^y_max must be finite",
        lambda: PreviewCBF(_system(), math.nan, 1.0),
    ),
    (
        "y_max not a number",
        ConfigurationError,
        r"^y_max must be a number",
        lambda: PreviewCBF(_system(), "wide", 1.0),
    ),
    (
        "zero u_max",
        ConfigurationError,
        r"^u_max must be > 0 in every entry",
        lambda: PreviewCBF(_system(), 0.2, 0.0),
    ),
    (
        "negative u_max entry",
        ConfigurationError,
        r"^u_max must be > 0 in every entry",
        lambda: PreviewCBF(_two_input_system(), 0.2, [1.0, -1.0]),
    ),
    (
        "u_max wrong length",
        ShapeError,
        r"^u_max must be a scalar or have shape \(1,\)",
        lambda: PreviewCBF(_system(), 0.2, [1.0, 2.0]),
    ),
    (
        "u_max wrong length m=2",
        ShapeError,
        r"^u_max must be a scalar or have shape \(2,\)",
        lambda: StandardCBF(_two_input_system(), 0.2, [1.0, 2.0, 3.0], 1.0),
    ),
    (
        "inf u_max",
        NonFiniteError,
        r"^u_max must be finite",
        lambda: PreviewCBF(_system(), 0.2, math.inf),
    ),
    (
        "system not a LinearSystem",
        ShapeError,
        r"^system must be a prevlane.LinearSystem",
        lambda: PreviewCBF("exo", 0.2, 1.0),
    ),
    (
        "horizon zero",
        ConfigurationError,
        r"^horizon must be",
        lambda: PreviewCBF(_system(), 0.2, 1.0, horizon=0.0),
    ),
    (
        "horizon NaN",
        ConfigurationError,
        r"^horizon must be",
        lambda: PreviewCBF(_system(), 0.2, 1.0, horizon=math.nan),
    ),
    (
        "a_max NaN",
        ConfigurationError,
        r"^a_max must be finite",
        lambda: StandardCBF(_system(), 0.2, 1.0, math.nan),
    ),
    (
        "a_max not a number",
        ConfigurationError,
        r"^a_max must be a finite number",
        lambda: StandardCBF(_system(), 0.2, 1.0, "big"),
    ),
    # ---- class-K alpha
    (
        "alpha = -1",
        ClassKError,
        r"alpha gain gamma must be > 0.*got -1",
        lambda: PreviewCBF(_system(), 0.2, 1.0, alpha=-1),
    ),
    (
        "alpha = 0",
        ClassKError,
        r"alpha gain gamma",
        lambda: PreviewCBF(_system(), 0.2, 1.0, alpha=0.0),
    ),
    (
        "alpha h*h",
        ClassKError,
        r"^alpha must be strictly increasing",
        lambda: PreviewCBF(_system(), 0.2, 1.0, alpha=lambda h: h * h),
    ),
    (
        "alpha 1 + h",
        ClassKError,
        r"^alpha\(0\) must be 0.*got 1",
        lambda: PreviewCBF(_system(), 0.2, 1.0, alpha=lambda h: 1 + h),
    ),
    (
        "alpha decreasing",
        ClassKError,
        r"^alpha must be strictly increasing",
        lambda: StandardCBF(_system(), 0.2, 1.0, 1.0, alpha=lambda h: -h),
    ),
    (
        "alpha raises",
        ClassKError,
        r"^alpha\(h\) failed",
        lambda: PreviewCBF(_system(), 0.2, 1.0, alpha=lambda h: 1.0 / h),
    ),
    (
        "alpha bool",
        ClassKError,
        r"^alpha must be a gain",
        lambda: PreviewCBF(_system(), 0.2, 1.0, alpha=True),
    ),
    (
        "alpha string",
        ClassKError,
        r"^alpha must be a gain",
        lambda: PreviewCBF(_system(), 0.2, 1.0, alpha="fast"),
    ),
    # ---- preview grid and values
    (
        "times non-increasing",
        PreviewError,
        r"^times must be strictly increasing.*times\[2\]",
        lambda: PreviewGrid([0.0, 0.1, 0.3, 0.3, 0.4]),
    ),
    (
        "times decreasing",
        PreviewError,
        r"^times must be strictly increasing",
        lambda: PreviewGrid([0.0, 0.2, 0.1]),
    ),
    (
        "times not from 0",
        PreviewError,
        r"^times must start at 0.*0\.1",
        lambda: PreviewGrid([0.1, 0.2, 0.3]),
    ),
    (
        "times single sample",
        ShapeError,
        r"^times must be a 1-D array of at least 2",
        lambda: PreviewGrid([0.0]),
    ),
    ("times NaN", NonFiniteError, r"^times must be finite", lambda: PreviewGrid([0.0, math.nan])),
    (
        "uniform not a multiple",
        PreviewError,
        r"^horizon must be a positive multiple of step",
        lambda: PreviewGrid.uniform(1.0, 0.3),
    ),
    (
        "uniform negative step",
        ConfigurationError,
        r"^step must be > 0",
        lambda: PreviewGrid.uniform(1.0, -0.1),
    ),
    (
        "values wrong length",
        ShapeError,
        r"^values must have shape \(301, l\)",
        lambda: Preview(GRID, np.zeros(300)),
    ),
    (
        "values 3-D",
        ShapeError,
        r"^values must have shape",
        lambda: Preview(GRID, np.zeros((301, 1, 1))),
    ),
    (
        "NaN preview",
        NonFiniteError,
        r"^values must be finite",
        lambda: Preview(GRID, np.where(np.arange(301) == 7, math.nan, 0.0)),
    ),
    (
        "d not callable",
        PreviewError,
        r"^d must be callable",
        lambda: Preview.from_function(0.4, GRID),
    ),
    (
        "preview too short",
        PreviewTooShortError,
        r"preview horizon is 3\.0 s but 5\.0 s",
        lambda: PreviewCBF(_system(), 0.2, 1.0, horizon=5.0).evaluate(np.zeros(2), PV),
    ),
    (
        "preview too short (predict)",
        PreviewTooShortError,
        r"horizon",
        lambda: PreviewCBF(_system(), 0.2, 1.0, horizon=3.5).predict_braking(np.zeros(2), PV),
    ),
    ("preview evaluated outside", PreviewError, r"^t must lie in \[0, 3\.0\]", lambda: PV(3.5)),
    # ---- evaluate / step inputs
    (
        "x wrong shape",
        ShapeError,
        r"^x must have shape \(2,\), got \(3,\)",
        lambda: PreviewCBF(_system(), 0.2, 1.0).evaluate(np.zeros(3), PV),
    ),
    (
        "x wrong shape (standard)",
        ShapeError,
        r"^x must have shape \(2,\)",
        lambda: StandardCBF(_system(), 0.2, 1.0, 1.0).evaluate(np.zeros((2, 1)), PV),
    ),
    (
        "preview not a Preview",
        PreviewError,
        r"^preview must be a prevlane.Preview",
        lambda: PreviewCBF(_system(), 0.2, 1.0).evaluate(np.zeros(2), np.zeros(301)),
    ),
    (
        "preview disturbance count",
        ShapeError,
        r"^preview must carry 1 disturbance",
        lambda: PreviewCBF(_system(), 0.2, 1.0).evaluate(
            np.zeros(2), Preview(GRID, np.zeros((301, 2)))
        ),
    ),
    (
        "u_legacy NaN",
        NonFiniteError,
        r"^u_legacy must be finite",
        lambda: SafetyFilter(PreviewCBF(_system(), 0.2, 1.0)).step(np.zeros(2), PV, math.nan),
    ),
    (
        "u_legacy inf (osqp)",
        NonFiniteError,
        r"^u_legacy must be finite",
        lambda: SafetyFilter(PreviewCBF(_two_input_system(), 0.2, 1.0)).step(
            np.zeros(2), PV, [0.0, math.inf]
        ),
    ),
    (
        "u_legacy wrong length",
        ShapeError,
        r"^u_legacy must have 1 entries",
        lambda: SafetyFilter(PreviewCBF(_system(), 0.2, 1.0)).step(np.zeros(2), PV, [0.1, 0.2]),
    ),
    # ---- filter configuration
    (
        "unknown solver",
        ConfigurationError,
        r"^solver must be one of .*got 'qpoases'",
        lambda: SafetyFilter(PreviewCBF(_system(), 0.2, 1.0), solver="qpoases"),
    ),
    (
        "exact with m = 2",
        ConfigurationError,
        r"^solver 'exact' handles one input.*m = 2",
        lambda: SafetyFilter(PreviewCBF(_two_input_system(), 0.2, 1.0), solver="exact"),
    ),
    (
        "not a barrier",
        ConfigurationError,
        r"^barrier must provide system, u_max",
        lambda: SafetyFilter(object()),
    ),
    (
        "intervention_tol zero",
        ConfigurationError,
        r"^intervention_tol must be > 0",
        lambda: SafetyFilter(PreviewCBF(_system(), 0.2, 1.0), intervention_tol=0.0),
    ),
]


@pytest.mark.parametrize(
    ("error", "pattern", "build"), [c[1:] for c in CASES], ids=[c[0] for c in CASES]
)
def test_malformed_construction_raises_typed_error(error, pattern, build) -> None:
    with pytest.raises(error, match=pattern) as info:
        build()
    assert isinstance(info.value, ConfigurationError) and isinstance(info.value, ValueError)


def test_case_count() -> None:
    """The brief asks for at least 14 malformed constructions; keep the list from shrinking."""
    assert len(CASES) >= 14
    assert len({c[0] for c in CASES}) == len(CASES)


def test_standard_cbf_with_nonpositive_a_max_is_not_an_error() -> None:
    """docs/mathematics.md, section 7: a_max <= 0 is a result (the baseline is infeasible), not
    an exception."""
    std = StandardCBF(_system(), 0.2, 1.0, -0.5)
    assert std.feasible is False


@pytest.mark.parametrize(
    ("pattern", "build"),
    [
        (r"horizon", lambda: PreviewCBF(_system(), 0.2, 1.0, horizon="3 s")),
        (r"^x ", lambda: PreviewCBF(_system(), 0.2, 1.0).evaluate("ab", PV)),
        (
            r"^u_legacy",
            lambda: SafetyFilter(PreviewCBF(_system(), 0.2, 1.0)).step(np.zeros(2), PV, "a"),
        ),
    ],
    ids=["horizon", "x", "u_legacy"],
)
def test_non_numeric_inputs_name_the_parameter(pattern, build) -> None:
    with pytest.raises(ConfigurationError, match=pattern):
        build()
