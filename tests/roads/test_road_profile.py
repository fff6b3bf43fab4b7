"""CurvatureProfile: validation, curvature interpolation, exact heading integral."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from prevlane.roads import CurvatureProfile, ProfileError, RoadError
from scipy.integrate import quad

# kappa: 0 -> 0.1 (clothoid), 0.1 (arc), 0.1 -> -0.05 (clothoid)
KNOTS = [0.0, 10.0, 30.0, 40.0]
KAPPAS = [0.0, 0.1, 0.1, -0.05]


@pytest.mark.parametrize(
    ("s", "kappa", "field", "fragment"),
    [
        ([[0.0, 1.0]], [[0.0, 0.0]], "s", "1-D"),
        ([0.0, 1.0, 2.0], [0.0, 0.0], "kappa", "same length"),
        ([0.0], [0.0], "s", "at least 2"),
        ([0.0, np.nan], [0.0, 0.0], "s", "finite"),
        ([0.0, 1.0], [0.0, np.inf], "kappa", "finite"),
        ([1.0, 2.0], [0.0, 0.0], "s", "start at 0"),
        ([0.0, 2.0, 2.0], [0.0, 0.0, 0.0], "s", "strictly increasing"),
        ([0.0, 2.0, 1.0], [0.0, 0.0, 0.0], "s", "strictly increasing"),
        ("ab", [0.0, 0.0], "s", "numbers"),
        ([0.0, 1.0], [0.0, "x"], "kappa", "numbers"),
        ([0.0, 1.0], None, "kappa", "1-D"),
    ],
)
def test_invalid_profiles_name_the_field(s, kappa, field, fragment):
    with pytest.raises(ProfileError) as info:
        CurvatureProfile(s, kappa)
    assert info.value.field == field
    assert str(info.value).startswith(field)
    assert fragment in str(info.value)
    assert isinstance(info.value, RoadError)
    assert isinstance(info.value, ValueError)


def test_curvature_is_linear_between_knots_and_zero_past_the_ends():
    p = CurvatureProfile(KNOTS, KAPPAS)
    query = [-5.0, 0.0, 5.0, 10.0, 20.0, 30.0, 35.0, 40.0, 40.5, 1e6]
    expected = [0.0, 0.0, 0.05, 0.1, 0.1, 0.1, 0.025, -0.05, 0.0, 0.0]
    np.testing.assert_allclose(p.curvature(query), expected, rtol=0, atol=1e-15)
    assert isinstance(p.curvature(5.0), float)
    assert p.curvature(np.zeros((2, 3))).shape == (2, 3)
    np.testing.assert_allclose(p.curvature_rate, [0.01, 0.0, -0.015], atol=1e-15)
    assert p.length == 40.0
    assert p.n_segments == 3
    assert p.max_abs_curvature == pytest.approx(0.1)
    assert p.max_abs_curvature_rate == pytest.approx(0.015)


def test_heading_change_against_hand_values():
    p = CurvatureProfile(KNOTS, KAPPAS)
    query = [-3.0, 0.0, 5.0, 10.0, 20.0, 30.0, 35.0, 40.0, 50.0]
    expected = [0.0, 0.0, 0.125, 0.5, 1.5, 2.5, 2.8125, 2.75, 2.75]
    np.testing.assert_allclose(p.heading_change(query), expected, rtol=0, atol=1e-14)
    assert p.total_heading_change == pytest.approx(2.75, abs=1e-14)
    np.testing.assert_allclose(p.knot_heading_change, [0.0, 0.5, 2.5, 2.75], atol=1e-14)


@st.composite
def profiles(draw):
    n = draw(st.integers(1, 6))
    lengths = draw(st.lists(st.floats(0.1, 100.0), min_size=n, max_size=n))
    kappa = draw(st.lists(st.floats(-0.2, 0.2), min_size=n + 1, max_size=n + 1))
    return CurvatureProfile(np.concatenate(([0.0], np.cumsum(lengths))), kappa)


@settings(max_examples=60, deadline=None)
@given(profiles(), st.floats(-0.1, 1.1))
def test_heading_change_matches_quadrature(profile, fraction):
    s = fraction * profile.length
    end = min(max(s, 0.0), profile.length)
    ref = 0.0
    for a, b in zip(profile.s[:-1], profile.s[1:], strict=True):  # smooth on each piece
        if a < end:
            ref += quad(lambda u: np.interp(u, profile.s, profile.kappa), a, min(b, end))[0]
    assert profile.heading_change(s) == pytest.approx(ref, abs=1e-10)


def test_profile_is_immutable_and_copies_its_input():
    s = np.array(KNOTS)
    p = CurvatureProfile(s, KAPPAS)
    s[1] = 5.0
    assert p.s[1] == 10.0
    with pytest.raises(ValueError, match="read-only"):
        p.kappa[0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.s = np.array([0.0, 1.0])  # type: ignore[misc]


def test_equality_and_hash():
    a = CurvatureProfile(KNOTS, KAPPAS)
    b = CurvatureProfile(list(KNOTS), np.array(KAPPAS))
    c = CurvatureProfile(KNOTS, [0.0, 0.1, 0.1, -0.04])
    assert a == b
    assert hash(a) == hash(b)
    assert a != c
    assert a != "profile"
    assert "n_segments=3" in repr(a)
