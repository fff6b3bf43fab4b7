"""One step of the sampled-data closed loop, shared by :func:`prevlane.sim.simulate` and the
highway-env environment (:class:`prevlane.envs.LaneKeepingEnv`).

At control instant ``t_k`` a :class:`ClosedLoop` takes the legacy input (from its legacy
controller, or given to :meth:`ClosedLoop.step`), checks it, lets the safety filter modify it
(or clips it to the input bound without a filter), advances the plant exactly over one period
(:class:`prevlane.sim.ExactStepper`: input held, disturbance linear between the instants of
the :class:`~prevlane.schedule.PreviewSchedule`) and moves to the preview of ``t_{k+1}``. The
runner and the environment both step this object, so an episode of the environment driven by
the runner's inputs is the runner's trajectory to rounding, and a change to the loop is made
here once.

Two options model what a real controller has (issue 12, ``docs/limited_preview.md``):

* an **input delay** ``tau_d = q dt``: the input chosen at ``t_k`` acts on
  ``[t_k + q dt, t_k + (q + 1) dt)``. The loop keeps the ``q`` inputs in flight (sent, not yet
  applied; oldest first) and advances the plant with the oldest. A barrier with an
  ``inputs_in_flight`` attribute (:class:`prevlane.limited.LimitedPreviewCBF`) is given them
  before each filter step, so it predicts from ``t_k + tau_d``; any other barrier filters as if
  its input acted at once (delay-unaware);
* **observed previews**: the previews the legacy controller and the filter see may differ from
  the disturbance the plant gets (:class:`prevlane.preview_error.PreviewErrorSchedule`: a preview
  off by a bounded error). The plant always gets the true disturbance of ``schedule``.

Left at their defaults (no delay, the plant's own previews) the loop is the plain one, step for
step the same arithmetic.

:class:`BatchClosedLoop` steps ``B`` such loops in lockstep (:func:`prevlane.sim.simulate_batch`):
each episode is a :class:`ClosedLoop`, and one call advances the plants of all of them.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from prevlane._validation import (
    array_rows,
    finite_vector,
    nonnegative_float,
    positive_float,
    positive_vector,
)
from prevlane.batch_path import BatchStep, VectorPath
from prevlane.errors import (
    ConfigurationError,
    NonFiniteError,
    PrevlaneRuntimeError,
    ShapeError,
)
from prevlane.schedule import PreviewSchedule

if TYPE_CHECKING:
    from prevlane.filter import FilterResult, SafetyFilter
    from prevlane.preview import Preview
    from prevlane.sim import ExactStepper, LegacyController
    from prevlane.system import LinearSystem

__all__ = [
    "DELAY_RTOL",
    "PERIOD_RTOL",
    "BatchClosedLoop",
    "ClosedLoop",
    "StepRecord",
    "check_filter",
    "check_filter_delay",
    "check_filter_period",
    "delay_steps",
]

#: A barrier's ``period`` matches the loop's ``dt`` when they differ by at most this, relative.
PERIOD_RTOL = 1e-12
#: ``input_delay / dt`` within this relative distance of an integer counts as a whole number of
#: periods (the tolerance of :class:`prevlane.limited.LimitedPreviewCBF`).
DELAY_RTOL = 1e-9

_FLOAT = np.dtype(float)


@dataclass(slots=True, eq=False)
class StepRecord:
    """What one :meth:`ClosedLoop.step` did; ``n`` states, ``m`` inputs.

    ``k``: index of the step; ``t``: its time ``t_k`` (s); ``x`` (n,): the state at ``t_k``
    (what the filter saw); ``u_legacy`` (m,): the legacy input as given (not copied); ``u``
    (m,): the input chosen at ``t_k`` (the filter's, or the clipped legacy input), which acts on
    ``[t_k + tau_d, t_k + tau_d + dt)``; ``x_next`` (n,): the state at ``t_k + dt``; ``result``:
    the filter's :class:`~prevlane.filter.FilterResult`, None without a filter; ``u_applied``
    (m,): the input held over ``[t_k, t_k + dt)``, chosen ``tau_d`` earlier (the same object as
    ``u`` without a delay). A plain record (slots, no validation): one is made at every step.
    """

    k: int
    t: float
    x: np.ndarray
    u_legacy: np.ndarray
    u: np.ndarray
    x_next: np.ndarray
    result: FilterResult | None
    u_applied: np.ndarray


def delay_steps(input_delay: Any, dt: float, name: str = "input_delay") -> int:
    """The number ``q`` of control periods ``dt`` (s) in ``input_delay`` (s): a real number
    ``>= 0`` that is a whole multiple of ``dt`` (to :data:`DELAY_RTOL`), else
    :class:`~prevlane.errors.ConfigurationError` naming ``name``."""
    delay = nonnegative_float(name, input_delay, unit="s")
    ratio = delay / dt
    q = round(ratio)
    if abs(q - ratio) > DELAY_RTOL * max(1.0, ratio):
        raise ConfigurationError(
            f"{name} must be 0 or a whole multiple of the control period dt ({dt:g} s), got "
            f"{delay:g} s ({ratio:.6g} periods)",
            field=name,
        )
    return int(q)


def check_filter_period(safety_filter: Any, dt: float) -> None:
    """Raise :class:`~prevlane.errors.ConfigurationError` unless every ``period`` (s) that
    ``safety_filter`` or its barrier declares equals the control period ``dt`` (s) to
    :data:`PERIOD_RTOL`: such a barrier predicts one input held for its period."""
    for owner in (safety_filter, safety_filter.barrier):
        period = getattr(owner, "period", None)
        if period is None:
            continue
        name = f"{type(owner).__name__}.period"
        period = positive_float(name, period)
        if abs(period - dt) > PERIOD_RTOL * dt:
            raise ConfigurationError(
                f"{name} ({period} s) must equal the loop's control period dt ({dt} s): a "
                f"barrier built with period = {period} s predicts one input held that long, so "
                f"its guarantee does not hold at the instants of a loop with control period "
                f"dt = {dt} s; build it with period = dt"
            )


def check_filter(safety_filter: Any, system: LinearSystem, dt: float) -> None:
    """Raise :class:`~prevlane.errors.ConfigurationError` unless ``safety_filter`` is a filter
    (``step`` and ``barrier``) whose barrier is built on this ``system`` instance, for the
    control period ``dt`` (s) (:func:`check_filter_period`)."""
    if not (hasattr(safety_filter, "step") and hasattr(safety_filter, "barrier")):
        raise ConfigurationError(
            f"safety_filter must be a SafetyFilter (wrap a barrier as SafetyFilter(barrier)), "
            f"got {type(safety_filter).__name__}"
        )
    if safety_filter.barrier.system is not system:
        raise ConfigurationError("safety_filter must be built on the same LinearSystem instance")
    check_filter_period(safety_filter, dt)


def check_filter_delay(safety_filter: Any, q: int, dt: float) -> None:
    """Raise :class:`~prevlane.errors.ConfigurationError` if the barrier of ``safety_filter``
    declares an ``input_delay`` (s) other than the loop's ``q`` periods of ``dt`` (s): it would
    predict from the wrong instant. A barrier that declares none is delay-unaware and allowed."""
    declared = getattr(safety_filter.barrier, "input_delay", None)
    if declared is None:
        return
    declared = float(declared)
    if abs(declared - q * dt) > PERIOD_RTOL * max(dt, declared):
        raise ConfigurationError(
            f"{type(safety_filter.barrier).__name__}.input_delay ({declared:g} s) must equal the "
            f"loop's input_delay ({q * dt:g} s): the barrier predicts from t + input_delay "
            f"under the inputs in flight",
            field="input_delay",
        )


def _flight_queue(q: int, m: int, values: Any) -> deque:
    """The ``q`` inputs in flight at the start as a queue of (m,) arrays, oldest first."""
    if values is None:
        return deque(np.zeros(m) for _ in range(q))
    meaning = f"the {q} inputs in flight at t_0, oldest first"
    try:
        flat = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        flat = values  # finite_vector names the bad value
    flat = finite_vector("inputs_in_flight0", flat, q * m, meaning)
    return deque(row.copy() for row in flat.reshape(q, m))


def _check_observed(observed: Any, schedule: PreviewSchedule) -> None:
    """Raise :class:`~prevlane.errors.ConfigurationError` unless ``observed`` gives previews at
    the schedule's control instants."""
    if not callable(getattr(observed, "preview", None)):
        raise ConfigurationError(
            f"observed must give previews (a PreviewErrorSchedule or PreviewSchedule), got "
            f"{type(observed).__name__}",
            field="observed",
        )
    dt, n = getattr(observed, "dt", None), getattr(observed, "n_steps", None)
    if dt is None or abs(dt - schedule.dt) > PERIOD_RTOL * schedule.dt or n != schedule.n_steps:
        raise ConfigurationError(
            f"observed must have the schedule's dt ({schedule.dt} s) and n_steps "
            f"({schedule.n_steps}), got dt = {dt}, n_steps = {n}",
            field="observed",
        )


class ClosedLoop:
    """The closed loop of one episode, stepped one control period at a time.

    Parameters
    ----------
    stepper : the plant over one period, a :class:`prevlane.sim.ExactStepper` (its ``system``
        has ``n`` states, ``m`` inputs, ``l`` disturbances; its ``dt`` is the control period, s).
    schedule : the disturbance previews at the instants ``t_k = t0 + k dt``,
        ``k = 0 .. n_steps``, a :class:`~prevlane.schedule.PreviewSchedule` with the same ``dt``
        and ``l`` values per time; the episode has ``schedule.n_steps`` steps.
    x0 : the state at ``t_0`` (n,), finite.
    legacy : ``legacy(t, x, preview) -> u`` (m,), asked by :meth:`step` when it gets no input;
        None: every input is given to :meth:`step` (the environment's action).
    safety_filter : a :class:`~prevlane.filter.SafetyFilter` on ``stepper.system`` (the same
        instance) whose barrier, if it has a ``period``, was built for ``dt``; None: the legacy
        input is clipped to ``u_max``.
    u_max : input bound, scalar or (m,), > 0, that clips the legacy input without a filter (a
        filter bounds its input itself); default: the filter's bound, else none.
    source : who gives the legacy input, for the error messages (``"the policy"`` in the
        environment).
    input_delay : ``tau_d`` (s), 0 (default) or a whole multiple ``q dt`` of the period: the input
        chosen at ``t_k`` acts on ``[t_k + tau_d, t_k + tau_d + dt)``. A barrier that declares an
        ``input_delay`` must declare this one; one with an ``inputs_in_flight`` attribute is
        given the inputs in flight (oldest first, (q,) for one input, else (q, m)) before each
        filter step.
    inputs_in_flight0 : the ``q`` inputs in flight at ``t_0``, oldest first ((q,) for one
        input, or (q, m)), finite: what acts on ``[t_0, t_0 + tau_d)``; default zeros (no
        input before the episode). Only with a delay.
    observed : the previews the legacy controller and the filter see, an object with
        ``preview(k) -> Preview`` for ``k = 0 .. n_steps``, ``dt`` and ``n_steps`` equal to the
        schedule's (a :class:`prevlane.preview_error.PreviewErrorSchedule`); default the
        schedule's own previews. The plant always gets ``schedule``'s disturbance.

    Bad inputs raise :class:`~prevlane.errors.ConfigurationError` (or a subclass) here, before
    any step. The state ``x``, step index ``k``, time ``t`` and ``preview`` are those of the
    current instant; :meth:`step` advances them by one period.

    Batches
    -------
    This class is one episode (``x`` is (n,)). :class:`BatchClosedLoop` steps ``B`` of them in
    lockstep: each episode is a :class:`ClosedLoop` (this class, unchanged: its checks, filter
    or clip, delay and previews) whose stepper only collects ``[x, u, d_k, d_{k+1}]``, and the
    batch advances the plant of all ``B`` with one matrix product.
    """

    __slots__ = (
        "_advance",
        "_barrier",
        "_bound",
        "_d",
        "_d_now",
        "_filter_step",
        "_flight",
        "_input_shape",
        "_k",
        "_legacy",
        "_n_steps",
        "_observed",
        "_preview",
        "_preview_at",
        "_safety_filter",
        "_scalar_bound",
        "_schedule",
        "_set_flight",
        "_source",
        "_times",
        "_x",
    )

    def __init__(
        self,
        stepper: ExactStepper,
        schedule: PreviewSchedule,
        x0: Any,
        *,
        legacy: LegacyController | None = None,
        safety_filter: SafetyFilter | None = None,
        u_max: Any = None,
        source: str = "the legacy controller",
        input_delay: Any = 0.0,
        inputs_in_flight0: Any = None,
        observed: Any = None,
    ) -> None:
        system = stepper.system
        n, m, nd = system.n_states, system.n_inputs, system.n_disturbances
        dt = stepper.dt
        if not isinstance(schedule, PreviewSchedule):
            raise ConfigurationError(
                f"schedule must be a prevlane.schedule.PreviewSchedule, got "
                f"{type(schedule).__name__}"
            )
        if abs(schedule.dt - dt) > PERIOD_RTOL * dt:
            raise ConfigurationError(
                f"schedule.dt ({schedule.dt} s) must equal the stepper's control period dt ({dt} s)"
            )
        if schedule.at_steps.shape[1] != nd:
            raise ShapeError(
                f"the disturbance gives {schedule.at_steps.shape[1]} value(s) per time but Bd "
                f"has {nd} column(s)"
            )
        x = finite_vector("x0", x0, n, "the initial state")
        if legacy is not None and not callable(legacy):
            raise ConfigurationError(
                f"legacy must be a callable legacy(t, x, preview) -> u, got {type(legacy).__name__}"
            )
        if safety_filter is not None:
            check_filter(safety_filter, system, dt)
        if u_max is None and safety_filter is not None:
            bound = safety_filter.barrier.u_max
        elif u_max is None:
            bound = np.full(m, np.inf)
        else:
            bound = positive_vector("u_max", u_max, m)
        q = delay_steps(input_delay, dt)
        if safety_filter is not None:
            check_filter_delay(safety_filter, q, dt)
        self._flight = _flight_queue(q, m, inputs_in_flight0) if q else None
        self._barrier = None if safety_filter is None else safety_filter.barrier
        self._set_flight = q > 0 and hasattr(self._barrier, "inputs_in_flight")
        self._schedule = schedule
        self._observed = observed
        self._safety_filter = safety_filter
        if observed is None:
            observed = schedule
        else:
            _check_observed(observed, schedule)
        self._legacy = legacy
        self._source = source
        self._bound = bound
        self._scalar_bound = float(bound[0]) if m == 1 else None
        self._input_shape = (m,)
        self._filter_step = None if safety_filter is None else safety_filter.step
        self._advance = stepper.step
        self._n_steps = schedule.n_steps
        self._times = schedule.step_times.tolist()
        self._d = schedule.at_steps
        self._d_now = schedule.at_steps[0]
        self._preview_at = observed.preview
        self._k = 0
        self._x = x
        self._preview = observed.preview(0)

    @property
    def k(self) -> int:
        """Index of the current instant, ``0 .. n_steps``."""
        return self._k

    @property
    def t(self) -> float:
        """Time of the current instant ``t_k`` (s)."""
        return self._times[self._k]

    @property
    def x(self) -> np.ndarray:
        """State at the current instant (n,); a new array after each step, never changed."""
        return self._x

    @property
    def preview(self) -> Preview:
        """Disturbance preview at the current instant."""
        return self._preview

    @property
    def n_steps(self) -> int:
        """Steps of the episode (the schedule's)."""
        return self._n_steps

    @property
    def done(self) -> bool:
        """True once all ``n_steps`` steps are taken."""
        return self._k >= self._n_steps

    @property
    def bound(self) -> np.ndarray:
        """The input bound (m,), infinite entries where there is none. Without a filter the
        applied input is the legacy input clipped to it; a filter bounds its input itself."""
        return self._bound

    def step(self, u_legacy: Any = None) -> StepRecord:
        """Take one control period from the current instant and return its :class:`StepRecord`.

        ``u_legacy`` (m,): the legacy input; None asks the legacy controller
        ``legacy(t_k, x, preview)``. It must be ``m`` finite numbers (else
        :class:`~prevlane.errors.ShapeError` or :class:`~prevlane.errors.NonFiniteError`
        naming the step, and nothing advances). The filter's input, or without a filter the
        legacy input clipped to the bound, is held while the plant advances to ``t_{k+1}``,
        whose state and preview become the current ones.
        """
        k = self._k
        if k >= self._n_steps:
            raise PrevlaneRuntimeError(f"the closed loop has taken all its {self._n_steps} steps")
        x = self._x
        preview = self._preview
        t = self._times[k]
        if u_legacy is None:
            legacy = self._legacy
            if legacy is None:
                raise ShapeError(
                    f"{self._source} gave no input (None) at t = {t:.6g} s (step {k}) and the "
                    f"loop has no legacy controller to ask; give an input of shape "
                    f"{self._input_shape}"
                )
            u_legacy = legacy(t, x, preview)
        if type(u_legacy) is np.ndarray and u_legacy.dtype is _FLOAT and u_legacy.ndim == 1:
            raw = u_legacy  # the usual legacy output, which np.asarray would return as is
        else:
            raw = self._as_input(u_legacy)
        if raw.shape != self._input_shape:
            raise ShapeError(
                f"{self._source} returned an input of shape {raw.shape}; it must have shape "
                f"{self._input_shape}"
            )
        b = self._scalar_bound
        if b is not None:  # one input: a float, which the filter takes as is
            value = float(raw[0])
            finite = math.isfinite(value)
        else:
            value = raw
            finite = bool(np.isfinite(raw).all())
        if not finite:
            raise NonFiniteError(
                f"{self._source} returned a non-finite input at t = {t:.6g} s (step {k}): "
                f"{raw.tolist()}"
            )
        filter_step = self._filter_step
        flight = self._flight
        if filter_step is not None:
            if self._set_flight:  # a delay-aware barrier predicts from t_k + tau_d
                self._barrier.inputs_in_flight = self._flight_values()
            result = filter_step(x, preview, value)
            u = result.u
        elif b is not None:
            result = None
            u = np.array((-b if value < -b else b if value > b else value,))
        else:
            result = None
            u = np.clip(raw, -self._bound, self._bound)
        if flight is None:
            applied = u
        else:  # the oldest input in flight acts now; the one just chosen joins the queue
            applied = flight.popleft()
            flight.append(u)
        d_next = self._d[k + 1]
        x_next = self._advance(x, applied, self._d_now, d_next)
        self._k = k + 1
        self._x = x_next
        self._d_now = d_next
        self._preview = self._preview_at(k + 1)
        return StepRecord(
            k=k, t=t, x=x, u_legacy=raw, u=u, x_next=x_next, result=result, u_applied=applied
        )

    def _jump(self, k: int, x: np.ndarray) -> None:
        """Move to step ``k`` with state ``x`` (n,): the batch's vectorised path
        (:meth:`BatchClosedLoop.step_arrays`) steps its episodes' states without them and sets
        them here when they are read (an episode there has no input delay)."""
        self._k = k
        self._x = x
        self._d_now = self._d[k]
        self._preview = self._preview_at(k)

    @property
    def inputs_in_flight(self) -> np.ndarray:
        """The inputs sent and not yet applied, oldest first: (q,) for one input, else (q, m)
        (a new array; empty without a delay)."""
        if self._flight is None:
            return np.zeros(0 if self._input_shape == (1,) else (0,) + self._input_shape)
        return self._flight_values()

    def _flight_values(self) -> np.ndarray:
        values = np.array(self._flight)
        return values.reshape(-1) if values.shape[1] == 1 else values

    def _as_input(self, u_legacy: Any) -> np.ndarray:
        """``u_legacy`` as a float vector, or :class:`~prevlane.errors.ShapeError`."""
        try:
            return np.asarray(u_legacy, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise ShapeError(
                f"{self._source} returned {u_legacy!r}, not an input of shape {self._input_shape}"
            ) from exc


class _RowStepper:
    """The plant step of episode ``row`` of a :class:`BatchClosedLoop`, with the interface of
    :class:`prevlane.sim.ExactStepper` (``system``, ``dt``, ``step``).

    ``step(x, u, d_now, d_next)`` writes ``[x; u; d_now; d_next]`` (n + m + 2 l,) into row
    ``row`` of the batch's step inputs and returns row ``row`` of the batch's next states, which
    :meth:`BatchClosedLoop.step` fills (one call for all rows) once every episode has chosen its
    input. Only the batch steps the episode that holds it.
    """

    __slots__ = ("_batch", "_row", "dt", "system")

    def __init__(self, batch: BatchClosedLoop, row: int, stepper: ExactStepper) -> None:
        self._batch = batch
        self._row = row
        self.system = stepper.system
        self.dt = stepper.dt

    def step(
        self, x: np.ndarray, u: np.ndarray, d_now: np.ndarray, d_next: np.ndarray
    ) -> np.ndarray:
        batch = self._batch
        np.concatenate((x, u, d_now, d_next), out=batch._inputs[self._row])
        return batch._x_next[self._row]


def _per_episode(name: str, value: Any, B: int, meaning: str) -> list[Any]:
    """``value`` as a list of ``B`` per-episode entries: a list or tuple of ``B`` entries as
    given, anything else (None, a callable, a scalar) the same for every episode."""
    if isinstance(value, list | tuple):
        if len(value) != B:
            raise ShapeError(
                f"{name} must be one value shared by the batch or {B} values (one per "
                f"episode: {meaning}), got {len(value)}",
                field=name,
            )
        return list(value)
    return [value] * B


def _name_episode(exc: ConfigurationError, i: int) -> ConfigurationError:
    """``exc`` again (its class where it takes a message and a field), its message prefixed
    with the episode ``i`` it concerns."""
    message = f"episode {i}: {exc}"
    try:
        return type(exc)(message, field=exc.field)
    except TypeError:
        return ConfigurationError(message, field=exc.field)


class BatchClosedLoop:
    """``B`` episodes of :class:`ClosedLoop` with the same plant and control period stepped in
    lockstep; the plants of all ``B`` advance with one numpy call per step.

    Episode ``i`` is the :class:`ClosedLoop` ``episodes[i]``: the legacy input, its checks, the
    filter (or clip), the inputs in flight and the previews are that class's, row by row; its
    stepper collects the row ``z_i = [x_i; u_i; d_i(t_k); d_i(t_{k+1})]`` (n + m + 2 l,) and
    :meth:`step` computes every ``x_i(t_{k+1}) = S z_i`` in one call, ``matmul(S, Z[:, :,
    None])`` (Z (B, n + m + 2 l), ``S = [Phi, Gu, Gd - Gs, Gs]`` (n, n + m + 2 l), the
    ``stacked`` matrix of the :class:`~prevlane.sim.ExactStepper`): numpy evaluates it as one
    matrix-vector product per row, the very product of ``ExactStepper.step``, so a batched
    episode is its episode alone bit for bit (a matrix-matrix product ``Z S^T`` would round
    differently, and a filter near its bound can amplify that rounding). With ``B = 1``, or a
    stepper without a ``stacked`` matrix (a plant that is not one linear map of ``z``), every
    episode keeps ``stepper`` itself and steps its own plant: with ``B = 1`` the batch is the
    :class:`ClosedLoop`, bit for bit.

    Parameters
    ----------
    stepper : the plant over one period shared by the batch (:class:`prevlane.sim.ExactStepper`,
        ``n`` states, ``m`` inputs, ``l`` disturbances, period ``dt`` s).
    schedules : ``B >= 1`` :class:`~prevlane.schedule.PreviewSchedule`, one per episode, with
        ``dt`` and the same ``n_steps`` (their roads, times and preview grids may differ).
    x0 : the initial states (B, n), finite.
    legacy, safety_filters, u_max, inputs_in_flight0, observed : as :class:`ClosedLoop`'s
        ``legacy``, ``safety_filter``, ``u_max``, ``inputs_in_flight0`` and ``observed``, either
        one value for every episode or a list (or tuple) of ``B`` values, one per episode (a
        list or tuple is always read per episode: give a value shared by the batch that is a
        sequence itself, such as the inputs in flight, as a numpy array). A filter keeps state
        between steps (its warm start, a delay-aware barrier's inputs in
        flight), so a filter is given per episode, each built on ``stepper.system``. A bound
        shared by the batch is a scalar; give a vector bound as a list of ``B`` (m,) values.
    source, input_delay : as :class:`ClosedLoop`'s, the same for every episode.

    A bad argument raises the :class:`~prevlane.errors.ConfigurationError` (or subclass) of
    :class:`ClosedLoop` with the episode it concerns named (``episode 2: x0 must ...``), before
    any step.
    """

    __slots__ = (
        "_broken",
        "_delay",
        "_episodes",
        "_inputs",
        "_n_steps",
        "_product",
        "_row_n_steps",
        "_row_n_steps_min",
        "_source",
        "_stepper",
        "_synced",
        "_vector",
        "_vector_built",
        "_vstate",
        "_x_next",
    )

    def __init__(
        self,
        stepper: ExactStepper,
        schedules: Any,
        x0: Any,
        *,
        legacy: Any = None,
        safety_filters: Any = None,
        u_max: Any = None,
        source: str = "the legacy controller",
        input_delay: Any = 0.0,
        inputs_in_flight0: Any = None,
        observed: Any = None,
    ) -> None:
        if isinstance(schedules, PreviewSchedule) or not isinstance(schedules, list | tuple):
            raise ConfigurationError(
                f"schedules must be a list of PreviewSchedule, one per episode, got "
                f"{type(schedules).__name__}",
                field="schedules",
            )
        B = len(schedules)
        if B < 1:
            raise ShapeError("schedules must hold at least one episode, got 0", field="schedules")
        system = stepper.system
        n, m, nd = system.n_states, system.n_inputs, system.n_disturbances
        states = array_rows("x0", x0, B, n, f"the {B} initial states").copy()
        per_episode = {
            "legacy": _per_episode("legacy", legacy, B, "legacy(t, x, preview) -> u"),
            "safety_filter": _per_episode(
                "safety_filters", safety_filters, B, "a SafetyFilter or None"
            ),
            "u_max": _per_episode("u_max", u_max, B, "a bound, scalar or (m,), or None"),
            "inputs_in_flight0": _per_episode(
                "inputs_in_flight0", inputs_in_flight0, B, "the inputs in flight at t_0"
            ),
            "observed": _per_episode("observed", observed, B, "the observed previews or None"),
        }
        filters = [f for f in per_episode["safety_filter"] if f is not None]
        if B > 1 and len({id(f) for f in filters}) < len(filters):
            raise ConfigurationError(
                "safety_filters must be one filter per episode, not one object shared by "
                "several episodes: a filter keeps state between steps",
                field="safety_filters",
            )
        n_steps = {getattr(s, "n_steps", None) for s in schedules}
        if len(n_steps) > 1:
            raise ConfigurationError(
                f"schedules must all have the same n_steps (the episodes step in lockstep), "
                f"got {sorted(n_steps, key=str)}",
                field="schedules",
            )
        stacked = getattr(stepper, "stacked", None)
        shared = B > 1 and stacked is not None
        self._inputs = np.empty((B, n + m + 2 * nd))
        self._x_next = states
        self._product = stacked if shared else None
        self._source = source
        self._stepper = stepper
        self._delay = input_delay
        self._broken: str | None = None
        episodes = []
        for i in range(B):
            own = _RowStepper(self, i, stepper) if shared else stepper
            try:
                episodes.append(
                    ClosedLoop(
                        own,
                        schedules[i],
                        states[i],
                        source=source,
                        input_delay=input_delay,
                        **{key: values[i] for key, values in per_episode.items()},
                    )
                )
            except ConfigurationError as exc:
                if B == 1:  # the batch of one is the ClosedLoop, with its messages
                    raise
                raise _name_episode(exc, i) from exc
        self._episodes = episodes
        self._n_steps = episodes[0].n_steps
        self._vector: VectorPath | None = None
        self._vector_built = False  # built at the first step_arrays (and after a restart)
        # (steps, X) of the vectorised path: steps one int (lockstep) or (B,) ints
        self._vstate: tuple[Any, np.ndarray] | None = None
        self._synced = True

    @property
    def episodes(self) -> tuple[ClosedLoop, ...]:
        """The ``B`` episodes, each a :class:`ClosedLoop` (read their ``x``, ``k``, ``preview``;
        step them only through :meth:`step` or :meth:`step_arrays`)."""
        self._sync()
        return tuple(self._episodes)

    def _sync(self) -> None:
        """Give the episodes the state of the vectorised path, which steps without them."""
        if not self._synced:
            steps, X = self._vstate  # type: ignore[misc]
            at = [steps] * len(X) if isinstance(steps, int) else steps.tolist()
            for i, (episode, k) in enumerate(zip(self._episodes, at, strict=True)):
                if episode.k != k:
                    episode._jump(k, X[i])
            self._synced = True

    def _episodes_lead(self) -> None:
        """The episodes are about to step one by one (or be replaced): they hold the state."""
        self._sync()
        self._vstate = None

    def restart(self, i: int, schedule: PreviewSchedule, x0: Any, **options: Any) -> ClosedLoop:
        """Replace episode ``i`` by a new one from ``x0`` (n,) on ``schedule`` (any
        ``n_steps``; ``dt`` the batch's), with ``options`` of :class:`ClosedLoop` (``legacy``,
        ``safety_filter``, ``u_max``, ``inputs_in_flight0``, ``observed``; the batch's
        ``source`` and ``input_delay``); returns it. The other episodes go on where they are
        (a vector environment resets one episode when it ends): afterwards the episodes may be
        at different steps, which :meth:`step` with ``active`` and :meth:`step_arrays` take."""
        if (
            isinstance(i, bool)
            or not isinstance(i, int | np.integer)
            or not 0 <= i < len(self._episodes)
        ):
            raise ConfigurationError(
                f"i must be an episode index 0 .. {len(self._episodes) - 1}, got {i!r}", field="i"
            )
        i = int(i)
        own = self._stepper if self._product is None else _RowStepper(self, i, self._stepper)
        episode = ClosedLoop(
            own, schedule, x0, source=self._source, input_delay=self._delay, **options
        )
        path = self._vector if self._vector_built else None
        if path is not None and self._vstate is not None and path.replace(i, episode):
            steps, X = self._vstate  # new arrays: the steps returned keep theirs
            if isinstance(steps, int):
                steps = np.full(len(X), steps, dtype=np.intp)
            else:
                steps = steps.copy()
            X = X.copy()
            steps[i], X[i] = 0, episode.x
            self._vstate = (steps, X)
            self._row_n_steps[i] = episode.n_steps
            self._row_n_steps_min = int(self._row_n_steps.min())
            self._episodes[i] = episode
            return episode
        self._episodes_lead()
        self._episodes[i] = episode
        self._vector_built = False
        return episode

    @property
    def size(self) -> int:
        """``B``, the number of episodes."""
        return len(self._episodes)

    @property
    def k(self) -> int:
        """Index of the current instant, ``0 .. n_steps``, shared by the episodes (in lockstep;
        after :meth:`restart` or a step of some episodes, ask each episode)."""
        if self._vstate is not None and isinstance(self._vstate[0], int):
            return self._vstate[0]
        steps = (
            set(self._vstate[0].tolist())
            if self._vstate is not None
            else {episode.k for episode in self._episodes}
        )
        if len(steps) > 1:
            raise PrevlaneRuntimeError(
                f"the episodes are at different steps {sorted(steps)}: read episodes[i].k"
            )
        return steps.pop()

    @property
    def n_steps(self) -> int:
        """Steps of every episode as built (an episode of :meth:`restart` has its own)."""
        return self._n_steps

    @property
    def done(self) -> bool:
        """True once every episode has taken all its steps."""
        self._sync()
        return all(episode.done for episode in self._episodes)

    @property
    def x(self) -> np.ndarray:
        """The states of the episodes at their current instants (B, n), a new array."""
        if self._vstate is not None:
            return self._vstate[1].copy()
        return np.stack([episode.x for episode in self._episodes])

    @property
    def vectorised(self) -> bool:
        """True if :meth:`step_arrays` takes the vectorised path (:mod:`prevlane.batch_path`):
        every episode qualifies."""
        if not self._vector_built:
            self._build_vector()
        return self._vector is not None

    def samples(self, steps: np.ndarray) -> np.ndarray:
        """The disturbance samples ``d(t_k)`` (B, l) of each episode at its step ``steps``
        (B,), from the vectorised path's tables (only where :attr:`vectorised`)."""
        if not self.vectorised:
            raise PrevlaneRuntimeError(
                "samples() reads the vectorised path, which this batch has not"
            )
        return self._vector.samples(steps)  # type: ignore[union-attr]

    def _build_vector(self) -> None:
        self._episodes_lead()
        self._vector = VectorPath.build(self._stepper, self._episodes)
        self._vector_built = True
        self._row_n_steps = np.array([episode.n_steps for episode in self._episodes])
        self._row_n_steps_min = int(self._row_n_steps.min())

    def step_arrays(self, u_legacy: Any = None, active: Any = None) -> BatchStep:
        """:meth:`step` of every episode (or of the ``active`` ones), returned as arrays (a
        :class:`BatchStep`).

        Where every episode qualifies (:mod:`prevlane.batch_path`: the exact plant without a
        delay, its own previews on one grid, a linear legacy controller or given inputs, the
        ``prev`` filter) the batch takes the vectorised path: the legacy inputs, the filter and
        the plants of all episodes in one call each, the same numbers as :meth:`step` bit for
        bit; otherwise it steps the episodes one by one and collects their records. The
        episodes may be at different steps. ``u_legacy``, ``active`` and the errors are
        :meth:`step`'s.
        """
        if self._broken is not None:
            raise PrevlaneRuntimeError(self._broken)
        if not self._vector_built:
            self._build_vector()
        path = self._vector
        if path is not None:
            if self._vstate is None:
                at = {episode.k for episode in self._episodes}
                self._vstate = (
                    at.pop()
                    if len(at) == 1
                    else np.array([episode.k for episode in self._episodes], dtype=np.intp),
                    np.stack([episode.x for episode in self._episodes]),
                )
            steps, X = self._vstate
            mask = self._as_mask(active)
            if mask is None and isinstance(steps, int):  # lockstep, every episode
                stepping: Any = steps
                ended = steps >= self._row_n_steps_min
            else:
                if isinstance(steps, int):
                    steps = np.full(len(X), steps, dtype=np.intp)
                stepping = steps if mask is None else np.where(mask, steps, -1)
                ended = bool(np.any(stepping >= self._row_n_steps))
            if ended:
                path = None  # step() says which episode has taken all its steps
            elif u_legacy is None:
                lockstep = isinstance(stepping, int)
                inputs = path.legacy_inputs(stepping if lockstep else np.maximum(stepping, 0), X)
                finite = np.isfinite(inputs if lockstep else inputs[stepping >= 0])
                if not finite.all():  # NaN also for an episode without a controller
                    path = None  # step() names the episode
            else:
                inputs = self._as_inputs(u_legacy, (True,) * len(X) if mask is None else mask)
        if path is None:
            x = self.x
            return BatchStep.from_records(self.step(u_legacy, active), x)
        result = path.step(stepping, X, inputs)
        if isinstance(stepping, int):
            advanced: Any = stepping + 1
        else:
            advanced = np.where(stepping >= 0, stepping + 1, steps)
        self._vstate = (advanced, result.x_next)
        self._synced = False
        return result

    def _as_mask(self, active: Any) -> np.ndarray | None:
        """``active`` as a bool mask (B,), None for all, or :class:`~prevlane.errors.
        ShapeError`."""
        if active is None:
            return None
        B = len(self._episodes)
        mask = np.asarray(active)
        if mask.dtype != np.bool_ or mask.shape != (B,):
            raise ShapeError(
                f"active must be a bool mask of shape ({B},), got {mask.dtype} of shape "
                f"{mask.shape}",
                field="active",
            )
        return mask

    def step(self, u_legacy: Any = None, active: Any = None) -> list[StepRecord | None]:
        """Take one control period in every episode (or in the ``active`` ones); return their
        :class:`StepRecord`, in order (None for an episode not stepped).

        ``u_legacy``: None (each episode asks its legacy controller), or the legacy inputs
        (B, m) (also (B,) for one input), row ``i`` for episode ``i`` (each checked by its
        episode as in :meth:`ClosedLoop.step`; the rows of episodes not stepped are ignored).
        ``active``: None (all) or a bool mask (B,) of the episodes to step. Given inputs of the
        wrong shape or not finite, or an active episode that has taken all its steps, raise
        before any episode advances. A legacy controller's bad output raises naming its
        episode and leaves the batch unusable (the episodes before it have taken the step):
        start a new batch.
        """
        if self._broken is not None:
            raise PrevlaneRuntimeError(self._broken)
        self._episodes_lead()
        episodes = self._episodes
        B = len(episodes)
        given = self._as_mask(active)
        mask: Any = (True,) * B if given is None else given.tolist()
        if u_legacy is None:
            rows: Any = (None,) * B
        else:
            rows = self._as_inputs(u_legacy, mask)
        if B == 1:
            return [episodes[0].step(rows[0])] if mask[0] else [None]
        for i, episode in enumerate(episodes):
            if mask[i] and episode.done:
                raise PrevlaneRuntimeError(
                    f"episode {i} has taken all its {episode.n_steps} steps (the closed loop "
                    f"has taken all its steps); restart it or leave it out of active"
                )
        product = self._product
        if product is not None:  # a new array: the records of earlier steps keep theirs
            out = np.empty(self._x_next.shape + (1,))
            self._x_next = out[:, :, 0]
        records: list[StepRecord | None] = []
        for i, episode in enumerate(episodes):
            if not mask[i]:
                records.append(None)
                continue
            try:
                records.append(episode.step(rows[i]))
            except ConfigurationError as exc:
                self._broken = (
                    f"the batch stopped at step {episode.k} when episode {i} failed ({exc}); "
                    f"start a new batch"
                )
                raise _name_episode(exc, i) from exc
        if product is not None:
            np.matmul(product, self._inputs[:, :, None], out=out)
        return records

    def _as_inputs(self, u_legacy: Any, mask: Any) -> Any:
        """The legacy inputs as (B, m) rows, or :class:`~prevlane.errors.ShapeError`."""
        B = len(self._episodes)
        m = self._episodes[0].bound.size
        rows = array_rows("u_legacy", u_legacy, B, m, f"the {B} legacy inputs")
        finite = np.isfinite(rows).all(axis=1) | ~np.asarray(mask, dtype=bool)
        if not finite.all():
            i = int(np.flatnonzero(~finite)[0])
            episode = self._episodes[i]
            raise NonFiniteError(
                f"episode {i}: {self._source} returned a non-finite input at t = "
                f"{episode.t:.6g} s (step {episode.k}): {rows[i].tolist()}",
                field="u_legacy",
            )
        return rows
