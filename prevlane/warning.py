r"""The early departure warning as a signal of a running loop.

:func:`prevlane.rescue.departure_warning_time` answers, from the state ``x`` (n,) and the
preview at one control instant, the earliest time ``j dt`` (s ahead of that instant) by which
the output leaves ``|y| <= y_max`` whatever admissible input ``|u| <= u_max`` is applied, or
None when some input keeps it inside as far as the preview reaches. Where a linear tracking
law shows that the band can be kept it costs two matrix-vector products (the witness of
:mod:`prevlane.rescue`); elsewhere a feasibility LP over the preview (HiGHS), plus a bisection
over the horizon when it fires, far more than a filter step. So it is opt-in:

* :class:`DepartureWarning` evaluates it along one episode, at every step or every
  ``refresh`` steps;
* :class:`DepartureWarningFilter` wraps a safety filter (:class:`prevlane.SafetyFilter` or
  :class:`prevlane.mpc.MpcSafetyFilter`) so that each of its
  :class:`~prevlane.filter.FilterResult` carries the warning in ``departure_warning_time``;
  it runs in :func:`prevlane.sim.simulate` and :class:`prevlane.loop.ClosedLoop` like the
  filter it wraps;
* the highway-env environment reports it in its ``info`` (config key
  ``departure_warning``, :mod:`prevlane.envs.config`).

Refresh
-------
With ``refresh = R > 1`` the LP is solved at calls ``0, R, 2R, ...`` of an episode (counted
from :meth:`DepartureWarning.reset`). In between, a warning ``w`` found ``i`` calls earlier is
reported as ``max(w - i dt, 0)`` (the same instant of departure, seen from later) and no
warning stays no warning; an output already outside the band gives 0 at every call. So a
warning can come up to ``(R - 1) dt`` late, and a refreshed one is never earlier than the
exact one: it is the value at the last refresh, carried forward, not a bound on the current
one. ``refresh = 1`` (default) is the exact warning at every instant.

Runtime trouble: if HiGHS does not solve an LP, the warning of that call is NaN (unknown), the
step itself is unaffected, and the next call solves again.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from prevlane._validation import integer, positive_float
from prevlane.errors import ConfigurationError, PrevlaneRuntimeError
from prevlane.filter import FilterResult
from prevlane.limited import parse_preview_error
from prevlane.loop import PERIOD_RTOL
from prevlane.preview import Preview
from prevlane.rescue import FEASIBILITY_TOL, _feasibility_lp, departure_warning_time
from prevlane.system import LinearSystem

__all__ = ["DepartureWarning", "DepartureWarningFilter"]


class DepartureWarning:
    """The early departure warning of one episode, call after call.

    Parameters
    ----------
    system : the plant (:class:`prevlane.LinearSystem`).
    u_max : the input box, scalar or (m,), > 0.
    y_max : the output bound (units of y), > 0.
    dt : the control period (s), > 0: one call per control instant.
    refresh : solve the LP every ``refresh`` calls (an integer >= 1; see the module docstring).
    preview_error : None (an exact preview), or the bound ``e0`` or ``(e0, e1)`` on the
        preview's error (:func:`prevlane.rescue.departure_warning_time`): the warning then holds
        against every such error (conservative).

    Call it as ``warning(x, preview) -> float | None`` at each control instant: s ahead of
    that instant, None when no departure is foreseen, NaN when an LP failed; on a plant with
    an input delay give the inputs in flight too, ``warning(x, preview, inputs_in_flight)``
    (:func:`prevlane.rescue.departure_warning_time`). Call
    :meth:`reset` at the start of each episode (it matters only for ``refresh > 1``).
    """

    def __init__(
        self,
        system: LinearSystem,
        u_max: Any,
        y_max: float,
        dt: float,
        refresh: int = 1,
        preview_error: Any = None,
    ) -> None:
        # builds (and checks the parameters of) the LP shared with departure_warning_time
        self._lp = _feasibility_lp(system, u_max, y_max, dt)
        self.preview_error = (
            None
            if preview_error is None
            else parse_preview_error(preview_error, system.n_disturbances)
        )
        self.system = system
        self.u_max = self._lp.u_max
        self.y_max = self._lp.y_max
        self.dt = self._lp.dt
        self.refresh = integer("refresh", refresh, minimum=1)
        self._c = np.asarray(system.C[0], dtype=float)
        self.reset()

    def reset(self) -> None:
        """Start a new episode: the next call solves the LP."""
        self._calls = 0
        self._last: float | None = None
        self._since = 0

    def __call__(
        self, x: np.ndarray, preview: Preview, inputs_in_flight: Any = None
    ) -> float | None:
        """The warning at the state ``x`` (n,) with ``preview`` and the ``inputs_in_flight``
        of a delayed plant (s ahead, None or NaN)."""
        call = self._calls
        self._calls = call + 1
        if call % self.refresh == 0:
            self._since = 0
            try:
                self._last = departure_warning_time(
                    self.system,
                    x,
                    preview,
                    self.u_max,
                    self.y_max,
                    self.dt,
                    inputs_in_flight,
                    self.preview_error,
                )
            except PrevlaneRuntimeError:
                self._last = math.nan
            return self._last
        self._since += 1
        state = np.asarray(x, dtype=float)
        if abs(float(self._c @ state)) > self.y_max + FEASIBILITY_TOL:
            return 0.0
        last = self._last
        if last is None or math.isnan(last):
            return last
        return max(last - self._since * self.dt, 0.0)

    def __repr__(self) -> str:
        return (
            f"DepartureWarning(u_max={self.u_max.tolist()}, y_max={self.y_max:g}, "
            f"dt={self.dt:g}, refresh={self.refresh})"
        )


class DepartureWarningFilter:
    """A safety filter whose results carry the early departure warning.

    ``safety_filter``: a :class:`prevlane.SafetyFilter` or :class:`prevlane.mpc.MpcSafetyFilter`;
    the warning uses its barrier's plant, ``u_max`` and ``y_max``. ``dt``: the control period
    (s); None takes the ``period`` the filter or its barrier declares (the sampled Prev-CBF and
    the MPC filter do; the continuous-time barriers need ``dt``). ``refresh``: as in
    :class:`DepartureWarning`.

    :meth:`step` is the wrapped filter's step with ``departure_warning_time`` set (s ahead of
    the instant, from the state and preview the filter saw); its ``solve_time`` is the
    filter's own, without the warning's LP. ``barrier`` and ``period`` are the filter's, so
    the closed loop checks it as it checks the filter (:func:`prevlane.loop.check_filter`).
    Call :meth:`reset` between episodes when ``refresh > 1``.
    """

    def __init__(self, safety_filter: Any, dt: float | None = None, refresh: int = 1) -> None:
        if not (hasattr(safety_filter, "step") and hasattr(safety_filter, "barrier")):
            raise ConfigurationError(
                f"safety_filter must be a prevlane.SafetyFilter or prevlane.mpc.MpcSafetyFilter, "
                f"got {type(safety_filter).__name__}"
            )
        barrier = safety_filter.barrier
        declared = getattr(safety_filter, "period", None) or getattr(barrier, "period", None)
        if dt is None:
            if declared is None:
                raise ConfigurationError(
                    f"dt (the control period, s) is needed: {type(barrier).__name__} declares "
                    f"no period"
                )
            dt = declared
        dt = positive_float("dt", dt)
        if declared is not None and abs(float(declared) - dt) > PERIOD_RTOL * dt:
            raise ConfigurationError(
                f"dt ({dt:g} s) must equal the filter's period ({float(declared):g} s)"
            )
        self.safety_filter = safety_filter
        self.barrier = barrier
        self.period = dt
        self.warning = DepartureWarning(
            barrier.system,
            barrier.u_max,
            barrier.y_max,
            dt,
            refresh=refresh,
            preview_error=getattr(barrier, "preview_error", None),  # a limited-preview barrier's
        )

    def reset(self) -> None:
        """Start a new episode (see :meth:`DepartureWarning.reset`)."""
        self.warning.reset()

    def step(self, x: np.ndarray, preview: Preview, u_legacy: Any) -> FilterResult:
        """The wrapped filter's :class:`~prevlane.filter.FilterResult` for ``u_legacy`` at
        ``x`` (n,) with ``preview``, with ``departure_warning_time`` (s ahead, or None)."""
        result = self.safety_filter.step(x, preview, u_legacy)
        flight = getattr(self.barrier, "inputs_in_flight", None)  # a delay-aware barrier's
        return result._replace(departure_warning_time=self.warning(x, preview, flight))

    def __repr__(self) -> str:
        return f"DepartureWarningFilter({self.safety_filter!r}, refresh={self.warning.refresh})"
