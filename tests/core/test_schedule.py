"""PreviewSchedule: the previews of a run from one batch sample of the signal."""

from __future__ import annotations

import numpy as np
import pytest

from prevlane import PreviewGrid
from prevlane.errors import ConfigurationError, NonFiniteError, ShapeError
from prevlane.schedule import PreviewSchedule, uniform_ratio
from prevlane.signals import FunctionSignal, as_signal


def _signal():
    return as_signal(lambda t: np.column_stack([np.sin(3.0 * t), np.cos(t) + t**2]))


@pytest.mark.parametrize(
    ("dt", "step", "ratio"),
    [(0.01, 0.01, 1), (0.001, 0.01, 10), (0.002, 0.01, 5), (0.003, 0.01, None), (0.02, 0.01, None)],
)
def test_ratio_of_uniform_grids(dt: float, step: float, ratio: int | None) -> None:
    assert uniform_ratio(PreviewGrid.uniform(1.0, step), dt) == ratio


def test_non_uniform_grid_has_no_ratio() -> None:
    assert uniform_ratio(PreviewGrid([0.0, 0.01, 0.03, 0.04]), 0.01) is None


@pytest.mark.parametrize(("dt", "step"), [(0.01, 0.01), (0.001, 0.01), (0.002, 0.006)])
def test_table_windows_are_the_signal_at_the_preview_times(dt: float, step: float) -> None:
    """Each window equals the signal sampled at ``t_k + tau_j`` to rounding of the times."""
    signal = _signal()
    grid = PreviewGrid.uniform(0.6, step)
    schedule = PreviewSchedule(signal, grid, t0=0.25, dt=dt, n_steps=40)
    assert schedule.table is not None
    for k in (0, 1, 17, 40):
        window = schedule.values(k)
        direct = signal.sample(0.25 + dt * k + grid.times)
        assert window.shape == (grid.n_samples, 2)
        np.testing.assert_allclose(window, direct, rtol=0, atol=1e-13)
        assert not window.flags.writeable
        pv = schedule.preview(k)
        assert pv.grid is grid and pv.values is not None
        np.testing.assert_array_equal(pv.values, window)
    np.testing.assert_allclose(
        schedule.at_steps, signal.sample(0.25 + dt * np.arange(41)), rtol=0, atol=0
    )
    with pytest.raises(IndexError, match="0..40"):
        schedule.values(41)


def test_other_grids_are_sampled_step_by_step() -> None:
    signal = _signal()
    grid = PreviewGrid([0.0, 0.01, 0.05, 0.2])
    schedule = PreviewSchedule(signal, grid, t0=0.0, dt=0.01, n_steps=5)
    assert schedule.table is None
    for k in range(6):
        np.testing.assert_array_equal(schedule.values(k), signal.sample(0.01 * k + grid.times))


def test_the_signal_is_sampled_once_on_a_uniform_grid() -> None:
    calls = []

    def d(t):
        calls.append(np.size(t))
        return np.sin(t)

    signal = FunctionSignal(d, 1, True)
    schedule = PreviewSchedule(signal, PreviewGrid.uniform(1.0, 0.01), 0.0, 0.01, 300)
    for k in range(301):
        schedule.preview(k)
    assert calls == [300 + 100 + 1]


def test_bad_arguments_and_bad_signals() -> None:
    grid = PreviewGrid.uniform(1.0, 0.1)
    with pytest.raises(ConfigurationError, match="dt"):
        PreviewSchedule(_signal(), grid, 0.0, 0.0, 5)
    with pytest.raises(ConfigurationError, match="n_steps"):
        PreviewSchedule(_signal(), grid, 0.0, 0.1, 0)
    with pytest.raises(ConfigurationError, match="t0"):
        PreviewSchedule(_signal(), grid, float("nan"), 0.1, 5)
    with pytest.raises(ShapeError, match="grid"):
        PreviewSchedule(_signal(), [0.0, 0.1], 0.0, 0.1, 5)
    nan_late = as_signal(lambda t: np.where(t > 1.2, np.nan, t))
    with pytest.raises(NonFiniteError, match="NaN"):
        PreviewSchedule(nan_late, grid, 0.0, 0.1, 5)

    class Wrong:
        n_disturbances = 1

        def sample(self, times):
            return np.zeros(3)

    wrong = Wrong()
    with pytest.raises(ShapeError, match="signal.sample"):
        PreviewSchedule(wrong, grid, 0.0, 0.1, 5)
