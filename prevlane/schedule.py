"""The previews of a sampled-data run, sampled from the signal once instead of at every step.

At control instant ``t_k = t0 + k dt`` the loop needs ``d(t_k + tau_j)`` on the preview grid
``tau_j``. When the grid is uniform with a step that is a whole multiple ``r`` of ``dt`` (the
usual case: a 10 ms preview in a 10 ms or 1 ms loop), every sample time of every step lies on the
one fine grid ``t0 + i dt``; the signal is sampled there once (one vectorised call) and the
preview at step ``k`` is the strided view ``table[k : k + r N + 1 : r]``, checked once and never
copied. Other grids are sampled step by step at ``t_k + tau_j``.

The sample times are ``t0 + (k + r j) dt`` rather than ``t_k + tau_j``: the same times up to
rounding (about 1e-16 relative). Every consumer of previews in prevlane goes through this class
(the closed loop :class:`prevlane.loop.ClosedLoop`, which :func:`prevlane.sim.simulate`, the
experiment runner and the highway-env environment step), so they see identical samples.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from prevlane._validation import finite_float, positive_float
from prevlane.errors import ConfigurationError, NonFiniteError, ShapeError
from prevlane.preview import Preview, PreviewGrid
from prevlane.signals import Signal

#: ``step / dt`` within this relative distance of an integer counts as a whole multiple.
RATIO_TOL = 1e-9


def uniform_ratio(grid: PreviewGrid, dt: float) -> int | None:
    """``r`` if the grid is ``0, r dt, 2 r dt, ...`` (to 1e-9 relative), else None."""
    times = grid.times
    step = float(times[1])
    ratio = round(step / dt)
    if ratio < 1 or abs(ratio * dt - step) > RATIO_TOL * step:
        return None
    cells = times.size - 1
    expected = np.arange(cells + 1) * step
    if np.max(np.abs(times - expected)) > RATIO_TOL * max(step, float(times[-1])):
        return None
    return ratio


class PreviewSchedule:
    """Previews at the control instants ``t_k = t0 + k dt``, ``k = 0 .. n_steps``.

    Parameters
    ----------
    signal : a :class:`prevlane.signals.Signal` (``sample(times) -> (K, l)``).
    grid : the preview grid (times relative to now, s).
    t0 : time of step 0 (s).
    dt : control period (s), > 0.
    n_steps : number of control periods, >= 1; previews exist for ``k = 0 .. n_steps``.
    """

    def __init__(
        self, signal: Signal, grid: PreviewGrid, t0: float, dt: float, n_steps: int
    ) -> None:
        if not isinstance(grid, PreviewGrid):
            raise ShapeError(f"grid must be a prevlane.PreviewGrid, got {type(grid).__name__}")
        self.dt = positive_float("dt", dt)
        self.t0 = finite_float("t0", t0)
        if isinstance(n_steps, bool) or not isinstance(n_steps, numbers.Integral) or n_steps < 1:
            raise ConfigurationError(f"n_steps must be an integer >= 1, got {n_steps!r}")
        self.signal = signal
        self.grid = grid
        self.n_steps = int(n_steps)
        self.ratio = uniform_ratio(grid, self.dt)
        cells = grid.n_samples - 1
        if self.ratio is not None:
            self.times = self.t0 + self.dt * np.arange(n_steps + self.ratio * cells + 1)
            self.table = self._checked(signal.sample(self.times), self.times.size)
            self._span = self.ratio * cells + 1
            steps = self.times[: n_steps + 1]
            #: ``d(t_k)`` for ``k = 0 .. n_steps``, shape (n_steps + 1, l).
            self.at_steps = self.table[: n_steps + 1]
        else:
            self.times = None
            self.table = None
            steps = self.t0 + self.dt * np.arange(n_steps + 1)
            self.at_steps = self._checked(signal.sample(steps), steps.size)
        steps.setflags(write=False)
        #: The control instants ``t_k = t0 + k dt`` (s), ``k = 0 .. n_steps``, read-only.
        self.step_times = steps

    @staticmethod
    def _checked(values: np.ndarray, count: int) -> np.ndarray:
        out = np.asarray(values, dtype=float)
        if out.ndim == 1:
            out = out.reshape(-1, 1)
        if out.ndim != 2 or out.shape[0] != count:
            raise ShapeError(
                f"signal.sample must return ({count}, l) values for {count} times, got "
                f"shape {np.shape(values)}"
            )
        if not math.isfinite(float(out.sum())):
            raise NonFiniteError("the disturbance signal returned NaN or infinity")
        out.setflags(write=False)
        return out

    def values(self, k: int) -> np.ndarray:
        """Preview samples ``d(t_k + tau_j)`` at step ``k``, shape (N+1, l), read-only."""
        if self.table is not None:
            if not 0 <= k <= self.n_steps:
                raise IndexError(f"step k must be in 0..{self.n_steps}, got {k}")
            ratio = self.ratio
            return self.table[k : k + self._span : ratio]
        return self._checked(
            self.signal.sample(self.t0 + self.dt * k + self.grid.times), self.grid.n_samples
        )

    def preview(self, k: int) -> Preview:
        """The :class:`Preview` at step ``k``."""
        return Preview._trusted(self.grid, self.values(k))
