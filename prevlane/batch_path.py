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
* **legacy controller**: one whose ``linear_feedback()`` gives ``(K (n,), k_d (l,))`` with
  ``legacy(t, x, preview) = k_d . d(t) - K . x`` for one input, evaluated in that order (the
  lane-keeping LQR, :class:`prevlane.controllers.lqr.LaneKeepingLQR`). The products ``K . x``
  of all rows are one ``matmul(X[:, None, :], K[:, :, None])``, which numpy evaluates as one
  dot product per row, the ``np.dot`` of the controller;
* **filter**: a :class:`~prevlane.filter.SafetyFilter` with the exact solver over a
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

__all__ = ["STATUS_DTYPE", "BatchStep", "VectorPath"]

#: The status string of a row the filter left on its status-OK path.
_OK = FilterStatus.OK.value
_STATUS_WIDTH = max(len(status.value) for status in FilterStatus)
#: The dtype of :attr:`BatchStep.status`: a string as long as the longest status.
STATUS_DTYPE = np.dtype(f"<U{_STATUS_WIDTH}")


class BatchStep(NamedTuple):
    """What one :meth:`prevlane.loop.BatchClosedLoop.step_arrays` did for its ``B`` episodes
    (``n`` states, ``m`` inputs); row ``i`` is episode ``i``.

    ``k``: index of the step (the episodes step in lockstep); ``x`` (B, n): the states at
    ``t_k``; ``u_legacy`` (B, m): the legacy inputs; ``u`` (B, m): the inputs chosen;
    ``u_applied`` (B, m): the inputs held over ``[t_k, t_k + dt)`` (``u`` without a delay);
    ``x_next`` (B, n): the states at ``t_{k+1}``; ``h_up``, ``h_lo`` (B,) m, ``stopping_time``
    (B,) s, ``filter_time`` (B,) s: the filter's values, NaN without a filter (or where the
    filter gave none); ``feasible``, ``intervened`` (B,) bool (True and False without a
    filter); ``status`` (B,) str: the :class:`~prevlane.filter.FilterStatus` value, ``"none"``
    without a filter.
    """

    k: int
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
    def from_records(cls, records: list[Any], x: np.ndarray, x_next: np.ndarray) -> BatchStep:
        """The arrays of ``B`` :class:`~prevlane.loop.StepRecord` of one step (every episode
        stepped), with the states ``x`` and ``x_next`` (B, n)."""
        B = len(records)
        h_up, h_lo, stop, ftime = (np.full(B, np.nan) for _ in range(4))
        feasible = np.ones(B, dtype=bool)
        intervened = np.zeros(B, dtype=bool)
        status = np.full(B, "none", dtype=STATUS_DTYPE)
        for i, record in enumerate(records):
            result = record.result
            if result is not None:
                h_up[i], h_lo[i] = _float(result.h_up), _float(result.h_lo)
                stop[i], ftime[i] = _float(result.stopping_time), _float(result.solve_time)
                feasible[i], intervened[i] = result.feasible, result.intervened
                status[i] = result.status.value
        return cls(
            records[0].k,
            x,
            np.stack([record.u_legacy for record in records]),
            np.stack([record.u for record in records]),
            np.stack([record.u_applied for record in records]),
            x_next,
            h_up,
            h_lo,
            stop,
            ftime,
            feasible,
            intervened,
            status,
        )


def _float(value: Any) -> float:
    return np.nan if value is None else value


