"""The vectorised step of a :class:`prevlane.loop.BatchClosedLoop`: legacy controller, safety
filter and plant of ``B`` episodes evaluated with one call each, instead of one Python call
per episode.

The batch takes this path (:meth:`~prevlane.loop.BatchClosedLoop.step_arrays`) when every
episode has what it evaluates, and otherwise steps its episodes one by one; both give the same
numbers, bit for bit (``tests/core/test_batch_path.py``):

* **plant**: the exact discretisation (:class:`prevlane.sim.ExactStepper`) without an input
  delay, advanced as ``matmul(S, Z[:, :, None])`` (one matrix-vector product per row, the
  product of ``ExactStepper.step``);
* **previews**: each episode's own :class:`~prevlane.schedule.PreviewSchedule` (no observed
  preview error) on one uniform grid whose step is a whole number of periods and on which one
  period is a knot; the ``B`` sample tables are stacked once;
* **legacy controller**: none (the inputs are given to each step, as by a policy), or one
  whose ``linear_feedback()`` gives ``(K (n,), k_d (l,))`` with
  ``legacy(t, x, preview) = k_d . d(t) - K . x`` for one input, evaluated in that order (the
  lane-keeping LQR, :class:`prevlane.controllers.lqr.LaneKeepingLQR`). The products ``K . x``
  of all rows are one ``matmul(X[:, None, :], K[:, :, None])``, which numpy evaluates as one
  dot product per row, the ``np.dot`` of the controller;
* **filter**: none in every row (the legacy input clipped to the loop's bound, as
  :meth:`ClosedLoop.step <prevlane.loop.ClosedLoop.step>` clips it), or in every row a
  :class:`~prevlane.filter.SafetyFilter` with the exact solver over a
  :class:`~prevlane.sampled.SampledPreviewCBF` with ``alpha(h) = gamma h`` and its compiled
  plans (the ``prev`` filter). The compiled ``sampled_filter_batch`` evaluates every row's
  status-OK path (certified, projection feasible, interval clip non-empty) with the same
  operations as the filter; a row that leaves that path (recovery input, no stop in the
  preview, a non-finite state) is handed to its own filter's :meth:`SafetyFilter.step`, which
  recomputes it and gives its :class:`~prevlane.filter.FilterResult`.

A step of this path makes no Python object per episode on the status-OK path. The filter time
of each row is the batch's filter call divided by ``B`` (a row the filter recomputed: its own
``solve_time`` added).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from prevlane.filter import INTERVENTION_TOL, FilterStatus, SafetyFilter
from prevlane.qp import FEASIBILITY_TOL

try:
    from prevlane._kernel import sampled_filter_batch
except ImportError:  # pragma: no cover - exercised with PREVLANE_PURE_PYTHON
    sampled_filter_batch = None

if TYPE_CHECKING:
    from prevlane.loop import ClosedLoop
    from prevlane.sim import ExactStepper

__all__ = ["STATUS_DTYPE", "BatchStep", "VectorPath", "put_padded_row"]

#: The status string of a row the filter left on its status-OK path, and of a row without one.
_OK = FilterStatus.OK.value
_STATUS_WIDTH = max(len(status.value) for status in FilterStatus)
#: The dtype of :attr:`BatchStep.status`: a string as long as the longest status.
STATUS_DTYPE = np.dtype(f"<U{_STATUS_WIDTH}")


class BatchStep(NamedTuple):
    """What one :meth:`prevlane.loop.BatchClosedLoop.step_arrays` did for its ``B`` episodes
    (``n`` states, ``m`` inputs); row ``i`` is episode ``i``.

    ``k`` (B,) int: the index of each row's step, -1 for a row not stepped (outside ``active``;
    its state stays, its other values are NaN, ``"none"``); ``x`` (B, n): the states at
    ``t_k``; ``u_legacy`` (B, m): the legacy inputs; ``u`` (B, m): the inputs chosen;
    ``u_applied`` (B, m): the inputs held over ``[t_k, t_k + dt)`` (``u`` without a delay);
    ``x_next`` (B, n): the states at ``t_{k+1}``; ``h_up``, ``h_lo`` (B,) m, ``stopping_time``
    (B,) s, ``filter_time`` (B,) s: the filter's values, NaN without a filter (or where the
    filter gave none); ``feasible``, ``intervened`` (B,) bool (True and False without a
    filter); ``status`` (B,) str: the :class:`~prevlane.filter.FilterStatus` value, ``"none"``
    without a filter.
    """

    k: np.ndarray
    x: np.ndarray
    u_legacy: np.ndarray
    u: np.ndarray
    u_applied: np.ndarray
    x_next: np.ndarray
    h_up: np.ndarray
    h_lo: np.ndarray
    stopping_time: np.ndarray
    filter_time: np.ndarray
    feasible: np.ndarray
    intervened: np.ndarray
    status: np.ndarray

    @classmethod
    def of(
        cls,
        k: np.ndarray,
        x: np.ndarray,
        u_legacy: np.ndarray,
        u: np.ndarray,
        u_applied: np.ndarray,
        x_next: np.ndarray,
        columns: FilterColumns,
    ) -> BatchStep:
        """The step from its loop arrays and the filter's :class:`FilterColumns`."""
        return cls(
            k=k,
            x=x,
            u_legacy=u_legacy,
            u=u,
            u_applied=u_applied,
            x_next=x_next,
            **columns._asdict(),
        )

    @classmethod
    def from_records(cls, records: list[Any], x: np.ndarray) -> BatchStep:
        """The arrays of the ``B`` :class:`~prevlane.loop.StepRecord` (None for a row not
        stepped) of one step from the states ``x`` (B, n)."""
        B, m = len(records), next(r for r in records if r is not None).u.shape[0]
        k = np.full(B, -1, dtype=np.intp)
        u_legacy, u, u_applied = (np.full((B, m), np.nan) for _ in range(3))
        x_next = x.copy()
        columns = FilterColumns.empty(B)
        for i, record in enumerate(records):
            if record is None:
                continue
            k[i] = record.k
            u_legacy[i], u[i], u_applied[i] = record.u_legacy, record.u, record.u_applied
            x_next[i] = record.x_next
            if record.result is not None:
                columns.filter_time[i] = 0.0
                columns.put(i, record.result)
        return cls.of(k, x, u_legacy, u, u_applied, x_next, columns)


