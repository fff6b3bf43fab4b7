r"""An MPC predictive safety filter: the reference for how late and how little a filter can act.

At each control instant ``t`` the filter applies the first input of the plan closest to the
legacy input ``k``::

    min  ||u_0 - k||^2
    s.t. x_{i+1} = Phi x_i + Gu u_i + (Gd - Gs) d_i + Gs d_{i+1},   i = 0 .. N-1,  x_0 = x(t)
         |C x_i| <= y_max,                                          i = 1 .. N
         |u_i| <= u_max,                                            i = 0 .. N-1
         x_N in X_f

with the exact discretisation of :class:`prevlane.sim.ExactStepper` (input held over each period
``dt``, disturbance linear between the control instants) and ``d_i = d(t + i dt)`` read off the
preview (linear between its samples): the model the closed loop itself runs. ``N`` is the plan
length in periods (default :data:`DEFAULT_HORIZON` seconds). Only ``u_0`` is applied; the plan
is solved again at the next instant.

The terminal set (``terminal="prev-cbf"``)
------------------------------------------
Write ``u_b^+ = -diag(sgn(C A B)) u_max`` for the braking input that slows a rising output (it
pushes ``y`` down) and ``u_b^- = -u_b^+``. Held from a state ``x`` at the instant ``t + N dt``,
the braked output after ``j`` periods is

    y_j^s(x) = C Phi^j x + c_j^s,    c_j^s = (response to d from t + N dt) + S_j u_b^s,

affine in ``x`` for each ``j`` (``S_j``: the output ``j`` periods after a unit input is applied
from rest). The terminal set is

    X_f = { x :  y_j^+(x) <= y_max  and  y_j^-(x) >= -y_max,   j = 0 .. M }

over the rest of the preview, ``M = floor(T_p / dt) - N`` periods (``j = 0`` is the plan's own
row at step ``N``). Both bounds act on the same affine function ``C Phi^j x``, so ``X_f`` adds
``M`` two-sided rows on ``x_N``: ``-y_max - c_j^- <= C Phi^j x_N <= y_max - c_j^+``.

(a) *Convexity.* ``X_f`` is an intersection of half-spaces, a polyhedron. The Prev-CBF's own set
``{h_up >= 0, h_lo >= 0}`` is not convex in general: ``h_up`` brakes only while ``ydot > 0`` and
is ``y_max - y`` otherwise, so which affine pieces count depends on ``sgn(ydot)``, which is not a
linear function of ``x``. It is convex, and equal to ``X_f`` at the instants, under

    (R1) under its braking input ``s y_j^s`` is unimodal: it rises until the braked output
         stops (at once if it starts moving away from the ``s`` bound), the stop comes inside
         the window, and it falls from there through the end of the next preview,

because then ``y_max - h_up = max_j y_j^+(x)`` whatever the sign of ``ydot`` (the braked maximum
when ``ydot > 0``, ``y`` itself when ``ydot <= 0``), a maximum of affine functions of ``x``, and
likewise for ``h_lo``. Where (R1) fails (a disturbance beyond the actuator's capacity turns the
braked output back inside the preview) ``X_f`` is a subset of the Prev-CBF's set: it asks that
the braked output stay inside for the whole window, not only up to its first stop. Two other
convex choices were rejected. Rest, ``ydot = 0`` and ``|y| <= y_max``, is not control invariant
under ``|u| <= u_max`` (a held input cannot keep ``ydot`` at zero against a changing ``d``) and
removes most of the set. A single direction ``s`` taken from the previous plan, with
``s ydot(x_N) >= 0`` as one more row, is one piece of the Prev-CBF set that fixes the sign of
the terminal motion in advance; under (R1) ``X_f`` contains it and needs no choice.

(b) *Recursive feasibility.* Let the plan ``u_0 .. u_{N-1}`` with states ``x_1 .. x_N`` be
feasible at ``t`` and the preview exact (at ``t + dt`` it agrees with the one at ``t`` where they
overlap). The candidate at ``t + dt`` is ``u_1 .. u_{N-1}, kappa`` with ``kappa`` a braking input
held from ``x_N``; its steps ``1 .. N-1`` are the old steps ``2 .. N``. With
``s = sgn(ydot(x_N))``:

* if the ``s``-braked output does not stop during the coming period, ``kappa = u_b^s``. The new
  state ``x_{N+1}`` lies on the ``s``-braked trajectory: its ``s`` rows are the old rows
  ``j + 1`` (the last one, past the old window, holds by (R1): the stop came inside the window)
  and ``s y_{N+1} <= y_max`` is the old row ``j = 1``. Its ``-s`` rows brake an output that
  moves away from the ``-s`` bound; by (R1) it never passes its starting value, which is inside
  (``-s y_{N+1} <= -s y_N <= y_max``).
* if it stops during the period (the output is nearly at rest, ``|ydot| <= |yddot| dt``),
  ``kappa`` pushes toward the centre: ``u_b^+`` if ``y_N >= 0``, else ``u_b^-``. The side it
  brakes keeps its rows as above; the other side must stop a speed of at most ``2 |yddot| dt``
  from the centre half of the band, a distance of order ``|yddot| dt^2``, which fits when
  ``|yddot| dt^2 << y_max`` (the condition behind the sampled Prev-CBF's tolerance).

So under (R1) and that condition the problem at ``t + dt`` is feasible whenever the one at ``t``
is; ``tests/test_mpc.py`` builds the candidate along closed-loop runs and checks it
against the next problem. ``terminal="none"`` drops ``X_f``: without it a short plan can end
where no input stops the output in time, and feasibility is not kept.

The bound is tightened along the plan: step ``i`` (plan steps ``1 .. N``, terminal rows
``N + 1 .. N + M``) has ``|y_i| <= y_max (1 - TIGHTENING i)``. The candidate then meets every row
of the next problem with a slack of at least ``TIGHTENING y_max``, which covers the solver's
tolerance: a plan is applied when, with its inputs clipped to the box, it meets its rows to
``ACCEPT_TOL y_max`` (half that slack), whatever OSQP's status. Without the tightening, a filter
that intervenes as late as possible drives the state to where the feasible plans shrink to one
(full braking that reaches ``y_max`` exactly), a degenerate QP that OSQP reports infeasible or
does not solve. The tightening is at most ``TIGHTENING (N + M) y_max``, far below any tolerance
of interest.

Tolerances and between the instants
-----------------------------------
The outputs are constrained at the control instants: an applied plan keeps ``|y|`` below
``y_max (1 - TIGHTENING / 2)`` at the next instant. Between two instants inside the band the
output can exceed the bound by at most ``sup |yddot| dt^2 / 8`` over that hold (its gap to the
chord between the two instants vanishes at both ends and has second derivative ``yddot``). The
MPC filter, which lets the output reach the bound as late as the plant allows and turns it
around there inside a hold, attains this bound; the sampled Prev-CBF (:mod:`prevlane.sampled`),
which constrains the instants in the same way, approaches the bound gradually and stays far
inside it.

The solver
----------
OSQP on the condensed problem: the variables are the inputs, each output row is the exact
response ``free x_0 + forced u + (disturbance terms)`` of :class:`OutputResponse`, so the
constraint matrix (stored sparse: lower-triangular output rows, dense terminal rows, the input
box) never changes. It is set up once per window length ``M``; each step updates ``q`` (the
legacy input) and the bounds (the current state's free response, the disturbance terms and the
terminal offsets ``c_j^s``), starts from the previous solution and solves; polishing off, no
output. The sparse formulation, with the states as variables and the dynamics as equality rows,
was tried and rejected: ADMM stalls far above the tolerance on that long chain of equalities
through the plant's integrators. ADMM still converges slowly where the optimal plan touches
the bound tangentially at its braked stop (consecutive rows then are nearly parallel and nearly
active, most of all with plans shorter than the braking manoeuvre), and it can stop at the
iteration limit there. Each step therefore checks the plan it applies: OSQP's plan, clipped to
the box, must meet the rows to ``ACCEPT_TOL y_max``, whatever OSQP's status. If it does not, the
last applied plan shifted by one period and ended with a braking input (the candidate of (b)) is
checked instead and, if it passes, applied: the step is safe by the argument of (b), and
reported as :attr:`FilterStatus.SOLVER_FAILED` with ``feasible`` True (the input is certified
by a plan, though not the one nearest the legacy input). If neither passes, the step is
flagged like the other filters' failures, ``feasible`` False: primal infeasible gives
:attr:`FilterStatus.EMPTY_SET`, anything else :attr:`FilterStatus.SOLVER_FAILED`, and the filter
applies the Prev-CBF's recovery input (:meth:`prevlane.SafetyFilter.recovery_input`: for one
input the extreme with the larger barrier after one held period, otherwise full input toward
the inside of the bound at risk), never the legacy input.

``h_up``, ``h_lo`` in the result are the Prev-CBF's barriers at the current state
(:class:`prevlane.SampledPreviewCBF` for one input, :class:`prevlane.PreviewCBF` otherwise); the
MPC has no stopping time (``stopping_time`` is NaN).
"""

