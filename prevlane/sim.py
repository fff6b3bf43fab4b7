"""The shared simulation core: exact sampled-data closed loop with an optional safety filter.

The plant ``xdot = A x + B u + Bd d`` is advanced exactly over each control period ``dt`` with
the input held (zero-order hold) and ``d`` linear between the control instants (first-order
hold), via the matrix exponential of the augmented matrix (computed once). :func:`simulate` runs
the closed loop :class:`prevlane.loop.ClosedLoop` over a whole run: at each step the legacy
controller is called on the state and the preview (from the
:class:`~prevlane.schedule.PreviewSchedule` of the disturbance signal), the filter (if any)
modifies its input, the plant advances, and everything is recorded in a :class:`Trajectory`.

The highway-env environment steps the same :class:`~prevlane.loop.ClosedLoop` (with the action
as the legacy input), so a video shows exactly what a table measured. :func:`simulate_batch`
runs ``B`` episodes of one plant and timing together (:class:`prevlane.loop.BatchClosedLoop`),
each the :func:`simulate` of its episode.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from operator import attrgetter
from typing import Any

import numpy as np
from scipy.linalg import expm

from prevlane._validation import finite_float, positive_float
from prevlane.batch_path import STATUS_DTYPE, BatchStep
from prevlane.errors import ConfigurationError, PreviewError
from prevlane.filter import SafetyFilter
from prevlane.loop import BatchClosedLoop, ClosedLoop, StepRecord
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
        self._stacked.flags.writeable = False
        self._free = np.hstack([self.Phi, self.Gd - self.Gs, self.Gs])

    @property
    def stacked(self) -> np.ndarray:
        """``S = [Phi, Gu, Gd - Gs, Gs]`` (n, n + m + 2 l), read-only: ``x(t + dt) = S z`` with
        ``z = [x; u; d_now; d_next]`` (:meth:`step`); a batch of rows ``Z`` (B, n + m + 2 l) steps
        as ``matmul(S, Z[:, :, None])`` (:class:`prevlane.loop.BatchClosedLoop`)."""
        return self._stacked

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
    A run recorded with ``record="metrics"`` (:func:`simulate`) has ``intervened``, ``status``
    and ``u_applied`` None (:data:`METRIC_COLUMNS`).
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
    stepper: Any = None,
    record: str = "full",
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
    None: the true previews. ``stepper``: the plant over one period, with the interface of
    :class:`ExactStepper` (``system``, ``dt``, ``step(x, u, d_now, d_next)`` returning the next
    measured state), whose ``system`` is ``system`` (the filter's and the legacy controller's
    model) and whose ``dt`` is ``config.dt``; for example a vehicle plant whose own state is
    not the model's (:class:`prevlane.plants.vehicle.VehiclePlant`). None: the exact
    discretisation of ``system``. ``record``: ``"full"`` (every column) or ``"metrics"`` (the
    columns of :data:`METRIC_COLUMNS` only, see :class:`_MetricRecorder`).

    Bad inputs raise :class:`~prevlane.errors.ConfigurationError` before the run; a legacy
    controller returning NaN or infinity raises :class:`~prevlane.errors.NonFiniteError` naming
    the step.
    """
    t0 = finite_float("t0", t0)
    recorder_type = _recorder_type(record)
    signal = as_signal(disturbance)
    if stepper is None:
        stepper = ExactStepper(system, config.dt)
    elif getattr(stepper, "system", None) is not system:
        raise ConfigurationError(
            f"stepper must advance the plant of system (stepper.system is system), got "
            f"{type(stepper).__name__}"
        )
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
    recorder = recorder_type(loop, K)
    add = recorder.add
    step = loop.step
    for k in range(K):
        add(k, step())
    return recorder.trajectory(system, loop, schedule, config.dt)


