"""The shared simulation core: exact sampled-data closed loop with an optional safety filter.

The plant ``xdot = A x + B u + Bd d`` is advanced exactly over each control period ``dt`` with
the input held (zero-order hold) and ``d`` linear between the control instants (first-order
hold), via the matrix exponential of the augmented matrix (computed once). At each step the
preview window is sampled from the disturbance signal, the legacy controller is called, the
filter (if any) modifies its input, and everything is recorded in a :class:`Trajectory`.

The experiment runner and the highway-env environment both use :class:`ExactStepper` and
:func:`simulate`, so a video shows exactly what a table measured.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import expm

from prevlane._validation import positive_float
from prevlane.errors import ConfigurationError, ShapeError
from prevlane.filter import SafetyFilter
from prevlane.prediction import augmented_matrix
from prevlane.preview import Preview, PreviewGrid
from prevlane.schedule import PreviewSchedule
from prevlane.signals import Signal, as_signal
from prevlane.system import LinearSystem

#: ``legacy(t, x, preview) -> u``: the controller whose input the filter modifies.
LegacyController = Callable[[float, np.ndarray, Preview], Any]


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


@dataclass(frozen=True)
class SimulationConfig:
    """Timing of a closed-loop run (all in s).

    ``dt``: control period; ``duration``: simulated time (``round(duration / dt)`` steps);
    ``preview_horizon`` and ``preview_step``: the preview grid ``0, step, ..., horizon``.
    """

    dt: float = 1e-3
    duration: float = 20.0
    preview_horizon: float = 2.0
    preview_step: float = 0.01

    def __post_init__(self) -> None:
        for name in ("dt", "duration", "preview_horizon", "preview_step"):
            object.__setattr__(self, name, positive_float(name, getattr(self, name)))
        if self.preview_step > self.preview_horizon:
            raise ConfigurationError(
                f"preview_step ({self.preview_step} s) must not exceed preview_horizon "
                f"({self.preview_horizon} s)"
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
    ``u`` (K, m) applied input; ``u_legacy`` (K, m) legacy input before saturation; ``u_nominal``
    (K, m) legacy input saturated to ``|u| <= u_max`` (what the actuator would apply without a
    filter); ``h_up``, ``h_lo``, ``stopping_time`` (K,) (NaN when undefined or no filter);
    ``intervened``, ``feasible`` (K,) bool; ``status`` (K,) str; ``filter_time`` (K,) s
    (NaN without filter); ``d`` (K, l) disturbance at ``t``.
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
) -> Trajectory:
    """Run the sampled-data closed loop for ``config.n_steps`` control periods.

    ``x0`` (n,): initial state; ``disturbance``: a :class:`prevlane.signals.Signal` or callable
    ``d(t)``; ``legacy(t, x, preview)`` gives the legacy input; ``safety_filter`` modifies it
    (None: the legacy input is applied, saturated to ``u_max`` if given). ``u_max`` defaults to
    the filter's bound.
    """
    signal = as_signal(disturbance)
    if signal.n_disturbances != system.n_disturbances:
        raise ShapeError(
            f"disturbance gives {signal.n_disturbances} value(s) per time but Bd has "
            f"{system.n_disturbances} column(s)"
        )
    x = np.array(x0, dtype=float)
    if x.shape != (system.n_states,):
        raise ShapeError(f"x0 must have shape ({system.n_states},), got {x.shape}")
    if safety_filter is not None and safety_filter.barrier.system is not system:
        raise ConfigurationError("safety_filter must be built on the same LinearSystem instance")
    if u_max is None and safety_filter is not None:
        bound = safety_filter.barrier.u_max
    elif u_max is None:
        bound = np.full(system.n_inputs, np.inf)
    else:
        bound = np.broadcast_to(np.asarray(u_max, dtype=float), (system.n_inputs,))
    stepper = ExactStepper(system, config.dt)
    grid = config.grid
    K, n, m = config.n_steps, system.n_states, system.n_inputs
    dt = config.dt
    t = t0 + dt * np.arange(K)
    schedule = PreviewSchedule(signal, grid, t0, dt, K)
    d_at_steps = schedule.at_steps
    xs = np.empty((K + 1, n))
    us = np.empty((K, m))
    legacy_u = np.empty((K, m))
    xs[0] = x
    times = t.tolist()
    results: list = []
    filter_step = None if safety_filter is None else safety_filter.step
    for k in range(K):
        tk = times[k]
        preview = schedule.preview(k)
        raw = np.asarray(legacy(tk, x, preview), dtype=float).reshape(-1)
        if raw.shape != (m,):
            raise ShapeError(f"legacy controller must return {m} input(s), got shape {raw.shape}")
        legacy_u[k] = raw
        if filter_step is None:
            u = np.clip(raw, -bound, bound)
        else:
            res = filter_step(x, preview, float(raw[0]) if m == 1 else raw)
            results.append((res.h_up, res.h_lo, res.stopping_time, res.intervened, res.feasible,
                            res.status, res.solve_time))  # fmt: skip
            u = res.u
        us[k] = u
        x = stepper.step(x, u, d_at_steps[k], d_at_steps[k + 1])
        xs[k + 1] = x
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
    return Trajectory(
        t=t, x=xs, y=y, u=us, u_legacy=legacy_u, u_nominal=np.clip(legacy_u, -bound, bound),
        h_up=h_up, h_lo=h_lo, stopping_time=stop, intervened=intervened, feasible=feasible,
        status=status, filter_time=ftime, d=d_at_steps[:K], dt=dt,
    )  # fmt: skip
