r"""The sampled-data Prev-CBF for what is really known ahead: a limited preview horizon, a preview
error that grows with look-ahead, and an input delay (issue 12; after Pati, Hwang and Yong's
LPrev-CBF, arXiv 2403.04243). The full derivation is in ``docs/limited_preview.md``.

What is known
-------------
At time ``t`` the preview gives ``p(sigma)``, ``0 <= sigma <= T_p`` (piecewise linear between its
samples, ``T_p`` its horizon). The true disturbance is any realisation with

* ``|d(t + sigma) - p(sigma)| <= e0 + e1 sigma`` inside the window (``preview_error``), and
* ``d(t + sigma) in [d_lo, d_hi]`` beyond it (``disturbance_bounds``; for roads
  ``r_d in v0 [-kappa_max, kappa_max]``),

so at every ``tau`` the admissible values form an interval with centre ``d_c(tau)`` and radius
``d_r(tau)`` (inside the window the band is not intersected with the bound, which would make the
centre a nonlinear function of the preview). The input chosen at ``t`` acts on
``[t + tau_d, t + tau_d + T]`` (``T`` the period, ``tau_d = input_delay``, a whole number ``q``
of periods); the ``q`` inputs already sent act before it and are given to
:meth:`LimitedPreviewCBF.evaluate` (or set as :attr:`LimitedPreviewCBF.inputs_in_flight` before
:meth:`prevlane.SafetyFilter.step`).

The worst case is a sign choice
-------------------------------
For the linear plant, with all inputs fixed, ``y(sigma) = y_c(sigma) + int_0^sigma g(sigma - tau)
(d(tau) - d_c(tau)) dtau`` with ``g(r) = C e^{A r} Bd`` and ``y_c`` the output under ``d_c``. Over
the admissible realisations the largest ``y(sigma)`` takes ``d = d_c + sgn(g(sigma - tau)) d_r``::

    W(sigma) = y_c(sigma) + R(sigma),   R(sigma) = int_0^sigma |g(sigma - tau)| d_r(tau) dtau

(the smallest is ``y_c - R``), and ``sup_sigma sup_d y = sup_sigma W``: the two suprema commute,
so this is the exact worst-case extreme, not a bound. ``R`` does not depend on the state or the
inputs: with ``G0(r) = int_0^r |g|`` and ``G1(r) = int_0^r G0`` it is ``e0 G0 + e1 G1`` inside the
window and a combination of ``G0, G1`` at ``sigma`` and ``sigma - T_p`` beyond it, computed once
per preview grid, exactly (Van Loan integrals of ``e^{A r}`` between the zeros of ``g``).

The barriers
------------
Bound ``i`` (``s = +1`` upper, ``-1`` lower) is protected by its braking input
``u_b^i = -s diag(sgn(C A B)) u_max``, the full input that pushes the output away from it.
With ``V_i = s y_c + R`` under the inputs in flight, then ``u_b^i``::

    h_i  = y_max - sup_{sigma >= tau_d} V_i            (braking from t + tau_d)
    H_i(u) = y_max - sup_{sigma >= tau_d + T} V_i(u)   (u held one period, then braking)

and the condition is the sampled one of :class:`prevlane.SampledPreviewCBF`,
``H_i(u) >= h_i - T alpha(h_i)`` (and ``>= 0`` when ``h_i >= 0``). ``y_c`` is affine in ``u`` at
every ``sigma``, so each condition is ``a_i(sigma) + s b(sigma) u <= Y_i`` for all ``sigma``: a
set of linear inequalities, whose solution set is an exact interval (``H_i`` is concave in
``u``, everywhere). Both bounds are always constrained, whatever ``sgn(ydot)``: the future may
bend either way.

Supremum over continuous sigma
------------------------------
``sigma`` runs over internal cells (the preview samples, the input switching times, ``T_p``,
the zeros of ``g`` and ``T_p`` plus them, cells no longer than ``0.5 / ||A||``). On a cell
``V_i`` is a polynomial exact to rounding (Taylor series of the Van Loan exponential, and of
``G0, G1``). Exact values of ``V, V', V''`` at every knot give the cells that hold a local
maximum (``V'`` from ``+`` to ``-``, or a dip or bump of ``V'`` seen from the sign of ``V''``
at the ends); those are refined by safeguarded Newton steps on the cell's polynomial to
:data:`ROOT_TOL` seconds, so the value is exact to rounding (the error is second order in the
time). The interval is found from the knots, then Newton cuts at the refined maximiser
(valid half-spaces, so nothing admissible is cut) until both conditions hold to
:data:`SUP_TOL`; every input reported admissible has been evaluated this way.

The horizon and the tail
------------------------
``sigma`` runs to ``S = max(T_p, tau_d + T) + tail_horizon``. Beyond ``S`` the inputs and the
disturbance interval are constant, and ``A = V diag(N, H) V^-1`` (``N`` nilpotent, ``H``
Hurwitz; required) gives rigorous bounds. With ``p`` the least power with ``C V_N N^p = 0`` (0 for
a stable plant, 2 for lane keeping: ``y`` and ``psi`` integrate), the ``p``-th derivative of
``V_i`` on ``[S, inf)`` is at most ``c_p + beta_p ||delta_H(S)||_P + Rbar_p``: ``c_p`` the steady
value under ``u_b^i`` and the centre ``d_c``, ``Rbar_p`` the disturbance radius's steady demand
plus decaying terms, ``delta_H`` the Hurwitz modes' distance from their steady state (``P``
solves ``H^T P + P H = -I``). For ``p >= 1`` the tail is certified (``sup`` on ``[S, inf)`` at
most ``V(S)``) when that bound and ``V'(S)`` are ``<= 0``: the braking authority exceeds the
steady demand of the disturbance bound and the braked worst case has turned back by ``S``.
Otherwise there is no finite barrier: status NO_STOPPING_TIME, and the filter's recovery
applies; an input after which the tail cannot be certified is not admissible. For ``p = 0``
the bound itself caps ``V`` on the tail and enters the supremum (exact when it lies below).

Guarantee
---------
Conditions: the plant is the linear model, the loop's period is ``period`` and the inputs
are applied with the delay ``input_delay`` (the inputs in flight given are those applied), the
true disturbance is admissible at every step. Then:

* per step: an ``ok`` input with ``h_i >= 0`` keeps ``|y(t + tau_d + T)| <= y_max`` against every
  admissible realisation (the condition holds at ``sigma = tau_d + T`` and the inputs up to
  then are the ones predicted);
* invariance, when the information is nested (what is admissible at ``t + T`` was admissible
  at ``t``: exact previews, ``e = 0``): ``h_i(t + T) >= H_i(u)`` (the same inputs, a subset of the
  realisations, the supremum over a subset of the same future), so ``h_i >= 0`` at every
  control instant and ``|y| <= y_max`` at every instant ``t_k + tau_d``. ``H_i(u_b^i) >= h_i``
  (braking one period later from the same braked trajectory), so each bound's condition alone
  is always met by its braking input. Previews with errors are not nested in general (two
  previews may err in opposite directions): the per-step statement holds, recursive
  feasibility may be lost, and the filter then says so.

Between control instants the output can pass a turning point inside a hold, as for
:class:`prevlane.SampledPreviewCBF` (order ``|yddot| T^2 / 8`` at the bound).

Both bounds at risk
-------------------
The upper condition bounds ``u`` from one side and the lower one from the other (for lane
keeping ``b > 0`` everywhere). When both bounds are at risk (a narrow band, a fast drift toward
one edge and a large uncertainty ahead: the input that saves the near edge lets the worst case
reach the far one), the two intervals can be disjoint although both barriers are positive: the
evaluation returns rows no input meets, the filter reports
``empty_set`` (or ``h_negative``) and applies :meth:`LimitedPreviewCBF.recovery_input`, the input
extreme with the larger worst-case barrier after one hold. Nothing is hidden.

Agreement with SampledPreviewCBF
--------------------------------
With ``T_p`` covering the braking manoeuvre, ``e = 0`` and no delay, ``V_i`` is the braked
trajectory of :class:`prevlane.SampledPreviewCBF` up to ``T_p``. Where that trajectory has a
single extreme (for each bound, the supremum of ``V_i`` on ``[sigma_0, inf)`` is its first
stationary point, or ``sigma_0`` when it starts away from the bound, and lies inside the
preview), both filters give the same input (``tests/test_limited_preview.py``; against
SampledPreviewCBF's condition solved to convergence: it stops its Newton steps within its
``BOUNDARY_TOL``).

Besides the :class:`prevlane.Barrier` protocol, :meth:`LimitedPreviewCBF.worst_case` and
:meth:`LimitedPreviewCBF.worst_case_tube` give the worst-case extremes and the tube after a hold.
Everything that does not depend on the state is computed once per preview grid and shared in the
process by filters with the same parameters.

Modules
-------
This module holds the barrier (its parameters, the inputs in flight, the plan cache and the
Barrier protocol). The rest, one purpose each:

* :mod:`prevlane._limited_response`: ``G0``, ``G1`` and the zeros of ``g`` (the radius ``R``);
* :mod:`prevlane._limited_tail`: the modal decomposition of ``A`` and the tail bound's constants;
* :mod:`prevlane._limited_plan`: the plan of a preview grid (knots, chunk matrices, constant
  rows, ``R`` on the cells, cell polynomials, tail rows), shared in the process;
* :mod:`prevlane._limited_step`: one evaluation on a plan in pure Python (centre rows, suprema,
  tail certificate, projection) and the :class:`~prevlane.barrier.BarrierEvaluation` built from
  its outcome: the reference;
* ``prevlane._limited_kernel`` (compiled, optional): the same evaluation in C, used for
  ``alpha(h) = gamma h`` when it is built (:data:`LIMITED_KERNEL`);
  ``tests/core/test_limited_kernel.py`` compares the two on random states.

Limitation: one input (``m = 1``); ``A`` with eigenvalues 0 or of negative real part, ``p <= 2``.
"""

