"""One evaluation of the limited-preview Prev-CBF on a plan, in pure Python and numpy: the
reference of the compiled kernel :mod:`prevlane._limited_kernel` (``docs/limited_preview.md``
sections 3 and 5).

:class:`_Step` holds the centre rows of one state (the chunk products of the plan), the
suprema of ``V_i`` over the knots and cells (a local maximum inside a cell refined by
safeguarded Newton steps on its polynomial), the tail certificate, and the projection of the
nominal input onto the admissible interval by Newton cuts at the exact maximiser.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from prevlane._limited_tail import _interval_of_ball
from prevlane.barrier import BarrierEvaluation, BarrierStatus
from prevlane.cell_roots import derivatives, horner, interior_minimum
from prevlane.errors import NonFiniteError
from prevlane.prediction import StopStatus

if TYPE_CHECKING:
    from prevlane._limited_plan import _Plan
    from prevlane.limited import LimitedPreviewCBF

#: An input meets a condition when ``sup V_i - Y_i <= SUP_TOL`` (units of y).
SUP_TOL = 1e-12
#: Newton steps for a stationary point in a cell stop below this step (s).
ROOT_TOL = 1e-10
#: Most Newton cuts on the admissible interval in one evaluation.
MAX_CUTS = 40

#: Codes of a step's outcome (:func:`evaluation_from`; the compiled kernel uses the same).
CERTIFIED, EMPTY, NO_STOP_NOW, NO_STOP_AFTER_HOLD, NOT_FINITE = range(5)


class _Sup(NamedTuple):
    """The supremum of ``V_i`` over a region: ``value``; ``cell`` and ``offset`` (s into it) where
    it is attained (``offset`` 0: at the cell's start knot; ``cell`` == number of cells: at
    ``S``)."""

    value: float
    cell: int
    offset: float


class _Step:
    """One evaluation: the centre rows for this state, and the suprema built on them. ``V``
    rows are (2, 5, cells + 1) arrays: bound (0 upper, 1 lower) by the layout of :class:`_Plan`."""

    def __init__(self, barrier: LimitedPreviewCBF, plan: _Plan, x, values, flight) -> None:
        self.barrier, self.plan = barrier, plan
        samples = values.reshape(-1)
        rows = np.zeros(plan.layout)
        state, zs = x, []
        for chunk in plan.chunks:
            z = np.concatenate((state, flight, samples[chunk.sample_start : chunk.sample_stop]))
            out = chunk.matrix.dot(z)
            if chunk.count:
                rows[:, chunk.first : chunk.first + chunk.count] = out[: 5 * chunk.count].reshape(
                    5, chunk.count
                )
            state = out[5 * chunk.count :]
            zs.append(z)
        if not math.isfinite(state.sum()):
            raise NonFiniteError(f"x must be finite, got {np.asarray(x).tolist()}", field="x")
        rows[0, plan.cells] = plan.c_row.dot(state)
        self.q = rows + plan.c  # centre rows, u = 0, no braking
        self.tail_base = plan.tail_gain.dot(state) + plan.tail_shift
        self._products: tuple[float, float, float] | None = None
        self.zs = zs
        self._cell_core: dict[int, np.ndarray] = {}
        self.y = float(plan.c_row.dot(x))
        self.ydot = float(plan.ca_row.dot(x) + plan.cbd_row.dot(values[0]))

    # -- rows and suprema --------------------------------------------------------------------

    def rows_now(self) -> np.ndarray:
        """``V_i`` rows with each bound braking from ``tau_d``."""
        return self.plan.signs3 * self.q + self.plan.k_now

    def rows_after(self, u: float) -> np.ndarray:
        """``V_i`` rows with ``u`` held, then each bound's braking input."""
        plan = self.plan
        return plan.signs3 * (self.q + plan.b * u) + plan.k_after

    def _coefficients(self, i: int, cell: int, u: float | None) -> list[float]:
        """Polynomial coefficients of ``V_i`` on ``cell`` (``u`` None: braking from ``tau_d``)."""
        plan = self.plan
        core = self._cell_core.get(cell)
        if core is None:
            core = plan.taylor_core[cell].dot(self.zs[plan.chunk_of[cell]])
            self._cell_core[cell] = core
        s = plan.signs[i]
        if u is None:
            return (s * core + plan.t_now[i, cell]).tolist()
        return (s * core + plan.t_after[i, cell] + u * plan.t_b[i, cell]).tolist()

    def sups(self, values: np.ndarray, start: int, u: float | None) -> list[_Sup]:
        """``sup V_i`` for both bounds over the knots and cells from ``start``: the largest knot
        value, or a larger local maximum inside a cell where ``V'`` turns from + to - (or
        ``V''`` changes sign: a dip or a bump of ``V'`` between the knots), refined on the
        cell's polynomial."""
        cells = self.plan.cells
        knots = values[:, 0, start:]
        top = knots.argmax(axis=1).tolist()
        best = [_Sup(float(knots[i, top[i]]), start + top[i], 0.0) for i in (0, 1)]
        block = values[:, 1:, start:cells]  # (2, 4, cells): V' start, V' end, V'' start, end
        positive = block > 0.0
        # V' from + to - (True > False), or V'' changing sign (a possible dip or bump)
        flags = (positive[:, 0] > positive[:, 1]) | (positive[:, 2] != positive[:, 3])
        if not flags.any():
            return best
        for i, c in zip(*(index.tolist() for index in np.nonzero(flags)), strict=True):
            f_lo, f_hi, g_lo, g_hi = block[i, :, c].tolist()
            if f_lo > 0.0 and f_hi <= 0.0:
                kind = 0
            elif f_lo > 0.0 and g_lo < 0.0 < g_hi:
                kind = 1
            elif f_hi < 0.0 and g_lo > 0.0 > g_hi:
                kind = 2
            else:
                continue
            found = self._cell_max(i, start + c, u, kind, (f_lo, f_hi, g_lo, g_hi))
            if found is not None and found[1] > best[i].value:
                best[i] = _Sup(found[1], start + c, found[0])
        return best

    def _cell_max(self, i, cell, u, kind, ends) -> tuple[float, float] | None:
        """``(offset, V_i)`` at a local maximum inside ``cell`` of the given kind (0: ``V'`` goes
        from + to -; 1: a dip of ``V'`` below 0; 2: a bump above 0), None if there is none;
        ``ends``: ``V'`` and ``V''`` at the cell's start and end."""
        h = float(self.plan.lengths[cell])
        coeffs = self._coefficients(i, cell, u)
        f_lo, f_hi, g_lo, g_hi = ends
        if kind == 0:
            guess = _hermite_root(h, f_lo, f_hi, g_lo, g_hi)
            return _stationary(coeffs[::-1], 0.0, h, f_lo, f_hi, guess)
        if kind == 1:
            minimum = interior_minimum(coeffs, 1, h)
            if minimum is None:
                return None
            return _stationary(coeffs[::-1], 0.0, minimum[0], f_lo, minimum[1])
        peak = interior_minimum(coeffs, -1, h)
        if peak is None:
            return None
        return _stationary(coeffs[::-1], peak[0], h, -peak[1], f_hi)

    def slope(self, i: int, where: _Sup) -> float:
        """``d V_i / du`` at the maximiser ``where``: ``s b(sigma)``."""
        plan = self.plan
        s = plan.signs[i]
        if where.offset == 0.0:
            return float(s * plan.b[0, where.cell])
        return float(s * horner(plan.t_b[0, where.cell].tolist(), where.offset))

    # -- the tail beyond S ------------------------------------------------------------------

    def _tail_norm(self, i: int, u: float) -> float:
        """``||delta_H(S)||_P`` of ``V_i``'s trajectory with ``u`` held: the Hurwitz modes'
        distance from their steady state under bound ``i``'s braking input (the norm of
        ``base + u beta + s gamma``, from the products of :meth:`_tail_products`)."""
        aa, ab, ag = self._tail_products()
        bb, gg, bg = self.plan.tail_products
        s = self.plan.signs[i]
        square = aa + u * u * bb + gg + 2.0 * (u * ab + s * ag + s * u * bg)
        return math.sqrt(max(square, 0.0))

    def _tail_products(self) -> tuple[float, float, float]:
        """``(base.base, base.beta, base.gamma)`` of this state (computed once)."""
        products = self._products
        if products is None:
            plan = self.plan
            base = self.tail_base
            products = (
                float(base.dot(base)),
                float(base.dot(plan.tail_beta)),
                float(base.dot(plan.tail_gamma)),
            )
            self._products = products
        return products

    def tail(self, i: int, u: float, values: np.ndarray) -> tuple[bool, float]:
        """``(certified, cap)`` for ``V_i`` on ``[S, inf)`` with ``u`` held (bound ``i``'s
        braking input for the barrier now). ``p = 0``: ``cap`` bounds ``V_i`` there; ``p >= 1``:
        certified when ``V_i`` cannot rise past ``V_i(S)`` (``cap`` is then ``-inf``)."""
        plan, modes = self.plan, self.barrier._modes
        level = plan.tail_level[i] + modes.beta * self._tail_norm(i, u)
        if modes.p == 0:
            return True, level
        if level > 0.0 or (modes.p == 2 and values[i, 2, plan.cells - 1] > 0.0):
            return False, math.inf
        return True, -math.inf

    def tail_interval(self, i: int, top: float) -> tuple[float, float] | None:
        """The inputs ``u`` after which the tail of ``V_i`` is certified (for ``p = 0``: stays
        at most ``top``), an interval; None when there is none."""
        plan, modes = self.plan, self.barrier._modes
        limit = (top - plan.tail_level[i]) if modes.p == 0 else -plan.tail_level[i]
        if modes.beta == 0.0:
            interval = (-math.inf, math.inf) if limit >= 0.0 else None
        else:
            # ||a + u beta|| <= limit / beta_p with a = base + s gamma
            aa, ab, ag = self._tail_products()
            bb, gg, bg = plan.tail_products
            s = plan.signs[i]
            interval = _interval_of_ball(
                aa + 2.0 * s * ag + gg, ab + s * bg, bb, limit / modes.beta
            )
        if interval is None or modes.p != 2:
            return interval
        # V_i'(S; u) <= 0: s (q + b u) + k <= 0 at the end of the last cell
        last = plan.cells - 1
        s = plan.signs[i]
        offset = s * self.q[2, last] + plan.k_after[2, last]
        gain = s * plan.b[2, last]
        lo, hi = interval
        if gain > 0.0:
            hi = min(hi, -offset / gain)
        elif gain < 0.0:
            lo = max(lo, -offset / gain)
        elif offset > 0.0:
            return None
        return (lo, hi) if lo <= hi else None

    # -- the evaluation ----------------------------------------------------------------------

    def barrier_now(self) -> tuple[list[float], list[_Sup]]:
        """``[h_up, h_lo]`` (NaN where the tail is not certified) and where the suprema are."""
        values = self.rows_now()
        plan, b = self.plan, self.barrier
        found = self.sups(values, 0, None)
        hs = []
        for i in (0, 1):
            certified, cap = self.tail(i, plan.ub * plan.signs[i], values)
            hs.append(b.y_max - max(found[i].value, cap) if certified else math.nan)
        return hs, found

    def recovery_margin(self, u: float) -> float:
        """``min(H_up, H_lo)`` after holding ``u``, over the horizon (and the tail cap of a
        stable plant)."""
        values = self.rows_after(u)
        b = self.barrier
        found = self.sups(values, self.plan.after_start, u)
        tops = [found[i].value for i in (0, 1)]
        if b._modes.p == 0:
            tops = [max(tops[i], self.tail(i, u, values)[1]) for i in (0, 1)]
        return b.y_max - max(tops)

    def evaluation(self, u0: float) -> BarrierEvaluation:
        """The evaluation for the nominal input ``u0`` (:func:`evaluation_from` of
        :meth:`outcome`)."""
        return evaluation_from(self.barrier, self.plan, u0, self.outcome(u0))

    def outcome(self, u0: float) -> tuple:
        """The numbers of the evaluation for the nominal input ``u0``, in the layout of
        :func:`evaluation_from` (the compiled kernel returns the same tuple)."""
        b, plan = self.barrier, self.plan
        (h_up, h_lo), where = self.barrier_now()
        nan = math.nan
        if math.isnan(h_up) or math.isnan(h_lo):
            return (
                NO_STOP_NOW,
                h_up,
                h_lo,
                nan,
                nan,
                nan,
                -1,
                nan,
                nan,
                nan,
                nan,
                self.y,
                self.ydot,
                nan,
                nan,
            )
        # the bound at risk: the smaller barrier
        risk = 0 if h_up <= h_lo else 1
        stop = where[risk]
        t_stop = float(plan.knots[stop.cell] + stop.offset)
        y_stop = stop.value if risk == 0 else -stop.value
        targets = (b._target(h_up), b._target(h_lo))
        outcome = self._project(u0, targets)
        if outcome is None:  # no input after which the worst case is certified to turn back
            code, u_ref, active, H, gradients = NO_STOP_AFTER_HOLD, nan, -1, (nan, nan), (nan, nan)
        else:
            u_ref, active, H, gradients = outcome
            if u_ref is None:
                code, u_ref, H, gradients = EMPTY, nan, (nan, nan), (nan, nan)
            else:
                code = CERTIFIED
        return (
            code,
            h_up,
            h_lo,
            t_stop,
            y_stop,
            u_ref,
            active,
            *H,
            *gradients,
            self.y,
            self.ydot,
            *targets,
        )

    def _project(self, u0: float, targets: tuple[float, float]):
        """The projection of ``u0`` onto the admissible interval: ``(u, active, (H_up, H_lo),
        (dH_up/du, dH_lo/du))`` with ``active`` the bound whose condition ``u`` lies on (-1:
        none), ``u`` None when the interval is empty; None when no input has a certified tail
        (no finite barrier after the hold)."""
        b, plan = self.barrier, self.plan
        u_max = b._u_max_scalar
        top = (b.y_max - targets[0], b.y_max - targets[1])
        lo, hi, owner_lo, owner_hi = -u_max, u_max, -1, -1
        for i in (0, 1):
            interval = self.tail_interval(i, top[i])
            if interval is None:
                return None
            if interval[0] > lo:
                lo, owner_lo = interval[0], i
            if interval[1] < hi:
                hi, owner_hi = interval[1], i
        if lo > hi:
            return None
        empty = None, -1, None, None
        start = plan.after_start
        u = min(max(u0, lo), hi)
        values = self.rows_after(u)
        found = self.sups(values, start, u)
        if u == u0 and found[0].value <= top[0] and found[1].value <= top[1]:
            return self._admitted(u, u0, values, found, lo, hi, -1, -1)
        # the knots: a_i + s b u <= top_i at every knot after the hold
        a = plan.signs2 * self.q[0, start:] + plan.k_after[0, start:]
        room = np.array(top)[:, None] - a
        if plan.flat_knots is not None and np.any(room[plan.flat_knots] < -SUP_TOL):
            return empty
        ratio = room * plan.inv_slope
        highs = ratio.min(axis=1, where=plan.rising, initial=math.inf).tolist()
        lows = (
            ratio.max(axis=1, where=plan.falling, initial=-math.inf).tolist()
            if plan.any_falling
            else (-math.inf, -math.inf)
        )
        for i in (0, 1):
            if highs[i] < hi:
                hi, owner_hi = highs[i], i
            if lows[i] > lo:
                lo, owner_lo = lows[i], i
        if lo > hi:
            return empty
        # Newton cuts at the exact maximiser until both conditions hold
        u = min(max(u0, lo), hi)
        for _ in range(MAX_CUTS):
            values = self.rows_after(u)
            found = self.sups(values, start, u)
            excess = (found[0].value - top[0], found[1].value - top[1])
            i = 0 if excess[0] >= excess[1] else 1
            if excess[i] <= 0.0:
                break
            slope = self.slope(i, found[i])
            if slope == 0.0:
                if excess[i] <= SUP_TOL:
                    break
                return empty
            cut = u - excess[i] / slope  # the condition at this sigma is affine in u
            if slope > 0.0:
                if cut < hi:
                    hi, owner_hi = cut, i
            elif cut > lo:
                lo, owner_lo = cut, i
            if lo > hi:
                if lo - hi > SUP_TOL * u_max:
                    return empty
                lo = hi
            new = min(max(u0, lo), hi)
            if abs(new - u) <= 1e-15 * u_max:  # no progress left: rounding
                if excess[i] > SUP_TOL:
                    return empty
                u = new
                values = self.rows_after(u)
                found = self.sups(values, start, u)
                break
            u = new
        else:
            return empty
        if max(found[0].value - top[0], found[1].value - top[1]) > SUP_TOL:
            return empty
        return self._admitted(u, u0, values, found, lo, hi, owner_lo, owner_hi)

    def _admitted(self, u, u0, values, found, lo, hi, owner_lo, owner_hi):
        """The result of :meth:`_project` for the admissible input ``u`` (its rows ``values``
        and suprema ``found``), on the boundary ``lo`` or ``hi`` of the condition of bound
        ``owner_lo`` or ``owner_hi`` when it differs from ``u0``."""
        b = self.barrier
        tops = [found[0].value, found[1].value]
        if b._modes.p == 0:
            tops = [max(tops[i], self.tail(i, u, values)[1]) for i in (0, 1)]
        H = (b.y_max - tops[0], b.y_max - tops[1])
        gradients = (-self.slope(0, found[0]), -self.slope(1, found[1]))
        active = -1
        if u == hi and u < u0:
            active = owner_hi
        elif u == lo and u > u0:
            active = owner_lo
        return u, active, H, gradients


