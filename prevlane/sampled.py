r"""The sampled-data Prev-CBF: the input is held for one control period, then the car brakes.

Why
---
The continuous-time constraint of :mod:`prevlane.prevcbf` is ``s c_T u <= alpha(h) - ...`` with
``c_T = C e^{A T_s} B``. Because ``C B = 0``, ``c_T ~ C A B T_s -> 0`` whenever ``ydot`` crosses
zero, e.g. while the filter holds the output at the bound: the constraint loses its grip on
``u``. A sampled-data loop that holds each input for a period ``tau`` then keeps switching
between "inactive" and "active" and creeps past ``y_max`` by an amount proportional to
``tau``.

Formulation
-----------
Treat the held input as what it is. For a candidate input ``u`` held on ``[t, t + tau]``:

* ``x1(u) = Phi x + Gamma_u u + (disturbance terms)`` is the exact state at ``t + tau``;
* from ``x1`` the braking input of ``sgn(ydot(t + tau))`` is applied, with the preview shifted by
  ``tau``, giving the braked extremes exactly as in Lemma 1 / Definition 6.

``H_up(u) = y_max - (braked maximum from x1(u))`` (``y_max - y(t + tau)`` if the output then
moves down) and its mirror ``H_lo`` are the barrier values *after* one period. The condition
is the discrete-time analogue of ``hdot >= -alpha(h)``::

    H_i(u) >= h_i - tau * alpha(h_i)      (and >= 0 whenever h_i >= 0),   i in {up, lo}

where ``h_i`` are the barriers at the current state. While the sign of ``ydot(t + tau)`` and
the branch of the braked stop do not change with ``u``, the braked extreme is the maximum over
time of functions affine in ``u``, so ``H_i`` is concave there. It is not concave everywhere:
where ``ydot(t + tau)`` changes sign with ``u`` (at a turning point near the bound) ``H_i``
switches between the braked extreme and ``y(t + tau)``, and where the braked ``ydot`` has a
dip that touches zero for one ``u`` and not for the next, the first stopping time jumps and
``H_i`` is discontinuous in ``u``. The boundary nearest the nominal input is found by Newton's
method from it (the derivative is exact by the envelope argument,
``dH_up/du = -C e^{A T_s'} Gamma_u``, ``T_s'`` the stopping time after the hold); where a
Newton step lands past the boundary, bisection between that point and the previous iterate
finds it. The input returned as feasible has always been evaluated and meets both conditions
to :data:`BOUNDARY_TOL` (``tests/core/test_sampled_safeguards.py``).

When no input meets the conditions the filter applies :meth:`SampledPreviewCBF.recovery_input`:
the input extreme with the larger barrier predicted after one held period, so that the bound at
risk over the coming period is protected whichever way the output moves now.

Guarantee: at every control instant ``h >= 0`` is kept (forward invariance of the sampled
set), so ``|y| <= y_max`` at the instants. Between them the output can pass a turning point
inside a hold; it then exceeds its value at the next instant by at most ``ydot^2 / (2 |yddot|)``
at the start of that hold, which at the bound (where ``|ydot|`` is of order ``|yddot| tau``) is
of order ``|yddot| tau^2 / 8`` and in practice far smaller (``tests/core/test_sampled_cbf.py``
measures it between samples). The extreme inside the hold is not made a constraint too: at
the bound it is nearly independent of ``u`` (the turning point comes before the input acts),
so such a constraint would make the held input oscillate from step to step. As
``tau -> 0`` the condition tends to the continuous-time one. The gradient
``C Gamma_u ~ C A B tau^2 / 2`` does not vanish at ``T_s = 0``, so the filter keeps its
authority at turning points and holds the output at the bound without switching.

Limitation: one input (``m = 1``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from prevlane._kernel_types import PredictionCode, ProjectionCode
from prevlane._validation import positive_float
from prevlane.barrier import BarrierBase, BarrierEvaluation, BarrierStatus
from prevlane.classk import DEFAULT_GAMMA, LinearClassK
from prevlane.errors import ConfigurationError, NonFiniteError
from prevlane.plan_cache import PlanCache
from prevlane.prediction import StopStatus
from prevlane.prediction import _kernel as _compiled
from prevlane.preview import Preview, PreviewGrid
from prevlane.sim import ExactStepper
from prevlane.system import LinearSystem

#: An input meets a sampled condition when ``H >= target``; the projection aims at
#: ``target + BOUNDARY_TOL / 2`` and stops on a boundary once ``0 <= H - target <= BOUNDARY_TOL``
#: (units of y), so that the input it returns never breaks the condition.
BOUNDARY_TOL = 1e-10
#: Largest number of Newton steps on one boundary.
MAX_NEWTON = 30
#: Bisection on a boundary (after a Newton step past it) stops when the bracket is narrower
#: than this times ``u_max``; the input returned is the end that meets both conditions.
BRACKET_TOL = 1e-12


class Projection(NamedTuple):
    """Outcome of :meth:`SampledPreviewCBF._project_python`, with the fields of the compiled
    kernel's ``Projection`` (so both go to one :meth:`SampledPreviewCBF._certified`).

    ``code``: a :class:`ProjectionCode` (the reference raises :class:`NonFiniteError` instead
    of returning NOT_FINITE); ``u``: the input found (FEASIBLE: the verified input; otherwise
    the last one evaluated); ``H_up``, ``dH_up``, ``H_lo``, ``dH_lo``: the barriers (units of
    y) after holding ``u`` and their derivatives d/du (NaN for NO_STOP_AFTER_HOLD);
    ``active``: the condition whose boundary ``u`` lies on (0 upper, 1 lower, -1 none).
    """

    code: ProjectionCode
    u: float
    H_up: float
    dH_up: float
    H_lo: float
    dH_lo: float
    active: int


def _projection(code: ProjectionCode, u: float, values, active: int) -> Projection:
    """A :class:`Projection` from ``values``, the ``((H_up, dH_up/du), (H_lo, dH_lo/du))`` of
    :meth:`SampledPreviewCBF._after_hold` at ``u``, or None when the braked output after the
    hold does not stop inside the preview (the barriers are then NaN)."""
    if values is None:
        nan = math.nan
        return Projection(code=code, u=u, H_up=nan, dH_up=nan, H_lo=nan, dH_lo=nan, active=active)
    (H_up, g_up), (H_lo, g_lo) = values
    return Projection(code=code, u=u, H_up=H_up, dH_up=g_up, H_lo=H_lo, dH_lo=g_lo, active=active)


# bound once: reading a member off an Enum class is a descriptor call, slow on the hot path
_NOW_NOT_FINITE, _NOW_NOT_IN_PREVIEW, _NOW_FOUND = (
    PredictionCode.NOT_FINITE,
    PredictionCode.NOT_IN_PREVIEW,
    PredictionCode.FOUND,
)
_FEASIBLE, _EMPTY, _NO_STOP_AFTER_HOLD, _HOLD_NOT_FINITE = (
    ProjectionCode.FEASIBLE,
    ProjectionCode.EMPTY,
    ProjectionCode.NO_STOP_AFTER_HOLD,
    ProjectionCode.NOT_FINITE,
)


def _violated(values, targets: tuple[float, float]) -> int:
    """Index of the first condition ``H_i >= target_i`` that ``values`` break (0 upper, 1
    lower), or -1."""
    if values[0][0] < targets[0]:
        return 0
    if values[1][0] < targets[1]:
        return 1
    return -1


class SampledPreviewCBF(BarrierBase):
    """Prev-CBF for a loop that holds each input for ``period`` seconds (one input).

    Parameters as :class:`prevlane.PreviewCBF`, plus ``period`` (s): the control period of the
    loop the filter runs in. The preview must reach beyond ``period``.
    """

    uses_nominal_input = True

    def __init__(
        self,
        system: LinearSystem,
        y_max: float,
        u_max: float | np.ndarray,
        period: float,
        alpha: object = DEFAULT_GAMMA,
        horizon: float | None = None,
    ) -> None:
        super().__init__(system, y_max, u_max, alpha)
        if system.n_inputs != 1:
            raise ConfigurationError(
                f"SampledPreviewCBF handles one input; the system has m = {system.n_inputs}"
            )
        self.period = positive_float("period", period)
        self.horizon = None if horizon is None else positive_float("horizon", horizon)
        stepper = ExactStepper(system, self.period)
        self._stepper = stepper
        self._gamma_u = stepper.Gu[:, 0].copy()
        self._now_plans = PlanCache(system, self.u_max)
        self._next_plans = PlanCache(system, self.u_max, response=stepper.Gu)
        self._c_gamma_u = float(system.C[0] @ self._gamma_u)
        self._shifted: dict[tuple[int, bytes], tuple[PreviewGrid, np.ndarray, int, float]] = {}
        self._grid_state: tuple = (None,)  # (grid, now plan, plan after the hold, index, lam)
        self._compiled = False
        self._gamma = self.alpha.gamma if isinstance(self.alpha, LinearClassK) else None
        self._u_max_scalar = float(self.u_max[0])

    # -- preview after one period ------------------------------------------------------------

    def _shift(self, preview: Preview) -> tuple[PreviewGrid, np.ndarray, np.ndarray]:
        """Grid and values of the preview seen one period later, and ``d(t + period)``."""
        grid = preview.grid
        entry = self._shifted.get(grid.key)
        if entry is None:
            times = grid.times
            if times[-1] <= self.period:
                raise ConfigurationError(
                    f"preview horizon ({times[-1]} s) must exceed the period ({self.period} s)"
                )
            j = int(np.searchsorted(times, self.period, side="right"))
            on_knot = abs(times[j - 1] - self.period) <= 1e-12 * max(1.0, self.period)
            first = j - 1 if on_knot else j
            new_times = times[first:] - self.period
            if on_knot:
                new_times[0] = 0.0
            else:
                new_times = np.concatenate(([0.0], new_times))
            lam = (self.period - times[j - 1]) / (times[j] - times[j - 1])
            entry = (PreviewGrid(new_times), times, first if on_knot else -j, lam)
            if len(self._shifted) > 16:
                self._shifted.pop(next(iter(self._shifted)))
            self._shifted[grid.key] = entry
        new_grid, _, index, lam = entry
        shifted, d_next = self._after_period(preview.values, index, lam)
        return new_grid, shifted, d_next

    # -- the barrier ---------------------------------------------------------------------------

    def _prepare(self, preview: Preview) -> None:
        """Plans and the one-period shift for this preview's grid (cached on the grid)."""
        grid = preview.grid
        if self.horizon is not None:
            preview.require_horizon(self.horizon)
        self._shift(preview)  # validates the horizon against the period, fills the cache
        new_grid, _, index, lam = self._shifted[grid.key]
        now_plan, next_plan = self._now_plans.get(grid), self._next_plans.get(new_grid)
        self._grid_state = (grid, now_plan, next_plan, index, lam)
        self._compiled = (
            _compiled is not None
            and self._gamma is not None
            and now_plan._kernel is not None
            and next_plan._kernel is not None
        )

    def evaluate(
        self, x: np.ndarray, preview: Preview, u_nominal: np.ndarray | float | None = None
    ) -> BarrierEvaluation:
        """Exact conditions near ``u_nominal`` ((1,) or float; default: 0) as rows ``G u <= b``.

        The rows are the tangents of ``H_up`` and ``H_lo`` at the projection of ``u_nominal``
        onto the safe interval, so the filter's projection is exact. Runs in the compiled
        kernel for ``alpha(h) = gamma h`` when it is built; :meth:`_evaluate_python` is the
        reference (the same steps).
        """
        x = self._state(x, preview)
        if self._grid_state[0] is not preview.grid:
            self._prepare(preview)
        u0 = self._nominal(u_nominal)
        if not self._compiled:
            return self._evaluate_values(x, preview.values, u0)
        step = self._kernel_step(x, preview.values, u0)
        now, projection = step.prediction, step.projection
        code = now.code
        if code is _NOW_NOT_FINITE:
            raise NonFiniteError(f"x must be finite, got {x.tolist()}")
        if code is _NOW_NOT_IN_PREVIEW:
            s = now.direction
            u_brake = self._grid_state[1]._brake[s]
            return BarrierEvaluation.not_in_preview(self.y_max, s, 1, u_brake, now.y, now.ydot)
        if projection.code is _HOLD_NOT_FINITE:
            raise self._not_finite_after_hold(x)
        if code is _NOW_FOUND:
            stop_status, u_brake = StopStatus.FOUND, self._grid_state[1]._brake[now.direction]
        else:
            stop_status, u_brake = StopStatus.AT_REST, np.zeros(1)
        return self._certified(
            step.h_up,
            step.h_lo,
            (step.target_up, step.target_lo),
            u0,
            projection,
            u_brake,
            now.y,
            now.ydot,
            now.stopping_time,
            stop_status,
            now.y_stop,
        )

    def _kernel_step(self, x: np.ndarray, values: np.ndarray, u0: float):
        """The compiled kernel's ``SampledStep`` for state ``x`` (n,), preview samples
        ``values`` (N+1, l) on the prepared grid and nominal input ``u0``."""
        _, now_plan, plan1, index, lam = self._grid_state
        values1, d_next = self._after_period(values, index, lam)
        return _compiled.sampled_step(
            now_plan._kernel,
            plan1._kernel,
            x,
            values,
            values1,
            d_next,
            self._stepper._free,
            self._gamma_u,
            u0,
            self.y_max,
            self.period,
            self._gamma,
            self._u_max_scalar,
            self._c_gamma_u,
            BOUNDARY_TOL,
            BRACKET_TOL * self._u_max_scalar,
            MAX_NEWTON,
        )

    def _not_finite_after_hold(self, x: np.ndarray) -> NonFiniteError:
        """The error for a finite state ``x`` from which the state after holding an input for
        one period is not finite."""
        return NonFiniteError(
            f"x must give a finite state after holding the input for one period "
            f"({self.period:g} s); x = {x.tolist()} overflows"
        )

    def _evaluate_python(
        self, x: np.ndarray, preview: Preview, u_nominal: np.ndarray | float | None = None
    ) -> BarrierEvaluation:
        """:meth:`evaluate` in Python and numpy (any class-K ``alpha``): the reference."""
        x = self._check_inputs(x, preview, finite=False)
        if self._grid_state[0] is not preview.grid:
            self._prepare(preview)
        return self._evaluate_values(x, preview.values, self._nominal(u_nominal))

    def _nominal(self, u_nominal: np.ndarray | float | None) -> float:
        u_max = self._u_max_scalar
        if u_nominal is None:
            u0 = 0.0
        elif type(u_nominal) is float:
            u0 = u_nominal
        else:
            u0 = float(np.asarray(u_nominal, dtype=float).reshape(-1)[0])
        return min(max(u0, -u_max), u_max)

    @staticmethod
    def _after_period(values: np.ndarray, index: int, lam: float) -> tuple[np.ndarray, np.ndarray]:
        """Preview samples one period later and their first sample ``d(t + period)``."""
        if index >= 0:
            return values[index:], values[index]
        j = -index
        d_next = (1.0 - lam) * values[j - 1] + lam * values[j]
        return np.vstack([d_next[None, :], values[j:]]), d_next

    def _evaluate_values(self, x: np.ndarray, values: np.ndarray, u0: float):
        _, now_plan, plan1, index, lam = self._grid_state
        now = now_plan._predict_python(x, values)  # raises NonFiniteError for a non-finite x
        if now.status is StopStatus.NOT_IN_PREVIEW:
            return BarrierEvaluation.not_in_preview(
                self.y_max, now.direction, 1, now.u_brake, now.y, now.ydot
            )
        s, y_max = now.direction, self.y_max
        h_up = y_max - (now.y_stop if s > 0 else now.y)
        h_lo = y_max + (now.y_stop if s < 0 else now.y)
        targets = (self._target(h_up), self._target(h_lo))
        values1, d_next = self._after_period(values, index, lam)
        context = (self._free_step(x, values[0], d_next), plan1, values1)
        try:
            projection = self._project_python(u0, targets, context, self._u_max_scalar)
        except NonFiniteError:  # x is finite (_predict_python checked it): a hold overflows
            raise self._not_finite_after_hold(x) from None
        return self._certified(
            h_up,
            h_lo,
            targets,
            u0,
            projection,
            now.u_brake,
            now.y,
            now.ydot,
            now.stopping_time,
            now.status,
            now.y_stop,
        )

    def _certified(
        self,
        h_up,
        h_lo,
        targets,
        u0,
        projection,
        u_brake,
        y,
        ydot,
        t_stop,
        stop_status,
        y_stop,
    ) -> BarrierEvaluation:
        """The evaluation from the barriers now and the ``projection`` (a :class:`Projection`
        or the kernel's, FEASIBLE, EMPTY or NO_STOP_AFTER_HOLD) after the hold.

        The rows are the tangents of ``H_up`` and ``H_lo`` at ``projection.u`` (the projection
        of the nominal input ``u0``), placed so that the filter's projection of ``u0`` onto
        them is ``projection.u`` exactly, the input the projection verified: the row of the
        ``active`` condition passes through it and excludes ``u0``; the other row keeps it (a
        slack below zero, within the tolerance, counts as zero)."""
        code = projection.code
        if code is _NO_STOP_AFTER_HOLD:
            status = BarrierStatus.NO_STOPPING_TIME
            return BarrierEvaluation.uncertified(
                status, h_up, h_lo, 1, u_brake, y, ydot, t_stop, stop_status, y_stop
            )
        H_up, H_lo = projection.H_up, projection.H_lo
        if code is _EMPTY:
            rows = ((0.0,), (0.0,))
            bounds = (-1.0, -1.0)  # empty: no input meets the sampled condition
        else:
            # H_i(u_ref) + g_i (u - u_ref) >= target_i  <=>  -g_i u <= slack_i - g_i u_ref
            u_ref, active = projection.u, projection.active
            gradients = [projection.dH_up, projection.dH_lo]
            slacks = [max(H_up - targets[0], 0.0), max(H_lo - targets[1], 0.0)]
            if active >= 0:
                slacks[active] = 0.0
                moved = 1.0 if u_ref > u0 else -1.0
                if not gradients[active] * moved > 0.0:
                    gradients[active] = moved  # a row that excludes u0 whatever the local slope
            rows = ((-gradients[0],), (-gradients[1],))
            bounds = (slacks[0] - gradients[0] * u_ref, slacks[1] - gradients[1] * u_ref)
        tau = self.period
        offsets = ((H_up - h_up) / tau, (H_lo - h_lo) / tau)  # difference quotients at u_ref
        return BarrierEvaluation(
            status=BarrierStatus.CERTIFIED,
            h_up=h_up,
            h_lo=h_lo,
            rows=rows,
            bounds=bounds,
            hdot_offset=offsets,
            u_brake=u_brake,
            y=y,
            ydot=ydot,
            stopping_time=t_stop,
            stop_status=stop_status,
            y_stop=y_stop,
        )

    def _free_step(self, x: np.ndarray, d0: np.ndarray, d_next: np.ndarray) -> np.ndarray:
        """State one period ahead with ``u = 0`` (``x1(u) = this + Gamma_u u``)."""
        return self._stepper.free_step(x, d0, d_next)

    def _target(self, h: float) -> float:
        """Discrete-time counterpart of ``hdot >= -alpha(h)``: ``h - tau alpha(h)``, >= 0 if
        ``h >= 0``."""
        target = h - self.period * self.alpha(h)
        return max(target, 0.0) if h >= 0.0 else target

    def _barriers_after_hold(self, u: float, x: np.ndarray, preview: Preview):
        """``((H_up, dH_up/du), (H_lo, dH_lo/du))`` for input ``u`` held one period from ``x``
        (None if a braked stop after the hold is not inside the preview)."""
        return self._after_hold(u, self._hold_context(x, preview))

    def recovery_input(self, x: np.ndarray, preview: Preview) -> np.ndarray:
        """The input (1,) applied when no input meets the sampled condition: the input extreme,
        ``+u_max`` or ``-u_max``, with the larger :meth:`recovery_margin` (``+u_max`` on a tie).

        This protects the bound that is at risk over the coming period, whichever way the
        output is moving now: a car on the centre line entering a curve it cannot follow drifts
        out of the curve, and the extreme that steers into the curve is chosen even though
        ``ydot`` is still zero or points the other way."""
        u_max = self._u_max_scalar
        context = self._hold_context(x, preview)
        better = self._recovery_margin(u_max, context) >= self._recovery_margin(-u_max, context)
        return np.array((u_max if better else -u_max,))

    def recovery_margin(self, u: float, x: np.ndarray, preview: Preview) -> float:
        """The smaller barrier (m) after holding ``u`` for one period from ``x``:
        ``min(H_up, H_lo)`` of :meth:`_barriers_after_hold`, where, if the output braked after
        the hold does not stop inside the preview, its braked extreme is its value at the end
        of the preview (the farthest the preview lets the prediction go)."""
        return self._recovery_margin(u, self._hold_context(x, preview))

    def _hold_context(self, x: np.ndarray, preview: Preview):
        """``(state after holding u = 0 for one period, plan after the hold, preview one period
        later)`` from state ``x`` (n,): what :meth:`_after_hold` needs."""
        x = self._check_inputs(x, preview)
        grid1, values1, d_next = self._shift(preview)
        base = self._free_step(x, preview.values[0], d_next)
        return base, self._next_plans.get(grid1), values1

    def _recovery_margin(self, u: float, context) -> float:
        base, plan1, values1 = context
        x1 = base + self._gamma_u * u
        pred = plan1.predict(x1, values1)
        if pred.status is StopStatus.NOT_IN_PREVIEW:
            s = pred.direction
            far = float(self.system.C[0] @ plan1.end_state(x1, values1, s))
            up, lo = (far, pred.y) if s > 0 else (pred.y, far)
        else:
            up = pred.y_stop if pred.direction > 0 else pred.y
            lo = pred.y_stop if pred.direction < 0 else pred.y
        return min(self.y_max - up, self.y_max + lo)

    def _after_hold(self, u: float, context):
        base, plan1, values1 = context
        pred = plan1._predict_python(base + self._gamma_u * u, values1)
        if pred.status is StopStatus.NOT_IN_PREVIEW:
            return None
        y_max = self.y_max
        # the braked extremes after the hold and their gradients d/du (envelope theorem)
        if pred.direction > 0:
            up, g_up = pred.y_stop, float(pred.c_T[0])
            lo, g_lo = pred.y, self._c_gamma_u
        elif pred.direction < 0:
            up, g_up = pred.y, self._c_gamma_u
            lo, g_lo = pred.y_stop, float(pred.c_T[0])
        else:
            up = lo = pred.y
            g_up = g_lo = self._c_gamma_u
        return (y_max - up, -g_up), (y_max + lo, g_lo)

    def _project_python(
        self, u0: float, targets: tuple[float, float], context, u_max: float
    ) -> Projection:
        """The :class:`Projection` of ``u0`` onto the inputs in ``[-u_max, u_max]`` that meet
        both targets (``u`` the nearest such input found). The reference of the compiled
        ``_project`` of :mod:`prevlane._kernel` (run by ``sampled_step``); raises
        :class:`NonFiniteError` where that returns NOT_FINITE.

        Newton steps from ``u0`` toward the boundary of the violated condition. ``H`` need not
        be concave (see :meth:`_bracket`), so a step can land past the boundary, inside the
        feasible set with slack: the boundary then lies between that point and the previous,
        infeasible iterate, and :meth:`_bracket` bisects there. Every input returned as
        feasible has been evaluated and meets both targets to :data:`BOUNDARY_TOL`."""
        values = self._after_hold(u0, context)
        if values is None:
            return _projection(_NO_STOP_AFTER_HOLD, u0, None, -1)
        u, direction, active, u_bad = u0, 0, -1, math.nan
        for _ in range(2 * MAX_NEWTON):
            i = _violated(values, targets)
            if i < 0:
                if active >= 0 and values[active][0] - targets[active] > BOUNDARY_TOL:
                    return self._bracket(u_bad, u, values, active, targets, context)
                return _projection(_FEASIBLE, u, values, active)
            H, g = values[i]
            if g == 0.0:
                return _projection(_EMPTY, u, values, i)
            step_dir = 1 if g > 0.0 else -1
            if direction and step_dir != direction:
                return _projection(_EMPTY, u, values, i)  # the two conditions pull apart
            direction, active = step_dir, i
            u_new = u + (targets[i] + 0.5 * BOUNDARY_TOL - H) / g
            if u_new > u_max or u_new < -u_max:
                u_new = math.copysign(u_max, u_new)
                if u_new == u:
                    return _projection(_EMPTY, u, values, i)
            u_bad, u = u, u_new
            values = self._after_hold(u, context)
            if values is None:
                return _projection(_NO_STOP_AFTER_HOLD, u, None, i)
        return _projection(_EMPTY, u, values, active)

    def _bracket(
        self, u_bad: float, u_good: float, good, active: int, targets, context
    ) -> Projection:
        """Bisect between ``u_bad`` (violates a target, or has no braked stop after the hold)
        and ``u_good`` (meets both) until ``u_good`` lies on the boundary of condition
        ``active`` to :data:`BOUNDARY_TOL`, or the bracket is narrower than
        :data:`BRACKET_TOL` ``* u_max``; returns as :meth:`_project_python`.

        Why Newton alone is not enough: ``H`` is concave in ``u`` only while the sign of
        ``ydot`` after the hold and the braked stop's branch stay the same. Where ``ydot`` after
        the hold changes sign with ``u``, ``H`` switches between the braked extreme and the
        output after the hold, and the first zero of the braked ``ydot`` can jump (a dip of the
        braked ``ydot`` that touches zero for one ``u`` and not for the next), so ``H`` can even
        be discontinuous in ``u``. Bisection needs neither concavity nor continuity: the input
        returned always meets both targets."""
        width = BRACKET_TOL * self._u_max_scalar
        while good[active][0] - targets[active] > BOUNDARY_TOL and abs(u_good - u_bad) > width:
            mid = 0.5 * (u_bad + u_good)
            values = self._after_hold(mid, context)
            if values is not None and _violated(values, targets) < 0:
                u_good, good = mid, values
            else:
                u_bad = mid
        return _projection(_FEASIBLE, u_good, good, active)

    def __repr__(self) -> str:
        return (
            f"SampledPreviewCBF(y_max={self.y_max:g}, u_max={self.u_max.tolist()}, "
            f"period={self.period:g}, alpha={self.alpha!r})"
        )