from __future__ import annotations

import math

import numpy as np

from prevlane._limited_plan import (
    CHUNK_SAMPLES,
    KERNEL_CHUNK_SAMPLES,
    KNOT_RTOL,
    SHARED_PLANS,
    SHARED_SIZE,
    _Plan,
)
from prevlane._limited_response import _AbsResponse
from prevlane._limited_step import (
    MAX_CUTS,
    NOT_FINITE,
    ROOT_TOL,
    SUP_TOL,
    _Step,
    evaluation_from,
)
from prevlane._limited_tail import ZERO_EIGENVALUE_RTOL, _Modes
from prevlane._validation import (
    _describe,
    finite_float,
    is_real,
    nonnegative_float,
    positive_float,
)
from prevlane.barrier import BarrierBase, BarrierEvaluation
from prevlane.classk import DEFAULT_GAMMA, LinearClassK
from prevlane.errors import ConfigurationError, NonFiniteError
from prevlane.prediction import KERNEL
from prevlane.preview import Preview, PreviewGrid
from prevlane.system import LinearSystem

try:  # the compiled per-step evaluation (setup.py); optional, _limited_step is the reference
    from prevlane import _limited_kernel as _compiled
except ImportError:  # a build without a C compiler: the pure-Python path
    _compiled = None
