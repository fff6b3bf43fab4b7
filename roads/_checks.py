"""The checks of :mod:`prevlane._validation` as the road modules use them: the same rules and
messages, raising :class:`~roads.errors.RoadParameterError` naming the field (not public API)."""

from __future__ import annotations

from functools import partial

from prevlane.roads.errors import RoadParameterError

from prevlane import _validation
from prevlane._validation import _describe as describe

__all__ = [
    "describe",
    "finite_float",
    "nonnegative_float",
    "number_pair",
    "positive_float",
    "positive_int",
]

finite_float = partial(_validation.finite_float, error=RoadParameterError)
positive_float = partial(_validation.positive_float, error=RoadParameterError)
nonnegative_float = partial(_validation.nonnegative_float, error=RoadParameterError)
positive_int = partial(_validation.integer, minimum=1, error=RoadParameterError)
number_pair = partial(_validation.number_pair, error=RoadParameterError)
