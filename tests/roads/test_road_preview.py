"""Curvature preview: v0 * kappa(s_ego + v0 t) sampled on a PreviewGrid."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from prevlane.roads import RoadParameterError, arc, curvature_preview, curvature_preview_values

from prevlane.preview import Preview, PreviewGrid

RADIUS, LT, LEAD_IN, ARC_LEN = 100.0, 40.0, 50.0, 80.0
ROAD = arc(RADIUS, length=2 * LT + ARC_LEN, transition_length=LT, lead_in=LEAD_IN, lead_out=70.0)
GRID = PreviewGrid.uniform(3.0, 0.05)


def kappa_oracle(s: float) -> float:
    """Curvature of ROAD written out by hand: straight, clothoid, arc, clothoid, straight."""
    k = 1.0 / RADIUS
    a = LEAD_IN
    b = a + LT
    c = b + ARC_LEN
    d = c + LT
    if s < a or s > d:
        return 0.0
    if s < b:
        return k * (s - a) / LT
    if s <= c:
        return k
    return k * (d - s) / LT


@settings(max_examples=80, deadline=None)
@given(s_ego=st.floats(-100.0, 400.0), v0=st.floats(0.0, 40.0))
def test_preview_matches_direct_evaluation(s_ego, v0):
    preview = curvature_preview(ROAD, s_ego, v0, GRID)
    expected = [v0 * kappa_oracle(s_ego + v0 * t) for t in GRID.times]
    assert isinstance(preview, Preview)
    assert preview.grid is GRID
    assert preview.values.shape == (GRID.n_samples, 1)
    np.testing.assert_allclose(preview.values[:, 0], expected, rtol=0, atol=1e-12)
    raw = curvature_preview_values(ROAD, s_ego, v0, GRID)
    assert raw.shape == (GRID.n_samples,)
    np.testing.assert_array_equal(raw, preview.values[:, 0])


def test_preview_on_a_non_uniform_grid_and_a_profile():
    times = [0.0, 0.1, 0.5, 2.0]
    preview = curvature_preview(ROAD, 60.0, 20.0, times)
    expected = [20.0 * kappa_oracle(60.0 + 20.0 * t) for t in times]
    np.testing.assert_allclose(preview.values[:, 0], expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        curvature_preview_values(ROAD.profile, 60.0, 20.0, np.array(times)), expected, atol=1e-12
    )


def test_preview_in_the_arc_and_past_the_end():
    inside = curvature_preview_values(ROAD, LEAD_IN + LT + 1.0, 10.0, [0.0, 5.0])
    np.testing.assert_allclose(inside, 10.0 / RADIUS, rtol=1e-14)
    beyond = curvature_preview_values(ROAD, ROAD.length + 1.0, 25.0, GRID)
    np.testing.assert_array_equal(beyond, 0.0)


@pytest.mark.parametrize(
    ("s_ego", "v0", "field"),
    [(float("nan"), 10.0, "s_ego"), (0.0, -1.0, "v0"), (0.0, float("inf"), "v0")],
)
def test_preview_rejects_bad_arguments(s_ego, v0, field):
    with pytest.raises(RoadParameterError) as info:
        curvature_preview(ROAD, s_ego, v0, GRID)
    assert info.value.field == field