def simulate_batch(
    system: LinearSystem,
    x0: Any,
    disturbances: Sequence[Signal | Callable[[Any], Any]],
    legacy: LegacyController | Sequence[LegacyController],
    config: SimulationConfig,
    safety_filters: Sequence[SafetyFilter | None] | None = None,
    u_max: Any = None,
    t0: float = 0.0,
    *,
    input_delay: Any = 0.0,
    inputs_in_flight0: Any = None,
    observed: Any = None,
    record: str = "full",
) -> list[Trajectory]:
    """:func:`simulate` of ``B`` episodes of one plant and one timing, stepped together
    (:class:`prevlane.loop.BatchClosedLoop`: one numpy call advances every plant).

    ``x0`` (B, n): the initial states; ``disturbances``: ``B`` signals (or callables ``d(t)``),
    one per episode; ``legacy``: one controller for all or a list of ``B``; ``safety_filters``:
    None or a list of ``B`` filters (each a :class:`~prevlane.filter.SafetyFilter` on
    ``system`` or None; one object per episode, a filter keeps state); ``u_max``: one scalar
    bound or a list of ``B`` (each None, scalar or (m,)); ``t0`` (s) and ``input_delay`` (s):
    shared; ``inputs_in_flight0``: None or a list of ``B``; ``observed``: None, one
    ``observed(schedule)`` for all, or a list of ``B`` (each a callable or None). Returns the
    ``B`` :class:`Trajectory`, each what :func:`simulate` gives for its episode: the same
    arithmetic row by row (bit for bit where numpy evaluates the batched plant product as one
    matrix-vector product per row, as it does with a BLAS; always for ``B = 1``). ``record``:
    as in :func:`simulate`, for every episode.

    Bad inputs raise :class:`~prevlane.errors.ConfigurationError` naming the parameter (and the
    episode), before the run.
    """
    t0 = finite_float("t0", t0)
    recorder_type = _recorder_type(record)
    if not isinstance(disturbances, list | tuple):
        raise ConfigurationError(
            f"disturbances must be a list of signals, one per episode, got "
            f"{type(disturbances).__name__}",
            field="disturbances",
        )
    stepper = ExactStepper(system, config.dt)
    K = config.n_steps
    schedules = [PreviewSchedule(as_signal(d), config.grid, t0, config.dt, K) for d in disturbances]
    B = len(schedules)
    if isinstance(observed, list | tuple) and len(observed) == B:
        views = [None if o is None else o(s) for o, s in zip(observed, schedules, strict=True)]
    elif observed is None or isinstance(observed, list | tuple):
        views = observed  # None, or a list of the wrong length the loop names
    else:
        views = [observed(s) for s in schedules]
    loop = BatchClosedLoop(
        stepper,
        schedules,
        x0,
        legacy=list(legacy) if isinstance(legacy, list | tuple) else legacy,
        safety_filters=None if safety_filters is None else list(safety_filters),
        u_max=u_max,
        input_delay=input_delay,
        inputs_in_flight0=inputs_in_flight0,
        observed=views,
    )
    episodes = loop.episodes
    recorder = _BatchRecorder(episodes, K, full=recorder_type is _Recorder)
    add = recorder.add
    step = loop.step_arrays
    for k in range(K):
        add(k, step())
    return [
        recorder.trajectory(i, system, episode, schedule, config.dt)
        for i, (episode, schedule) in enumerate(zip(episodes, schedules, strict=True))
    ]


#: The fields of a :class:`~prevlane.filter.FilterResult` kept as columns, as scalars: a result
#: is not kept beyond its step.
_RESULT_FIELDS = attrgetter(
    "h_up", "h_lo", "stopping_time", "intervened", "feasible", "status", "solve_time"
)


def _recorder_type(record: Any) -> type[_Recorder]:
    """The recorder of ``record`` (``"full"`` or ``"metrics"``), else ConfigurationError."""
    if not isinstance(record, str) or record not in _RECORDERS:
        raise ConfigurationError(
            f"record must be one of {', '.join(map(repr, _RECORDERS))}, got {record!r}",
            field="record",
        )
    return _RECORDERS[record]


