"""The LQR legacy controller: gain against an independent Riccati oracle, stability, feedforward."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from prevlane.controllers.lqr import (
    DEFAULT_Q,
    DEFAULT_R,
    LaneKeepingLQR,
    LqrWeights,
    lane_keeping_lqr,
)

from prevlane.errors import ConfigurationError
from prevlane.plants.bicycle import BicycleParams
from prevlane.preview import Preview, PreviewGrid


def _oracle_gain(params: BicycleParams, q, r) -> np.ndarray:
    """``K = R^-1 B^T P`` with ``P`` from scipy's continuous-time algebraic Riccati solver."""
    A, B = params.A, params.B
    Q, R = np.diag(q), np.array([[r]])
    P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    return np.linalg.solve(R, B.T @ P)


@pytest.mark.parametrize(
    ("v0", "q", "r"),
    [
        (20.0, DEFAULT_Q, DEFAULT_R),
        (20.0, (10.0, 1.0, 5.0, 0.5), 1.0),
        (30.0, (1.0, 0.0, 0.0, 0.0), 1000.0),
        (12.0, (0.5, 0.1, 2.0, 0.0), 20.0),
    ],
)
def test_gain_matches_riccati_oracle(v0, q, r):
    params = BicycleParams(v0=v0)
    K = lane_keeping_lqr(params, LqrWeights(q=q, r=r))
    assert K.shape == (1, 4)
    np.testing.assert_allclose(K, _oracle_gain(params, q, r), rtol=1e-8, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(
    q=st.tuples(*[st.floats(0.0, 100.0) for _ in range(4)]).filter(lambda q: q[0] > 1e-3),
    r=st.floats(1e-2, 1e4),
    v0=st.floats(5.0, 40.0),
)
def test_closed_loop_is_stable(q, r, v0):
    """``q_y > 0`` makes every mode detectable (y integrates psi and nu): A - B K is Hurwitz."""
    params = BicycleParams(v0=v0)
    K = lane_keeping_lqr(params, LqrWeights(q=q, r=r))
    eig = np.linalg.eigvals(params.A - params.B @ K)
    assert np.all(eig.real < 0.0), eig
    np.testing.assert_allclose(K, _oracle_gain(params, q, r), rtol=1e-6, atol=1e-10)


def test_default_closed_loop_eigenvalues():
    params = BicycleParams()
    K = lane_keeping_lqr(params, LqrWeights())
    eig = np.linalg.eigvals(params.A - params.B @ K)
    # the open loop has a double integrator (y, psi): the soft default is slow but stable
    assert np.all(np.linalg.eigvals(params.A).real <= 1e-12)
    assert np.max(eig.real) < -1.0


def _preview(r_d_now: float, later: float = 0.7) -> Preview:
    grid = PreviewGrid.uniform(1.0, 0.5)
    return Preview(grid, [r_d_now, later, later])


@settings(max_examples=50, deadline=None)
@given(
    x=st.lists(st.floats(-2.0, 2.0), min_size=4, max_size=4),
    r_d=st.floats(-0.5, 0.5),
)
def test_controller_is_minus_k_times_offset_from_feedforward(x, r_d):
    K = np.array([[0.3, -0.2, 1.5, 0.7]])
    ctrl = LaneKeepingLQR(K)
    u = ctrl(0.0, np.array(x), _preview(r_d))
    assert u.shape == (1,)
    expected = -K[0] @ (np.array(x) - np.array([0.0, 0.0, 0.0, r_d]))
    assert u[0] == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_controller_reads_only_the_current_preview_sample():
    ctrl = LaneKeepingLQR.from_params()
    x = np.array([0.1, -0.2, 0.01, 0.05])
    a = ctrl(0.0, x, _preview(0.2, later=0.0))
    b = ctrl(3.0, x, _preview(0.2, later=-1.0))
    assert a[0] == b[0]
    # at x = x_ff the input is zero
    assert ctrl(0.0, ctrl.feedforward_state(0.2), _preview(0.2))[0] == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"q": (1.0, 0.0, 0.1)}, "LqrWeights.q"),
        ({"q": (1.0, -1.0, 0.1, 0.0)}, "LqrWeights.q"),
        ({"q": (1.0, math.nan, 0.1, 0.0)}, "LqrWeights.q[1]"),
        ({"q": (0.0, 0.0, 0.0, 0.0)}, "LqrWeights.q"),
        ({"q": "1 0 0 0"}, "LqrWeights.q"),
        ({"r": 0.0}, "LqrWeights.r"),
        ({"r": -3.0}, "LqrWeights.r"),
        ({"r": "big"}, "LqrWeights.r"),
        ({"r": math.inf}, "LqrWeights.r"),
    ],
)
def test_bad_weights_name_the_field(kwargs, field):
    with pytest.raises(ConfigurationError, match=field.replace("[", r"\[").replace(".", r"\.")):
        LqrWeights(**kwargs)


def test_weights_are_frozen_and_normalised():
    w = LqrWeights(q=[1, 0, 2, 0], r=5)
    assert w.q == (1.0, 0.0, 2.0, 0.0) and isinstance(w.r, float)
    with pytest.raises(AttributeError):
        w.r = 3.0  # type: ignore[misc]
    np.testing.assert_array_equal(w.Q, np.diag([1.0, 0.0, 2.0, 0.0]))


def test_undetectable_weights_are_reported():
    # q on r only: y and psi (the double integrator) are unobserved by the cost
    with pytest.raises(ConfigurationError, match=r"not asymptotically stable.*q\[0\]"):
        lane_keeping_lqr(BicycleParams(), LqrWeights(q=(0.0, 0.0, 0.0, 1.0), r=1.0))


@pytest.mark.parametrize("K", [np.zeros((2, 4)), [1.0, 2.0, 3.0], [[np.nan, 0, 0, 0]], "abc"])
def test_bad_gain_is_rejected(K):
    with pytest.raises(ConfigurationError, match="K must"):
        LaneKeepingLQR(K)
