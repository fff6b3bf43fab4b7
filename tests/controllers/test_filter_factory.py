"""The one factory of safety filters by name (prevlane.factory), on a plant other than the car."""

from __future__ import annotations

import numpy as np
import pytest

from prevlane import PreviewCBF, SafetyFilter, StandardCBF
from prevlane.errors import ConfigurationError
from prevlane.factory import (
    FILTER_NAMES,
    UnknownFilterError,
    check_filter_name,
    filter_name_of,
    make_filter,
)
from prevlane.mpc import DEFAULT_HORIZON, MpcSafetyFilter
from prevlane.plants import exoskeleton as exo
from prevlane.sampled import SampledPreviewCBF
from prevlane.sim import SimulationConfig, simulate

SYSTEM = exo.joint_system()
Y_MAX = exo.ExoskeletonParams().y_max  # rad
U_MAX = 1.2  # N m
DT = 0.01  # s
#: One second from near the bound with the legacy torque pushing outwards at full strength.
CONFIG = SimulationConfig(dt=DT, duration=1.0, preview_horizon=3.0, preview_step=0.01)
X0 = np.array([0.15, 0.0])


def _push_out(t, x, preview):
    return [U_MAX]


def _run(safety_filter: SafetyFilter):
    return simulate(SYSTEM, X0, exo.interaction_torque, _push_out, CONFIG, safety_filter)


@pytest.mark.parametrize(
    ("name", "options", "by_hand"),
    [
        ("prev", {"period": DT}, SampledPreviewCBF(SYSTEM, Y_MAX, U_MAX, period=DT)),
        (
            "standard",
            {"a_max": exo.standard_cbf_a_max(U_MAX)},
            StandardCBF(SYSTEM, Y_MAX, U_MAX, exo.standard_cbf_a_max(U_MAX)),
        ),
        ("prev-ct", {}, PreviewCBF(SYSTEM, Y_MAX, U_MAX)),
    ],
)
def test_exoskeleton_filters_by_name(name, options, by_hand) -> None:
    """The factory builds the exoskeleton's filters from y_max, u_max and (standard) eq. (18)'s
    a_max: the same barrier as built by hand, and a few steps keep |e| <= y_max while the legacy
    torque pushes out."""
    safety_filter = make_filter(name, SYSTEM, Y_MAX, U_MAX, **options)
    barrier = safety_filter.barrier
    assert type(barrier) is type(by_hand) and filter_name_of(barrier) == name
    assert barrier.y_max == Y_MAX and float(barrier.u_max[0]) == U_MAX
    traj = _run(safety_filter)
    np.testing.assert_array_equal(traj.u, _run(SafetyFilter(by_hand)).u)
    assert traj.feasible.all() and traj.intervened.any()
    assert np.max(np.abs(traj.x[:, exo.JointState.E])) <= Y_MAX
    assert np.max(np.abs(traj.u)) <= U_MAX


def test_none_is_no_filter() -> None:
    assert make_filter("none", SYSTEM, Y_MAX, U_MAX) is None
    assert FILTER_NAMES == ("none", "standard", "prev", "prev-ct", "mpc")


def test_mpc_by_name():
    """``mpc`` is the MPC safety filter at the control period, with its documented defaults: the
    same inputs as one built by hand on the same run, which stays in the band while the legacy
    torque pushes out."""
    safety_filter = make_filter("mpc", SYSTEM, Y_MAX, U_MAX, period=DT)
    by_hand = MpcSafetyFilter(SYSTEM, Y_MAX, U_MAX, DT)
    assert type(safety_filter) is MpcSafetyFilter and safety_filter.period == DT
    assert safety_filter.horizon_steps == by_hand.horizon_steps == round(DEFAULT_HORIZON / DT)
    assert safety_filter.terminal == "prev-cbf"
    assert safety_filter.y_max == Y_MAX and float(safety_filter.u_max[0]) == U_MAX
    traj = _run(safety_filter)
    np.testing.assert_array_equal(traj.u, _run(by_hand).u)
    assert traj.feasible.all() and traj.intervened.any()
    assert np.max(np.abs(traj.x[:, exo.JointState.E])) <= Y_MAX
    assert np.max(np.abs(traj.u)) <= U_MAX


def test_bad_arguments_are_named() -> None:
    with pytest.raises(UnknownFilterError, match=r"'prevv' \(did you mean 'prev'\?\).*valid names"):
        make_filter("prevv", SYSTEM, Y_MAX, U_MAX)
    with pytest.raises(UnknownFilterError, match=r"valid names are \['prev'\] or anything"):
        check_filter_name("none", ("prev",), " or anything")
    for name in ("prev", "mpc"):
        with pytest.raises(ConfigurationError, match=f"'{name}'.*needs period"):
            make_filter(name, SYSTEM, Y_MAX, U_MAX)
    with pytest.raises(ConfigurationError, match="needs a_max"):
        make_filter("standard", SYSTEM, Y_MAX, U_MAX)
    for name in ("none", "prev", "prev-ct", "mpc"):
        with pytest.raises(ConfigurationError, match=f"'standard' only, not to '{name}'"):
            make_filter(name, SYSTEM, Y_MAX, U_MAX, period=DT, a_max=1.0)
    for bad in (True, "0.1", [0.1]):
        with pytest.raises(ConfigurationError, match=r"a_max must be a finite number, got"):
            make_filter("standard", SYSTEM, Y_MAX, U_MAX, a_max=bad)