class FilterColumns(NamedTuple):
    """The filter's columns of a :class:`BatchStep` (same names and meaning), (B,) each."""

    h_up: np.ndarray
    h_lo: np.ndarray
    stopping_time: np.ndarray
    filter_time: np.ndarray
    feasible: np.ndarray
    intervened: np.ndarray
    status: np.ndarray

    @classmethod
    def empty(cls, B: int, status: str = "none") -> FilterColumns:
        """The columns of ``B`` rows without a filter's values: NaN, feasible, not
        intervened, ``status``."""
        h_up, h_lo, stop, ftime = np.full((4, B), np.nan)
        return cls(
            h_up=h_up,
            h_lo=h_lo,
            stopping_time=stop,
            filter_time=ftime,
            feasible=np.ones(B, dtype=bool),
            intervened=np.zeros(B, dtype=bool),
            status=np.full(B, status, dtype=STATUS_DTYPE),
        )

    def put(self, i: int, result: Any) -> None:
        """Row ``i`` from a :class:`~prevlane.filter.FilterResult` (its ``solve_time`` added
        to ``filter_time[i]``)."""
        self.h_up[i], self.h_lo[i] = _float(result.h_up), _float(result.h_lo)
        self.stopping_time[i] = _float(result.stopping_time)
        self.filter_time[i] += result.solve_time
        self.feasible[i], self.intervened[i] = result.feasible, result.intervened
        self.status[i] = result.status.value


def _float(value: Any) -> float:
    return np.nan if value is None else value


