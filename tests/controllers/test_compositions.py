"""Compositions (none / standard / prev / prev-ct / mpc) and the standard CBF's F0 bound."""

from __future__ import annotations

import numpy as np
import pytest
from prevlane.controllers import (
    COMPOSITIONS,
    F0_BOUND_CHOICES,
    UnknownCompositionError,
    a_max_from_f0,
    f0_state_bound,
    make_composition,
    parse_f0_bound,
)

from prevlane import PreviewCBF, StandardCBF
from prevlane.errors import ConfigurationError
from prevlane.mpc import MpcSafetyFilter
from prevlane.plants import exoskeleton as exo
from prevlane.plants.bicycle import BicycleParams, lateral_system
from prevlane.sampled import SampledPreviewCBF
from prevlane.sim import SimulationConfig

PARAMS = BicycleParams()


@pytest.fixture(scope="module")
def system():
    return lateral_system(PARAMS)


def test_names_and_barriers(system):
    assert tuple(COMPOSITIONS) == ("none", "standard", "prev", "prev-ct", "mpc")
    none = make_composition("none", system, PARAMS, 0.18)
    assert none.safety_filter is None and none.feasible and none.a_max is None
    std = make_composition("standard", system, PARAMS, 0.18, f0_max=5000.0)
    assert isinstance(std.safety_filter.barrier, StandardCBF)
    # paper IV-B: a_max = (Cf u_max - F0_max) / M, computed by hand
    assert std.a_max == pytest.approx((98800.0 * 0.18 - 5000.0) / 1650.0, rel=1e-14)
    assert std.safety_filter.barrier.a_max == std.a_max
    prev = make_composition("prev", system, PARAMS, 0.18, period=0.01)
    assert isinstance(prev.safety_filter.barrier, SampledPreviewCBF)
    assert prev.safety_filter.barrier.period == 0.01
    ct = make_composition("prev-ct", system, PARAMS, 0.18)
    assert isinstance(ct.safety_filter.barrier, PreviewCBF)
    assert not isinstance(ct.safety_filter.barrier, SampledPreviewCBF)
    mpc = make_composition("mpc", system, PARAMS, 0.18, period=0.01)
    assert isinstance(mpc.safety_filter, MpcSafetyFilter) and mpc.safety_filter.period == 0.01
    assert mpc.a_max is None and mpc.feasible
    for comp in (std, prev, ct, mpc):
        assert comp.safety_filter.barrier.y_max == PARAMS.y_max
        assert float(comp.safety_filter.barrier.u_max[0]) == 0.18


def test_unknown_name_lists_valid_ones_with_hint(system):
    with pytest.raises(UnknownCompositionError, match=r"did you mean 'standard'.*valid names"):
        make_composition("stnadard", system, PARAMS, 0.18)
    with pytest.raises(ConfigurationError, match="prev-ct"):
        make_composition("lqr", system, PARAMS, 0.18)


def test_required_arguments(system):
    for name in ("prev", "mpc"):
        with pytest.raises(ConfigurationError, match=f"'{name}'.*needs period"):
            make_composition(name, system, PARAMS, 0.18)
    with pytest.raises(ConfigurationError, match="exactly one of f0_max"):
        make_composition("standard", system, PARAMS, 0.18)
    with pytest.raises(ConfigurationError, match="exactly one of f0_max"):
        make_composition("standard", system, PARAMS, 0.18, f0_max=1.0, a_max=1.0)
    with pytest.raises(ConfigurationError, match="'standard' only"):
        make_composition("prev", system, PARAMS, 0.18, period=0.01, f0_max=1.0)
    for bad in (0.0, -0.1, float("nan"), "0.1", True):
        with pytest.raises(ConfigurationError, match="u_max"):
            make_composition("none", system, PARAMS, bad)


def test_a_max_must_be_a_number(system):
    for bad in (True, "2.0"):
        with pytest.raises(ConfigurationError, match=r"a_max must be a finite number, got"):
            make_composition("standard", system, PARAMS, 0.18, a_max=bad)


