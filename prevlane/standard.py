"""The standard lane-keeping CBF baseline (Ames et al. 2017; paper eq. 18-21).

It assumes the output can always be decelerated at a constant ``a_max`` and restricts the input
so that ``|yddot| <= a_max``. With ``yddot = f0 + C A B u``, where
``f0 = C A^2 x + C A Bd d + C Bd ddot`` collects everything but the input, the restriction is
(eq. 19 and 21 in the plant-specific forms ``u in [(-I a_max + F0), (I a_max + F0)]`` and
``u in [(-M a_max + F0)/C_f, (M a_max + F0)/C_f]``)::

    C A B u <= a_max - f0,     -C A B u <= a_max + f0.

The barrier (eq. 20) ``h = y_max - sgn(ydot) y - ydot^2 / (2 a_max)`` is used as the same pair of
C^1 barriers as the Prev-CBF (identical to eq. 20 on the braking side)::

    h_up = y_max - y - max(ydot, 0)^2 / (2 a_max),   h_lo = y_max + y - min(ydot, 0)^2 / (2 a_max)

with ``hdot_up = -ydot - max(ydot, 0) yddot / a_max`` (and the mirror image), linear in ``u``.
Its stopping time is ``|ydot| / a_max``. ``a_max`` comes from the input bound and worst-case
bounds of the other terms (eq. 18); ``a_max <= 0`` means the baseline has no authority at this
``u_max`` (the paper's "infeasible"): the barrier is still constructed, :attr:`feasible` is
False and every evaluation reports :attr:`BarrierStatus.NO_AUTHORITY`.

The current disturbance ``d(t)`` (and, only if ``C Bd != 0``, its current rate) is read from the
first preview sample(s); nothing further ahead is used.
"""

from __future__ import annotations

import math

import numpy as np

from prevlane._validation import finite_float
from prevlane.barrier import BarrierBase, BarrierEvaluation, BarrierStatus
from prevlane.classk import DEFAULT_GAMMA, LinearClassK
from prevlane.errors import NonFiniteError
from prevlane.prediction import StopStatus
from prevlane.preview import Preview
from prevlane.system import LinearSystem


class StandardCBF(BarrierBase):
    """Ames et al. lane-keeping CBF with acceleration bound ``a_max`` (units of y / s^2)."""

    n_constraints = 4

    def __init__(
        self,
        system: LinearSystem,
        y_max: float,
        u_max: float | np.ndarray,
        a_max: float,
        alpha: object = DEFAULT_GAMMA,
    ) -> None:
        super().__init__(system, y_max, u_max, alpha)
        self.a_max = finite_float("a_max", a_max)
        c, a, bd = system.C[0], system.A, system.Bd
        self._ca2 = c @ a @ a
        self._cabd = c @ a @ bd
        self._cbd = c @ bd
        self._ca = system.CA[0]
        self._cab = system.CAB[0]
        self._uses_rate = bool(np.any(self._cbd != 0.0))
        # [y, ydot, f0 without the rate term] = W x + D d(t)
        self._W = np.vstack([c, self._ca, self._ca2])
        self._D = np.vstack([np.zeros(bd.shape[1]), self._cbd, self._cabd])
        self._m = system.n_inputs
        self._gamma = self.alpha.gamma if isinstance(self.alpha, LinearClassK) else None
        self._brakes = {1: self.braking_input, -1: -self.braking_input, 0: np.zeros(self._m)}
        self._cab0 = float(self._cab[0])

    @property
    def feasible(self) -> bool:
        """False when ``a_max <= 0``: the baseline cannot be applied at this ``u_max``."""
        return self.a_max > 0.0

    def evaluate(self, x: np.ndarray, preview: Preview) -> BarrierEvaluation:
        """Barrier values and rows ``G u <= b`` (2 barrier rows, 2 acceleration rows)."""
        x = self._state(x, preview)
        values = preview.values
        d0 = values[0]
        y, ydot, f0 = (self._W.dot(x) + self._D.dot(d0)).tolist()
        if not math.isfinite(y + ydot + f0):  # any NaN or infinity in x reaches all three
            raise NonFiniteError(f"x must be finite, got {x.tolist()}")
        s = (ydot > 0.0) - (ydot < 0.0)
        u_brake = self._brakes[s]
        m = self._m
        if not self.a_max > 0.0:
            nan = math.nan
            status = BarrierStatus.NO_AUTHORITY
            return BarrierEvaluation.uncertified(status, nan, nan, m, u_brake, y, ydot)
        if self._uses_rate:
            rate = (values[1] - values[0]) / preview.times[1]
            f0 += float(self._cbd @ rate)
        a_max = self.a_max
        speed = abs(ydot)
        if m == 1:
            cab = self._cab0
            brake_row: object = ((ydot / a_max) * cab,)
            zero: object = (0.0,)
            accel_rows: tuple = ((cab,), (-cab,))
        else:
            brake_row = (ydot / a_max) * self._cab
            zero = np.zeros(m)
            accel_rows = (self._cab, -self._cab)
        if s > 0:
            h_up = self.y_max - y - ydot * ydot / (2.0 * a_max)
            h_lo = self.y_max + y
            offsets = (-speed - ydot * f0 / a_max, speed)
            rows = (brake_row, zero)
        elif s < 0:
            h_up = self.y_max - y
            h_lo = self.y_max + y - ydot * ydot / (2.0 * a_max)
            offsets = (speed, -speed - ydot * f0 / a_max)
            rows = (zero, brake_row)
        else:
            h_up, h_lo = self.y_max - y, self.y_max + y
            offsets = (0.0, 0.0)
            rows = (zero, zero)
        if self._gamma is not None:
            a_up, a_lo = self._gamma * h_up, self._gamma * h_lo
        else:
            a_up, a_lo = self.alpha(h_up), self.alpha(h_lo)
        bounds = (a_up + offsets[0], a_lo + offsets[1], a_max - f0, a_max + f0)
        stop = speed / a_max
        status = StopStatus.FOUND if s else StopStatus.AT_REST
        y_stop = y + s * ydot * ydot / (2.0 * a_max)
        return BarrierEvaluation(
            status=BarrierStatus.CERTIFIED,
            h_up=h_up,
            h_lo=h_lo,
            rows=rows + accel_rows,
            bounds=bounds,
            hdot_offset=offsets,
            u_brake=u_brake,
            y=y,
            ydot=ydot,
            stopping_time=stop,
            stop_status=status,
            y_stop=y_stop,
        )

    def __repr__(self) -> str:
        return (
            f"StandardCBF(y_max={self.y_max:g}, u_max={self.u_max.tolist()}, "
            f"a_max={self.a_max:g}, alpha={self.alpha!r})"
        )
