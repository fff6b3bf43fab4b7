"""Previews that are off by a bounded error: what a camera or a map gives a filter.

The model of ``docs/limited_preview.md`` section 1 (issue 12): at control instant ``t_k`` the
preview ``p_k(sigma)`` of the disturbance at look-ahead ``sigma`` (s) may differ from the true
``d(t_k + sigma)`` by at most ``e(sigma) = e0 + e1 sigma``. :class:`PreviewErrorSchedule` gives
one seeded realisation inside that band, on the grid of a
:class:`~prevlane.schedule.PreviewSchedule`::

    p_k(sigma_j) = d(t_k + sigma_j) + xi_k (e0 + e1 sigma_j),     xi_k ~ Uniform[-1, 1]

``xi_k`` drawn independently at every control instant (``numpy.random.default_rng(seed)``,
one draw per instant ``k = 0 .. n_steps`` in order), the same for every disturbance channel: an
error of one sign over the whole window that grows with the look-ahead (a misjudged curvature),
which changes from one instant to the next, so that two consecutive previews may disagree (the
case of section 7 in which the information is not nested). Every value lies in the band, so
the realisation is admissible for a filter that declares ``(e0, e1)``; the band's edges are
reached only in the limit ``|xi_k| -> 1``.

The closed loop (:class:`prevlane.loop.ClosedLoop`, ``observed=``) gives these previews to the
legacy controller and the filter; the plant gets the true disturbance of the schedule.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from prevlane._validation import _describe, integer, is_real, nonnegative_float
from prevlane.errors import ConfigurationError
from prevlane.preview import Preview
from prevlane.schedule import PreviewSchedule

__all__ = ["PreviewErrorSchedule", "parse_preview_error"]


def parse_preview_error(value: Any, name: str = "preview_error") -> tuple[float, float]:
    """``e0`` or ``(e0, e1)`` (or ``[e0]``) as the pair ``(e0, e1)`` of floats ``>= 0``
    (``e1`` defaults to 0); a one-line :class:`~prevlane.errors.ConfigurationError` naming
    ``name`` otherwise."""
    if is_real(value):
        parts: list[Any] = [value]
    elif isinstance(value, str | bytes) or not hasattr(value, "__iter__"):
        parts = []
    else:
        parts = list(value)
    if len(parts) not in (1, 2):
        raise ConfigurationError(
            f"{name} must be E0 or (E0, E1), numbers >= 0, got {_describe(value)}", field=name
        )
    e0 = nonnegative_float(f"{name}[0]" if len(parts) == 2 else name, parts[0])
    e1 = nonnegative_float(f"{name}[1]", parts[1]) if len(parts) == 2 else 0.0
    return e0, e1


class PreviewErrorSchedule:
    """The previews of ``schedule`` corrupted by one realisation of a bounded error.

    Parameters
    ----------
    schedule : the true previews (a :class:`~prevlane.schedule.PreviewSchedule`, ``l``
        disturbance channels).
    preview_error : ``e0`` or ``(e0, e1)``, each >= 0: the error bound ``e0 + e1 sigma`` in the
        units of the disturbance (``e0``) and of the disturbance per second of look-ahead
        (``e1``).
    seed : seed (an int >= 0) of the realisation ``xi_k`` (module docstring).

    ``preview(k)`` and ``values(k)`` are those of the schedule, corrupted; ``dt``, ``n_steps``
    and ``grid`` are the schedule's; ``xi`` ((n_steps + 1,)) is the realisation and ``band``
    ((N + 1,)) the bound ``e0 + e1 sigma_j`` on the grid.
    """

    def __init__(self, schedule: PreviewSchedule, preview_error: Any, seed: Any = 0) -> None:
        if not isinstance(schedule, PreviewSchedule):
            raise ConfigurationError(
                f"schedule must be a prevlane.schedule.PreviewSchedule, got "
                f"{type(schedule).__name__}",
                field="schedule",
            )
        self.e0, self.e1 = parse_preview_error(preview_error)
        self.seed = integer("seed", seed, minimum=0)
        self.schedule = schedule
        self.grid = schedule.grid
        self.dt = schedule.dt
        self.n_steps = schedule.n_steps
        self.xi = np.random.default_rng(self.seed).uniform(-1.0, 1.0, self.n_steps + 1)
        self.xi.setflags(write=False)
        self.band = self.e0 + self.e1 * self.grid.times
        self.band.setflags(write=False)
        self._band = self.band[:, None]

    def values(self, k: int) -> np.ndarray:
        """Corrupted preview samples at step ``k``, shape (N+1, l), read-only."""
        values = self.schedule.values(k) + self.xi[k] * self._band
        values.setflags(write=False)
        return values

    def preview(self, k: int) -> Preview:
        """The corrupted :class:`~prevlane.preview.Preview` at step ``k``."""
        return Preview._trusted(self.grid, self.values(k))

    def __repr__(self) -> str:
        return (
            f"PreviewErrorSchedule(e0={self.e0:g}, e1={self.e1:g}, seed={self.seed}, "
            f"n_steps={self.n_steps})"
        )
