"""The shared simulation core: exact sampled-data closed loop with an optional safety filter.

The plant ``xdot = A x + B u + Bd d`` is advanced exactly over each control period ``dt`` with
the input held (zero-order hold) and ``d`` linear between the control instants (first-order
hold), via the matrix exponential of the augmented matrix (computed once). :func:`simulate` runs
the closed loop :class:`prevlane.loop.ClosedLoop` over a whole run: at each step the legacy
controller is called on the state and the preview (from the
:class:`~prevlane.schedule.PreviewSchedule` of the disturbance signal), the filter (if any)
modifies its input, the plant advances, and everything is recorded in a :class:`Trajectory`.

The highway-env environment steps the same :class:`~prevlane.loop.ClosedLoop` (with the action
as the legacy input), so a video shows exactly what a table measured.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from operator import attrgetter
from typing import Any

import numpy as np
from scipy.linalg import expm

from prevlane._validation import finite_float, positive_float
from prevlane.errors import ConfigurationError, PreviewError
from prevlane.filter import SafetyFilter
from prevlane.loop import ClosedLoop
from prevlane.prediction import augmented_matrix
from prevlane.preview import Preview, PreviewGrid
from prevlane.schedule import PreviewSchedule
from prevlane.signals import Signal, as_signal
from prevlane.system import LinearSystem

#: ``legacy(t, x, preview) -> u``: the controller whose input the filter modifies.
LegacyController = Callable[[float, np.ndarray, Preview], Any]

#: Default control period (s) of the library, the lane-keeping experiment, the environment and
#: the command line (100 Hz). Import it rather than restating the value.
DEFAULT_DT = 0.01


class ExactStepper:
    """``x(t + dt) = Phi x + Gu u + Gd d(t) + Gs (d(t + dt) - d(t)) / dt`` exactly (ZOH u,
    FOH d). ``dt`` in s."""

    def __init__(self, system: LinearSystem, dt: float) -> None:
        self.system = system
        self.dt = positive_float("dt", dt)
        n, m, nd = system.n_states, system.n_inputs, system.n_disturbances
        block = expm(augmented_matrix(system) * self.dt)[:n, :]
        self.Phi = np.ascontiguousarray(block[:, :n])
        self.Gu = np.ascontiguousarray(block[:, n : n + m])
        self.Gd = np.ascontiguousarray(block[:, n + m : n + m + nd])
        self.Gs = np.ascontiguousarray(block[:, n + m + nd :] / self.dt)
        # x(t + dt) = [Phi, Gu, Gd - Gs, Gs] [x; u; d_now; d_next]: one product per step
        self._stacked = np.hstack([self.Phi, self.Gu, self.Gd - self.Gs, self.Gs])
        self._free = np.hstack([self.Phi, self.Gd - self.Gs, self.Gs])

    def step(
        self, x: np.ndarray, u: np.ndarray, d_now: np.ndarray, d_next: np.ndarray
    ) -> np.ndarray:
        """State after one period from ``x`` (n,) with input ``u`` (m,) held and ``d`` going
        linearly from ``d_now`` to ``d_next`` (l,)."""
        return self._stacked.dot(np.concatenate((x, u, d_now, d_next)))

    def free_step(self, x: np.ndarray, d_now: np.ndarray, d_next: np.ndarray) -> np.ndarray:
        """:meth:`step` with ``u = 0`` (then ``x(t + dt) = this + Gu u``)."""
        return self._free.dot(np.concatenate((x, d_now, d_next)))


#: Most control periods one run may have (``duration / dt``). A :class:`Trajectory` keeps
#: ``114 + 8 (n + l) + 24 m`` bytes per step (n states, m inputs, l disturbances: float64 ``t``,
#: ``x``, ``y``, three inputs, four filter columns, ``d``; two bools; a 16-character status), 178
#: bytes for the lane-keeping model, and the run holds about as much again in the filter's
#: per-step results until they become columns: a few GB at this limit.
MAX_STEPS = 10**7


@dataclass(frozen=True)
class SimulationConfig:
    """Timing of a closed-loop run (all in s).

    ``dt``: control period (default :data:`DEFAULT_DT`); ``duration``: simulated time
    (``round(duration / dt)`` steps), at least one period and at most :data:`MAX_STEPS` periods
    (every step is recorded in memory); ``preview_horizon`` and ``preview_step``: the preview
    grid ``0, step, ..., horizon``. The horizon must be a whole multiple of the step and exceed
    ``dt`` (the preview reaches past the next control instant). Each value must be a finite real
    number > 0; a bad one raises :class:`~prevlane.errors.ConfigurationError` naming it.
    """

    dt: float = DEFAULT_DT
    duration: float = 20.0
    preview_horizon: float = 2.0
    preview_step: float = 0.01

    def __post_init__(self) -> None:
        for name in ("dt", "duration", "preview_horizon", "preview_step"):
            object.__setattr__(self, name, positive_float(name, getattr(self, name)))
        dt, horizon, step = self.dt, self.preview_horizon, self.preview_step
        if step > horizon:
            raise ConfigurationError(
                f"preview_step ({step} s) must not exceed preview_horizon ({horizon} s)"
            )
        try:
            PreviewGrid.uniform(horizon, step)
        except PreviewError as exc:
            raise ConfigurationError(
                f"preview_step ({step} s) must divide preview_horizon ({horizon} s) into whole "
                f"steps, got {horizon / step:.6g} steps"
            ) from exc
        if horizon <= dt:
            raise ConfigurationError(
                f"preview_horizon ({horizon} s) must exceed the control period dt ({dt} s)"
            )
        if self.duration < dt:
            raise ConfigurationError(
                f"duration ({self.duration} s) must be at least one control period dt ({dt} s)"
            )
        steps = self.duration / dt  # inf when the ratio overflows
        if steps > MAX_STEPS:
            raise ConfigurationError(
                f"duration ({self.duration:g} s) / dt ({dt:g} s) = {steps:.3g} steps; a run has "
                f"at most MAX_STEPS = {MAX_STEPS:.0e} steps (each is recorded in memory): "
                f"shorten duration or lengthen dt"
            )

    @property
    def n_steps(self) -> int:
        return max(1, round(self.duration / self.dt))

    @property
    def grid(self) -> PreviewGrid:
        return PreviewGrid.uniform(self.preview_horizon, self.preview_step)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Record of a closed-loop run; K steps, n states, m inputs.

    ``t`` (K,) s; ``x`` (K+1, n) states at ``t`` and after the last step; ``y`` (K,) output;
    ``u`` (K, m) the input chosen at ``t`` (the filter's; applied ``input_delay`` later);
    ``u_legacy`` (K, m) legacy input before saturation; ``u_nominal``
    (K, m) legacy input saturated to ``|u| <= u_max`` (what the actuator would apply without a
    filter); ``h_up``, ``h_lo``, ``stopping_time`` (K,) (NaN when undefined or no filter);
    ``intervened``, ``feasible`` (K,) bool; ``status`` (K,) str; ``filter_time`` (K,) s
    (NaN without filter); ``d`` (K, l) disturbance at ``t``; ``u_applied`` (K, m) the input
    held over ``[t, t + dt)`` (``u`` itself without an input delay, None when not recorded).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    u: np.ndarray
    u_legacy: np.ndarray
    u_nominal: np.ndarray
    h_up: np.ndarray
    h_lo: np.ndarray
    stopping_time: np.ndarray
    intervened: np.ndarray
    feasible: np.ndarray
    status: np.ndarray
    filter_time: np.ndarray
    d: np.ndarray
    dt: float
    u_applied: np.ndarray | None = None

    @property
    def n_steps(self) -> int:
        return self.t.size


def simulate(
    system: LinearSystem,
    x0: Any,
    disturbance: Signal | Callable[[Any], Any],
    legacy: LegacyController,
    config: SimulationConfig,
    safety_filter: SafetyFilter | None = None,
    u_max: Any = None,
    t0: float = 0.0,
    *,
    input_delay: Any = 0.0,
    inputs_in_flight0: Any = None,
    observed: Callable[[PreviewSchedule], Any] | None = None,
) -> Trajectory:
    """Run the sampled-data closed loop for ``config.n_steps`` control periods.

    ``x0`` (n,): initial state, finite; ``disturbance``: a :class:`prevlane.signals.Signal` or
    callable ``d(t)``; ``legacy(t, x, preview)`` gives the legacy input (m,), which must be
    finite; ``safety_filter`` (a :class:`~prevlane.filter.SafetyFilter`) modifies it (None: the
    legacy input is applied, saturated to ``u_max`` if given). A barrier with a ``period`` (s),
    such as :class:`prevlane.sampled.SampledPreviewCBF`, must have been built for this loop:
    ``period == config.dt``. ``u_max`` (scalar or (m,), > 0) defaults to the filter's bound.
    ``t0``: time of the first step (s). ``input_delay`` (s) and ``inputs_in_flight0``: the
    input delay of the plant and the inputs in flight at ``t0`` (:class:`prevlane.loop.ClosedLoop`);
    ``observed``: ``observed(schedule)`` gives the previews the legacy controller and the filter
    see (for example a :class:`prevlane.preview_error.PreviewErrorSchedule` of ``schedule``);
    None: the true previews.

    Bad inputs raise :class:`~prevlane.errors.ConfigurationError` before the run; a legacy
    controller returning NaN or infinity raises :class:`~prevlane.errors.NonFiniteError` naming
    the step.
    """
    t0 = finite_float("t0", t0)
    signal = as_signal(disturbance)
    stepper = ExactStepper(system, config.dt)
    K = config.n_steps
    schedule = PreviewSchedule(signal, config.grid, t0, config.dt, K)
    loop = ClosedLoop(
        stepper,
        schedule,
        x0,
        legacy=legacy,
        safety_filter=safety_filter,
        u_max=u_max,
        input_delay=input_delay,
        inputs_in_flight0=inputs_in_flight0,
        observed=None if observed is None else observed(schedule),
    )
    delayed = loop.inputs_in_flight.size > 0
    n, m = system.n_states, system.n_inputs
    xs = np.empty((K + 1, n))
    us = np.empty((K, m))
    applied = np.empty((K, m)) if delayed else us
    legacy_u = np.empty((K, m))
    xs[0] = loop.x
    step = loop.step
    # the filter's fields as scalars: a FilterResult is not kept beyond its step
    fields = attrgetter(
        "h_up", "h_lo", "stopping_time", "intervened", "feasible", "status", "solve_time"
    )
    results: list = []
    for k in range(K):
        record = step()
        legacy_u[k] = record.u_legacy
        us[k] = record.u
        if delayed:
            applied[k] = record.u_applied
        xs[k + 1] = record.x_next
        result = record.result
        if result is not None:
            results.append(fields(result))
    if results:
        columns = list(zip(*results, strict=True))
        h_up, h_lo, stop = (np.array(c, dtype=float) for c in columns[:3])
        intervened, feasible = (np.array(c, dtype=bool) for c in columns[3:5])
        status = np.array([value.value for value in columns[5]], dtype=str)
        ftime = np.array(columns[6], dtype=float)
    else:
        h_up = np.full(K, math.nan)
        h_lo = np.full(K, math.nan)
        stop = np.full(K, math.nan)
        intervened = np.zeros(K, dtype=bool)
        feasible = np.ones(K, dtype=bool)
        status = np.full(K, "none")
        ftime = np.full(K, math.nan)
    y = xs[:-1] @ system.C[0]
    bound = loop.bound
    return Trajectory(
        t=schedule.step_times[:K].copy(),
        x=xs,
        y=y,
        u=us,
        u_legacy=legacy_u,
        u_nominal=np.clip(legacy_u, -bound, bound),
        h_up=h_up,
        h_lo=h_lo,
        stopping_time=stop,
        intervened=intervened,
        feasible=feasible,
        status=status,
        filter_time=ftime,
        d=schedule.at_steps[:K],
        dt=config.dt,
        u_applied=applied,
    )
