"""Extended class-K functions ``alpha`` for the barrier condition ``hdot >= -alpha(h)`` (eq. 5)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from prevlane._validation import _describe, is_real, positive_float
from prevlane.errors import ClassKError

#: Default gain of ``alpha(h) = gamma * h`` (1/s). Larger values let the filter act later and
#: harder; 10/s lets the barrier decay with a 0.1 s time constant, fast against the 1-3 s of
#: the paper's examples but slow against a 1-10 ms control period.
DEFAULT_GAMMA = 10.0

_PROBES = (-10.0, -1.0, -0.1, -1e-3, 0.0, 1e-3, 0.1, 1.0, 10.0)


@dataclass(frozen=True)
class LinearClassK:
    """``alpha(h) = gamma * h`` with ``gamma > 0`` (1/s)."""

    gamma: float = DEFAULT_GAMMA

    def __post_init__(self) -> None:
        gamma = positive_float("alpha gain gamma", self.gamma, unit="1/s", error=ClassKError)
        object.__setattr__(self, "gamma", gamma)

    def __call__(self, h: float) -> float:
        return self.gamma * h


def as_class_k(alpha: float | Callable[[float], float] | None) -> Callable[[float], float]:
    """Return ``alpha`` as a validated extended class-K function.

    A real number (python or numpy, not bool) is the gain of :class:`LinearClassK`; ``None``
    gives :data:`DEFAULT_GAMMA`. A callable must map floats to finite floats, vanish at 0 and be
    strictly increasing on probe points spanning both signs (extended class-K: the filter
    evaluates it at ``h < 0`` too).
    """
    if alpha is None:
        return LinearClassK()
    if isinstance(alpha, LinearClassK):
        return alpha
    if is_real(alpha):
        return LinearClassK(alpha)  # type: ignore[arg-type]
    if not callable(alpha):
        raise ClassKError(
            f"alpha must be a gain > 0 (int or float) or a class-K callable alpha(h), got "
            f"{_describe(alpha)} ({type(alpha).__name__})"
        )
    try:
        values = [float(alpha(h)) for h in _PROBES]
    except Exception as exc:  # a user callable may raise anything
        raise ClassKError(f"alpha(h) failed on probe values {_PROBES}: {exc!r}") from exc
    if not all(math.isfinite(v) for v in values):
        raise ClassKError(f"alpha(h) must be finite, got {values} at h = {_PROBES}")
    if values[_PROBES.index(0.0)] != 0.0:
        raise ClassKError(f"alpha(0) must be 0 for a class-K function, got {values[4]}")
    if any(b <= a for a, b in zip(values, values[1:], strict=False)):
        raise ClassKError(
            f"alpha must be strictly increasing (extended class-K), got alpha(h) = {values} at "
            f"h = {_PROBES}"
        )
    return alpha