from __future__ import annotations

import math
import numbers
import time
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from prevlane._validation import _describe, finite_vector, positive_float
from prevlane.errors import ConfigurationError, PreviewTooShortError, ShapeError
from prevlane.filter import INTERVENTION_TOL, FilterResult, FilterStatus, SafetyFilter
from prevlane.prevcbf import PreviewCBF
from prevlane.preview import Preview
from prevlane.qp import quiet_osqp
from prevlane.sampled import SampledPreviewCBF
from prevlane.sim import ExactStepper
from prevlane.system import LinearSystem

__all__ = [
    "ACCEPT_TOL",
    "DEFAULT_HORIZON",
    "EPS_ABS",
    "EPS_INFEASIBLE",
    "EPS_REL",
    "MAX_ITER",
    "TERMINALS",
    "TIGHTENING",
    "MpcPlan",
    "MpcSafetyFilter",
    "OutputResponse",
    "period_samples",
]

#: Default plan length (s): long enough to steer around what the preview shows before the
#: terminal braking takes over (``N = round(DEFAULT_HORIZON / period)`` periods).
DEFAULT_HORIZON = 1.0
#: Terminal sets: ``"prev-cbf"`` (the polyhedral Prev-CBF set of the module docstring) or
#: ``"none"``.
TERMINALS = ("prev-cbf", "none")
#: OSQP's absolute and relative tolerances on the (unscaled) residuals: absolute only, so a
#: solved plan meets its output rows to ``EPS_ABS`` (units of y) however large the rows' values.
EPS_ABS = 1e-9
EPS_REL = 0.0
#: OSQP's tolerance for a certificate of primal infeasibility. A filter that intervenes as late
#: as possible keeps the state where the feasible plans form a thin slab (as thin as the
#: tightening step), and OSQP's default would mistake that for infeasibility.
EPS_INFEASIBLE = 1e-10
#: The output bound at plan step ``i`` is ``y_max (1 - TIGHTENING i)`` (tightened along the
#: plan, so that the shifted plan meets the next problem's rows with a slack of
#: ``TIGHTENING y_max`` and the QP never degenerates to a single feasible plan).
TIGHTENING = 1e-7
#: OSQP's iteration limit (a plan it stops with is applied only if it passes the check of
#: :data:`ACCEPT_TOL`).
MAX_ITER = 4000
#: A plan is applied when, with its inputs clipped to the box, its outputs pass their
#: tightened bounds by at most ``ACCEPT_TOL y_max``: half the tightening between two steps,
#: so the shifted plan still meets the next problem's rows.
ACCEPT_TOL = TIGHTENING / 2.0
_INFEASIBLE = ("primal infeasible", "primal infeasible inaccurate")
#: A preview reaches ``j dt`` when its horizon is at least ``j dt (1 - this)`` (rounding of
#: ``j * dt`` against the grid's last sample).
_REACH_RTOL = 1e-9


