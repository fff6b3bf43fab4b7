"""Disturbance signals ``d(t)`` that can be sampled ahead (the source of every preview)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from prevlane._validation import _describe
from prevlane.errors import PreviewError, ShapeError


@runtime_checkable
class Signal(Protocol):
    """A disturbance that can be sampled at many times at once."""

    n_disturbances: int

    def sample(self, times: np.ndarray) -> np.ndarray:
        """``d`` at ``times`` (K,) (s), shape (K, l)."""
        ...


@dataclass(frozen=True)
class FunctionSignal:
    """A signal from a callable ``d(t)``; vectorised callables are called once per sample set.

    ``d`` receives an array of times (K,) and must return (K,) or (K, l); if it does not accept
    arrays it is called once per time, returning a scalar or (l,).
    """

    function: Callable[[Any], Any]
    n_disturbances: int
    vectorised: bool

    def sample(self, times: np.ndarray) -> np.ndarray:
        if self.vectorised:
            out = np.asarray(self.function(times), dtype=float)
            return out.reshape(times.size, self.n_disturbances)
        rows = [np.atleast_1d(np.asarray(self.function(t), dtype=float)) for t in times.tolist()]
        return np.stack(rows).reshape(times.size, self.n_disturbances)


@dataclass(frozen=True, eq=False)
class SampledSignal:
    """A signal given by samples ``values[k] = d(times[k])``, linear in between, held constant
    outside ``[times[0], times[-1]]``. ``times`` (K,) strictly increasing, ``values`` (K, l)."""

    times: np.ndarray
    values: np.ndarray

    def __init__(self, times: Any, values: Any) -> None:
        t = np.array(times, dtype=float)
        v = np.array(values, dtype=float)
        if v.ndim == 1:
            v = v.reshape(-1, 1)
        if t.ndim != 1 or t.size < 2 or v.shape[0] != t.size:
            raise ShapeError(
                f"times must be 1-D with >= 2 samples and values (len(times), l); got "
                f"times {t.shape}, values {np.shape(values)}"
            )
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
            raise PreviewError("times and values of a sampled signal must be finite")
        if np.any(np.diff(t) <= 0):
            raise PreviewError("times of a sampled signal must be strictly increasing")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "values", v)

    @property
    def n_disturbances(self) -> int:
        return self.values.shape[1]

    def sample(self, times: np.ndarray) -> np.ndarray:
        return np.column_stack([np.interp(times, self.times, col) for col in self.values.T])


def as_signal(d: Any) -> Signal:
    """Accept a :class:`Signal`, a callable ``d(t)`` or ``(times, values)`` samples."""
    if isinstance(d, Signal):
        return d
    if isinstance(d, tuple) and len(d) == 2:
        return SampledSignal(*d)
    if not callable(d):
        raise PreviewError(
            f"disturbance must be a callable d(t), a Signal or (times, values), got {_describe(d)}"
        )
    probe = np.array([0.0, 0.5, 1.0])
    try:
        out = np.asarray(d(probe), dtype=float)
        vectorised = out.shape[0] == probe.size and out.ndim in (1, 2)
    except Exception:  # not array-aware: fall back to one call per time
        vectorised = False
    if vectorised:
        n = 1 if out.ndim == 1 else out.shape[1]
        return FunctionSignal(d, n, True)
    first = np.atleast_1d(np.asarray(d(0.0), dtype=float))
    if first.ndim != 1:
        raise ShapeError(f"d(t) must return a scalar or a 1-D array, got shape {first.shape}")
    return FunctionSignal(d, first.size, False)