class VectorPath:
    """The vectorised step of ``episodes`` (the :class:`~prevlane.loop.ClosedLoop` rows of a
    batch on ``stepper``), built by :meth:`build` when every episode qualifies (see the
    module docstring)."""

    __slots__ = (
        "_bracket",
        "_bracket_tol",
        "_c_direction",
        "_d_gain",
        "_direction",
        "_episodes",
        "_filtered",
        "_filters",
        "_free",
        "_gain",
        "_gamma",
        "_grid",
        "_index",
        "_max_newton",
        "_next_kernels",
        "_next_tuple",
        "_no_steps",
        "_now_kernels",
        "_now_tuple",
        "_period",
        "_product",
        "_ratio",
        "_rows",
        "_span",
        "_tables",
        "_tol",
        "_u_max",
        "_y_max",
    )

    @classmethod
    def build(cls, stepper: ExactStepper, episodes: list[ClosedLoop]) -> VectorPath | None:
        """The path for ``episodes`` (at any steps, of schedules of any lengths), or None where
        an episode has something it does not evaluate."""
        from prevlane import sampled  # sampled -> sim -> loop -> this module: import late

        if sampled_filter_batch is None or len(episodes) < 2:
            return None
        product = getattr(stepper, "stacked", None)
        if product is None or stepper.system.n_inputs != 1:
            return None
        first = episodes[0]._schedule
        parts = [_row_parts(episode, first.grid, first.ratio) for episode in episodes]
        if any(part is None for part in parts):
            return None
        filtered = parts[0][1] is not None
        if any((part[1] is not None) != filtered for part in parts):
            return None  # rows with and rows without a filter: one by one
        system = stepper.system
        path = cls.__new__(cls)
        path._episodes = list(episodes)
        path._product = product
        path._grid = first.grid
        path._ratio = first.ratio
        path._span = first._span
        path._filtered = filtered
        if filtered:
            barrier0 = parts[0][1]
            path._index = parts[0][2]
            path._period = barrier0.period
            path._free = np.ascontiguousarray(barrier0._stepper._free)
            path._direction = np.ascontiguousarray(barrier0._gamma_u)
            path._c_direction = barrier0._c_gamma_u
            path._bracket_tol = sampled.BRACKET_TOL
            path._tol = sampled.BOUNDARY_TOL
            path._max_newton = sampled.MAX_NEWTON
            if not all(path._fits(part) for part in parts):
                return None
        B = len(episodes)
        length = max(episode._schedule.table.shape[0] for episode in episodes)
        path._tables = np.zeros((B, length, first.table.shape[1]))
        path._filters = [None] * B
        path._gain = np.empty((B, system.n_states, 1))
        path._d_gain = np.empty((B, system.n_disturbances))
        path._now_kernels = [None] * B
        path._next_kernels = [None] * B
        path._rows = np.arange(B)
        path._no_steps = np.zeros(B, dtype=np.intp)
        path._y_max, path._gamma, path._u_max = np.empty(B), np.empty(B), np.empty(B)
        for i, part in enumerate(parts):
            path._set_row(i, episodes[i], part)
        return path

    def _fits(self, part: tuple) -> bool:
        """Whether a row's barrier (or its lack of one) shares the path's period, shift and
        free response."""
        barrier = part[1]
        if barrier is None or not self._filtered:
            return barrier is None and not self._filtered
        return (
            barrier.period == self._period
            and part[2] == self._index
            and np.array_equal(barrier._stepper._free, self._free)
            and np.array_equal(barrier._gamma_u, self._direction)
        )

    def _set_row(self, i: int, episode: ClosedLoop, part: tuple) -> None:
        schedule, barrier, _, (gain, d_gain) = part
        self._tables = put_padded_row(self._tables, i, schedule.table)
        self._episodes[i] = episode
        self._filters[i] = episode._safety_filter
        self._gain[i, :, 0] = gain
        self._d_gain[i] = d_gain
        if barrier is None:  # the legacy input clipped to the loop's bound
            self._u_max[i] = episode._scalar_bound
            return
        self._now_kernels[i] = barrier._grid_state[1]._kernel
        self._next_kernels[i] = barrier._grid_state[2]._kernel
        self._now_tuple = tuple(self._now_kernels)
        self._next_tuple = tuple(self._next_kernels)
        self._y_max[i] = barrier.y_max
        self._gamma[i] = barrier._gamma
        self._u_max[i] = barrier._u_max_scalar
        self._bracket = self._bracket_tol * self._u_max

    def replace(self, i: int, episode: ClosedLoop) -> bool:
        """Take ``episode`` as row ``i`` (a restarted episode); False, and the path unchanged,
        where it does not qualify (the batch then steps its episodes one by one)."""
        part = _row_parts(episode, self._grid, self._ratio)
        if part is None or not self._fits(part):
            return False
        self._set_row(i, episode, part)
        return True

    def step(self, steps: Any, X: np.ndarray, u_legacy: np.ndarray) -> BatchStep:
        """One control period of the rows with ``steps[i] >= 0`` from the states ``X`` (B, n)
        at their steps ``steps`` (B,) (or one int: every row at that step) with the legacy
        inputs ``u_legacy`` (B, 1) (:meth:`legacy_inputs`, or given); a row with
        ``steps[i] = -1`` keeps its state and gets NaN values. The caller has checked that
        each step is one of its row's and the inputs of the rows stepped finite."""
        B = X.shape[0]
        tables = self._tables
        if isinstance(steps, int):  # lockstep: the rows' samples are a view
            k = steps
            steps = self._no_steps + k
            stepped = None
            d_now = tables[:, k, :]
            d_next = tables[:, k + 1, :]
        else:
            stepped = steps >= 0
            if stepped.all():
                stepped = None
                at = steps
            else:
                at = np.where(stepped, steps, 0)
            rows = self._rows
            d_now = tables[rows, at, :]
            d_next = tables[rows, at + 1, :]
        if not self._filtered:
            return self._step_unfiltered(steps, stepped, X, u_legacy, d_now, d_next)
        u = np.empty(B)
        done = np.empty(B, dtype=np.uint8)
        columns = FilterColumns.empty(B, _OK)
        ftime, status = columns.filter_time, columns.status
        start = time.perf_counter()
        sampled_filter_batch(
            self._now_tuple,
            self._next_tuple,
            X,
            tables,
            steps,
            self._ratio,
            self._span,
            self._index,
            self._free,
            self._direction,
            u_legacy[:, 0],
            self._y_max,
            self._gamma,
            self._u_max,
            self._bracket,
            self._period,
            self._c_direction,
            self._tol,
            self._max_newton,
            FEASIBILITY_TOL,
            INTERVENTION_TOL,
            u,
            columns.h_up,
            columns.h_lo,
            columns.stopping_time,
            done,
            columns.intervened.view(np.uint8),
        )
        elapsed = time.perf_counter() - start
        if stepped is None:
            ftime.fill(elapsed / B)
            left = None if done.all() else done == 0
        else:
            idle = ~stepped
            ftime.fill(elapsed / max(B - int(np.count_nonzero(idle)), 1))
            for out in (u, columns.h_up, columns.h_lo, columns.stopping_time, ftime):
                out[idle] = np.nan
            status[idle] = "none"
            left = stepped & (done == 0)
        if left is not None and left.any():
            for i in np.flatnonzero(left).tolist():
                episode = self._episodes[i]
                k = int(steps[i])
                result = self._filters[i].step(X[i], episode._preview_at(k), float(u_legacy[i, 0]))
                u[i] = result.u[0]
                columns.put(i, result)
        u = u[:, None]
        x_next = self._advance(X, u, d_now, d_next, stepped)
        return BatchStep.of(steps, X, u_legacy, u, u, x_next, columns)  # u_applied = u: no delay

    def _step_unfiltered(
        self,
        steps: np.ndarray,
        stepped: np.ndarray | None,
        X: np.ndarray,
        u_legacy: np.ndarray,
        d_now: np.ndarray,
        d_next: np.ndarray,
    ) -> BatchStep:
        """:meth:`step` of rows without a filter: the legacy input clipped to the bound."""
        bound = self._u_max[:, None]
        u = np.minimum(np.maximum(u_legacy, -bound), bound)
        if stepped is not None:
            u[~stepped] = np.nan
        x_next = self._advance(X, u, d_now, d_next, stepped)
        return BatchStep.of(steps, X, u_legacy, u, u, x_next, FilterColumns.empty(X.shape[0]))

    def _advance(
        self,
        X: np.ndarray,
        u: np.ndarray,
        d_now: np.ndarray,
        d_next: np.ndarray,
        stepped: np.ndarray | None,
    ) -> np.ndarray:
        """The next states (B, n): ``matmul(S, [x; u; d_now; d_next])`` per row (the product of
        ``ExactStepper.step``); a row not ``stepped`` (its ``u`` NaN) keeps its state."""
        held = u if stepped is None else np.where(stepped[:, None], u, 0.0)
        Z = np.concatenate((X, held, d_now, d_next), axis=1)
        x_next = np.matmul(self._product, Z[:, :, None])[:, :, 0]
        if stepped is not None:
            x_next[~stepped] = X[~stepped]
        return x_next

    def samples(self, steps: np.ndarray) -> np.ndarray:
        """The disturbance samples ``d(t_k)`` (B, l) of each row at its step ``steps`` (B,)."""
        return self._tables[self._rows, steps]

    def legacy_inputs(self, steps: np.ndarray, X: np.ndarray) -> np.ndarray:
        """The legacy inputs (B, 1) at the steps ``steps`` (B,) (>= 0; or one int for every
        row) from the states ``X`` (B, n); NaN for a row without a legacy controller."""
        products = np.matmul(X[:, None, :], self._gain)[:, 0, :]
        d = self._tables[:, steps, :] if isinstance(steps, int) else self._tables[self._rows, steps]
        feedforward = self._d_gain * d
        if feedforward.shape[1] > 1:  # the dot product k_d . d of the controller
            feedforward = feedforward.sum(axis=1, keepdims=True)
        return feedforward - products