class OutputResponse:
    """The output of the exact sampled-data model over ``steps`` periods, as affine maps.

    For a start state ``x0`` (n,), held inputs ``u`` (steps, m) and disturbance samples ``d``
    (steps + 1, l) at the control instants (linear in between), the output after ``j``
    periods is ``free[j] @ x0 + forced[j] @ u.ravel() + disturbance[j] @ d.ravel()``,
    ``j = 0 .. steps``: ``free`` (steps + 1, n) holds ``C Phi^j``, ``forced``
    (steps + 1, steps m) and ``disturbance`` (steps + 1, (steps + 1) l) are lower triangular
    (Toeplitz). Built from the matrices of ``stepper`` (:class:`prevlane.sim.ExactStepper`,
    control period ``stepper.dt`` s).
    """

    def __init__(self, stepper: ExactStepper, steps: int) -> None:
        system = stepper.system
        n, m, nd = system.n_states, system.n_inputs, system.n_disturbances
        self.steps = steps
        free = np.empty((steps + 1, n))
        row = system.C[0].copy()
        for j in range(steps + 1):
            free[j] = row
            row = row @ stepper.Phi
        impulse_u = free[:steps] @ stepper.Gu  # (steps, m): C Phi^r Gu
        impulse_now = free[:steps] @ (stepper.Gd - stepper.Gs)  # (steps, l)
        impulse_next = free[:steps] @ stepper.Gs
        later, earlier = np.tril_indices(steps + 1, -1)  # pairs j > i: input i reaches y_j
        lag = later - 1 - earlier
        forced = np.zeros((steps + 1, steps, m))
        forced[later, earlier] = impulse_u[lag]
        disturbance = np.zeros((steps + 1, steps + 1, nd))
        disturbance[later, earlier] = impulse_now[lag]
        disturbance[later, earlier + 1] += impulse_next[lag]
        self.free = free
        self.forced = forced.reshape(steps + 1, steps * m)
        self.disturbance = disturbance.reshape(steps + 1, (steps + 1) * nd)