class VectorPath:
    """The vectorised step of ``episodes`` (the :class:`~prevlane.loop.ClosedLoop` rows of a
    batch on ``stepper``), built by :meth:`build` when every episode qualifies (see the
    module docstring)."""

    __slots__ = (
        "_bracket",
        "_d_gain",
        "_direction",
        "_episodes",
        "_filters",
        "_free",
        "_gain",
        "_gamma",
        "_index",
        "_max_newton",
        "_next_kernels",
        "_now_kernels",
        "_period",
        "_product",
        "_ratio",
        "_span",
        "_c_direction",
        "_tables",
        "_tol",
        "_u_max",
        "_y_max",
    )

    @classmethod
    def build(cls, stepper: ExactStepper, episodes: list[ClosedLoop]) -> VectorPath | None:
        """The path for ``episodes`` (all at step 0 of schedules of one length), or None where
        an episode has something it does not evaluate."""
        from prevlane import sampled  # sampled -> sim -> loop -> this module: import late

        if sampled_filter_batch is None or len(episodes) < 2:
            return None
        product = getattr(stepper, "stacked", None)
        if product is None or stepper.system.n_inputs != 1:
            return None
        first = episodes[0]._schedule
        grid = first.grid
        parts = []
        for episode in episodes:
            part = _row_parts(episode, grid, first.ratio, sampled)
            if part is None:
                return None
            parts.append(part)
        period = parts[0][1].period
        if any(abs(p[1].period - period) > 0.0 or p[2] != parts[0][2] for p in parts):
            return None
        path = cls.__new__(cls)
        path._episodes = episodes
        path._product = product
        path._ratio = first.ratio
        path._span = first._span
        path._index = parts[0][2]
        path._period = period
        barrier0 = parts[0][1]
        path._free = np.ascontiguousarray(barrier0._stepper._free)
        path._direction = np.ascontiguousarray(barrier0._gamma_u)
        path._c_direction = barrier0._c_gamma_u
        if any(
            not np.array_equal(p[1]._stepper._free, path._free)
            or not np.array_equal(p[1]._gamma_u, path._direction)
            for p in parts
        ):
            return None
        path._filters = [episode._safety_filter for episode in episodes]
        if len({episode._schedule.table.shape for episode in episodes}) > 1:
            return None
        path._tables = np.stack([episode._schedule.table for episode in episodes])
        path._gain = np.stack([p[3][0] for p in parts])[:, :, None]
        path._d_gain = np.stack([p[3][1] for p in parts])
        path._now_kernels = tuple(p[1]._grid_state[1]._kernel for p in parts)
        path._next_kernels = tuple(p[1]._grid_state[2]._kernel for p in parts)
        path._y_max = np.array([p[1].y_max for p in parts])
        path._gamma = np.array([p[1]._gamma for p in parts])
        path._u_max = np.array([p[1]._u_max_scalar for p in parts])
        path._bracket = sampled.BRACKET_TOL * path._u_max
        path._tol = sampled.BOUNDARY_TOL
        path._max_newton = sampled.MAX_NEWTON
        return path

    def step(self, k: int, X: np.ndarray, u_legacy: np.ndarray) -> BatchStep:
        """One control period of every row from the states ``X`` (B, n) at step ``k`` with
        the legacy inputs ``u_legacy`` (B, 1) (:meth:`legacy_inputs`, or given); the caller
        has checked that ``k`` is a step of every row and the inputs finite."""
        B = X.shape[0]
        tables = self._tables
        d_now = tables[:, k, :]
        u = np.empty(B)
        h_up = np.empty(B)
        h_lo = np.empty(B)
        stop = np.empty(B)
        done = np.empty(B, dtype=np.uint8)
        intervened = np.empty(B, dtype=np.uint8)
        start = time.perf_counter()
        sampled_filter_batch(
            self._now_kernels,
            self._next_kernels,
            X,
            tables,
            k,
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
            h_up,
            h_lo,
            stop,
            done,
            intervened,
        )
        ftime = np.full(B, (time.perf_counter() - start) / B)
        feasible = np.ones(B, dtype=bool)
        intervened = intervened.view(bool)
        status = np.full(B, _OK, dtype=STATUS_DTYPE)
        if not done.all():
            for i in np.flatnonzero(done == 0).tolist():
                episode = self._episodes[i]
                result = self._filters[i].step(X[i], episode._preview_at(k), float(u_legacy[i, 0]))
                u[i] = result.u[0]
                h_up[i], h_lo[i] = _float(result.h_up), _float(result.h_lo)
                stop[i] = _float(result.stopping_time)
                ftime[i] += result.solve_time
                feasible[i], intervened[i] = result.feasible, result.intervened
                status[i] = result.status.value
        u = u[:, None]
        d_next = tables[:, k + 1, :]
        Z = np.concatenate((X, u, d_now, d_next), axis=1)
        x_next = np.matmul(self._product, Z[:, :, None])[:, :, 0]
        return BatchStep(
            k,
            X,
            u_legacy,
            u,
            u,
            x_next,
            h_up,
            h_lo,
            stop,
            ftime,
            feasible,
            intervened,
            status,
        )

    def legacy_inputs(self, k: int, X: np.ndarray) -> np.ndarray:
        """The legacy inputs (B, 1) at step ``k`` from the states ``X`` (B, n)."""
        products = np.matmul(X[:, None, :], self._gain)[:, 0, :]
        feedforward = self._d_gain * self._tables[:, k, :]
        return feedforward.sum(axis=1, keepdims=True) - products


def _row_parts(episode: ClosedLoop, grid: Any, ratio: Any, sampled: Any) -> tuple | None:
    """``(schedule, barrier, shift index, (K, k_d))`` of an episode the path evaluates, else
    None."""
    schedule = episode._schedule
    safety_filter = episode._safety_filter
    legacy = episode._legacy
    if (
        episode._flight is not None
        or episode._observed is not None
        or schedule.table is None
        or schedule.ratio != ratio
        or schedule.grid.key != grid.key
        or type(safety_filter) is not SafetyFilter
        or safety_filter.solver != "exact"
        or not callable(getattr(legacy, "linear_feedback", None))
    ):
        return None
    barrier = safety_filter.barrier
    if type(barrier) is not sampled.SampledPreviewCBF or barrier._gamma is None:
        return None
    barrier._prepare(schedule.preview(0))
    if not barrier._compiled:
        return None
    _, _, _, index, _ = barrier._grid_state
    if index < 0:
        return None
    gain, d_gain = legacy.linear_feedback()
    n, nd = barrier.system.n_states, barrier.system.n_disturbances
    gain = np.asarray(gain, dtype=float)
    d_gain = np.asarray(d_gain, dtype=float)
    if gain.shape != (n,) or d_gain.shape != (nd,):
        return None
    return schedule, barrier, index, (gain, d_gain)