if KERNEL != "compiled":  # PREVLANE_PURE_PYTHON forces the pure-Python paths of every kernel
    _compiled = None
#: Which implementation evaluates the barrier for ``alpha(h) = gamma h``: ``"compiled"``
#: (``prevlane._limited_kernel``) or ``"python"`` (:mod:`prevlane._limited_step`, the reference;
#: no kernel built, or forced by ``PREVLANE_PURE_PYTHON``). Other class-K functions always run
#: the pure-Python path.
LIMITED_KERNEL = "python" if _compiled is None else "compiled"

__all__ = [
    "CHUNK_SAMPLES",
    "KERNEL_CHUNK_SAMPLES",
    "DELAY_RTOL",
    "KNOT_RTOL",
    "LIMITED_KERNEL",
    "MAX_CUTS",
    "ROOT_TOL",
    "SUP_TOL",
    "TAIL_TIME_CONSTANTS",
    "TAIL_WITHOUT_MODES",
    "ZERO_EIGENVALUE_RTOL",
    "LimitedPreviewCBF",
]

#: Default ``tail_horizon``: this many time constants of the slowest stable mode of ``A``.
TAIL_TIME_CONSTANTS = 10.0
#: Default ``tail_horizon`` (s) when ``A`` has no stable modes.
TAIL_WITHOUT_MODES = 2.0
#: ``input_delay / period`` within this relative distance of an integer counts as whole.
DELAY_RTOL = 1e-9