def period_samples(preview: Preview, dt: float, count: int) -> np.ndarray:
    """``d(t + i dt)`` for ``i = 0 .. count - 1``, shape (count, l), from the preview (linear
    between its samples). Raises :class:`PreviewTooShortError` if the preview does not reach
    ``(count - 1) dt`` seconds."""
    reach = (count - 1) * dt
    if preview.horizon < reach * (1.0 - _REACH_RTOL):
        raise PreviewTooShortError(
            f"preview horizon is {preview.horizon:g} s but {reach:g} s ({count - 1} periods of "
            f"{dt:g} s) are needed; sample the disturbance at least {reach:g} s ahead"
        )
    times = np.arange(count) * dt
    grid, values = preview.times, preview.values
    return np.column_stack([np.interp(times, grid, column) for column in values.T])


class MpcPlan(NamedTuple):
    """The plan a step applied (OSQP's, or the shifted one): inputs ``u`` (N, m), each held
    over one period from that instant on, and the planned outputs ``y`` (N + 1,) at the
    instants (``y[0]`` the output then)."""

    u: np.ndarray
    y: np.ndarray


def _horizon_steps(value: object, period: float) -> int:
    if value is None:
        return max(1, round(DEFAULT_HORIZON / period))
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Integral):
        raise ConfigurationError(
            f"horizon_steps must be an integer >= 1 (periods) or None for "
            f"{DEFAULT_HORIZON:g} s, got {_describe(value)} ({type(value).__name__})"
        )
    if value < 1:
        raise ConfigurationError(f"horizon_steps must be an integer >= 1 (periods), got {value}")
    return int(value)


