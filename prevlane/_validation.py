"""The input checks of every layer (core, roads, controllers, environment, experiments): one rule
for what a number is, one message format and one "did you mean" (not public API).

Numbers
-------
A real number is a python ``int`` or ``float`` or a numpy integer or floating scalar (or a 0-d
array of one); ``bool`` is a flag, not a quantity, and is rejected, as are complex numbers and
strings. A numpy float narrower than float64 is read at the shortest decimal it prints as, the
value its author wrote: widened bit for bit, ``np.float32(0.01)`` would be 0.009999999776 s, which
no longer divides a 3 s preview horizon, and ``np.float32(0.18)`` would exceed a 0.18 rad bound.
The same holds for the entries of a parameter vector (:func:`positive_vector`); arrays of data
(matrices, states, samples: :func:`as_float_array`) are widened exactly.

Messages name the parameter, the value received and what is allowed::

    u_max must be a number > 0, got 'big' (str)
    u_max must be finite and > 0, got nan
    u_max must be > 0, got -0.1

Every check raises :class:`~prevlane.errors.ConfigurationError` (or the ``error`` class given,
e.g. :class:`roads.errors.RoadParameterError`) with ``field`` set to the parameter's name.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Iterable, Mapping
from difflib import get_close_matches
from typing import Any

import numpy as np

from prevlane.errors import ConfigurationError, NonFiniteError, ShapeError, UnknownKeyError

#: A :class:`ConfigurationError` subclass: called as ``error(message, field=name)``.
ErrorType = type[ConfigurationError]

#: Smallest similarity (:func:`difflib.get_close_matches`) of a "did you mean" suggestion.
HINT_CUTOFF = 0.5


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


def _as_float(value: Any) -> float:
    """A real number as a float, a narrow numpy float at the decimal it prints as."""
    if isinstance(value, np.ndarray):
        value = value[()]
    if isinstance(value, np.floating) and value.dtype.itemsize < 8:
        return float(str(value))
    return float(value)


def real_number(
    name: str,
    value: object,
    *,
    minimum: float | None = None,
    strict: bool = True,
    unit: str = "",
    or_none: bool = False,
    error: ErrorType | None = None,
) -> float:
    """``value`` (a real number, see the module docstring) as a finite float.

    ``minimum``: the value must be ``> minimum`` (``>= minimum`` if not ``strict``). ``unit``
    (e.g. ``"m/s"``) and ``or_none`` (None is allowed too, the caller handles it) only add to
    the message. Raises ``error`` (default :class:`ConfigurationError`, and
    :class:`NonFiniteError` for NaN or infinity) naming ``name``.
    """
    relation = "" if minimum is None else f"{'>' if strict else '>='} {minimum:g}"
    suffix = (f" ({unit})" if unit else "") + (" or None" if or_none else "")
    if not is_real(value):
        kind = f"a number {relation}" if relation else "a finite number"
        raise (error or ConfigurationError)(
            f"{name} must be {kind}{suffix}, got {_describe(value)} ({type(value).__name__})",
            field=name,
        )
    number = _as_float(value)
    if not math.isfinite(number):
        allowed = f"finite and {relation}" if relation else "finite"
        raise (error or NonFiniteError)(
            f"{name} must be {allowed}{suffix}, got {number}", field=name
        )
    if minimum is not None and (number <= minimum if strict else number < minimum):
        raise (error or ConfigurationError)(
            f"{name} must be {relation}{suffix}, got {number}", field=name
        )
    return number


def finite_float(name: str, value: object, **options: Any) -> float:
    """``value`` as a finite float (:func:`real_number` options: ``unit``, ``error``, ...)."""
    return real_number(name, value, **options)


def positive_float(name: str, value: object, **options: Any) -> float:
    """``value`` as a finite float > 0 (:func:`real_number` options)."""
    return real_number(name, value, minimum=0.0, **options)


def nonnegative_float(name: str, value: object, **options: Any) -> float:
    """``value`` as a finite float >= 0 (:func:`real_number` options)."""
    return real_number(name, value, minimum=0.0, strict=False, **options)


def integer(name: str, value: object, *, minimum: int, error: ErrorType | None = None) -> int:
    """``value`` (a python or numpy integer, not bool and not a float) as an int ``>= minimum``."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Integral):
        raise (error or ConfigurationError)(
            f"{name} must be an integer >= {minimum}, got {_describe(value)} "
            f"({type(value).__name__})",
            field=name,
        )
    if value < minimum:
        raise (error or ConfigurationError)(
            f"{name} must be an integer >= {minimum}, got {value}", field=name
        )
    return int(value)