class _Recorder:
    """The columns of one episode's :class:`Trajectory`, filled one :class:`StepRecord` at a
    time (:meth:`add`), then assembled (:meth:`trajectory`)."""

    __slots__ = ("applied", "delayed", "legacy_u", "results", "us", "xs")

    def __init__(self, loop: ClosedLoop, K: int) -> None:
        self.delayed = loop.inputs_in_flight.size > 0
        n, m = loop.x.size, loop.bound.size
        self.xs = np.empty((K + 1, n))
        self.us = np.empty((K, m))
        self.applied = np.empty((K, m)) if self.delayed else self.us
        self.legacy_u = np.empty((K, m))
        self.xs[0] = loop.x
        self.results: list = []

    def add(self, k: int, record: StepRecord) -> None:
        """Store the record of step ``k``."""
        self.legacy_u[k] = record.u_legacy
        self.us[k] = record.u
        if self.delayed:
            self.applied[k] = record.u_applied
        self.xs[k + 1] = record.x_next
        result = record.result
        if result is not None:
            self.results.append(_RESULT_FIELDS(result))

    def filter_columns(self, K: int) -> tuple:
        """``(h_up, h_lo, stopping_time, intervened, feasible, status, filter_time)`` of the
        ``K`` steps (:class:`Trajectory`)."""
        results = self.results
        if results:
            columns = list(zip(*results, strict=True))
            h_up, h_lo, stop = (np.array(c, dtype=float) for c in columns[:3])
            intervened, feasible = (np.array(c, dtype=bool) for c in columns[3:5])
            status = np.array([value.value for value in columns[5]], dtype=str)
            ftime = np.array(columns[6], dtype=float)
            return h_up, h_lo, stop, intervened, feasible, status, ftime
        nan = np.full(K, math.nan)
        return (
            nan,
            nan.copy(),
            nan.copy(),
            np.zeros(K, bool),
            np.ones(K, bool),
            np.full(K, "none"),
            nan.copy(),
        )

    def trajectory(
        self, system: LinearSystem, loop: ClosedLoop, schedule: PreviewSchedule, dt: float
    ) -> Trajectory:
        """The :class:`Trajectory` of the ``K`` recorded steps of ``loop`` (on ``system``,
        period ``dt`` s) on ``schedule``."""
        K = self.legacy_u.shape[0]
        columns = self.filter_columns(K)
        return _assemble(
            system, loop.bound, schedule, dt, self.xs, self.us, self.legacy_u, self.applied, columns
        )


def _assemble(
    system: LinearSystem,
    bound: np.ndarray,
    schedule: PreviewSchedule,
    dt: float,
    xs: np.ndarray,
    us: np.ndarray,
    legacy_u: np.ndarray,
    applied: np.ndarray | None,
    columns: tuple,
) -> Trajectory:
    """The :class:`Trajectory` of recorded columns: states ``xs`` (K+1, n), inputs ``us``,
    legacy inputs ``legacy_u`` and applied inputs ``applied`` (K, m), the filter ``columns``
    ``(h_up, h_lo, stopping_time, intervened, feasible, status, filter_time)`` (K,), for a
    loop with input bound ``bound`` (m,) on ``schedule``, period ``dt`` s."""
    K = legacy_u.shape[0]
    h_up, h_lo, stop, intervened, feasible, status, ftime = columns
    return Trajectory(
        t=schedule.step_times[:K].copy(),
        x=xs,
        y=xs[:-1] @ system.C[0],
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
        dt=dt,
        u_applied=applied,
    )


class _BatchRecorder:
    """The columns of ``B`` episodes stepped together, filled one
    :class:`~prevlane.batch_path.BatchStep` at a time (:meth:`add`), then assembled per
    episode (:meth:`trajectory`): (B, K) arrays written in place, no Python object per episode
    and step. ``full``: every column (as :class:`_Recorder`), else :data:`METRIC_COLUMNS`
    only (as :class:`_MetricRecorder`: the intervention flags, status strings and applied
    inputs are not kept). A row holds the same values as the one-episode recorders, so each
    trajectory equals its episode's :func:`simulate`."""

    __slots__ = (
        "applied",
        "delayed",
        "feasible",
        "ftime",
        "full",
        "h_lo",
        "h_up",
        "intervened",
        "legacy_u",
        "status",
        "stop",
        "us",
        "xs",
    )

    def __init__(self, episodes: Sequence[ClosedLoop], K: int, full: bool) -> None:
        B = len(episodes)
        n, m = episodes[0].x.size, episodes[0].bound.size
        self.full = full
        self.delayed = full and episodes[0].inputs_in_flight.size > 0
        self.xs = np.empty((B, K + 1, n))
        self.xs[:, 0] = [episode.x for episode in episodes]
        self.us = np.empty((B, K, m))
        self.applied = np.empty((B, K, m)) if self.delayed else None
        self.legacy_u = np.empty((B, K, m))
        self.h_up = np.empty((B, K))
        self.h_lo = np.empty((B, K))
        self.stop = np.empty((B, K))
        self.ftime = np.empty((B, K))
        self.feasible = np.empty((B, K), dtype=bool)
        self.intervened = np.empty((B, K), dtype=bool) if full else None
        self.status = np.empty((B, K), dtype=STATUS_DTYPE) if full else None

    def add(self, k: int, step: BatchStep) -> None:
        """Store step ``k`` of every episode."""
        self.legacy_u[:, k] = step.u_legacy
        self.us[:, k] = step.u
        if self.delayed:
            self.applied[:, k] = step.u_applied
        self.xs[:, k + 1] = step.x_next
        self.h_up[:, k] = step.h_up
        self.h_lo[:, k] = step.h_lo
        self.stop[:, k] = step.stopping_time
        self.ftime[:, k] = step.filter_time
        self.feasible[:, k] = step.feasible
        if self.full:
            self.intervened[:, k] = step.intervened
            self.status[:, k] = step.status

    def trajectory(
        self,
        i: int,
        system: LinearSystem,
        loop: ClosedLoop,
        schedule: PreviewSchedule,
        dt: float,
    ) -> Trajectory:
        """The :class:`Trajectory` of episode ``i`` (``loop``, on ``schedule``)."""
        us = self.us[i]
        if self.full:
            applied = self.applied[i] if self.delayed else us
            columns = (
                self.h_up[i],
                self.h_lo[i],
                self.stop[i],
                self.intervened[i],
                self.feasible[i],
                self.status[i],
                self.ftime[i],
            )
        else:
            applied = None
            columns = (self.h_up[i], self.h_lo[i], self.stop[i], None, self.feasible[i], None)
            columns += (self.ftime[i],)
        return _assemble(
            system, loop.bound, schedule, dt, self.xs[i], us, self.legacy_u[i], applied, columns
        )