class _PlanQp:
    """The OSQP problem for plan length ``N`` and terminal window ``M`` (0: no terminal set).

    Variables ``u_0 .. u_{N-1}`` (``N m``); rows: the outputs at steps ``1 .. N``, the ``M``
    terminal rows (the braked outputs at steps ``N + 1 .. N + M``) and the input box.
    """

    def __init__(self, owner: MpcSafetyFilter, window: int) -> None:
        stepper, N = owner.stepper, owner.horizon_steps
        m = stepper.system.n_inputs
        self.N, self.M, self.m = N, window, m
        self.response = response = OutputResponse(stepper, N + window)
        forced = response.forced.reshape(N + window + 1, N + window, m)
        self._rows = np.arange(1, N + window + 1)
        self._plan_part = response.forced[:, : N * m]  # the plan's inputs on every output
        # the terminal braking input held from step N on: its output per unit input (m)
        self._after_plan = forced[:, N:].sum(axis=1)  # zero up to step N
        y_max, u_max = owner.y_max, owner.u_max
        # the output bound at plan step i (steps 1 .. N, then the terminal rows N+1 .. N+M)
        self.band = y_max * (1.0 - TIGHTENING * self._rows)
        self._out_rows = self._plan_part[self._rows]  # dense: the rows' check after a solve
        A = sp.vstack([sp.csc_matrix(self._out_rows), sp.identity(N * m)], format="csc")
        self._n_out = N + window
        self.lower = np.concatenate([-self.band, np.tile(-u_max, N)])
        self.upper = np.concatenate([self.band, np.tile(u_max, N)])
        P = sp.csc_matrix((np.ones(m), (np.arange(m), np.arange(m))), shape=(N * m, N * m))
        self.q = np.zeros(N * m)
        self.solver = quiet_osqp(
            P,
            self.q,
            A,
            self.lower,
            self.upper,
            eps_abs=EPS_ABS,
            eps_rel=EPS_REL,
            max_iter=MAX_ITER,
            check_termination=10,
            eps_prim_inf=EPS_INFEASIBLE,
        )
        self.u_brake = -stepper.system.braking_direction * u_max  # u_b^+: pushes y down
        self.tolerance = ACCEPT_TOL * y_max
        self._last: np.ndarray | None = None  # the plan applied at the last step

    def _offsets(self, x0: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The outputs at steps ``0 .. N + M`` without the plan's inputs, with the terminal
        braking ``u_b^+`` (for the upper rows) and ``u_b^-`` (for the lower rows) from step
        ``N`` on."""
        response = self.response
        free = response.free @ x0 + response.disturbance @ d.reshape(-1)
        brake = self._after_plan @ self.u_brake
        return free + brake, free - brake

    def solve(self, x0: np.ndarray, d: np.ndarray, k: np.ndarray) -> tuple[str, np.ndarray | None]:
        """The outcome and the plan ``u_0 .. u_{N-1}`` (N m,) for state ``x0`` (n,), disturbance
        samples ``d`` (N + M + 1, l) on the period grid and the saturated legacy input ``k``
        (m,): ``"solved"`` (OSQP's plan, checked), ``"shifted"`` (OSQP gave no plan that
        passes the check, the last plan shifted by one period does), ``"infeasible"`` (OSQP's
        certificate, and no shifted plan) or ``"failed"`` (neither); no plan for the last
        two."""
        up, lo = self._offsets(x0, d)
        rows, n_out = self._rows, self._n_out
        self.lower[:n_out] = -self.band - lo[rows]
        self.upper[:n_out] = self.band - up[rows]
        self.q[: self.m] = -k
        self.solver.update(q=self.q, l=self.lower, u=self.upper)
        result = self.solver.solve(raise_error=False)  # warm: from the last solution
        z = np.clip(result.x, self.lower[n_out:], self.upper[n_out:])
        if result.info.status not in _INFEASIBLE and self._passes(z):
            self._last = z
            return "solved", z
        shifted = self._shifted()
        self._last = shifted
        if shifted is not None:
            self.solver.warm_start(x=shifted)
            return "shifted", shifted
        return ("infeasible" if result.info.status in _INFEASIBLE else "failed"), None

    def _passes(self, z: np.ndarray) -> bool:
        """Whether the plan ``z`` (inside the box) meets the output rows to ``ACCEPT_TOL``."""
        if not np.all(np.isfinite(z)):  # OSQP leaves NaN when it proves infeasibility
            return False
        n_out, tol = self._n_out, self.tolerance
        y = self._out_rows @ z
        return bool(np.all(y <= self.upper[:n_out] + tol) and np.all(y >= self.lower[:n_out] - tol))

    def _shifted(self) -> np.ndarray | None:
        """The last applied plan shifted by one period, ending with the braking input
        ``u_b^+`` or ``u_b^-``, if one of the two passes this instant's check (the candidate of
        the module docstring); else None."""
        if self._last is None:
            return None
        for brake in (self.u_brake, -self.u_brake):
            z = np.concatenate([self._last[self.m :], brake])
            if self._passes(z):
                return z
        return None

    def outputs(self, x0: np.ndarray, d: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Outputs at steps ``0 .. N`` (N + 1,) of the plan ``u`` (N m,) from ``x0``."""
        response, N = self.response, self.N
        free = response.free[: N + 1] @ x0 + response.disturbance[: N + 1] @ d.reshape(-1)
        return free + self._plan_part[: N + 1] @ u


