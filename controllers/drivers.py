"""Legacy drivers beyond the LQR: an inattentive driver, a pure-pursuit follower, a late driver.

Each driver is a callable ``driver(t, x, preview) -> u`` (shape (1,), rad), the
:data:`prevlane.sim.LegacyController` signature of :class:`~controllers.lqr.LaneKeepingLQR`,
with the state ``x = [y, nu, psi, r]`` of :mod:`prevlane.plants.bicycle` (m, m/s, rad, rad/s)
and a preview of the desired yaw rate ``r_d = v0 kappa`` (rad/s) ahead.

- :class:`InattentiveDriver` (``hold``): a base driver (the LQR) who looks away during
  ``[onset, onset + duration)`` and holds the wheel at the angle it had just before:

      u(t) = u_base(t_h)   for onset <= t < onset + duration,   u_base(t) otherwise,     (1)

  ``t_h`` the last control instant before ``onset``. The lane-departure-warning situation: the
  car keeps its heading error and drifts while the road bends away under it.
- :class:`PurePursuitDriver` (``pure-pursuit``): the classic robotics path follower. It aims at
  the centre-line point a look-ahead distance ``L`` (m) ahead and steers the kinematic arc
  through it; with the wheelbase ``l = a + b`` and, linearised in the lane frame, the target's
  lateral offset from the car's axis ``e = p(L) - y - L psi``:

      u = 2 l e / L^2,   p(L) = integral_0^L (L - s) kappa(s) ds                          (2)

  ``p(L)`` is the centre line's lateral offset at ``L`` from its tangent at the car, computed
  exactly from the preview (piecewise linear in time, ``kappa(s) = r_d(s / v0) / v0``). On a
  straight ``u = -2 l (y + L psi) / L^2``; on the centre line of an arc of curvature ``kappa``,
  ``u = l kappa`` (the kinematic steering angle). A short look-ahead tracks tightly but, with the
  tyre dynamics the kinematic law ignores, overshoots.
- :class:`DelayedDriver` (``delayed``): a base driver who reacts ``delay`` (s) late:

      u(t) = u_base(t - delay)   (the input the base chose at the last instant <= t - delay;
                                  before the first such instant, the first input)          (3)

:func:`make_driver` builds one by name (:data:`DRIVERS`); ``seed`` draws the inattention window
(``hold``) or the delay (``delayed``) from ranges when they are not given, so a set of runs can
vary them reproducibly. The stateful drivers (``hold``, ``delayed``) remember their own past
inputs: a call at a time not later than the previous call starts a new run (the state is
cleared), and :meth:`fresh` gives an independent copy for a run stepped alongside another.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from prevlane._validation import (
    did_you_mean,
    finite_float,
    integer,
    nonnegative_float,
    positive_float,
)
from prevlane.errors import ConfigurationError, PreviewTooShortError
from prevlane.plants.bicycle import BicycleParams, LateralState
from prevlane.preview import Preview

__all__ = [
    "DEFAULT_DELAY_RANGE",
    "DEFAULT_INATTENTION_DURATION_RANGE",
    "DEFAULT_INATTENTION_ONSET_RANGE",
    "DEFAULT_LOOKAHEAD",
    "DRIVERS",
    "DelayedDriver",
    "InattentiveDriver",
    "PurePursuitDriver",
    "check_driver_name",
    "make_driver",
    "path_offset",
]

#: Driver names: the LQR of :mod:`controllers.lqr` and the drivers of this module.
DRIVERS = ("lqr", "hold", "pure-pursuit", "delayed")
#: Range (s) of the inattention onset drawn with a seed.
DEFAULT_INATTENTION_ONSET_RANGE = (2.0, 6.0)
#: Range (s) of the inattention duration drawn with a seed.
DEFAULT_INATTENTION_DURATION_RANGE = (1.5, 3.0)
#: Default inattention window (s) without a seed: onset and duration.
DEFAULT_INATTENTION = (3.0, 2.0)
#: Range (s) of the reaction delay drawn with a seed: the short end of driver reaction times,
#: kept below the delay at which the default (soft) LQR of :mod:`controllers.lqr` loses
#: stability on its own at the default speed (a longer delay gives a diverging driver, not a late
#: one).
DEFAULT_DELAY_RANGE = (0.15, 0.27)
#: Default reaction delay (s) without a seed.
DEFAULT_DELAY = 0.25
#: Default look-ahead (m) of the pure-pursuit driver: short (0.4 s at 20 m/s).
DEFAULT_LOOKAHEAD = 8.0

Legacy = Callable[[float, np.ndarray, Preview], np.ndarray]


def check_driver_name(name: Any, key: str = "legacy") -> str:
    """``name`` if it is one of :data:`DRIVERS`, else :class:`ConfigurationError` naming
    ``key``, the value and the choices."""
    if not isinstance(name, str) or name not in DRIVERS:
        raise ConfigurationError(
            f"{key} must be one of {', '.join(DRIVERS)}, got {name!r}{did_you_mean(name, DRIVERS)}",
            field=key,
        )
    return name


class _Stateful:
    """Memory of a driver's own past calls, cleared when a new run starts (time not later than
    the previous call)."""

    _last_t: float

    def _new_run(self, t: float) -> bool:
        new = not t > self._last_t
        self._last_t = t
        return new

    def reset(self) -> None:
        """Forget the past calls (the next call starts a run)."""
        self._last_t = -math.inf


class InattentiveDriver(_Stateful):
    """Eq. (1): ``base`` holding the wheel during ``[onset, onset + duration)`` (s).

    ``base``: a legacy controller (the LQR). ``onset >= 0``, ``duration > 0`` (s).
    """

    def __init__(self, base: Legacy, onset: float, duration: float) -> None:
        self.base = base
        self.onset = nonnegative_float("onset", onset, unit="s")
        self.duration = positive_float("duration", duration, unit="s")
        self.reset()

    def reset(self) -> None:
        super().reset()
        self._held: np.ndarray | None = None
        self._before: np.ndarray | None = None

    def fresh(self) -> InattentiveDriver:
        """An independent copy with the same window and base (no memory)."""
        return InattentiveDriver(_fresh(self.base), self.onset, self.duration)

    def inattentive(self, t: float) -> bool:
        """Whether ``t`` (s) lies in the inattention window."""
        return self.onset <= t < self.onset + self.duration

    def __call__(self, t: float, x: np.ndarray, preview: Preview) -> np.ndarray:
        if self._new_run(t):
            self._held = None
            self._before = None
        if not self.inattentive(t):
            u = np.asarray(self.base(t, x, preview), dtype=float)
            if t < self.onset:
                self._before = u.copy()
            self._held = None
            return u
        if self._held is None:
            before = self._before
            self._held = (
                np.asarray(self.base(t, x, preview), dtype=float) if before is None else before
            )
        return self._held.copy()

    def __repr__(self) -> str:
        return f"InattentiveDriver(onset={self.onset:g} s, duration={self.duration:g} s)"


class DelayedDriver(_Stateful):
    """Eq. (3): ``base`` reacting ``delay`` (s, >= 0) late."""

    def __init__(self, base: Legacy, delay: float) -> None:
        self.base = base
        self.delay = nonnegative_float("delay", delay, unit="s")
        self.reset()

    def reset(self) -> None:
        super().reset()
        self._times: list[float] = []
        self._inputs: list[np.ndarray] = []

    def fresh(self) -> DelayedDriver:
        """An independent copy with the same delay and base (no memory)."""
        return DelayedDriver(_fresh(self.base), self.delay)

    def __call__(self, t: float, x: np.ndarray, preview: Preview) -> np.ndarray:
        if self._new_run(t):
            self._times.clear()
            self._inputs.clear()
        self._times.append(t)
        self._inputs.append(np.asarray(self.base(t, x, preview), dtype=float).copy())
        # the last instant <= t - delay, to the rounding of a sum of control periods
        k = int(np.searchsorted(self._times, t - self.delay + 1e-9 * max(1.0, t), side="right"))
        return self._inputs[max(k - 1, 0)].copy()

    def __repr__(self) -> str:
        return f"DelayedDriver(delay={self.delay:g} s)"


def path_offset(preview: Preview, v0: float, lookahead: float) -> float:
    """``p(L)`` of eq. (2) (m): ``integral_0^L (L - s) kappa(s) ds`` with ``kappa(s) =
    r_d(s / v0) / v0`` from the preview (linear between its samples), integrated exactly.

    In time ``tau = s / v0``: ``p = v0 integral_0^T (T - tau) r_d(tau) dtau``, ``T = L / v0``;
    on each preview cell both factors are linear, so Simpson's rule is exact.
    Raises :class:`~prevlane.errors.PreviewTooShortError` if ``T`` exceeds the preview.
    """
    horizon = lookahead / v0
    times = preview.times
    if horizon > preview.horizon * (1.0 + 1e-12):
        raise PreviewTooShortError(
            f"the pure-pursuit look-ahead {lookahead:g} m needs {horizon:g} s of preview at "
            f"{v0:g} m/s, the preview covers {preview.horizon:g} s"
        )
    r_d = preview.values[:, 0]
    k = int(np.searchsorted(times, horizon, side="left"))
    grid = np.concatenate([times[:k], [horizon]])
    values = np.interp(grid, times, r_d)
    t0, t1 = grid[:-1], grid[1:]
    f0, f1 = values[:-1], values[1:]
    tm = 0.5 * (t0 + t1)
    fm = 0.5 * (f0 + f1)
    integrand = lambda tau, f: (horizon - tau) * f  # noqa: E731 - the integrand of eq. (2)
    cells = (t1 - t0) / 6.0 * (integrand(t0, f0) + 4.0 * integrand(tm, fm) + integrand(t1, f1))
    return float(v0 * np.sum(cells))


@dataclass(frozen=True)
class PurePursuitDriver:
    """Eq. (2): pure pursuit of the centre line at ``lookahead`` (m, > 0) ahead.

    ``params``: the vehicle (its ``v0`` and wheelbase ``a + b``). The preview must reach
    ``lookahead / v0`` s ahead (else :class:`~prevlane.errors.PreviewTooShortError` at the
    call; :func:`make_driver` checks it up front).
    """

    params: BicycleParams
    lookahead: float = DEFAULT_LOOKAHEAD

    def __post_init__(self) -> None:
        object.__setattr__(self, "lookahead", positive_float("lookahead", self.lookahead, unit="m"))

    @property
    def wheelbase(self) -> float:
        """``l = a + b`` (m)."""
        return self.params.a + self.params.b

    def fresh(self) -> PurePursuitDriver:
        """Itself: the driver has no memory."""
        return self

    def __call__(self, t: float, x: np.ndarray, preview: Preview) -> np.ndarray:
        L = self.lookahead
        target = path_offset(preview, self.params.v0, L)
        e = target - x[LateralState.Y] - L * x[LateralState.PSI]
        return np.array((2.0 * self.wheelbase * e / (L * L),))


def _fresh(driver: Any) -> Any:
    return driver.fresh() if hasattr(driver, "fresh") else driver


def make_driver(
    name: str,
    lqr: Legacy,
    params: BicycleParams,
    *,
    seed: int | None = None,
    preview_horizon: float | None = None,
    onset: float | None = None,
    duration: float | None = None,
    delay: float | None = None,
    lookahead: float | None = None,
) -> Legacy:
    """The driver ``name`` of :data:`DRIVERS` (key ``legacy`` in messages).

    ``lqr``: the LQR (returned for ``"lqr"``, the base of ``hold`` and ``delayed``);
    ``params``: the vehicle. ``hold``: ``onset``, ``duration`` (s), or drawn from
    :data:`DEFAULT_INATTENTION_ONSET_RANGE` and :data:`DEFAULT_INATTENTION_DURATION_RANGE`
    with ``numpy.random.default_rng(seed)`` when ``seed`` is given, else
    :data:`DEFAULT_INATTENTION`. ``delayed``: ``delay`` (s), or drawn from
    :data:`DEFAULT_DELAY_RANGE`, else :data:`DEFAULT_DELAY`. ``pure-pursuit``: ``lookahead``
    (m, default :data:`DEFAULT_LOOKAHEAD`), which must fit in ``preview_horizon`` (s) at
    ``params.v0``. A ``seed`` for ``lqr`` or ``pure-pursuit`` is an error (they draw nothing).
    """
    name = check_driver_name(name)
    if seed is not None:
        seed = integer("legacy_seed", seed, minimum=0)
        if name in ("lqr", "pure-pursuit"):
            raise ConfigurationError(
                f"legacy_seed ({seed}) applies to the drivers hold and delayed, which draw "
                f"their timing from it; legacy {name!r} draws nothing: leave it unset",
                field="legacy_seed",
            )
    rng = np.random.default_rng(seed) if seed is not None else None
    if name == "lqr":
        return lqr
    if name == "hold":
        if rng is not None:
            drawn_onset = float(rng.uniform(*DEFAULT_INATTENTION_ONSET_RANGE))
            drawn_duration = float(rng.uniform(*DEFAULT_INATTENTION_DURATION_RANGE))
        else:
            drawn_onset, drawn_duration = DEFAULT_INATTENTION
        return InattentiveDriver(
            lqr,
            drawn_onset if onset is None else onset,
            drawn_duration if duration is None else duration,
        )
    if name == "delayed":
        drawn = float(rng.uniform(*DEFAULT_DELAY_RANGE)) if rng is not None else DEFAULT_DELAY
        return DelayedDriver(lqr, drawn if delay is None else delay)
    driver = PurePursuitDriver(params, DEFAULT_LOOKAHEAD if lookahead is None else lookahead)
    if preview_horizon is not None:
        needed = driver.lookahead / params.v0
        if needed > finite_float("preview_horizon", preview_horizon) * (1.0 + 1e-12):
            raise ConfigurationError(
                f"legacy pure-pursuit looks {driver.lookahead:g} m ahead, {needed:g} s at "
                f"{params.v0:g} m/s, more than the preview horizon {preview_horizon:g} s; "
                "lengthen the preview or shorten the look-ahead",
                field="legacy",
            )
    return driver