def _channels(name: str, value: object, size: int, nonnegative: bool) -> np.ndarray:
    """``value`` (a real number, or ``size`` of them, one per disturbance) as a float vector of
    ``size`` entries, each finite (and ``>= 0`` if ``nonnegative``)."""
    if is_real(value):
        entries = [value] * size
    else:
        try:
            entries = list(value)  # type: ignore[call-overload]
        except TypeError:
            entries = []
        if len(entries) != size or isinstance(value, str | bytes):
            raise ConfigurationError(
                f"{name} must hold a number or {size} numbers (one per disturbance), got "
                f"{_describe(value)}",
                field=name,
            )
    check = nonnegative_float if nonnegative else finite_float
    return np.array([check(name, v) for v in entries])


def parse_preview_error(value: object, nd: int) -> tuple[np.ndarray, np.ndarray]:
    """``preview_error`` (``e0`` or ``(e0, e1)``, numbers >= 0 or (l,) each) as ``(e0, e1)``,
    (l,) each, or a one-line :class:`~prevlane.errors.ConfigurationError` naming it."""
    if is_real(value):
        parts = [value, 0.0]
    else:
        try:
            parts = list(value)  # type: ignore[call-overload]
        except TypeError:
            parts = []
        if len(parts) == 1:
            parts.append(0.0)
    if len(parts) != 2 or isinstance(value, str | bytes):
        raise ConfigurationError(
            f"preview_error must be e0 or (e0, e1), numbers >= 0, got {_describe(value)}",
            field="preview_error",
        )
    e0 = _channels("preview_error", parts[0], nd, True)
    e1 = _channels("preview_error", parts[1], nd, True)
    return e0, e1