def evaluation_from(barrier: LimitedPreviewCBF, plan: _Plan, u0: float, outcome: tuple):
    """The :class:`~prevlane.barrier.BarrierEvaluation` of one step from its numbers
    ``outcome = (code, h_up, h_lo, t_stop, y_stop, u_ref, active, H_up, H_lo, dH_up/du,
    dH_lo/du, y, ydot, target_up, target_lo)`` (:meth:`_Step.outcome` or the compiled kernel):
    ``code`` one of :data:`CERTIFIED`, :data:`EMPTY`, :data:`NO_STOP_NOW`,
    :data:`NO_STOP_AFTER_HOLD`; ``u_ref`` the projection of ``u0`` on the admissible interval,
    on the boundary of bound ``active``'s condition (-1: none); ``target_i = h_i - T alpha(h_i)``
    (and ``>= 0`` when ``h_i >= 0``). The rows are the tangents of ``H_up`` and ``H_lo`` at
    ``u_ref``, placed so that the filter's projection is ``u_ref``."""
    (code, h_up, h_lo, t_stop, y_stop, u_ref, active, H_up, H_lo, g_up, g_lo, y, ydot) = outcome[
        :13
    ]
    # the bound at risk: the one without a finite barrier, else the smaller barrier
    risk = 0 if h_up != h_up or (h_lo == h_lo and h_up <= h_lo) else 1
    u_brake = plan.brakes[risk]
    if code == NO_STOP_NOW:
        return BarrierEvaluation.uncertified(
            BarrierStatus.NO_STOPPING_TIME, h_up, h_lo, 1, u_brake, y, ydot
        )
    if code == NO_STOP_AFTER_HOLD:
        return BarrierEvaluation.uncertified(
            BarrierStatus.NO_STOPPING_TIME,
            h_up,
            h_lo,
            1,
            u_brake,
            y,
            ydot,
            t_stop,
            StopStatus.FOUND,
            y_stop,
        )
    if code == EMPTY:
        rows, bounds = ((0.0,), (0.0,)), (-1.0, -1.0)  # empty: no input meets both
    else:
        # H_i(u_ref) + g_i (u - u_ref) >= target_i  <=>  -g_i u <= slack_i - g_i u_ref
        slack_up, slack_lo = H_up - outcome[13], H_lo - outcome[14]
        slack_up = 0.0 if slack_up < 0.0 else slack_up  # max(slack, 0.0)
        slack_lo = 0.0 if slack_lo < 0.0 else slack_lo
        if active >= 0:
            moved = 1.0 if u_ref > u0 else -1.0
            # a row that excludes u0 whatever the local slope
            if active == 0:
                slack_up = 0.0
                if not g_up * moved > 0.0:
                    g_up = moved
            else:
                slack_lo = 0.0
                if not g_lo * moved > 0.0:
                    g_lo = moved
        rows = ((-g_up,), (-g_lo,))
        bounds = (slack_up - g_up * u_ref, slack_lo - g_lo * u_ref)
    tau = barrier.period
    offsets = ((H_up - h_up) / tau, (H_lo - h_lo) / tau)  # difference quotients at u_ref
    return BarrierEvaluation(
        BarrierStatus.CERTIFIED,
        h_up,
        h_lo,
        rows,
        bounds,
        offsets,
        u_brake,
        y,
        ydot,
        t_stop,
        StopStatus.FOUND,
        y_stop,
    )