def test_compositions_on_another_plant():
    """Any LinearSystem with a previewed disturbance: the exoskeleton joint with its own legacy
    torque (pushing out at full strength), y_max (rad) and eq. (18)'s a_max (rad/s^2)."""
    system, u_max, y_max = exo.joint_system(), 1.2, 0.2

    def legacy(t, x, preview):
        return [u_max]

    prev = make_composition("prev", system, None, u_max, legacy=legacy, y_max=y_max, period=0.01)
    std = make_composition(
        "standard",
        system,
        None,
        u_max,
        legacy=legacy,
        y_max=y_max,
        a_max=exo.standard_cbf_a_max(u_max),
    )
    assert std.a_max == exo.standard_cbf_a_max(u_max) > 0.0
    config = SimulationConfig(0.01, 1.0, 3.0, 0.01)
    for comp in (prev, std):
        traj = comp.simulate([0.15, 0.0], exo.interaction_torque, config)
        assert traj.feasible.all() and traj.intervened.any()
        assert np.max(np.abs(traj.x[:, exo.JointState.E])) <= y_max
    with pytest.raises(ConfigurationError, match="give the plant's legacy, y_max"):
        make_composition("prev", system, None, u_max, period=0.01)
    with pytest.raises(ConfigurationError, match="f0_max gives .* needs its params"):
        make_composition("standard", system, None, u_max, legacy=legacy, y_max=y_max, f0_max=1.0)


def test_standard_without_authority_is_infeasible(system):
    comp = make_composition("standard", system, PARAMS, 0.1, f0_max=98800.0 * 0.1 + 1.0)
    assert comp.a_max < 0 and not comp.feasible
    assert not comp.safety_filter.barrier.feasible


def test_none_saturates_the_lqr(system):
    """On a tight constant curve the LQR asks for more than 0.02 rad; 'none' clips it."""
    comp = make_composition("none", system, PARAMS, 0.02)
    traj = comp.simulate(
        np.zeros(4), lambda t: np.full(np.shape(t), 0.2), SimulationConfig(0.01, 3.0, 1.0, 0.05)
    )
    assert np.max(np.abs(traj.u_legacy)) > 0.02
    assert np.max(np.abs(traj.u)) == pytest.approx(0.02, abs=1e-15)
    np.testing.assert_array_equal(traj.u, np.clip(traj.u_legacy, -0.02, 0.02))


def test_f0_bound_choices():
    assert F0_BOUND_CHOICES == ("state-bounds", "trajectory")
    assert parse_f0_bound("state-bounds") == "state-bounds"
    assert parse_f0_bound("Trajectory") == "trajectory"
    assert parse_f0_bound("state_bounds") == "state-bounds"
    assert parse_f0_bound(12000) == 12000.0
    assert parse_f0_bound("12000") == 12000.0
    with pytest.raises(ConfigurationError, match=r"f0_bound.*did you mean 'trajectory'"):
        parse_f0_bound("trajectroy")
    for bad in (-1.0, float("inf"), None, True, "tight"):
        with pytest.raises(ConfigurationError, match="f0_bound"):
            parse_f0_bound(bad)


def test_state_bound_formula_by_hand():
    p = PARAMS
    # (Cf + Cr)/v0 nu_max + |a Cf - b Cr|/v0 r_max + M v0 r_d_max with the paper's numbers
    expected = (
        (98800 + 133000) / 20 * 0.1
        + abs(1.11 * 98800 - 1.59 * 133000) / 20 * 0.3
        + (1650 * 20 * 0.25)
    )
    assert f0_state_bound(p, 0.1, 0.3, 0.25) == pytest.approx(expected, rel=1e-14)
    assert a_max_from_f0(0.18, expected, p) == pytest.approx((98800 * 0.18 - expected) / 1650)
    with pytest.raises(ConfigurationError, match="nu_max"):
        f0_state_bound(p, -0.1, 0.3, 0.25)
