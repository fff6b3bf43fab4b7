"""Previews: samples of the disturbance ``d`` over ``[t, t + T_p]`` (paper Def. 1, Assumption 1).

A preview is piecewise linear between its samples (first-order hold), which lets every
prediction be exact. The time grid is held in a :class:`PreviewGrid`, validated once; many
previews share one grid (and the precomputed prediction matrices keyed on it).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from prevlane._validation import _describe, positive_float
from prevlane.errors import NonFiniteError, PreviewError, PreviewTooShortError, ShapeError

#: Default preview horizon ``T_p`` (s) of the experiments, the environment and the sweeps: the
#: paper's 3 s.
DEFAULT_PREVIEW_HORIZON = 3.0
#: Default step (s) of their uniform preview grid.
DEFAULT_PREVIEW_STEP = 0.01


@dataclass(frozen=True, eq=False)
class PreviewGrid:
    """Sample times ``0 = t_0 < t_1 < ... < t_N = T_p`` (s), relative to now; shape (N+1,)."""

    times: np.ndarray

    def __init__(self, times: Any) -> None:
        try:
            t = np.array(times, dtype=float)
        except (TypeError, ValueError) as exc:
            raise PreviewError(f"times must be numeric, got {_describe(times)}") from exc
        if t.ndim != 1 or t.size < 2:
            raise ShapeError(
                f"times must be a 1-D array of at least 2 samples, got shape {t.shape}"
            )
        if not np.all(np.isfinite(t)):
            raise NonFiniteError(f"times must be finite, got {_describe(times)}")
        if t[0] != 0.0:
            raise PreviewError(f"times must start at 0 (relative to now), got times[0] = {t[0]}")
        steps = np.diff(t)
        if np.any(steps <= 0.0):
            k = int(np.argmax(steps <= 0.0))
            raise PreviewError(
                f"times must be strictly increasing, got times[{k}] = {t[k]} >= "
                f"times[{k + 1}] = {t[k + 1]}"
            )
        t.setflags(write=False)
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "_key", (t.size, t.tobytes()))

    @classmethod
    def uniform(cls, horizon: float, step: float) -> PreviewGrid:
        """Grid ``0, step, 2 step, ..., horizon``; ``horizon`` must be a multiple of ``step``."""
        horizon = positive_float("horizon", horizon)
        step = positive_float("step", step)
        cells = round(horizon / step)
        if cells < 1 or abs(cells * step - horizon) > 1e-9 * horizon:
            raise PreviewError(
                f"horizon must be a positive multiple of step, got horizon = {horizon}, "
                f"step = {step}"
            )
        return cls(np.arange(cells + 1) * step)

    @property
    def horizon(self) -> float:
        """``T_p`` (s)."""
        return float(self.times[-1])

    @property
    def n_samples(self) -> int:
        return self.times.size

    @property
    def key(self) -> tuple[int, bytes]:
        """Hashable identity of the grid values (used to cache prediction matrices)."""
        return self._key  # type: ignore[attr-defined]

    def __len__(self) -> int:
        return self.times.size

    def __repr__(self) -> str:
        return f"PreviewGrid(n_samples={self.n_samples}, horizon={self.horizon:g} s)"


@dataclass(frozen=True, eq=False)
class Preview:
    """The disturbance ahead: ``values[k] = d(t + times[k])``, shape (N+1, l), linear in between.

    ``times`` is a :class:`PreviewGrid` or anything it accepts. A 1-D ``values`` of length N+1 is
    read as a scalar disturbance (l = 1).
    """

    grid: PreviewGrid
    values: np.ndarray

    def __init__(self, times: PreviewGrid | Any, values: Any) -> None:
        grid = times if isinstance(times, PreviewGrid) else PreviewGrid(times)
        try:
            v = np.array(values, dtype=float)
        except (TypeError, ValueError) as exc:
            raise PreviewError(f"values must be numeric, got {_describe(values)}") from exc
        if v.ndim == 1:
            v = v.reshape(-1, 1)
        if v.ndim != 2 or v.shape[0] != grid.n_samples:
            raise ShapeError(
                f"values must have shape ({grid.n_samples}, l) to match {grid.n_samples} sample "
                f"times, got {np.shape(values)}"
            )
        if not np.all(np.isfinite(v)):
            raise NonFiniteError("values must be finite; the preview contains NaN or infinity")
        v.setflags(write=False)
        object.__setattr__(self, "grid", grid)
        object.__setattr__(self, "values", v)

    @classmethod
    def _trusted(cls, grid: PreviewGrid, values: np.ndarray) -> Preview:
        """A preview from read-only float64 values (N+1, l) already checked (finite, shape) by
        the caller, e.g. a view into a :class:`prevlane.schedule.PreviewSchedule` table."""
        preview = object.__new__(cls)
        object.__setattr__(preview, "grid", grid)
        object.__setattr__(preview, "values", values)
        return preview

    @classmethod
    def from_function(
        cls,
        d: Callable[[float], Any],
        grid: PreviewGrid | Any,
        start: float = 0.0,
    ) -> Preview:
        """Sample ``d(start + t_k)`` on ``grid`` (a :class:`PreviewGrid` or times array).

        A callable that accepts an array of times (returning (N+1,) or (N+1, l)) is called
        once; any other is called once per sample time.
        """
        if not callable(d):
            raise PreviewError(f"d must be callable d(t) -> value, got {_describe(d)}")
        grid = grid if isinstance(grid, PreviewGrid) else PreviewGrid(grid)
        times = start + grid.times
        try:
            batch = np.asarray(d(times), dtype=float)
        except Exception:  # not array-aware: sample one time at a time below
            batch = None
        if batch is not None and batch.ndim in (1, 2) and batch.shape[0] == times.size:
            return cls(grid, batch)
        values = [np.atleast_1d(np.asarray(d(t), dtype=float)) for t in times.tolist()]
        sizes = {v.shape for v in values}
        if len(sizes) != 1 or len(next(iter(sizes))) != 1:
            raise ShapeError(f"d(t) must return a scalar or a 1-D array of fixed size, got {sizes}")
        return cls(grid, np.stack(values))

    @property
    def times(self) -> np.ndarray:
        return self.grid.times

    @property
    def horizon(self) -> float:
        """``T_p`` (s)."""
        return self.grid.horizon

    @property
    def n_disturbances(self) -> int:
        return self.values.shape[1]

    def __call__(self, t: float) -> np.ndarray:
        """``d(now + t)`` by linear interpolation, for ``0 <= t <= T_p``; shape (l,)."""
        if not 0.0 <= t <= self.horizon:
            raise PreviewError(f"t must lie in [0, {self.horizon}] (the preview), got {t}")
        return np.array([np.interp(t, self.times, col) for col in self.values.T])

    def require_horizon(self, horizon: float) -> None:
        """Raise :class:`PreviewTooShortError` unless the preview covers ``horizon`` seconds."""
        if self.horizon < horizon * (1.0 - 1e-12):
            raise PreviewTooShortError(
                f"preview horizon is {self.horizon} s but {horizon} s were asked for; "
                f"sample the disturbance at least {horizon} s ahead"
            )

    def __repr__(self) -> str:
        return (
            f"Preview(n_samples={self.grid.n_samples}, horizon={self.horizon:g} s, "
            f"n_disturbances={self.n_disturbances})"
        )
