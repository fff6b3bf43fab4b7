r"""The physical limits a safety filter is measured against: the latest rescue time of a
legacy-alone run and the early departure warning.

Both rest on one feasibility problem. From a state ``x0`` at a control instant, is there an
input sequence ``u_0 .. u_{j-1}`` with ``|u_i| <= u_max``, each held for one control period
``dt``, that keeps ``|y_i| <= y_max`` at the instants ``i = 1 .. j``? The plant is advanced with
the exact discretisation of :class:`prevlane.sim.ExactStepper` (input held, disturbance linear
between the instants, the model the closed loop runs), so the problem is a linear program:
the states are variables tied by the ``j n`` dynamics equalities, the outputs are two-sided
rows on them, and the inputs are boxed. :class:`FeasibilityLP` solves it with HiGHS
(:func:`scipy.optimize.linprog`, ``method="highs"``) as the least excess of ``|y|`` over
``y_max`` that an admissible input achieves, to a primal feasibility tolerance of
:data:`FEASIBILITY_TOL`; the band can be kept when that excess is within the tolerance. Before
it solves the LP, :meth:`FeasibilityLP.feasible` tries a witness
(:mod:`prevlane._rescue_witness`): linear tracking laws whose inputs and outputs over the
horizon are affine in the state and the disturbance samples, so that checking one costs two
matrix-vector products; a law that stays in the box and in the band is an admissible sequence
that keeps it, an exact yes. Only where no law does is the LP solved. Like
the filters, it constrains the instants only (between them the output may pass a turning point
inside a hold, see :mod:`prevlane.sampled`).

Latest rescue time
------------------
For a recorded run of the legacy controller alone that leaves the band,
:func:`latest_rescue_time` is the latest control instant ``t*`` from which some admissible input
sequence still keeps ``|y| <= y_max`` for the next ``horizon`` seconds, stated on the control
grid (to ``dt``): ``t* = t_{k*}`` with ``k* + 1`` the first start that cannot be rescued. A
filter that first changes the legacy input after ``t*`` cannot keep the output in the band.

*Monotonicity.* Let ``v`` be the first recorded instant with ``|y_v| > y_max``. If for ``k < v``
the recorded step from ``x_k`` to ``x_{k+1}`` is one the plant makes under an admissible input
(true of a legacy run saturated at ``u_max`` on the filter's model, and of a filtered run,
whose inputs lie in the box), a rescue from ``x_{k+1}``
preceded by that input is a rescue from ``x_k`` (``H`` the horizon in periods): it keeps
``|y_{k+2}| .. |y_{k+1+H}|`` in the band, and ``|y_{k+1}|`` is the recorded output, inside when
``k + 1 < v``; that covers steps ``1 .. H`` from ``k``. So the starts that can be rescued form a
prefix ``0 .. k*`` of ``0 .. v - 1`` (``v`` itself is outside the band) and bisection on the
start index finds ``k*`` in ``ceil(log2(v + 1))`` LPs (the start ``0`` is one of the probes,
not a separate check). The premise is checked on the data: the
input of each recorded step is recovered by least squares through the model
(``x_{k+1} - free step = Gu u``) and must reproduce the step to rounding and lie in the box.
Where it does not (a run with inputs beyond ``u_max``, or states that are not from this model)
the starts are scanned in order up to the first that cannot be rescued.

The first warning of a recorded run (:func:`first_warning_time`) is the first start that
cannot be rescued over the preview horizon, ``k* + 1``: the same bisection.

*Input delay.* In a run whose inputs act ``tau_d = q dt`` after they are decided, a rescue
decided at ``t_k`` changes the inputs from ``t_{k+q}`` on; the inputs in flight until then are
the recorded run's, so the rescue starts from the recorded state ``x_{k+q}``, and the outputs
before it are the recorded ones, inside the band for ``k + q <= k*``. A decision at ``t_k``
rescues exactly when the start ``k + q`` can be rescued: the latest decision is ``k* - q``
(``t* - tau_d``), the first warning ``k* + 1 - q``. The same LPs, shifted.

Early departure warning
-----------------------
:func:`departure_warning_time` asks the same question from the current state over the preview:
it is the smallest ``j dt`` (s from now) for which no admissible input keeps ``|y_i| <= y_max``
for ``i = 1 .. j``, i.e. the time by which the output leaves the band whatever the input; None
if some input keeps it in the band as far as the preview reaches. Feasibility is monotone in
``j`` (a sequence that works for ``j`` works for every shorter horizon), so bisection on ``j``
finds it exactly. Inputs in flight (a delayed plant) are applied first. With a bound on the
preview's error the band is narrowed at each instant by the most the errors can move the output
with the inputs fixed (:meth:`FeasibilityLP.margin`, exact per instant: a sign choice on the
errors), so the answer holds against every error within the bound; monotone in ``j`` again.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from prevlane._rescue_witness import LinearWitness, open_loop_response
from prevlane._validation import _describe, finite_vector, positive_float, positive_vector
from prevlane.errors import ConfigurationError, NonFiniteError, PrevlaneRuntimeError, ShapeError
from prevlane.limited import parse_preview_error
from prevlane.mpc import period_samples
from prevlane.preview import Preview
from prevlane.signals import as_signal
from prevlane.sim import ExactStepper
from prevlane.system import LinearSystem

__all__ = [
    "FEASIBILITY_TOL",
    "FeasibilityLP",
    "departure_warning_time",
    "first_warning_time",
    "latest_rescue_time",
]

#: HiGHS's primal feasibility tolerance for the LP (units of ``y`` on the output rows, of ``x``
#: on the dynamics); an output within this of the band (recorded, or the LP's excess) counts as
#: inside it.
FEASIBILITY_TOL = 1e-9
#: A recorded step ``x_k -> x_{k+1}`` is reproduced by the model when the least-squares input
#: leaves a residual below this, relative to ``1 + |x_{k+1}|``, and lies in the box to this.
STEP_RTOL = 1e-9
#: Spacing of the recorded instants must equal ``dt`` to this, relative.
_TIME_RTOL = 1e-9


class FeasibilityLP:
    """Whether some admissible input keeps the output in the band for ``j`` periods.

    ``system``: the plant (``n`` states, ``m`` inputs, ``l`` disturbances); ``u_max``: the
    input box, scalar or (m,); ``y_max``: the output bound; ``dt``: the control period (s).

    The LP asks for the least excess ``e >= 0`` such that ``|y_i| <= y_max + e`` for
    ``i = 1 .. j`` under some admissible input (:meth:`excess`); the band can be kept when it
    is at most :data:`FEASIBILITY_TOL`. This LP is always feasible, so HiGHS answers it with an
    optimal point rather than an infeasibility certificate, which it fails to produce for the
    long chains of dynamics equalities of a plant with integrators. The matrices for ``j``
    periods are the leading block of the longest built so far (variables per period: ``u_i``
    then ``x_{i+1}``, and ``e`` last).
    """

    def __init__(self, system: LinearSystem, u_max: Any, y_max: float, dt: float) -> None:
        if not isinstance(system, LinearSystem):
            raise ShapeError(f"system must be a prevlane.LinearSystem, got {type(system).__name__}")
        self._setup(
            system,
            positive_vector("u_max", u_max, system.n_inputs),
            positive_float("y_max", y_max),
            dt,
        )

    @classmethod
    def _checked(cls, system: LinearSystem, u_max: np.ndarray, y_max: float, dt: float):
        """An LP for parameters its caller has already checked."""
        lp = cls.__new__(cls)
        lp._setup(system, u_max, y_max, dt)
        return lp

    def _setup(self, system: LinearSystem, u_max: np.ndarray, y_max: float, dt: float) -> None:
        self.system = system
        self.u_max = u_max
        self.y_max = y_max
        self.stepper = ExactStepper(system, dt)
        self.dt = self.stepper.dt
        self._built = 0
        self._eq = self._ub = None
        self._width = system.n_inputs + system.n_states
        self._witness = LinearWitness(self.stepper, self.u_max, self.y_max)
        self._response: np.ndarray | None = None  # |open_loop_response|, built as needed

    def _build(self, steps: int) -> None:
        """The matrices for ``steps`` periods: dynamics ``x_{i+1} - Phi x_i - Gu u_i = drive_i``
        and the rows ``+-C x_{i+1} - e <= y_max``."""
        st, system = self.stepper, self.system
        n, m = system.n_states, system.n_inputs
        block = sp.hstack([-st.Gu, sp.identity(n)])  # u_i, x_{i+1}
        previous = sp.hstack([sp.csr_matrix((n, m)), -st.Phi])  # x_i, in the block before
        self._eq = (
            sp.kron(sp.identity(steps), block) + sp.kron(sp.eye(steps, k=-1), previous)
        ).tocsc()
        row = sp.hstack([sp.csr_matrix((1, m)), system.C])
        self._ub = sp.kron(sp.identity(steps), sp.vstack([row, -row])).tocsc()
        self._built = steps

    def excess(self, x0: np.ndarray, d: np.ndarray, margin: np.ndarray | None = None) -> float:
        """The least ``e >= 0`` (units of y) such that some admissible input sequence keeps
        ``|y_i| <= y_max + e``, ``i = 1 .. j``, from ``x0`` (n,) with disturbance samples ``d``
        (j + 1, l) at the instants (``j >= 1``); with ``margin`` (j,) (:meth:`margin`),
        ``|y_i| <= y_max - margin_i + e``. Raises
        :class:`~prevlane.errors.PrevlaneRuntimeError` if HiGHS does not solve the LP."""
        steps = d.shape[0] - 1
        if steps > self._built:
            self._build(steps)
        st, n = self.stepper, self.system.n_states
        drive = d[:-1] @ (st.Gd - st.Gs).T + d[1:] @ st.Gs.T
        drive[0] += st.Phi @ x0
        cols = steps * self._width
        A_eq = sp.hstack([self._eq[: steps * n, :cols], sp.csc_matrix((steps * n, 1))])
        A_ub = sp.hstack([self._ub[: 2 * steps, :cols], -np.ones((2 * steps, 1))])
        box = np.concatenate([self.u_max, np.full(n, np.inf)])
        upper = np.append(np.tile(box, steps), np.inf)
        lower = np.append(np.tile(-box, steps), 0.0)
        cost = np.zeros(cols + 1)
        cost[-1] = 1.0
        result = linprog(
            cost,
            A_ub=A_ub,
            b_ub=(
                np.full(2 * steps, self.y_max)
                if margin is None
                else np.repeat(self.y_max - margin, 2)  # the rows +y_i, -y_i of each period
            ),
            A_eq=A_eq,
            b_eq=drive.reshape(-1),
            bounds=np.column_stack([lower, upper]),
            method="highs",
            options={"primal_feasibility_tolerance": FEASIBILITY_TOL},
        )
        if result.status != 0:
            raise PrevlaneRuntimeError(
                f"HiGHS did not solve the band-excess LP ({steps} periods of {self.dt:g} s): "
                f"status {result.status}, {result.message}"
            )
        return float(result.x[-1])

    def feasible(self, x0: np.ndarray, d: np.ndarray, margin: np.ndarray | None = None) -> bool:
        """True if an admissible input sequence keeps ``|y_i| <= y_max``, ``i = 1 .. j``
        (:meth:`excess` at most :data:`FEASIBILITY_TOL`; with ``margin``, the band narrowed by
        it at each instant). The linear tracking laws of :mod:`prevlane._rescue_witness` are
        tried first: when one of them keeps the band within the box, that sequence answers yes
        and no LP is solved."""
        if self._witness.keeps(x0, d, FEASIBILITY_TOL, margin):
            return True
        return self.excess(x0, d, margin) <= FEASIBILITY_TOL

    def margin(self, steps: int, e0: np.ndarray, e1: np.ndarray) -> np.ndarray:
        """The largest change (steps,) of ``y_1 .. y_j`` that disturbance samples off by at most
        ``e0 + e1 sigma`` at look-ahead ``sigma = i dt`` (``e0``, ``e1`` (l,), units of d and d
        per s) can make with the inputs held fixed: ``sum_q |S_iq| (e0 + e1 q dt)``, ``S`` the
        open-loop map from the samples to the outputs. A sequence that keeps the band narrowed
        by it keeps the band for every such error: each instant's worst case is a sign choice
        on the errors, attained by one realisation."""
        if self._response is None or self._response.shape[0] < steps:
            self._response = np.abs(open_loop_response(self.stepper, steps))
        nd = self.system.n_disturbances
        lookahead = self.dt * np.arange(steps + 1)[:, None]
        bound = (e0[None, :] + e1[None, :] * lookahead).reshape(-1)  # (steps + 1) l
        return self._response[:steps, : (steps + 1) * nd] @ bound


@lru_cache(maxsize=16)
def _cached_lp(system: LinearSystem, u_max: tuple[float, ...], y_max: float, dt: float):
    return FeasibilityLP._checked(system, np.array(u_max), y_max, dt)


def _feasibility_lp(system: Any, u_max: Any, y_max: Any, dt: Any) -> FeasibilityLP:
    """A :class:`FeasibilityLP` for these parameters (checked here), shared between calls."""
    if not isinstance(system, LinearSystem):
        raise ShapeError(f"system must be a prevlane.LinearSystem, got {type(system).__name__}")
    bound = tuple(positive_vector("u_max", u_max, system.n_inputs).tolist())
    return _cached_lp(system, bound, positive_float("y_max", y_max), positive_float("dt", dt))


def _states(x: Any, n: int, count: int) -> np.ndarray:
    try:
        states = np.array(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"x must be a numeric array of states, got {_describe(x)}") from exc
    if states.ndim != 2 or states.shape[1] != n or states.shape[0] not in (count, count + 1):
        raise ShapeError(
            f"x must have shape ({count}, {n}) or ({count + 1}, {n}) (the states at the {count} "
            f"times t, optionally with the state after the last step), got {states.shape}"
        )
    if not np.all(np.isfinite(states)):
        raise NonFiniteError("x must be finite; the recorded states contain NaN or infinity")
    return states


def _times(t: Any, dt: float) -> np.ndarray:
    try:
        times = np.array(t, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"t must be a numeric array of times (s), got {_describe(t)}") from exc
    if times.ndim != 1 or times.size < 2:
        raise ShapeError(f"t must be a 1-D array of at least 2 times (s), got shape {times.shape}")
    if not np.all(np.isfinite(times)):
        raise NonFiniteError("t must be finite; the recorded times contain NaN or infinity")
    steps = np.diff(times)
    if np.max(np.abs(steps - dt)) > _TIME_RTOL * dt:
        k = int(np.argmax(np.abs(steps - dt)))
        raise ConfigurationError(
            f"t must be spaced by dt = {dt:g} s (the control period), got t[{k + 1}] - t[{k}] "
            f"= {steps[k]:g} s"
        )
    return times


def _admissible_steps(lp: FeasibilityLP, x: np.ndarray, d: np.ndarray, count: int) -> bool:
    """Whether each recorded step ``x_k -> x_{k+1}``, ``k < count``, is made by the model under
    an input in the box (recovered by least squares, see the module docstring)."""
    st = lp.stepper
    free = x[:count] @ st.Phi.T + d[:count] @ (st.Gd - st.Gs).T + d[1 : count + 1] @ st.Gs.T
    change = x[1 : count + 1] - free
    u, *_ = np.linalg.lstsq(st.Gu, change.T, rcond=None)
    residual = np.abs(change - (st.Gu @ u).T).max(axis=1)
    scale = 1.0 + np.abs(x[1 : count + 1]).max(axis=1)
    inside = np.all(np.abs(u.T) <= lp.u_max * (1.0 + STEP_RTOL), axis=1)
    return bool(np.all(residual <= STEP_RTOL * scale) and np.all(inside))


def _rescue_index(
    system: LinearSystem,
    x: Any,
    t: Any,
    disturbance: Any,
    u_max: Any,
    y_max: float,
    dt: float,
    horizon: float,
) -> tuple[np.ndarray, int | None]:
    """The checked times ``t`` (K,) and the index ``k*`` of the latest start that can be
    rescued (see the module docstring): None when the recorded output never leaves the band,
    -1 when not even the first state can be rescued."""
    lp = _feasibility_lp(system, u_max, y_max, dt)
    dt = lp.dt
    horizon = positive_float("horizon", horizon)
    times = _times(t, dt)
    count = times.size
    states = _states(x, system.n_states, count)
    signal = as_signal(disturbance)
    steps = max(1, math.ceil(horizon / dt - _TIME_RTOL))
    y = states[:count] @ system.C[0]
    outside = np.flatnonzero(np.abs(y) > lp.y_max + FEASIBILITY_TOL)
    if outside.size == 0:
        return times, None
    first = int(outside[0])
    grid = times[0] + dt * np.arange(count + steps + 1)
    d = np.asarray(signal.sample(grid), dtype=float).reshape(grid.size, -1)
    if d.shape[1] != system.n_disturbances:
        raise ShapeError(
            f"disturbance must give {system.n_disturbances} value(s) per time to match Bd, got "
            f"{d.shape[1]}"
        )
    if not np.all(np.isfinite(d)):
        raise NonFiniteError("disturbance must be finite; it returned NaN or infinity")

    def rescued(k: int) -> bool:
        return lp.feasible(states[k], d[k : k + steps + 1])

    if first > 0 and _admissible_steps(lp, states, d, first):
        # rescued(good) (good = -1: none known yet), not rescued(bad); the start itself is
        # probed only if every later probe fails
        good, bad = -1, first
        while bad - good > 1:
            mid = (good + bad) // 2
            if rescued(mid):
                good = mid
            else:
                bad = mid
        return times, good
    for k in range(first):
        if not rescued(k):
            return times, k - 1
    return times, first - 1


def latest_rescue_time(
    system: LinearSystem,
    x: Any,
    t: Any,
    disturbance: Any,
    u_max: Any,
    y_max: float,
    dt: float,
    horizon: float,
    *,
    input_delay: float = 0.0,
) -> float | None:
    """The latest rescue time ``t*`` (s) of a recorded run (see the module docstring).

    Parameters
    ----------
    system : the plant the run was recorded on.
    x : the states (K, n) at the times ``t``, or (K + 1, n) with the state after the last step
        (a :class:`prevlane.sim.Trajectory`'s ``x``).
    t : the control instants (K,) (s), spaced by ``dt``.
    disturbance : the disturbance ``d(t)``: a :class:`prevlane.signals.Signal`, a callable or
        ``(times, values)`` samples; sampled at ``t_0 + i dt``, also past the run's end.
    u_max : the input box, scalar or (m,), > 0.
    y_max : the output bound, > 0.
    dt : the control period (s), > 0.
    horizon : how long (s) a rescue must keep ``|y| <= y_max``; ``ceil(horizon / dt)``
        periods, at least one.
    input_delay : ``tau_d`` (s, 0 or a whole multiple of ``dt``): the run's inputs act
        ``tau_d`` after they are decided (:class:`prevlane.loop.ClosedLoop`'s
        ``input_delay``). A rescue decided at ``t_k`` then acts from ``t_{k+q}``,
        ``q = tau_d / dt``; until then the inputs in flight are the run's own, so the state
        it starts from is the recorded ``x_{k+q}``. ``t*`` is therefore the latest decision
        instant: the undelayed ``t*`` minus ``tau_d`` (section *Input delay* of the module
        docstring).

    Returns None when the recorded output never leaves the band (``|y| <= y_max`` at every
    instant ``t``, to :data:`FEASIBILITY_TOL`), NaN when it leaves it and not even the first
    state can be rescued (with a delay: not even by a decision at the first instant), else
    ``t*``: the latest instant before the first start that cannot be rescued.
    """
    q = _delay_periods(input_delay, dt)
    times, index = _rescue_index(system, x, t, disturbance, u_max, y_max, dt, horizon)
    if index is None:
        return None
    return math.nan if index - q < 0 else float(times[index - q])


def first_warning_time(
    system: LinearSystem,
    x: Any,
    t: Any,
    disturbance: Any,
    u_max: Any,
    y_max: float,
    dt: float,
    horizon: float,
    *,
    input_delay: float = 0.0,
) -> float | None:
    """The first instant (s) of a recorded run at which the early departure warning fires:
    the first start from which no admissible input keeps ``|y| <= y_max`` for the next
    ``horizon`` seconds (or that is outside the band already), with the arguments of
    :func:`latest_rescue_time`.

    With ``horizon`` the preview horizon and a preview that samples ``d`` at the control
    instants, this is the first ``t_k`` at which :func:`departure_warning_time` of the state
    ``x_k`` and the preview at ``t_k`` is not None: the same feasibility problem. By the
    monotonicity of the module docstring the starts that can be rescued form a prefix of the
    run up to its first exit from the band, so this is ``t* + dt`` (``t_0`` when ``t*`` is
    NaN), found by the same bisection. None when the recorded output never leaves the band
    (on a run of the model a warning can then fire only within ``horizon`` of its end, for a
    departure past the recorded end; not computed). With ``input_delay`` (as in
    :func:`latest_rescue_time`) the warning is the first instant at which no decision taken
    then can rescue: ``t* + dt`` of the delayed ``t*``, ``t_0`` at the earliest.
    """
    q = _delay_periods(input_delay, dt)
    times, index = _rescue_index(system, x, t, disturbance, u_max, y_max, dt, horizon)
    if index is None:
        return None
    return float(times[max(index + 1 - q, 0)])


def _delay_periods(input_delay: Any, dt: Any) -> int:
    """``q = input_delay / dt`` (periods), each value checked (a one-line error naming it)."""
    from prevlane.loop import delay_steps  # loop -> sim -> ... : imported where it is used

    return delay_steps(input_delay, positive_float("dt", dt))


def departure_warning_time(
    system: LinearSystem,
    x: Any,
    preview: Preview,
    u_max: Any,
    y_max: float,
    dt: float,
    inputs_in_flight: Any = None,
    preview_error: Any = None,
) -> float | None:
    """The earliest time (s from now, a multiple of ``dt``) by which the output leaves
    ``|y| <= y_max`` whatever admissible input is applied, from state ``x`` (n,) with the
    ``preview``; 0 if it is outside now (by more than :data:`FEASIBILITY_TOL`); None if some
    input sequence keeps it inside at every instant the preview reaches
    (``floor(preview.horizon / dt)`` periods). See the module docstring.

    ``preview_error``: None (the preview is exact), or ``e0`` or ``(e0, e1)`` (units of d and
    of d per s, numbers >= 0 or (l,) each, :class:`prevlane.limited.LimitedPreviewCBF`'s
    form): the preview may be off by up to ``e0 + e1 sigma`` at look-ahead ``sigma``. The
    warning is then the earliest time by which *some* such error leaves no input sequence
    that keeps the band against every such error: the band narrowed at each instant by the
    most the errors can move the output (:meth:`FeasibilityLP.margin`). It fires no later
    than the exact-preview warning, and earlier the larger the error; the sequences are
    fixed in advance (a driver who sees the road as it comes may do better), so it is a
    conservative warning, not an exact one.

    ``inputs_in_flight``: None, or the ``q`` inputs already sent to a plant whose inputs act
    ``q`` periods late (``(q,)`` for one input, else ``(q, m)``, oldest first: what
    :attr:`prevlane.loop.ClosedLoop.inputs_in_flight` gives). They are applied first, over the
    previewed disturbance (the output leaving the band on the way gives that instant); the
    inputs chosen act from ``q dt`` on. With ``q`` periods or more of the preview taken by
    them, nothing can be chosen within it: None unless they leave the band.
    """
    lp = _feasibility_lp(system, u_max, y_max, dt)
    if not isinstance(preview, Preview):
        raise ConfigurationError(
            f"preview must be a prevlane.Preview, got {type(preview).__name__}"
        )
    if preview.n_disturbances != system.n_disturbances:
        raise ShapeError(
            f"preview must carry {system.n_disturbances} disturbance(s) per sample to match Bd, "
            f"got {preview.n_disturbances}"
        )
    state = finite_vector("x", x, system.n_states, "the current state")
    flight = _flight(inputs_in_flight, system.n_inputs)
    error = (
        None
        if preview_error is None
        else parse_preview_error(preview_error, preview.n_disturbances)
    )
    steps = math.floor(preview.horizon / lp.dt * (1.0 + _TIME_RTOL))
    if steps < 1:
        raise ConfigurationError(
            f"preview horizon ({preview.horizon:g} s) must reach at least one period dt "
            f"({lp.dt:g} s)"
        )
    if abs(system.output(state)) > lp.y_max + FEASIBILITY_TOL:
        return 0.0
    d = period_samples(preview, lp.dt, steps + 1)
    margin = np.zeros(steps) if error is None else lp.margin(steps, *error)
    q = flight.shape[0]
    if q:
        stepper = ExactStepper(system, lp.dt)
        for i in range(min(q, steps)):
            state = stepper.step(state, flight[i], d[i], d[i + 1])
            if abs(system.output(state)) > lp.y_max - margin[i] + FEASIBILITY_TOL:
                return (i + 1) * lp.dt
        if q >= steps:
            return None
        d, steps, margin = d[q:], steps - q, margin[q:]
    band = None if error is None else margin  # the exact preview: the plain LP
    if lp.feasible(state, d, band):
        return None
    good, bad = 0, steps  # kept inside for `good` periods, not for `bad`
    while bad - good > 1:
        mid = (good + bad) // 2
        if lp.feasible(state, d[: mid + 1], None if band is None else band[:mid]):
            good = mid
        else:
            bad = mid
    return (q + bad) * lp.dt


def _flight(inputs_in_flight: Any, m: int) -> np.ndarray:
    """``inputs_in_flight`` as (q, m) finite inputs (q = 0 for None), else a one-line error."""
    if inputs_in_flight is None:
        return np.zeros((0, m))
    try:
        flight = np.array(inputs_in_flight, dtype=float)
    except (TypeError, ValueError):
        flight = np.zeros((0, 0))
    if m == 1 and flight.ndim == 1:
        flight = flight[:, None]
    if flight.ndim != 2 or flight.shape[1] != m or not np.all(np.isfinite(flight)):
        raise ShapeError(
            f"inputs_in_flight must be finite inputs, (q,) for one input or (q, {m}), got "
            f"{_describe(inputs_in_flight)}",
            field="inputs_in_flight",
        )
    return flight
