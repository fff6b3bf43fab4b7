"""Small input-checking helpers shared by the core modules (not public API)."""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from difflib import get_close_matches

import numpy as np

from prevlane.errors import ConfigurationError, NonFiniteError, ShapeError, UnknownKeyError


def _describe(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def is_real(value: object) -> bool:
    """True for a real number: a python ``int`` or ``float``, a numpy integer or floating scalar
    (``np.int64(10)``, ``np.float32(0.5)``) or a 0-d array of one. False for ``bool`` (a flag,
    not a quantity), complex numbers, strings and everything else."""
    if isinstance(value, bool | np.bool_):
        return False
    if isinstance(value, numbers.Real):
        return True
    return isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf"


def real_float(name: str, value: object, allowed: str) -> float:
    """``value`` as a float if :func:`is_real`, else :class:`ConfigurationError` saying ``name``
    must be ``allowed`` (the float may still be NaN or infinite)."""
    if not is_real(value):
        raise ConfigurationError(
            f"{name} must be {allowed}, got {_describe(value)} ({type(value).__name__})"
        )
    return float(value)  # type: ignore[arg-type]


def finite_float(name: str, value: object) -> float:
    """Return ``value`` (a real number, see :func:`is_real`) as a finite float."""
    number = real_float(name, value, "a finite number")
    if not math.isfinite(number):
        raise NonFiniteError(f"{name} must be finite, got {number}")
    return number


def as_float_array(name: str, value: object, ndim: int) -> np.ndarray:
    """Return ``value`` as a finite float64 array with ``ndim`` dimensions (a fresh copy)."""
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name} must be a numeric array, got {_describe(value)}") from exc
    if ndim == 2 and array.ndim == 1:
        raise ShapeError(
            f"{name} must be 2-D (a matrix), got a 1-D array of shape {array.shape}; "
            f"write a row as [[...]] and a column as [[a], [b], ...]"
        )
    if array.ndim != ndim:
        raise ShapeError(f"{name} must be {ndim}-D, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise NonFiniteError(f"{name} must be finite, got {_describe(value)}")
    array.setflags(write=False)
    return array


def expect_shape(name: str, array: np.ndarray, shape: tuple[int, ...], meaning: str) -> None:
    """Raise :class:`ShapeError` unless ``array.shape == shape``."""
    if array.shape != shape:
        raise ShapeError(f"{name} must have shape {shape} ({meaning}), got {array.shape}")


def positive_float(name: str, value: object) -> float:
    """Return ``value`` (a real number, see :func:`is_real`) as a finite float > 0."""
    number = real_float(name, value, "a number > 0")
    if not math.isfinite(number):
        raise NonFiniteError(f"{name} must be finite and > 0, got {number}")
    if number <= 0.0:
        raise ConfigurationError(f"{name} must be > 0, got {number}")
    return number


def positive_vector(name: str, value: object, size: int) -> np.ndarray:
    """Return ``value`` as a read-only float vector of ``size`` entries, each finite and > 0.

    A scalar is broadcast to all entries. Entries must be real numbers (no bools, no strings).
    """
    try:
        given = np.asarray(value)
    except (TypeError, ValueError):  # ragged nesting
        given = None
    if given is None or given.dtype.kind not in "iuf":
        raise ConfigurationError(
            f"{name} must be a number or {size} numbers > 0, got {_describe(value)}"
        )
    array = np.array(given, dtype=float)
    if array.ndim == 0:
        array = np.full(size, float(array))
    if array.shape != (size,):
        raise ShapeError(f"{name} must be a scalar or have shape ({size},), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise NonFiniteError(f"{name} must be finite, got {_describe(value)}")
    if np.any(array <= 0.0):
        raise ConfigurationError(f"{name} must be > 0 in every entry, got {array.tolist()}")
    array.setflags(write=False)
    return array


def reject_unknown_keys(name: str, given: Mapping[str, object], valid: set[str]) -> None:
    """Raise :class:`UnknownKeyError` listing valid keys (with a 'did you mean') if needed."""
    unknown = sorted(set(given) - valid)
    if not unknown:
        return
    hints = []
    for key in unknown:
        close = get_close_matches(key, sorted(valid), n=1)
        hints.append(f"{key!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
    raise UnknownKeyError(
        f"{name} has unknown key(s) {', '.join(hints)}; valid keys are {sorted(valid)}"
    )