class MpcSafetyFilter:
    """MPC predictive safety filter for a linear plant with one or more inputs.

    Parameters
    ----------
    system : the plant, a :class:`prevlane.LinearSystem` (``n`` states, ``m`` inputs, ``l``
        disturbances).
    y_max : the output bound ``|y| <= y_max`` (units of y), > 0.
    u_max : the input box ``|u| <= u_max``, scalar or (m,), > 0.
    period : the control period ``dt`` (s) of the loop the filter runs in, > 0; each input is
        held for one period.
    horizon_steps : plan length ``N`` in periods, an integer >= 1; None:
        ``round(DEFAULT_HORIZON / period)``.
    terminal : ``"prev-cbf"`` (default; the polyhedral Prev-CBF set, see the module docstring)
        or ``"none"``.
    intervention_tol : ``|u - sat(k)|`` above this counts as an intervention.

    The preview given to :meth:`step` must reach ``(N + 1) period`` seconds with the terminal
    set (the plan and at least one terminal row), ``N period`` without; the terminal rows cover
    the rest of it. Bad parameters raise :class:`~prevlane.errors.ConfigurationError` naming
    them.

    :meth:`step` returns a :class:`prevlane.filter.FilterResult`: ``status`` OK (OSQP's plan),
    SOLVER_FAILED with ``feasible`` True (the last plan shifted, see the module docstring), or
    EMPTY_SET / SOLVER_FAILED with ``feasible`` False and the recovery input. ``last_plan`` is
    the :class:`MpcPlan` applied at the last step (None after a step without one).
    """

    def __init__(
        self,
        system: LinearSystem,
        y_max: float,
        u_max: float | np.ndarray,
        period: float,
        horizon_steps: int | None = None,
        terminal: str = "prev-cbf",
        intervention_tol: float = INTERVENTION_TOL,
    ) -> None:
        if not isinstance(system, LinearSystem):
            raise ShapeError(f"system must be a prevlane.LinearSystem, got {type(system).__name__}")
        self.period = positive_float("period", period)
        self.horizon_steps = _horizon_steps(horizon_steps, self.period)
        if not (isinstance(terminal, str) and terminal in TERMINALS):
            raise ConfigurationError(f"terminal must be one of {TERMINALS}, got {terminal!r}")
        self.terminal = terminal
        self.intervention_tol = positive_float("intervention_tol", intervention_tol)
        m = system.n_inputs
        # the Prev-CBF at the current state: barrier values for the result and the recovery
        if m == 1:
            self.barrier = SampledPreviewCBF(system, y_max, u_max, period=self.period)
        else:
            self.barrier = PreviewCBF(system, y_max, u_max)
        self.system = system
        self.y_max = self.barrier.y_max
        self.u_max = self.barrier.u_max
        self.stepper = ExactStepper(system, self.period)
        self._backup = SafetyFilter(self.barrier)
        self._uses_nominal = self.barrier.uses_nominal_input
        self._m = m
        self._problems: dict[int, _PlanQp] = {}
        #: The plan applied at the last step (None before the first and after a step without).
        self.last_plan: MpcPlan | None = None

    def _problem(self, preview: Preview) -> _PlanQp:
        """The QP for this preview's reach: the terminal window is the preview beyond the
        plan's ``N`` periods."""
        N = self.horizon_steps
        periods = math.floor(preview.horizon / self.period * (1.0 + _REACH_RTOL))
        window = periods - N if self.terminal == "prev-cbf" else 0
        need = N + 1 if self.terminal == "prev-cbf" else N
        if periods < need:
            raise PreviewTooShortError(
                f"preview horizon is {preview.horizon:g} s; the MPC filter with N = {N} periods "
                f"of {self.period:g} s and terminal={self.terminal!r} needs at least "
                f"{need * self.period:g} s ({need} periods)"
            )
        problem = self._problems.get(window)
        if problem is None:
            problem = self._problems[window] = _PlanQp(self, window)
        return problem

    def step(self, x: np.ndarray, preview: Preview, u_legacy: float | np.ndarray) -> FilterResult:
        """Filter ``u_legacy`` (float or (m,)) at state ``x`` (n,) with ``preview``."""
        start = time.perf_counter()
        k = finite_vector("u_legacy", u_legacy, self._m, "the legacy input")
        saturated = np.clip(k, -self.u_max, self.u_max)
        if self._uses_nominal:
            ev = self.barrier.evaluate(x, preview, saturated)  # checks x and preview
        else:
            ev = self.barrier.evaluate(x, preview)
        x = np.asarray(x, dtype=float)
        problem = self._problem(preview)
        d = period_samples(preview, self.period, problem.N + problem.M + 1)
        outcome, z = problem.solve(x, d, saturated)
        if z is not None:
            self.last_plan = MpcPlan(z.reshape(-1, self._m), problem.outputs(x, d, z))
            u = z[: self._m].copy()
            feasible = True
            flag = FilterStatus.OK if outcome == "solved" else FilterStatus.SOLVER_FAILED
        else:
            self.last_plan = None
            flag = FilterStatus.EMPTY_SET if outcome == "infeasible" else FilterStatus.SOLVER_FAILED
            u = self._backup.recovery_input(ev, flag, x, preview)
            feasible = False
        intervened = bool(np.max(np.abs(u - saturated)) > self.intervention_tol)
        return FilterResult(
            u,
            k,
            intervened,
            feasible,
            flag,
            ev.h_up,
            ev.h_lo,
            math.nan,
            time.perf_counter() - start,
            ev,
        )

    def __repr__(self) -> str:
        return (
            f"MpcSafetyFilter(y_max={self.y_max:g}, u_max={self.u_max.tolist()}, "
            f"period={self.period:g}, horizon_steps={self.horizon_steps}, "
            f"terminal={self.terminal!r})"
        )