def number_pair(
    name: str,
    value: object,
    *,
    minimum: float,
    maximum: float = math.inf,
    strict: bool = True,
    error: ErrorType | None = None,
) -> tuple[float, float]:
    """``value`` as a pair ``(lo, hi)`` of finite floats with ``minimum <(=) lo <= hi <=
    maximum`` (``strict``: ``lo > minimum``)."""
    pair: tuple[object, ...] = ()
    if not isinstance(value, str | bytes | Mapping):
        try:
            pair = tuple(value)  # type: ignore[arg-type]
        except TypeError:
            pair = ()
    if len(pair) != 2:
        raise (error or ConfigurationError)(
            f"{name} must be a pair (lo, hi), got {_describe(value)}", field=name
        )
    lo = finite_float(f"{name}[0]", pair[0], error=error)
    hi = finite_float(f"{name}[1]", pair[1], error=error)
    low_ok = lo > minimum if strict else lo >= minimum
    relation = ">" if strict else ">="
    if not low_ok or hi < lo or hi > maximum:
        bound = "" if math.isinf(maximum) else f" <= {maximum:g}"
        raise (error or ConfigurationError)(
            f"{name} must be a pair (lo, hi) with lo {relation} {minimum:g} and lo <= hi{bound}, "
            f"got ({lo:g}, {hi:g})",
            field=name,
        )
    return lo, hi


def bounds(name: str, values: object, item: str, allowed: str) -> tuple[float, ...]:
    """``values`` (one real number or a non-empty sequence of them) as a tuple of floats > 0;
    ``item`` names an entry in the messages, ``allowed`` describes the entries (``"steering
    bounds > 0 (rad)"``)."""
    if is_real(values):
        values = (values,)
    if isinstance(values, str | bytes | Mapping) or not isinstance(values, Iterable):
        raise ConfigurationError(
            f"{name} must be a sequence of {allowed}, got {values!r}", field=name
        )
    entries = tuple(values)
    if not entries:
        raise ConfigurationError(
            f"{name} must hold at least one bound (a sequence of {allowed}), got ()", field=name
        )
    return tuple(positive_float(item, v) for v in entries)


def names(
    name: str, values: object, valid: Iterable[str], check: Callable[[object], str]
) -> tuple[str, ...]:
    """``values`` (a non-empty sequence of names, not one string) with each entry passed through
    ``check``, which returns it or raises a :class:`ConfigurationError` naming the valid ones
    (raised again with ``name`` in front)."""
    if isinstance(values, str | bytes | Mapping) or not isinstance(values, Iterable):
        entries: tuple[object, ...] = ()
    else:
        entries = tuple(values)
    if not entries:
        raise ConfigurationError(
            f"{name} must be a non-empty sequence of names among {tuple(valid)}, got {values!r}",
            field=name,
        )
    try:
        return tuple(check(v) for v in entries)
    except ConfigurationError as exc:
        raise type(exc)(f"{name}: {exc}", field=name) from None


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


