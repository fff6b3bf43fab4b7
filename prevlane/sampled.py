r"""The sampled-data Prev-CBF: the input is held for one control period, then the car brakes.

Why
---
The continuous-time constraint of :mod:`prevlane.prevcbf` is ``s c_T u <= alpha(h) - ...`` with
``c_T = C e^{A T_s} B``. Because ``C B = 0``, ``c_T ~ C A B T_s -> 0`` whenever ``ydot`` crosses
zero, e.g. while the filter holds the output at the bound: the constraint loses its grip on
``u``. A sampled-data loop that holds each input for a period ``tau`` then alternates between
"inactive" and "active" (measured on the lane-keeping model: about 600 switches per second)
and creeps past ``y_max`` by an amount proportional to ``tau``.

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

where ``h_i`` are the barriers at the current state. The braked maximum is the maximum over
time of functions affine in ``u``, so it is convex in ``u`` and ``H_i`` is concave: each
condition is an interval of ``u`` (one input). Its boundary is found by Newton's method from
the legacy input, which for a concave function approaches the boundary monotonically from the
infeasible side; the derivative is exact by the envelope argument
(``dH_up/du = -C e^{A T_s'} Gamma_u``, ``T_s'`` the stopping time after the hold).

Guarantee: at every control instant ``h >= 0`` is kept (forward invariance of the sampled
set), so ``|y| <= y_max`` at the instants. Between them the output can pass a turning point
inside a hold; it then exceeds its value at the next instant by at most ``ydot^2 / (2 |yddot|)``
at the start of that hold, which at the bound (where ``|ydot|`` is of order ``|yddot| tau``) is
of order ``|yddot| tau^2 / 8`` and in practice far smaller (``tests/test_sampled_cbf.py``
measures it between samples). Requiring the extreme inside the hold as a constraint too was
tried and rejected: at the bound it is nearly independent of ``u`` (the turning point comes
before the input acts), which made the held input oscillate from step to step. As
``tau -> 0`` the condition tends to the continuous-time one. The gradient
``C Gamma_u ~ C A B tau^2 / 2`` does not vanish at ``T_s = 0``, so the filter keeps its
authority at turning points and holds the output at the bound without switching.

Limitation: one input (``m = 1``).
"""

from __future__ import annotations

import math

import numpy as np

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

