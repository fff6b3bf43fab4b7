r"""The preview control barrier function (Prev-CBF) in its verified form.

Setting (paper Section II): ``xdot = A x + B u + Bd d``, ``y = C x`` with ``C B = 0``,
``C A B != 0``, input box ``|u| <= u_max``, safety ``|y| <= y_max``, and a preview of ``d`` over
``[t, t + T_p]`` (Definition 1, Assumption 1).

Barrier (Lemma 1, eq. 10, restated)
-----------------------------------
Let ``s = sgn(ydot(t))`` and hold the braking input ``u_b = -s diag(sgn(C A B)) u_max`` from
``t`` on. With the previewed ``d`` the output is predicted exactly
(:mod:`prevlane.prediction`); the stopping time ``T_s`` is the first zero of the predicted
``ydot`` (Definition 6, Lemma 2 eq. 13), and ``y_stop = y_pred(t + T_s)`` is the extreme value
of the output under braking, i.e. ``C eps(t, T_s) - s D(t) u_max`` of eq. (12). The paper's
single barrier ``h = y_max + D u_max - s C eps = y_max - s y_stop`` switches between the upper
and the lower bound with ``sgn(ydot)`` and jumps at ``ydot = 0`` whenever ``y != 0``, so it is not
C^1 as Theorem 1 requires. We use two barriers that are C^1 (they meet ``y_max -+ y`` as
``ydot -> 0``, because ``T_s -> 0``)::

    h_up = y_max - y_stop   if ydot > 0,   else  y_max - y
    h_lo = y_max + y_stop   if ydot < 0,   else  y_max + y

Time derivative (replaces Proposition 1, eq. 15)
------------------------------------------------
Write ``y_pred(t + T) = C e^{AT} x(t) + C int_0^T e^{A(T-σ)} (B u_b + Bd d(t+σ)) dσ``. Then

``d/dt y_pred(t + T_s(t)) = ∂/∂t y_pred(t + T)|_{T=T_s} + ydot_pred(t + T_s) dT_s/dt``

and the second term vanishes because ``ydot_pred(t + T_s) = 0`` by definition of ``T_s``
(envelope argument). So no ``dT_s/dt`` (eq. 14) and no ``Delta(t)^{-1}`` (singular when the
braked acceleration vanishes at ``T_s``) is needed. The partial derivative is

``∂/∂t y_pred = C e^{A T_s} (A x + B u + Bd d(t)) + C int_0^{T_s} e^{A(T_s-σ)} Bd ddot(t+σ) dσ``.

Integrating the last term by parts and using ``ydot_pred(t + T_s) = 0`` and
``C A int_0^{T} e^{A(T-σ)} dσ B = C (e^{AT} - I) B = C e^{AT} B`` (since ``C B = 0``) reduces it to

``∂/∂t y_pred = c_T (u - u_b)``,   ``c_T = C e^{A T_s} B``  (1 x m),

hence on the braking side ``hdot = -s c_T (u - u_b)``, and on the other side ``hdot_up = -ydot``
(``hdot_lo = ydot``), independent of ``u``. In particular ``hdot(u_b) = 0``: whenever ``h >= 0``
and ``T_s`` exists, the braking input satisfies the barrier condition.

Constraint (replaces Proposition 2's ``P u <= q``, eq. 16)
---------------------------------------------------------
``hdot >= -alpha(h)`` on the braking side is the half-space

``s c_T u <= alpha(h) + s c_T u_b = alpha(h) - c_T diag(sgn(C A B)) u_max``,

and on the non-braking side ``0 u <= alpha(h) + |ydot|``. These are rows 0 (upper) and 1 (lower)
of ``G u <= b``.

Where the paper's printed formulas depart from this
---------------------------------------------------
* Proposition 1 (eq. 15) is wrong, not only mistyped: its ``eps_dot`` lacks the factor
  ``(1 + dT_s/dt)`` on ``A e^{A T_s} x + Bd d(t + T_s)``; its ``hdot`` is off by exactly
  ``s dT_s/dt (C A e^{A T_s} x + C Bd d(t + T_s))``, which is of the same order as ``hdot``
  itself along trajectories, and Proposition 2's ``P u <= q`` inherits the error (it admits
  inputs that violate the true condition). Lemma 2's ``dT_s/dt`` (eq. 14) is itself correct
  but is not needed.
* Typos: ``C E d(t)`` in eq. (13) means ``C Bd d(t)``; ``C A B d`` means ``C A Bd d``;
  ``C e^{A T_s} B u(t)`` inside ``eps_dot`` is ``e^{A T_s} B u``; eq. (13) misses ``sgn(ydot)``
  on ``|C A B| u_m``; Section IV-A's ``B_j = K_h + K_r`` means ``B_h + B_r``; several ``B`` /
  ``Bd`` swaps.
* Assumption 2 (``T_p = T_s``) is replaced by ``T_p >= T_s``: the preview only has to reach the
  stopping time; if it does not, the state is reported as uncertified
  (:attr:`BarrierStatus.NO_STOPPING_TIME`), never given a made-up ``T_s``.

Verification: ``tests/core/test_barrier_oracles.py`` checks ``h`` against brute-force ODE
prediction and ``hdot`` against central finite differences of ``h`` along simulated
trajectories.
"""