def finite_vector(name: str, value: object, size: int, meaning: str) -> np.ndarray:
    """Return ``value`` as a finite float64 vector of shape ``(size,)`` (``meaning`` says what
    it is, for the message); one-line :class:`ShapeError` / :class:`NonFiniteError` otherwise."""
    try:
        vector = np.array(value, dtype=float, ndmin=1)
    except (TypeError, ValueError) as exc:
        raise ShapeError(
            f"{name} must be a numeric array of shape ({size},) ({meaning}), got {_describe(value)}"
        ) from exc
    if vector.shape != (size,):
        raise ShapeError(f"{name} must have shape ({size},), got {vector.shape} ({meaning})")
    if not np.all(np.isfinite(vector)):
        raise NonFiniteError(f"{name} must be finite, got {vector.tolist()} ({meaning})")
    return vector


def array_rows(name: str, value: object, rows: int, width: int, meaning: str) -> np.ndarray:
    """``value`` as a float array of shape ``(rows, width)`` (a vector of ``rows`` is taken as a
    column when ``width == 1``); ``meaning`` says what the rows are, for the message. A one-line
    :class:`ShapeError` naming ``name`` otherwise. Finiteness is the caller's to check."""
    expected = f"{meaning}, shape ({rows}, {width})"
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name} must be {expected}, got {_describe(value)}", field=name) from exc
    if width == 1 and array.shape == (rows,):
        return array[:, None]
    if array.shape != (rows, width):
        raise ShapeError(f"{name} must be {expected}, got shape {array.shape}", field=name)
    return array


def expect_shape(name: str, array: np.ndarray, shape: tuple[int, ...], meaning: str) -> None:
    """Raise :class:`ShapeError` unless ``array.shape == shape``."""
    if array.shape != shape:
        raise ShapeError(f"{name} must have shape {shape} ({meaning}), got {array.shape}")


def positive_vector(name: str, value: object, size: int) -> np.ndarray:
    """Return ``value`` as a read-only float vector of ``size`` entries, each finite and > 0.

    A scalar is broadcast to all entries. Entries must be real numbers (no bools, no strings);
    narrow numpy floats are read at the decimals they print as (see the module docstring).
    """
    try:
        given = np.asarray(value)
    except (TypeError, ValueError):  # ragged nesting
        given = None
    if given is None or given.dtype.kind not in "iuf":
        raise ConfigurationError(
            f"{name} must be a number or {size} numbers > 0, got {_describe(value)}"
        )
    if given.dtype.kind == "f" and given.dtype.itemsize < 8:
        array = np.array([float(str(v)) for v in given.ravel()]).reshape(given.shape)
    else:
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


def did_you_mean(word: object, choices: Iterable[str], n: int = 1) -> str:
    """``" (did you mean 'x'?)"`` (``n`` > 1: ``'x' or 'y'``) with the closest of ``choices``
    to ``word``, or ``""`` when none is close."""
    close = get_close_matches(str(word), list(choices), n=n, cutoff=HINT_CUTOFF)
    return f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""


def reject_unknown_keys(
    name: str,
    given: Iterable[Any],
    valid: Iterable[str],
    *,
    what: str = "key",
    prefix: str = "",
    error: ErrorType = UnknownKeyError,
) -> None:
    """Raise ``error`` (default :class:`UnknownKeyError`, ``field`` = the first unknown key)
    if ``given`` (keys) holds any not in ``valid``: ``"{name} has unknown key(s) 'x' (did you
    mean 'y'?); valid keys are [...]"``; ``what`` replaces "key", ``prefix`` (the path of the
    table, e.g. ``"start."``) is put before the unknown keys shown and in ``field``."""
    valid = sorted(valid) if isinstance(valid, set | frozenset) else list(valid)
    unknown = [key for key in given if key not in valid]
    if not unknown:
        return
    hints = [f"{prefix + str(key)!r}{did_you_mean(key, valid)}" for key in unknown]
    raise error(
        f"{name} has unknown {what}(s) {', '.join(hints)}; valid {what}s are {valid}",
        field=prefix + str(unknown[0]),
    )
