"""Input-checking helpers shared by the road modules (not public API)."""

from __future__ import annotations

import math
from collections.abc import Mapping

from prevlane._validation import is_real
from roads.errors import RoadParameterError


def describe(value: object) -> str:
    """A short ``repr`` of ``value`` for error messages."""
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _fail(name: str, message: str) -> RoadParameterError:
    return RoadParameterError(f"{name} {message}", field=name)


def finite_float(name: str, value: object) -> float:
    """Return ``value`` as a finite float: a python or numpy real number (``np.float32(80)``);
    booleans, strings and complex numbers are rejected."""
    if not is_real(value):
        raise _fail(
            name, f"must be a finite number, got {describe(value)} ({type(value).__name__})"
        )
    number = float(value)  # type: ignore[arg-type]
    if not math.isfinite(number):
        raise _fail(name, f"must be a finite number, got {number}")
    return number


def positive_float(name: str, value: object) -> float:
    """Return ``value`` as a finite float > 0."""
    number = finite_float(name, value)
    if number <= 0.0:
        raise _fail(name, f"must be > 0, got {number}")
    return number


def nonnegative_float(name: str, value: object) -> float:
    """Return ``value`` as a finite float >= 0."""
    number = finite_float(name, value)
    if number < 0.0:
        raise _fail(name, f"must be >= 0, got {number}")
    return number


def positive_int(name: str, value: object) -> int:
    """Return ``value`` as an int >= 1 (integral floats such as ``2.0`` and numpy integers are
    accepted; booleans and strings are not)."""
    if not is_real(value):
        raise _fail(
            name, f"must be an integer >= 1, got {describe(value)} ({type(value).__name__})"
        )
    number = float(value)  # type: ignore[arg-type]
    if not math.isfinite(number) or number != int(number) or number < 1:
        raise _fail(name, f"must be an integer >= 1, got {describe(value)}")
    return int(number)


def float_range(
    name: str, value: object, *, minimum: float, maximum: float = math.inf, strict: bool = True
) -> tuple[float, float]:
    """Return ``value`` as a pair ``(lo, hi)`` with ``minimum <(=) lo <= hi <= maximum``.

    ``strict`` makes the lower bound strict (``lo > minimum``).
    """
    pair: tuple[object, ...] = ()
    if not isinstance(value, str | bytes | Mapping):
        try:
            pair = tuple(value)  # type: ignore[arg-type]
        except TypeError:
            pair = ()
    if len(pair) != 2:
        raise _fail(name, f"must be a pair (lo, hi), got {describe(value)}")
    lo = finite_float(f"{name}[0]", pair[0])
    hi = finite_float(f"{name}[1]", pair[1])
    low_ok = lo > minimum if strict else lo >= minimum
    relation = ">" if strict else ">="
    if not low_ok or hi < lo or hi > maximum:
        bound = "" if math.isinf(maximum) else f" <= {maximum:g}"
        raise _fail(
            name,
            f"must be a pair (lo, hi) with lo {relation} {minimum:g} and lo <= hi{bound}, "
            f"got ({lo:g}, {hi:g})",
        )
    return lo, hi