#: The :class:`Trajectory` columns a ``record="metrics"`` run keeps (the others are None): what
#: :func:`experiments.metrics.trajectory_metrics` and the lane-keeping record read.
METRIC_COLUMNS = (
    "t",
    "x",
    "y",
    "u",
    "u_legacy",
    "u_nominal",
    "h_up",
    "h_lo",
    "stopping_time",
    "feasible",
    "filter_time",
    "d",
)


class _MetricRecorder(_Recorder):
    """A :class:`_Recorder` that keeps only :data:`METRIC_COLUMNS`, each written in place into
    a preallocated array as the run steps: no Python object outlives its step (the full
    recorder keeps a tuple of seven filter fields per step until the end) and no status
    strings (16 characters, 64 bytes a step) are made.

    Per step it holds ``8 (n + 2 m + 4) + 1`` bytes (states, input, legacy input, ``h_up``,
    ``h_lo``, stopping time, filter time, feasibility), then ``8 (2 + m)`` more for ``t``,
    ``y`` and ``u_nominal`` when the trajectory is assembled. The states stay: the output
    ``y = C x`` is taken from them by the same matrix product as the full record (so every
    metric is the same to the last bit), and the departure warning of a run that leaves the
    band solves its LPs from them. The sums, medians and percentiles of the metrics are taken
    over the kept columns by the same numpy calls as for a full record, not accumulated: a
    running sum would round differently from numpy's pairwise summation.
    """

    __slots__ = ("ftime", "h_lo", "h_up", "ok", "stop")

    def __init__(self, loop: ClosedLoop, K: int) -> None:
        super().__init__(loop, K)
        self.applied = None  # not a metric column
        self.h_up = np.full(K, math.nan)
        self.h_lo = np.full(K, math.nan)
        self.stop = np.full(K, math.nan)
        self.ftime = np.full(K, math.nan)
        self.ok = np.ones(K, dtype=bool)

    def add(self, k: int, record: StepRecord) -> None:
        """Store the metric columns of step ``k``."""
        self.legacy_u[k] = record.u_legacy
        self.us[k] = record.u
        self.xs[k + 1] = record.x_next
        result = record.result
        if result is not None:
            self.h_up[k] = _as_column_float(result.h_up)
            self.h_lo[k] = _as_column_float(result.h_lo)
            self.stop[k] = _as_column_float(result.stopping_time)
            self.ftime[k] = _as_column_float(result.solve_time)
            self.ok[k] = bool(result.feasible)

    def filter_columns(self, K: int) -> tuple:
        return self.h_up, self.h_lo, self.stop, None, self.ok, None, self.ftime


def _as_column_float(value: Any) -> float:
    """``value`` as ``np.array([value], dtype=float)`` stores it (None: NaN)."""
    return math.nan if value is None else value


_RECORDERS: dict[str, type[_Recorder]] = {"full": _Recorder, "metrics": _MetricRecorder}