#: Newton on the barrier boundary stops when ``|H - target|`` (units of y) is below this; the
#: iterates approach the boundary from the infeasible side, so this bounds the violation.
BOUNDARY_TOL = 1e-10
#: Largest number of Newton steps on one boundary.
MAX_NEWTON = 30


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
        kernel for ``alpha(h) = gamma h`` when it is built; :meth:`evaluate_python` is the
        reference (the same steps).
        """
        x = self._state(x, preview)
        if self._grid_state[0] is not preview.grid:
            self._prepare(preview)
        u0 = self._nominal(u_nominal)
        if not self._compiled:
            return self._evaluate_python(x, preview.values, u0)
        _, now_plan, plan1, index, lam = self._grid_state
        values = preview.values
        values1, d_next = self._after_period(values, index, lam)
        (now_code, s, y, ydot, t_stop, y_stop, h_up, h_lo, t_up, t_lo, code, u_ref, H_up, g_up,
         H_lo, g_lo) = _compiled.sampled_step(
            now_plan._kernel, plan1._kernel, x, values, values1, d_next, self._stepper._free,
            self._gamma_u, u0, self.y_max, self.period, self._gamma, self._u_max_scalar,
            self._c_gamma_u, BOUNDARY_TOL, MAX_NEWTON,
        )  # fmt: skip
        if now_code == _compiled.NOT_FINITE or code == 3:
            raise NonFiniteError(f"x must be finite, got {x.tolist()}")
        if now_code == _compiled.NOT_IN_PREVIEW:
            return self._no_stop_now(s, y, ydot, now_plan._brake[s])
        if now_code == _compiled.FOUND:
            stop_status, u_brake = StopStatus.FOUND, now_plan._brake[s]
        else:
            stop_status, u_brake = StopStatus.AT_REST, np.zeros(1)
        after = None if code == 2 else ((H_up, g_up), (H_lo, g_lo))
        return self._certified(
            h_up, h_lo, (t_up, t_lo), u_ref, after, code == 0, u_brake, y, ydot, t_stop,
            stop_status, y_stop,
        )  # fmt: skip

    def evaluate_python(
        self, x: np.ndarray, preview: Preview, u_nominal: np.ndarray | float | None = None
    ) -> BarrierEvaluation:
        """:meth:`evaluate` in Python and numpy (any class-K ``alpha``): the reference."""
        x = self._check_inputs(x, preview, finite=False)
        if self._grid_state[0] is not preview.grid:
            self._prepare(preview)
        return self._evaluate_python(x, preview.values, self._nominal(u_nominal))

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
    def _after_period(
        values: np.ndarray, index: int, lam: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Preview samples one period later and their first sample ``d(t + period)``."""
        if index >= 0:
            return values[index:], values[index]
        j = -index
        d_next = (1.0 - lam) * values[j - 1] + lam * values[j]
        return np.vstack([d_next[None, :], values[j:]]), d_next

    def _no_stop_now(self, s: int, y: float, ydot: float, u_brake: np.ndarray):
        nan = math.nan
        h_free = self.y_max + s * y
        h_up, h_lo = (nan, h_free) if s > 0 else (h_free, nan)
        return BarrierEvaluation(
            BarrierStatus.NO_STOPPING_TIME, h_up, h_lo, np.zeros((0, 1)), np.zeros(0),
            (nan, nan), u_brake, y, ydot, nan, StopStatus.NOT_IN_PREVIEW, nan,
        )  # fmt: skip

    def _evaluate_python(self, x: np.ndarray, values: np.ndarray, u0: float):
        _, now_plan, plan1, index, lam = self._grid_state
        now = now_plan.predict_python(x, values)  # raises NonFiniteError for a non-finite x
        if now.status is StopStatus.NOT_IN_PREVIEW:
            return self._no_stop_now(now.direction, now.y, now.ydot, now.u_brake)
        s, y_max = now.direction, self.y_max
        h_up = y_max - (now.y_stop if s > 0 else now.y)
        h_lo = y_max + (now.y_stop if s < 0 else now.y)
        targets = (self._target(h_up), self._target(h_lo))
        values1, d_next = self._after_period(values, index, lam)
        context = (self._free_step(x, values[0], d_next), plan1, values1)
        u_ref, after, feasible = self._project_python(u0, targets, context, self._u_max_scalar)
        return self._certified(
            h_up, h_lo, targets, u_ref, after, feasible, now.u_brake, now.y, now.ydot,
            now.stopping_time, now.status, now.y_stop,
        )  # fmt: skip

    def _certified(
        self, h_up, h_lo, targets, u_ref, after, feasible, u_brake, y, ydot, t_stop, stop_status,
        y_stop,
    ) -> BarrierEvaluation:  # fmt: skip
        """The evaluation from the barriers now and after the hold (tangent rows at u_ref)."""
        if after is None:  # no braked stop inside the preview after the hold
            nan = math.nan
            return BarrierEvaluation(
                BarrierStatus.NO_STOPPING_TIME, h_up, h_lo, np.zeros((0, 1)), np.zeros(0),
                (nan, nan), u_brake, y, ydot, t_stop, stop_status, y_stop,
            )  # fmt: skip
        (H_up, g_up), (H_lo, g_lo) = after
        if not feasible:
            rows = ((0.0,), (0.0,))
            bounds = (-1.0, -1.0)  # empty: no input meets the sampled condition
        else:
            # tangent rows: H_i(u_ref) + g_i (u - u_ref) >= target_i  <=>  -g_i u <= ...
            rows = ((-g_up,), (-g_lo,))
            bounds = (H_up - targets[0] - g_up * u_ref, H_lo - targets[1] - g_lo * u_ref)
        tau = self.period
        offsets = ((H_up - h_up) / tau, (H_lo - h_lo) / tau)  # difference quotients at u_ref
        return BarrierEvaluation(
            BarrierStatus.CERTIFIED, h_up, h_lo, rows, bounds, offsets, u_brake, y, ydot, t_stop,
            stop_status, y_stop,
        )  # fmt: skip

    def _free_step(self, x: np.ndarray, d0: np.ndarray, d_next: np.ndarray) -> np.ndarray:
        """State one period ahead with ``u = 0`` (``x1(u) = this + Gamma_u u``)."""
        return self._stepper.free_step(x, d0, d_next)

    def _target(self, h: float) -> float:
        """Discrete-time counterpart of ``hdot >= -alpha(h)``: ``h - tau alpha(h)``, >= 0 if
        ``h >= 0``."""
        target = h - self.period * self.alpha(h)
        return max(target, 0.0) if h >= 0.0 else target

    def barriers_after_hold(self, u: float, x: np.ndarray, preview: Preview):
        """``((H_up, dH_up/du), (H_lo, dH_lo/du))`` for input ``u`` held one period from ``x``
        (None if a braked stop after the hold is not inside the preview)."""
        x = self._check_inputs(x, preview)
        grid1, values1, d_next = self._shift(preview)
        d0 = preview.values[0]
        base = self._free_step(x, d0, d_next)
        return self._after_hold(u, (base, self._next_plans.get(grid1), values1))

    def _after_hold(self, u: float, context):
        base, plan1, values1 = context
        pred = plan1.predict_python(base + self._gamma_u * u, values1)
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

    def _project_python(self, u0: float, targets: tuple[float, float], context, u_max: float):
        """Nearest ``u`` to ``u0`` in ``[-u_max, u_max]`` meeting both targets (concave H):
        ``(u, ((H_up, dH_up/du), (H_lo, dH_lo/du)) or None, feasible)``. The reference of the
        compiled ``_project`` of ``prevlane._kernel`` (run by ``sampled_step``)."""
        values = self._after_hold(u0, context)
        if values is None:
            return u0, None, False
        u = u0
        direction = 0
        for _ in range(2 * MAX_NEWTON):
            if values[0][0] - targets[0] < -BOUNDARY_TOL:
                i = 0
            elif values[1][0] - targets[1] < -BOUNDARY_TOL:
                i = 1
            else:
                return u, values, True
            H, g = values[i]
            if g == 0.0:
                return u, values, False
            step_dir = 1 if g > 0.0 else -1
            if direction and step_dir != direction:
                return u, values, False  # the two conditions pull apart: empty set
            direction = step_dir
            u_new = u + (targets[i] - H) / g
            if u_new > u_max or u_new < -u_max:
                u_new = math.copysign(u_max, u_new)
                if u_new == u:
                    return u, values, False
            u = u_new
            values = self._after_hold(u, context)
            if values is None:
                return u, None, False
        return u, values, False

    def __repr__(self) -> str:
        return (
            f"SampledPreviewCBF(y_max={self.y_max:g}, u_max={self.u_max.tolist()}, "
            f"period={self.period:g}, alpha={self.alpha!r})"
        )