class LimitedPreviewCBF(BarrierBase):
    """Sampled-data Prev-CBF against every disturbance consistent with a limited, inexact
    preview and an input delay (one input; the module docstring has the formulation).

    Parameters
    ----------
    system, y_max, u_max, alpha : as :class:`prevlane.SampledPreviewCBF`.
    period : control period (s) of the loop the filter runs in; each input is held this long.
    disturbance_bounds : ``(d_lo, d_hi)``, each a number or one per disturbance (units of
        ``d``), ``d_lo <= d_hi``: the disturbance beyond the preview (and everywhere). For roads
        ``(-v0 kappa_max, v0 kappa_max)`` (rad/s).
    preview_error : ``e0`` or ``(e0, e1)`` (units of ``d`` and of ``d`` per second; each a number
        >= 0 or one per disturbance; default 0): ``|d(t + sigma) - p(sigma)| <= e0 + e1 sigma``
        inside the preview. ``e0 + e1 T_p`` must not exceed half of ``d_hi - d_lo`` (checked at
        the first preview of each horizon ``T_p``).
    input_delay : ``tau_d`` (s), 0 or a whole multiple of ``period``: the input chosen at ``t``
        acts from ``t + tau_d``. The ``tau_d / period`` inputs sent and not yet applied are
        :attr:`inputs_in_flight` (or the ``inputs_in_flight`` argument of :meth:`evaluate`).
    tail_horizon : how far (s) past ``max(T_p, tau_d + period)`` the prediction runs before the
        tail bound takes over; default :data:`TAIL_TIME_CONSTANTS` time constants of the slowest
        stable mode of ``A``.

    Every parameter is checked here (the error bound against each preview horizon when it is
    first seen), each bad value with a one-line :class:`~prevlane.errors.ConfigurationError`
    naming it.
    """

    uses_nominal_input = True

    def __init__(
        self,
        system: LinearSystem,
        y_max: float,
        u_max: float | np.ndarray,
        period: float,
        disturbance_bounds: object,
        preview_error: object = 0.0,
        input_delay: float = 0.0,
        alpha: object = DEFAULT_GAMMA,
        tail_horizon: float | None = None,
    ) -> None:
        super().__init__(system, y_max, u_max, alpha)
        if system.n_inputs != 1:
            raise ConfigurationError(
                f"LimitedPreviewCBF handles one input; the system has m = {system.n_inputs}",
                field="system",
            )
        self.period = positive_float("period", period, unit="s")
        nd = system.n_disturbances
        self.disturbance_bounds = self._parse_bounds(disturbance_bounds, nd)
        d_lo, d_hi = self.disturbance_bounds
        self._d_centre = 0.5 * (d_lo + d_hi)
        self._d_radius = 0.5 * (d_hi - d_lo)
        self._e0, self._e1 = parse_preview_error(preview_error, nd)
        if np.any(self._e0 > self._d_radius * (1.0 + 1e-12)):
            j = int(np.argmax(self._e0 - self._d_radius))
            raise ConfigurationError(
                f"preview_error e0 = {self._e0[j]:g} exceeds the half-width {self._d_radius[j]:g} "
                f"of disturbance_bounds: the preview would be worse than knowing the bound alone",
                field="preview_error",
            )
        self.input_delay = nonnegative_float("input_delay", input_delay, unit="s")
        ratio = self.input_delay / self.period
        q = round(ratio)
        if abs(q - ratio) > DELAY_RTOL * max(1.0, ratio):
            raise ConfigurationError(
                f"input_delay must be 0 or a whole multiple of period ({self.period:g} s), got "
                f"{self.input_delay:g} s ({ratio:.6g} periods)",
                field="input_delay",
            )
        self._q = int(q)
        self._modes = _Modes(system)
        if tail_horizon is None:
            slowest = self._modes.slowest
            tail = TAIL_TIME_CONSTANTS / slowest if self._modes.nH else TAIL_WITHOUT_MODES
        else:
            tail = positive_float("tail_horizon", tail_horizon, unit="s")
        self.tail_horizon = float(tail)
        self._flight = np.zeros(self._q) if self._q == 0 else None
        self._plan: _Plan | None = None
        system_key = tuple(
            m.tobytes() + str(m.shape).encode() for m in (system.A, system.B, system.Bd, system.C)
        )
        numbers = [
            self.u_max,
            [self.period, self._q, self.tail_horizon],
            d_lo,
            d_hi,
            self._e0,
            self._e1,
        ]
        self._responses: _AbsResponse | None = None
        self._u_max_scalar = float(self.u_max[0])
        self._signs = np.array([1.0, -1.0])
        #: ``gamma`` of ``alpha(h) = gamma h`` when the compiled kernel evaluates the barrier;
        #: None on the pure-Python path (another class-K function, or no kernel)
        self._gamma = (
            self.alpha.gamma
            if _compiled is not None and isinstance(self.alpha, LinearClassK)
            else None
        )
        self._chunk_samples = CHUNK_SAMPLES if self._gamma is None else KERNEL_CHUNK_SAMPLES
        self._plan_key = system_key + (
            np.concatenate(numbers).tobytes(),
            self._chunk_samples,
        )

    # -- parameters --------------------------------------------------------------------------

    @staticmethod
    def _parse_bounds(value: object, nd: int) -> tuple[np.ndarray, np.ndarray]:
        pair: list = []
        if not isinstance(value, str | bytes) and not is_real(value):
            try:
                pair = list(value)  # type: ignore[call-overload]
            except TypeError:
                pair = []
        if len(pair) != 2:
            raise ConfigurationError(
                f"disturbance_bounds must be a pair (d_lo, d_hi), got {_describe(value)}",
                field="disturbance_bounds",
            )
        lo = _channels("disturbance_bounds", pair[0], nd, False)
        hi = _channels("disturbance_bounds", pair[1], nd, False)
        if np.any(lo > hi):
            raise ConfigurationError(
                f"disturbance_bounds must have d_lo <= d_hi, got ({lo.tolist()}, {hi.tolist()})",
                field="disturbance_bounds",
            )
        return lo, hi

    @property
    def preview_error(self) -> tuple[np.ndarray, np.ndarray]:
        """``(e0, e1)``, each (l,): the bound ``e0 + e1 sigma`` on the preview's error at
        look-ahead ``sigma`` (units of ``d`` and of ``d`` per s), new arrays."""
        return self._e0.copy(), self._e1.copy()

    @property
    def inputs_in_flight(self) -> np.ndarray | None:
        """The ``input_delay / period`` inputs sent and not yet applied, oldest first (the one
        that acts next first), shape (q,); None until set when ``input_delay > 0``."""
        return None if self._flight is None else self._flight.copy()

    @inputs_in_flight.setter
    def inputs_in_flight(self, values: object) -> None:
        self._flight = self._check_flight(values)

    def _check_flight(self, values: object) -> np.ndarray:
        q = self._q
        try:
            array = np.array(values, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise ConfigurationError(
                f"inputs_in_flight must be {q} numbers, got {_describe(values)}",
                field="inputs_in_flight",
            ) from exc
        if array.size != q:
            raise ConfigurationError(
                f"inputs_in_flight must hold {q} inputs (input_delay / period), got {array.size}",
                field="inputs_in_flight",
            )
        if not all(map(math.isfinite, array.tolist())):
            raise NonFiniteError(
                f"inputs_in_flight must be finite, got {array.tolist()}", field="inputs_in_flight"
            )
        return array

    def _flight_for(self, inputs_in_flight: object) -> np.ndarray:
        if inputs_in_flight is not None:
            return self._check_flight(inputs_in_flight)
        if self._flight is None:
            raise ConfigurationError(
                f"inputs_in_flight must be given (input_delay = {self.input_delay:g} s: the "
                f"{self._q} inputs sent and not yet applied), set it before the first step",
                field="inputs_in_flight",
            )
        return self._flight

    # -- per grid ----------------------------------------------------------------------------

    def _response_for(self, horizon: float) -> _AbsResponse:
        if self._responses is None or self._responses.horizon < horizon:
            self._responses = _AbsResponse(self.system, horizon)
        return self._responses

    def _plan_for(self, grid: PreviewGrid) -> _Plan:
        """The plan of ``grid``: kept per barrier, and shared in the process by barriers with
        the same parameters (the runs of a sweep rebuild equal filters)."""
        plan = self._plan
        if plan is not None and plan.grid.key == grid.key:
            return plan
        key = self._plan_key + (grid.key,)
        plan = SHARED_PLANS.pop(key, None)
        if plan is None:
            plan = _Plan(self, grid, self._chunk_samples)
            if len(SHARED_PLANS) >= SHARED_SIZE:
                SHARED_PLANS.pop(next(iter(SHARED_PLANS)))
        SHARED_PLANS[key] = plan  # most recently used last
        self._plan = plan
        return plan

    # -- the barrier -------------------------------------------------------------------------

    def _target(self, h: float) -> float:
        target = h - self.period * self.alpha(h)
        return max(target, 0.0) if h >= 0.0 else target

    def evaluate(
        self,
        x: np.ndarray,
        preview: Preview,
        u_nominal: np.ndarray | float | None = None,
        inputs_in_flight: object = None,
    ) -> BarrierEvaluation:
        """Barriers at state ``x`` (n,) with ``preview`` and the conditions near ``u_nominal``
        ((1,) or float, saturated to the box; default 0) as rows ``G u <= b``.

        ``inputs_in_flight`` ((q,), oldest first) overrides :attr:`inputs_in_flight`. The rows
        are the tangents of ``H_up`` and ``H_lo`` at the projection of ``u_nominal`` onto the
        admissible interval (verified there), so the filter's projection is that input. Status
        NO_STOPPING_TIME when the braked worst case cannot be certified to turn back (no finite
        barrier) now, or after a hold for either bound; an empty interval gives rows that no
        input meets (the filter reports ``empty_set`` or ``h_negative``). ``u_brake`` is the
        braking input of the bound at risk (the smaller barrier), ``stopping_time`` the time (s
        from now) of its worst-case extreme and ``y_stop`` that extreme (m).
        """
        x = self._state(x, preview)
        plan = self._plan_for(preview.grid)
        u0 = self._nominal(u_nominal)
        flight = self._flight_for(inputs_in_flight)
        if self._gamma is None:
            return _Step(self, plan, x, preview.values, flight).evaluation(u0)
        outcome = self._kernel(plan).evaluate(
            x,
            preview.values.reshape(-1),
            flight,
            u0,
            self.y_max,
            self.period,
            self._gamma,
            self._u_max_scalar,
        )
        if outcome[0] == NOT_FINITE:
            raise NonFiniteError(f"x must be finite, got {np.asarray(x).tolist()}", field="x")
        return evaluation_from(self, plan, u0, outcome)

    def _evaluate_reference(
        self,
        x: np.ndarray,
        preview: Preview,
        u_nominal: np.ndarray | float | None = None,
        inputs_in_flight: object = None,
    ) -> BarrierEvaluation:
        """:meth:`evaluate` on the pure-Python path (:class:`prevlane._limited_step._Step`), the
        reference of the compiled kernel."""
        x = self._state(x, preview)
        plan = self._plan_for(preview.grid)
        step = _Step(self, plan, x, preview.values, self._flight_for(inputs_in_flight))
        return step.evaluation(self._nominal(u_nominal))

    def _kernel(self, plan: _Plan):
        """The compiled evaluation of ``plan`` (built at its first use, kept on the plan)."""
        kernel = plan.kernel
        if kernel is None:
            kernel = plan.kernel = _compiled.LimitedKernel(plan, self._modes)
        return kernel

    def _nominal(self, u_nominal: np.ndarray | float | None) -> float:
        u_max = self._u_max_scalar
        if u_nominal is None:
            u0 = 0.0
        elif type(u_nominal) is float:
            u0 = u_nominal
        else:
            u0 = float(np.asarray(u_nominal, dtype=float).reshape(-1)[0])
        if not math.isfinite(u0):
            raise NonFiniteError(f"u_nominal must be finite, got {u0}", field="u_nominal")
        return min(max(u0, -u_max), u_max)

    def worst_case_tube(
        self, x: np.ndarray, preview: Preview, u: float, inputs_in_flight: object = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(sigma, y_high, y_low)`` (K,) each: at the prediction knots ``sigma`` (s from now,
        ``tau_d + period`` to the horizon's end) the largest output any admissible realisation
        gives when ``u`` is held after the inputs in flight and the upper bound's braking input
        follows, and the smallest under the lower bound's braking input."""
        x = self._check_inputs(x, preview)
        plan = self._plan_for(preview.grid)
        step = _Step(self, plan, x, preview.values, self._flight_for(inputs_in_flight))
        rows = step.rows_after(float(u))[:, 0, plan.after_start :]
        return plan.knots[plan.after_start :].copy(), rows[0].copy(), -rows[1]

    def worst_case(
        self, x: np.ndarray, preview: Preview, u: float, inputs_in_flight: object = None
    ) -> tuple[float, float]:
        """``(sup y_high, inf y_low)`` over all ``sigma >= tau_d + period``: the farthest any
        admissible realisation takes the output toward each bound when ``u`` is held after the
        inputs in flight and that bound's braking input follows (:meth:`worst_case_tube`
        between the knots, and beyond the horizon the tail bound). ``+inf`` (``-inf``) when the
        tail of that side cannot be certified."""
        x = self._check_inputs(x, preview)
        plan = self._plan_for(preview.grid)
        step = _Step(self, plan, x, preview.values, self._flight_for(inputs_in_flight))
        u = float(u)
        values = step.rows_after(u)
        found = step.sups(values, plan.after_start, u)
        tops = []
        for i in (0, 1):
            certified, cap = step.tail(i, u, values)
            tops.append(max(found[i].value, cap) if certified else math.inf)
        return tops[0], -tops[1]

    def recovery_input(
        self, x: np.ndarray, preview: Preview, inputs_in_flight: object = None
    ) -> np.ndarray:
        """The input (1,) applied when no input meets the conditions: the input extreme
        (``+u_max`` or ``-u_max``, ``+u_max`` on a tie) with the larger worst-case barrier
        ``min(H_up, H_lo)`` after one hold, over the horizon (the tail not certified: the
        farthest the prediction goes), with the tail bound for a stable plant."""
        x = self._check_inputs(x, preview)
        plan = self._plan_for(preview.grid)
        flight = self._flight_for(inputs_in_flight)
        u_max = self._u_max_scalar
        margins = None
        if self._gamma is not None:
            margins = self._kernel(plan).recovery_margins(
                x, preview.values.reshape(-1), flight, self.y_max, u_max
            )
        if margins is None:  # the pure-Python path (which reports a non-finite prediction)
            step = _Step(self, plan, x, preview.values, flight)
            margins = [step.recovery_margin(u) for u in (u_max, -u_max)]
        return np.array((u_max if margins[0] >= margins[1] else -u_max,))

    def _recovery_reference(
        self, x: np.ndarray, preview: Preview, inputs_in_flight: object = None
    ) -> np.ndarray:
        """:meth:`recovery_input` on the pure-Python path, the reference of the kernel."""
        x = self._check_inputs(x, preview)
        plan = self._plan_for(preview.grid)
        step = _Step(self, plan, x, preview.values, self._flight_for(inputs_in_flight))
        u_max = self._u_max_scalar
        margins = [step.recovery_margin(u) for u in (u_max, -u_max)]
        return np.array((u_max if margins[0] >= margins[1] else -u_max,))

    def __repr__(self) -> str:
        lo, hi = self.disturbance_bounds
        return (
            f"LimitedPreviewCBF(y_max={self.y_max:g}, u_max={self.u_max.tolist()}, "
            f"period={self.period:g}, disturbance_bounds=({lo.tolist()}, {hi.tolist()}), "
            f"preview_error=({self._e0.tolist()}, {self._e1.tolist()}), "
            f"input_delay={self.input_delay:g}, alpha={self.alpha!r})"
        )
