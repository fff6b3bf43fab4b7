"""The optimisation-based safety filter (paper Proposition 2, eq. 16).

``u = argmin 1/2 ||u - k||^2  s.t.  G u <= b,  |u| <= u_max`` with the rows ``G u <= b`` of a
barrier (:class:`prevlane.PreviewCBF` or :class:`prevlane.StandardCBF`).

Defined behaviour when the condition cannot be met: the filter applies the recovery input
(:meth:`SafetyFilter.recovery_input`: full input toward the inside of the bound at risk; this is
the braking input ``u_b``, which certifies the Prev-CBF whenever ``h >= 0``, unless the bound
at risk is the one the output is already moving away from), sets ``feasible=False`` and says
why in ``status``. It never passes the legacy input through.
"""

from __future__ import annotations

import math
import time
from enum import Enum
from typing import NamedTuple

import numpy as np

from prevlane.barrier import Barrier, BarrierEvaluation, BarrierStatus
from prevlane.errors import ConfigurationError, NonFiniteError, ShapeError
from prevlane.preview import Preview
from prevlane.qp import OsqpProjection, solve_interval

#: ``|u - sat(k)|`` above this counts as an intervention (docs/metrics.md).
INTERVENTION_TOL = 1e-6

SOLVERS = ("auto", "exact", "osqp")
#: The attributes of :class:`prevlane.barrier.Barrier` every barrier must have.
_BARRIER_NEEDS = ("system", "u_max", "y_max", "n_constraints", "evaluate")


class FilterStatus(Enum):
    """Outcome of one filter step."""

    OK = "ok"
    """The QP was solved; ``u`` satisfies the barrier condition."""
    H_NEGATIVE = "h_negative"
    """Empty constraint set: the state is outside the certified set (``h < 0``), too little input
    authority for what lies ahead. ``u`` is the recovery input."""
    EMPTY_SET = "empty_set"
    """Empty constraint set although ``h >= 0`` (possible for the sampled-data condition, whose
    braking input after a hold need not meet it). ``u`` is the recovery input."""
    NO_STOPPING_TIME = "no_stopping_time"
    """The braking input cannot stop the output within the preview. ``u`` is the braking input."""
    NO_AUTHORITY = "no_authority"
    """The barrier has no authority at this input bound (standard CBF, ``a_max <= 0``)."""
    SOLVER_FAILED = "solver_failed"
    """OSQP stopped without a solution or an infeasibility certificate; ``u`` is the recovery
    input."""


class FilterResult(NamedTuple):
    """One filter step. ``u``, ``u_legacy``: (m,); ``solve_time`` (s) covers the whole step
    (stopping time, barrier, constraint, QP); ``intervened``: ``|u - sat(k)| > tol`` (saturation
    of the legacy input to the box is not counted as an intervention);
    ``departure_warning_time``: the early departure warning (s ahead of this instant, see
    :mod:`prevlane.rescue`), set only by a filter wrapped in
    :class:`prevlane.warning.DepartureWarningFilter`; None when no departure is foreseen or it
    was not computed."""

    u: np.ndarray
    u_legacy: np.ndarray
    intervened: bool
    feasible: bool
    status: FilterStatus
    h_up: float
    h_lo: float
    stopping_time: float
    solve_time: float
    evaluation: BarrierEvaluation
    departure_warning_time: float | None = None


def _result(
    u: np.ndarray,
    k: np.ndarray,
    intervened: bool,
    feasible: bool,
    status: FilterStatus,
    ev: BarrierEvaluation,
    start: float,
) -> FilterResult:
    """The step's :class:`FilterResult`: input ``u`` (m,) for the legacy input ``k`` (m,), the
    barrier values of ``ev``; ``solve_time`` (s) runs from ``start`` (``time.perf_counter()``)."""
    # positional, in the order of FilterResult's fields: every step ends here, and a NamedTuple
    # built from keywords costs more than the rest of this function
    solve_time = time.perf_counter() - start
    return FilterResult(
        u, k, intervened, feasible, status, ev.h_up, ev.h_lo, ev.stopping_time, solve_time, ev
    )


