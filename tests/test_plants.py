"""The two plants: matrices against the paper's formulas, relative degree, validation."""

from __future__ import annotations

import dataclasses

import control
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from prevlane.errors import ConfigurationError
from prevlane.plants import bicycle, exoskeleton
from prevlane.plants.bicycle import BicycleParams, LateralState
from prevlane.plants.exoskeleton import ExoskeletonParams, JointState
from prevlane.system import LinearSystem

# ---------------------------------------------------------------- bicycle (paper IV-B)


@pytest.mark.parametrize("v0", [5.0, 20.0, 33.0])
def test_bicycle_matrices_match_paper_formulas(v0: float) -> None:
    p = BicycleParams(v0=v0)
    M, Iz, a, b, Cf, Cr = 1650.0, 2315.3, 1.11, 1.59, 98800.0, 133000.0
    A = p.A
    assert A.shape == (4, 4)
    Y, NU, PSI, R = LateralState.Y, LateralState.NU, LateralState.PSI, LateralState.R
    assert A[Y, NU] == 1.0 and A[Y, PSI] == v0 and A[Y, Y] == 0.0 and A[Y, R] == 0.0
    assert A[NU, NU] == pytest.approx(-(Cf + Cr) / (M * v0), rel=1e-14)
    assert A[NU, R] == pytest.approx((b * Cr - a * Cf) / (M * v0) - v0, rel=1e-14)
    assert A[NU, Y] == 0.0 and A[NU, PSI] == 0.0
    np.testing.assert_array_equal(A[PSI], [0.0, 0.0, 0.0, 1.0])
    assert A[R, NU] == pytest.approx((b * Cr - a * Cf) / (Iz * v0), rel=1e-14)
    assert A[R, R] == pytest.approx(-(a**2 * Cf + b**2 * Cr) / (Iz * v0), rel=1e-14)
    assert A[R, Y] == 0.0 and A[R, PSI] == 0.0
    np.testing.assert_allclose(p.B.ravel(), [0.0, Cf / M, 0.0, a * Cf / Iz], rtol=1e-14)
    np.testing.assert_array_equal(p.Bd.ravel(), [0.0, 0.0, -1.0, 0.0])
    np.testing.assert_array_equal(p.C, [[1.0, 0.0, 0.0, 0.0]])


def test_bicycle_defaults() -> None:
    p = BicycleParams()
    assert (p.M, p.Iz, p.a, p.b, p.Cf, p.Cr, p.v0, p.y_max) == (
        1650.0,
        2315.3,
        1.11,
        1.59,
        98800.0,
        133000.0,
        20.0,
        0.6,
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.M = 1.0  # type: ignore[misc]


def test_bicycle_relative_degree_two() -> None:
    p = BicycleParams()
    sys = bicycle.lateral_system(p)
    assert isinstance(sys, LinearSystem)
    assert float((sys.C @ sys.B)[0, 0]) == 0.0
    assert float(sys.CAB[0, 0]) == pytest.approx(p.Cf / p.M, rel=1e-14)
    assert float((sys.C @ sys.Bd)[0, 0]) == 0.0  # d does not enter ydot directly
    np.testing.assert_array_equal(sys.braking_direction, [1.0])


def test_bicycle_statespace_round_trip() -> None:
    p = BicycleParams(v0=25.0)
    ss = bicycle.statespace(p)
    assert isinstance(ss, control.StateSpace)
    assert ss.dt == 0
    np.testing.assert_array_equal(ss.A, p.A)
    np.testing.assert_array_equal(ss.B, p.B)
    np.testing.assert_array_equal(ss.C, p.C)
    np.testing.assert_array_equal(ss.D, [[0.0]])
    sys = LinearSystem.from_statespace(ss, Bd=p.Bd, output=0)
    for name in ("A", "B", "Bd", "C"):
        np.testing.assert_array_equal(getattr(sys, name), getattr(p, name))
    back = control.ss(sys.A, sys.B, sys.C, 0)
    np.testing.assert_array_equal(back.A, ss.A)


def test_bicycle_yddot_relation() -> None:
    """``M yddot = Cf u - F0`` (the relation behind the standard CBF's a_max)."""
    p = BicycleParams()
    rng = np.random.default_rng(1)
    A, B, Bd, C = p.A, p.B, p.Bd, p.C
    for _ in range(10):
        x = rng.normal(size=4) * [0.3, 0.2, 0.02, 0.05]
        u, kappa = rng.uniform(-0.2, 0.2), rng.uniform(-1 / 100, 1 / 100)
        r_d = bicycle.yaw_rate_disturbance(kappa, p)
        xdot = A @ x + B[:, 0] * u + Bd[:, 0] * r_d
        yddot = float((C @ A @ xdot)[0])  # C B = C Bd = 0
        f0 = bicycle.lateral_force_offset(x, r_d, p)
        assert p.M * yddot == pytest.approx(p.Cf * u - f0, rel=1e-12, abs=1e-9)


@pytest.mark.parametrize("field", [f.name for f in dataclasses.fields(BicycleParams)])
@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), "abc"])
def test_bicycle_validation_names_field(field: str, bad: object) -> None:
    with pytest.raises(ConfigurationError, match=rf"BicycleParams\.{field}\b"):
        BicycleParams(**{field: bad})