def _hermite_root(h: float, f0: float, f1: float, g0: float, g1: float) -> float:
    """The zero in ``(0, h)`` of the cubic Hermite interpolant of ``V'`` (values ``f0 > 0 >=
    f1`` and slopes ``g0, g1`` at the ends): a first guess within ``h^4`` of the stationary
    point (two Newton steps on the cubic, kept inside the cell)."""
    t = f0 / (f0 - f1)  # the secant
    a0, a1 = h * g0, h * g1
    for _ in range(2):
        t2 = t * t
        value = (
            (2.0 * t2 * t - 3.0 * t2 + 1.0) * f0
            + (t2 * t - 2.0 * t2 + t) * a0
            + (3.0 * t2 - 2.0 * t2 * t) * f1
            + (t2 * t - t2) * a1
        )
        slope = (
            (6.0 * t2 - 6.0 * t) * (f0 - f1)
            + (3.0 * t2 - 4.0 * t + 1.0) * a0
            + (3.0 * t2 - 2.0 * t) * a1
        )
        if slope == 0.0:
            break
        t = min(max(t - value / slope, 0.0), 1.0)
    return t * h


def _stationary(
    reversed_coeffs: list[float],
    lo: float,
    hi: float,
    f_lo: float,
    f_hi: float,
    guess: float | None = None,
) -> tuple[float, float]:
    """``(sigma, V(sigma))`` at the zero of ``V'`` in ``[lo, hi]`` where it goes from ``f_lo >= 0``
    to ``f_hi <= 0``: safeguarded Newton steps (bisection when a step leaves the bracket) from
    ``guess`` (default the secant) to :data:`ROOT_TOL`; the value is corrected to second order
    for the last step."""
    if f_hi == 0.0:
        return hi, horner(reversed_coeffs[::-1], hi)
    if f_lo == 0.0:
        return lo, horner(reversed_coeffs[::-1], lo)
    sigma = lo + (hi - lo) * f_lo / (f_lo - f_hi) if guess is None else guess
    for _ in range(100):
        value, rate, accel, _ = derivatives(reversed_coeffs, sigma)
        if rate > 0.0:
            lo = sigma
        elif rate < 0.0:
            hi = sigma
        else:
            return sigma, value
        step = rate / (2.0 * accel) if accel != 0.0 else math.inf
        candidate = sigma - step
        if not lo <= candidate <= hi:
            candidate = 0.5 * (lo + hi)
            step = sigma - candidate
        if abs(step) <= ROOT_TOL or hi - lo <= ROOT_TOL:
            return candidate, value - step * (rate - step * accel)
        sigma = candidate
    return sigma, horner(reversed_coeffs[::-1], sigma)