from __future__ import annotations

import math

import numpy as np

from prevlane._validation import positive_float
from prevlane.barrier import BarrierBase, BarrierEvaluation, BarrierStatus
from prevlane.classk import DEFAULT_GAMMA, LinearClassK
from prevlane.plan_cache import PlanCache
from prevlane.prediction import BrakingPlan, BrakingPrediction, StopStatus
from prevlane.preview import Preview
from prevlane.system import LinearSystem


class PreviewCBF(BarrierBase):
    """Two-sided Prev-CBF for ``|C x| <= y_max`` with input box ``|u| <= u_max``.

    Parameters
    ----------
    system : LinearSystem
    y_max : float > 0, output bound (units of y).
    u_max : float or (m,) > 0, input bound.
    alpha : gain ``gamma`` (1/s) of ``alpha(h) = gamma h`` (default
        :data:`prevlane.classk.DEFAULT_GAMMA` = 10/s) or an extended class-K callable.
    horizon : optional float > 0 (s): every preview must cover at least this horizon;
        :class:`prevlane.errors.PreviewTooShortError` otherwise. ``None`` accepts any preview
        (a stopping time beyond it is reported as :attr:`StopStatus.NOT_IN_PREVIEW`).
    """

    def __init__(
        self,
        system: LinearSystem,
        y_max: float,
        u_max: float | np.ndarray,
        alpha: object = DEFAULT_GAMMA,
        horizon: float | None = None,
    ) -> None:
        super().__init__(system, y_max, u_max, alpha)
        if horizon is not None:
            horizon = positive_float("horizon", horizon)
        self.horizon = horizon
        self._plans = PlanCache(system, self.u_max)
        self._gamma = self.alpha.gamma if isinstance(self.alpha, LinearClassK) else None
        self._m = system.n_inputs
        # |u_b| along the braking direction for one input: u_b = -s * _unit_brake
        self._unit_brake = float(-self.braking_input[0]) if self._m == 1 else math.nan
        self._last_grid: object = None
        self._last_plan: BrakingPlan | None = None

    def plan(self, preview: Preview) -> BrakingPlan:
        """The precomputed prediction for this preview's time grid (cached)."""
        grid = preview.grid
        if grid is not self._last_grid:
            if self.horizon is not None:
                preview.require_horizon(self.horizon)
            self._last_plan = self._plans.get(grid)
            self._last_grid = grid
        return self._last_plan

    def predict_braking(self, x: np.ndarray, preview: Preview) -> BrakingPrediction:
        """Stopping time and braked extreme from state ``x`` (n,) with ``preview``."""
        x = self._state(x, preview)
        grid = preview.grid
        plan = self._last_plan if grid is self._last_grid else self.plan(preview)
        return plan.predict(x, preview.values)

    def evaluate(self, x: np.ndarray, preview: Preview) -> BarrierEvaluation:
        """Barrier values and the constraint rows ``G u <= b`` at state ``x`` (n,)."""
        pred = self.predict_braking(x, preview)
        y_max, alpha, m = self.y_max, self.alpha, self._m
        s, y, ydot = pred.direction, pred.y, pred.ydot
        if pred.status is StopStatus.NOT_IN_PREVIEW:
            return BarrierEvaluation.not_in_preview(y_max, s, m, pred.u_brake, y, ydot)
        speed = abs(ydot)
        if s > 0:
            h_up, h_lo = y_max - pred.y_stop, y_max + y
        elif s < 0:
            h_up, h_lo = y_max - y, y_max + pred.y_stop
        else:
            h_up, h_lo = y_max - y, y_max + y
        if m == 1:
            g_brake = s * pred.c_T[0].item()
            hdot_brake = -g_brake * s * self._unit_brake  # s c_T u_b
            g_rows = ((g_brake,), (0.0,)) if s > 0 else ((0.0,), (g_brake,))
        else:
            g_vec = s * pred.c_T
            hdot_brake = float(g_vec @ pred.u_brake)
            zero = np.zeros(m)
            g_rows = (g_vec, zero) if s > 0 else (zero, g_vec)
        if s > 0:
            offsets = (hdot_brake, speed)
        elif s < 0:
            offsets = (speed, hdot_brake)
        else:
            offsets = (0.0, 0.0)
        if self._gamma is not None:
            bounds = (self._gamma * h_up + offsets[0], self._gamma * h_lo + offsets[1])
        else:
            bounds = (alpha(h_up) + offsets[0], alpha(h_lo) + offsets[1])
        return BarrierEvaluation(
            status=BarrierStatus.CERTIFIED,
            h_up=h_up,
            h_lo=h_lo,
            rows=g_rows,
            bounds=bounds,
            hdot_offset=offsets,
            u_brake=pred.u_brake,
            y=y,
            ydot=ydot,
            stopping_time=pred.stopping_time,
            stop_status=pred.status,
            y_stop=pred.y_stop,
        )

    def __repr__(self) -> str:
        return (
            f"PreviewCBF(y_max={self.y_max:g}, u_max={self.u_max.tolist()}, alpha={self.alpha!r}, "
            f"horizon={self.horizon})"
        )