def put_padded_row(table: np.ndarray, i: int, values: np.ndarray) -> np.ndarray:
    """``table`` (B, T, ...) with row ``i`` set to ``values`` (T_i, ...) and zeros beyond: a
    new, zero-padded table when ``T_i > T`` (the rows of a batch hold episodes of different
    lengths), else ``table`` itself, changed in place."""
    if values.shape[0] > table.shape[1]:
        grown = np.zeros((table.shape[0], *values.shape))
        grown[:, : table.shape[1]] = table
        table = grown
    table[i, : values.shape[0]] = values
    table[i, values.shape[0] :] = 0.0
    return table


def _row_parts(episode: ClosedLoop, grid: Any, ratio: Any) -> tuple | None:
    """``(schedule, barrier, shift index, (K, k_d))`` of an episode the path evaluates (barrier
    and index None for an episode without a filter), else None."""
    schedule = episode._schedule
    safety_filter = episode._safety_filter
    legacy = episode._legacy
    if (
        episode._flight is not None
        or episode._observed is not None
        or schedule.table is None
        or schedule.ratio != ratio
        or schedule.grid.key != grid.key
        or not (legacy is None or callable(getattr(legacy, "linear_feedback", None)))
    ):
        return None
    gains = _gains(legacy, episode._x.shape[0], schedule.table.shape[1])
    if gains is None:
        return None
    if safety_filter is None:
        return (schedule, None, None, gains) if episode._scalar_bound is not None else None
    if type(safety_filter) is not SafetyFilter or safety_filter.solver != "exact":
        return None
    from prevlane.sampled import SampledPreviewCBF  # sampled -> sim -> loop -> here: late

    barrier = safety_filter.barrier
    if type(barrier) is not SampledPreviewCBF or barrier._gamma is None:
        return None
    barrier._prepare(schedule.preview(0))
    if not barrier._compiled:
        return None
    _, _, _, index, _ = barrier._grid_state
    if index < 0:
        return None
    return schedule, barrier, index, gains


def _gains(legacy: Any, n: int, nd: int) -> tuple[np.ndarray, np.ndarray] | None:
    """``(K (n,), k_d (l,))`` of a linear legacy controller, NaN without one (inputs given at
    each step: :meth:`VectorPath.legacy_inputs` is not asked), None if the shapes differ."""
    if legacy is None:
        return np.full(n, np.nan), np.full(nd, np.nan)
    gain, d_gain = legacy.linear_feedback()
    gain = np.asarray(gain, dtype=float)
    d_gain = np.asarray(d_gain, dtype=float)
    if gain.shape != (n,) or d_gain.shape != (nd,):
        return None
    return gain, d_gain