# ---------------------------------------------------------------- exoskeleton (paper IV-A)


def test_exoskeleton_matrices() -> None:
    p = ExoskeletonParams(I_j=2.0, B_j=3.0, K_j=5.0)
    np.testing.assert_allclose(p.A, [[0.0, 1.0], [-2.5, -1.5]])
    np.testing.assert_allclose(p.B, [[0.0], [0.5]])
    np.testing.assert_allclose(p.Bd, [[0.0], [0.5]])
    np.testing.assert_array_equal(p.C, [[1.0, 0.0]])
    sys = exoskeleton.joint_system(p)
    assert float((sys.C @ sys.B)[0, 0]) == 0.0
    assert float(sys.CAB[0, 0]) == pytest.approx(0.5)
    assert JointState.E == 0 and JointState.E_DOT == 1


def test_exoskeleton_statespace_round_trip() -> None:
    p = ExoskeletonParams()
    ss = exoskeleton.statespace(p)
    assert ss.dt == 0
    np.testing.assert_array_equal(ss.A, [[0.0, 1.0], [-2.0, -2.0]])
    sys = LinearSystem.from_statespace(ss, Bd=p.Bd)
    np.testing.assert_array_equal(sys.A, ss.A)
    np.testing.assert_array_equal(sys.Bd, [[0.0], [1.0]])


def test_interaction_torque_vectorised() -> None:
    t = np.linspace(0.0, 10.0, 101)
    np.testing.assert_allclose(
        exoskeleton.interaction_torque(t), 0.43 * np.sin(0.2 * np.pi * t), rtol=0, atol=1e-15
    )
    assert isinstance(exoskeleton.interaction_torque(1.0), float)
    assert exoskeleton.interaction_torque(2.5) == pytest.approx(0.43)
    assert exoskeleton.interaction_torque(t.reshape(1, -1)).shape == (1, 101)


def test_standard_cbf_a_max_reproduces_paper_range() -> None:
    """Eq. (18) with edot_max = 0.1327 gives the paper's a_max 0.0046 to 1.9046 exactly.

    (The paper's text says edot_max = 0.1326, which gives 0.0048 and 1.9048.)
    """
    assert exoskeleton.standard_cbf_a_max(1.1) == pytest.approx(0.0046, abs=1e-12)
    assert exoskeleton.standard_cbf_a_max(3.0) == pytest.approx(1.9046, abs=1e-12)
    assert exoskeleton.standard_cbf_a_max(1.1, edot_max=0.1326) == pytest.approx(0.0048)
    # u_max = 1.0: a_max < 0, the standard CBF is infeasible (returned, not raised).
    assert exoskeleton.standard_cbf_a_max(1.0) < 0.0
    np.testing.assert_allclose(exoskeleton.standard_cbf_a_max([1.1, 3.0]), [0.0046, 1.9046])
    p = ExoskeletonParams(I_j=2.0)
    assert exoskeleton.standard_cbf_a_max(3.0, p) == pytest.approx(1.9046 / 2.0)


def test_edot_max_is_uncontrolled_peak() -> None:
    """``edot_max = 0.1327`` is the uncontrolled peak |e'| from rest; |e| > 0.2 from 3.19 s."""
    p = ExoskeletonParams()

    def f(t: float, x: np.ndarray) -> list[float]:
        return [x[1], -p.K_j * x[0] - p.B_j * x[1] + exoskeleton.interaction_torque(t)]

    def crosses(t: float, x: np.ndarray) -> float:
        return x[0] - 0.2

    sol = solve_ivp(
        f, (0.0, 20.0), [0.0, 0.0], rtol=1e-11, atol=1e-13, events=crosses, dense_output=True
    )
    t = np.linspace(0.0, 20.0, 20001)
    assert np.max(np.abs(sol.sol(t)[1])) == pytest.approx(exoskeleton.EDOT_MAX, abs=5e-5)
    assert sol.t_events[0][0] == pytest.approx(3.1916, abs=1e-4)


@pytest.mark.parametrize("field", [f.name for f in dataclasses.fields(ExoskeletonParams)])
def test_exoskeleton_validation_names_field(field: str) -> None:
    with pytest.raises(ConfigurationError, match=rf"ExoskeletonParams\.{field}\b"):
        ExoskeletonParams(**{field: -0.5})
