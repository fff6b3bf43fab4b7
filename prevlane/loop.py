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
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from prevlane._validation import (
    finite_vector,
    nonnegative_float,
    positive_float,
    positive_vector,
)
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
    The loop steps one episode: ``B = 1`` today, left implicit (``x`` is (n,)). ``B``
    episodes in lockstep (the same ``dt`` and ``n_steps``) would go through this same class with
    a leading batch axis everywhere: ``x`` (B, n), the legacy input and ``u`` (B, m), the
    schedule's samples (B, T, l) so that the preview is (B, N+1, l), the bound (B, m) or (m,),
    and the :class:`StepRecord` fields (B, ...) with ``result`` a batched filter result. The
    plant step becomes ``[x, u, d_k, d_k+1] @ stacked.T`` on (B, n + m + 2 l) rows (one matrix
    product for all episodes), the checks apply row-wise and name the episode, and the filter
    needs a batched ``step`` (or a loop over the rows until it has one); the environment keeps a
    per-episode ``done`` mask. ``step`` keeps its order: check, filter or clip, advance.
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
        "_preview",
        "_preview_at",
        "_scalar_bound",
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