_STATUS_OF_BARRIER = {
    BarrierStatus.NO_STOPPING_TIME: FilterStatus.NO_STOPPING_TIME,
    BarrierStatus.NO_AUTHORITY: FilterStatus.NO_AUTHORITY,
}


class SafetyFilter:
    """Minimal modification of a legacy input so that the barrier condition holds.

    Parameters
    ----------
    barrier : a barrier (``evaluate(x, preview) -> BarrierEvaluation``, ``u_max``, ``system``).
    solver : ``"exact"`` (closed-form interval clip, one input only), ``"osqp"`` (any number of
        inputs) or ``"auto"`` (exact for one input, OSQP otherwise).
    intervention_tol : threshold on ``|u - sat(k)|`` for ``intervened``.
    """

    def __init__(
        self, barrier: Barrier, solver: str = "auto", intervention_tol: float = INTERVENTION_TOL
    ) -> None:
        missing = [name for name in _BARRIER_NEEDS if not hasattr(barrier, name)]
        if missing:
            raise ConfigurationError(
                f"barrier must provide {', '.join(_BARRIER_NEEDS)} (the prevlane.Barrier "
                f"protocol); {type(barrier).__name__} has no {', '.join(missing)}"
            )
        if solver not in SOLVERS:
            raise ConfigurationError(f"solver must be one of {SOLVERS}, got {solver!r}")
        m = barrier.system.n_inputs
        if solver == "exact" and m != 1:
            raise ConfigurationError(
                f"solver 'exact' handles one input; the system has m = {m}: use 'osqp' or 'auto'"
            )
        if not (isinstance(intervention_tol, int | float) and intervention_tol > 0):
            raise ConfigurationError(f"intervention_tol must be > 0, got {intervention_tol!r}")
        self.barrier = barrier
        self.solver = (
            "exact" if solver == "auto" and m == 1 else "osqp" if solver == "auto" else solver
        )
        self.intervention_tol = float(intervention_tol)
        self._m = m
        self._uses_nominal = bool(getattr(barrier, "uses_nominal_input", False))
        self._inward = -barrier.system.braking_direction * barrier.u_max
        self._own_recovery = getattr(barrier, "recovery_input", None)
        self._u_max = barrier.u_max
        self._lower = -barrier.u_max
        self._u_max_scalar = float(barrier.u_max[0])
        self._osqp = (
            OsqpProjection(barrier.n_constraints, barrier.u_max) if self.solver == "osqp" else None
        )

    def step(self, x: np.ndarray, preview: Preview, u_legacy: float | np.ndarray) -> FilterResult:
        """Filter ``u_legacy`` (float or (m,)) at state ``x`` (n,) with ``preview``."""
        start = time.perf_counter()
        if type(u_legacy) is float and self._osqp is None:
            return self._step_exact(x, preview, u_legacy, start)  # hot path: no array parsing
        try:
            k = np.array(u_legacy, dtype=float, ndmin=1)
        except (TypeError, ValueError) as exc:
            raise ShapeError(f"u_legacy must be numeric, got {u_legacy!r}") from exc
        if k.shape != (self._m,):
            raise ShapeError(f"u_legacy must have {self._m} entries, got shape {k.shape}")
        if self._osqp is None:
            return self._step_exact(x, preview, float(k[0]), start)
        if not math.isfinite(k.sum()):
            raise NonFiniteError(f"u_legacy must be finite, got {k.tolist()}")
        saturated_k = np.minimum(np.maximum(k, self._lower), self._u_max)
        if self._uses_nominal:
            ev = self.barrier.evaluate(x, preview, saturated_k)
        else:
            ev = self.barrier.evaluate(x, preview)
        if ev.status is not BarrierStatus.CERTIFIED:
            return self._fallback(
                k, saturated_k, ev, _STATUS_OF_BARRIER[ev.status], start, x, preview
            )
        if np.all(ev.G @ saturated_k <= ev.b):
            u = saturated_k
        else:
            u, outcome = self._osqp.solve(k, ev.G, ev.b)
            if outcome == "failed":
                return self._fallback(
                    k, saturated_k, ev, FilterStatus.SOLVER_FAILED, start, x, preview
                )
            if u is None:
                return self._fallback(k, saturated_k, ev, self._empty_status(ev), start, x, preview)
        intervened = bool(np.max(np.abs(u - saturated_k)) > self.intervention_tol)
        return _result(u, k, intervened, True, FilterStatus.OK, ev, start)

    def _step_exact(self, x: np.ndarray, preview: Preview, k0: float, start: float) -> FilterResult:
        """:meth:`step` for one input with the exact solver: the closed-form interval clip."""
        if not math.isfinite(k0):
            raise NonFiniteError(f"u_legacy must be finite, got {k0}")
        u_max = self._u_max_scalar
        saturated = -u_max if k0 < -u_max else u_max if k0 > u_max else k0
        if self._uses_nominal:
            ev = self.barrier.evaluate(x, preview, saturated)
        else:
            ev = self.barrier.evaluate(x, preview)
        k = np.array((k0,))
        if ev.status is not BarrierStatus.CERTIFIED:
            status = _STATUS_OF_BARRIER[ev.status]
            return self._fallback(k, saturated, ev, status, start, x, preview)
        u0 = solve_interval(saturated, ev.rows, ev.bounds, u_max)
        if u0 is None:
            status = self._empty_status(ev)
            return self._fallback(k, saturated, ev, status, start, x, preview)
        intervened = abs(u0 - saturated) > self.intervention_tol
        return _result(np.array((u0,)), k, intervened, True, FilterStatus.OK, ev, start)

    @staticmethod
    def _empty_status(ev: BarrierEvaluation) -> FilterStatus:
        return FilterStatus.H_NEGATIVE if ev.h < 0.0 else FilterStatus.EMPTY_SET

    def recovery_input(
        self,
        ev: BarrierEvaluation,
        status: FilterStatus,
        x: np.ndarray | None = None,
        preview: Preview | None = None,
    ) -> np.ndarray:
        """The input applied when the condition cannot be met: full input toward the inside of
        the bound at risk.

        A barrier that predicts over the coming period defines the bound at risk itself: if it
        has a method ``recovery_input(x, preview) -> (m,)`` (as
        :class:`prevlane.SampledPreviewCBF` does, comparing the input extremes by the barrier
        predicted after one held period) and ``x`` and ``preview`` are given, that input is
        applied. Otherwise, without a stopping time, the braking input ``u_b`` of the current
        ``sgn(ydot)``; with one, the bound with the smaller barrier value decides (if it is the
        braking side this is ``u_b`` again; if it is the other side, ``u_b`` would push the
        output further out)."""
        if self._own_recovery is not None and x is not None and preview is not None:
            return self._own_recovery(x, preview)
        h_up, h_lo = ev.h_up, ev.h_lo
        if status is FilterStatus.NO_STOPPING_TIME or not (
            math.isfinite(h_up) and math.isfinite(h_lo)
        ):
            side = (ev.ydot > 0.0) - (ev.ydot < 0.0) or (ev.y > 0.0) - (ev.y < 0.0) or 1
        else:
            side = 1 if h_up <= h_lo else -1
        # self._inward = -diag(sgn(C A B)) u_max drives y down; a copy the caller may keep
        return self._inward.copy() if side > 0 else -self._inward

    def _fallback(
        self,
        k: np.ndarray,
        saturated: float | np.ndarray,
        ev: BarrierEvaluation,
        status: FilterStatus,
        start: float,
        x: np.ndarray,
        preview: Preview,
    ) -> FilterResult:
        """The result with the recovery input, for the legacy input ``k`` (m,) saturated to
        the box (``saturated``: a float for the exact solver, else (m,))."""
        u = self.recovery_input(ev, status, x, preview)
        if type(saturated) is float:
            intervened = abs(float(u[0]) - saturated) > self.intervention_tol
        else:
            intervened = bool(np.max(np.abs(u - saturated)) > self.intervention_tol)
        return _result(u, k, intervened, False, status, ev, start)

    def __repr__(self) -> str:
        return f"SafetyFilter({self.barrier!r}, solver={self.solver!r})"
