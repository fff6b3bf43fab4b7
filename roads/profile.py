"""Piecewise-linear curvature profiles ``kappa(s)`` of a road's reference line.

A profile is given by knots ``0 = s_0 < s_1 < ... < s_n`` (m, arc length along the reference line)
and the curvature ``kappa_i`` (1/m, positive = turning left) at each knot, linear in between.
This covers the three elements of road design: straights (``kappa = 0``), circular arcs (constant
``kappa``) and clothoids (``kappa`` linear in ``s``). The curvature is continuous inside the
profile; past both ends the road continues *straight* (``kappa = 0`` for ``s < 0`` and
``s > s_n``), so a profile whose end knots have a non-zero curvature has a curvature jump exactly
at its ends.

The heading change ``theta(s) = integral_0^s kappa`` is piecewise quadratic and evaluated exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from prevlane.roads._checks import describe
from prevlane.roads.errors import ProfileError

__all__ = ["CurvatureProfile"]


def _knot_array(name: str, value: Any) -> np.ndarray:
    if isinstance(value, str | bytes):
        raise ProfileError(
            f"{name} must be a 1-D array of numbers, got {describe(value)}", field=name
        )
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ProfileError(
            f"{name} must be a 1-D array of numbers, got {describe(value)}", field=name
        ) from exc
    if array.ndim != 1:
        raise ProfileError(f"{name} must be a 1-D array, got shape {array.shape}", field=name)
    bad = ~np.isfinite(array)
    if np.any(bad):
        k = int(np.argmax(bad))
        raise ProfileError(f"{name} must be finite, got {name}[{k}] = {array[k]}", field=name)
    return array


def _as_query(s: Any) -> np.ndarray:
    return np.asarray(s, dtype=float)


def _out(array: np.ndarray) -> Any:
    """0-d arrays become numpy scalars; other arrays are returned as they are."""
    return array[()] if array.ndim == 0 else array


@dataclass(frozen=True, eq=False)
class CurvatureProfile:
    """Curvature ``kappa(s)`` piecewise linear between knots.

    Parameters
    ----------
    s:
        Knots (m), shape (n+1,), n+1 >= 2, finite, ``s[0] == 0``, strictly increasing.
    kappa:
        Curvature at the knots (1/m), shape (n+1,), finite. Positive curvature turns left.

    Both arrays are copied and made read-only. Two profiles are equal when their knots and
    curvatures are equal element by element.
    """

    s: np.ndarray
    kappa: np.ndarray

    def __post_init__(self) -> None:
        s = _knot_array("s", self.s)
        kappa = _knot_array("kappa", self.kappa)
        if s.size != kappa.size:
            raise ProfileError(
                f"kappa must have the same length as s (one value per knot), got "
                f"len(s) = {s.size} and len(kappa) = {kappa.size}",
                field="kappa",
            )
        if s.size < 2:
            raise ProfileError(f"s must have at least 2 knots, got {s.size}", field="s")
        if s[0] != 0.0:
            raise ProfileError(f"s must start at 0, got s[0] = {s[0]}", field="s")
        steps = np.diff(s)
        if np.any(steps <= 0.0):
            k = int(np.argmax(steps <= 0.0))
            raise ProfileError(
                f"s must be strictly increasing, got s[{k}] = {s[k]} >= s[{k + 1}] = {s[k + 1]}",
                field="s",
            )
        rate = np.diff(kappa) / steps
        # Heading change at the knots: the integral of a linear function is exact by trapezoid.
        theta = np.concatenate(([0.0], np.cumsum(0.5 * steps * (kappa[:-1] + kappa[1:]))))
        for array in (s, kappa, rate, theta):
            array.setflags(write=False)
        object.__setattr__(self, "s", s)
        object.__setattr__(self, "kappa", kappa)
        object.__setattr__(self, "_rate", rate)
        object.__setattr__(self, "_theta", theta)

    # -- derived quantities -------------------------------------------------------------------

    @property
    def length(self) -> float:
        """Length of the profile ``s_n`` (m)."""
        return float(self.s[-1])

    @property
    def n_segments(self) -> int:
        """Number of linear pieces ``n``."""
        return self.s.size - 1

    @property
    def curvature_rate(self) -> np.ndarray:
        """``dkappa/ds`` on each segment (1/m^2), shape (n,)."""
        return self._rate  # type: ignore[attr-defined]

    @property
    def knot_heading_change(self) -> np.ndarray:
        """Heading change ``theta(s_i)`` at the knots (rad), shape (n+1,)."""
        return self._theta  # type: ignore[attr-defined]

    @property
    def total_heading_change(self) -> float:
        """Heading change over the whole profile ``theta(s_n)`` (rad)."""
        return float(self.knot_heading_change[-1])

    @property
    def max_abs_curvature(self) -> float:
        """``max |kappa|`` (1/m); the smallest radius of the road is its inverse."""
        return float(np.max(np.abs(self.kappa)))

    @property
    def max_abs_curvature_rate(self) -> float:
        """``max |dkappa/ds|`` over the segments (1/m^2)."""
        return float(np.max(np.abs(self.curvature_rate)))

    # -- evaluation ---------------------------------------------------------------------------

    def segment_index(self, s: Any) -> np.ndarray:
        """Index ``i`` of the segment ``[s_i, s_{i+1})`` holding each ``s`` (clipped to 0..n-1).

        ``s`` (m) has any shape; the result has the same shape (int). ``s = s_n`` belongs to
        the last segment; points before 0 or after ``s_n`` get 0 or ``n - 1``.
        """
        q = _as_query(s)
        index = np.searchsorted(self.s, q, side="right") - 1
        return np.clip(index, 0, self.n_segments - 1)

    def curvature(self, s: Any) -> Any:
        """``kappa(s)`` (1/m) for ``s`` (m) of any shape; 0 for ``s < 0`` and ``s > length``."""
        q = _as_query(s)
        return _out(np.interp(q, self.s, self.kappa, left=0.0, right=0.0))

    def heading_change(self, s: Any) -> Any:
        """Exact ``theta(s) = integral_0^s kappa(sigma) d sigma`` (rad) for ``s`` (m), any shape.

        Constant past both ends (0 before the start, :attr:`total_heading_change` after the end).
        """
        q = np.clip(_as_query(s), 0.0, self.length)
        i = self.segment_index(q)
        d = q - self.s[i]
        theta = self.knot_heading_change[i] + d * (self.kappa[i] + 0.5 * self.curvature_rate[i] * d)
        return _out(theta)

    # -- identity -----------------------------------------------------------------------------

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CurvatureProfile):
            return NotImplemented
        return np.array_equal(self.s, other.s) and np.array_equal(self.kappa, other.kappa)

    def __hash__(self) -> int:
        return hash((self.s.tobytes(), self.kappa.tobytes()))

    def __repr__(self) -> str:
        return (
            f"CurvatureProfile(n_segments={self.n_segments}, length={self.length:g} m, "
            f"max|kappa|={self.max_abs_curvature:g} 1/m)"
        )
