r"""A sampled-data Prev-CBF for a plant whose input passes through a steering servo.

Why
---
The Prev-CBF (:mod:`prevlane.sampled`) keeps its braking prediction inside the band: the
braking input held from the next instant until ``ydot`` stops. It assumes the commanded input
is the plant's input at once. Behind a :class:`~prevlane.plants.steering.SteeringServo` the
wheel angle ``delta`` follows the held command ``c`` with the lag ``T`` and at most the rate
limits (S1), so a full braking input decided at the last moment arrives ``|Delta c| / v_max``
later than planned, and on a fast car the filter, the lag and the LQR oscillate out of the
band (docs/plants.md). This filter plans with the braking the actuator can follow.

Model
-----
``x' = A x + B delta + Bd d``, ``y = C x`` (relative degree 2, :class:`prevlane.LinearSystem`;
one input), ``ydot = C A x + C Bd d``, ``delta`` the servo's angle under the held command (S1),
measured each period by ``actuator()``. Under a held command (S1) has a closed form: the angle
moves at the rate limit until it is within ``v T`` of the (angle-clipped) command, then
approaches it as ``exp(-t / T)`` (:func:`servo_angle`).

The braking plan and the barriers
---------------------------------
For the upper bound (``s = +1``) the braking command is ``u_b^+ = -braking_direction u_max``
(it pushes ``y`` down), for the lower bound ``u_b^- = -u_b^+``. From ``(x, delta)`` at ``t_k``
the plan holds ``u_b^s``; the angle follows (S1) towards it; the output is predicted until it
stops (``s ydot <= 0``) with the angle arrived (within ``v T`` of ``u_b^s``, where (S1) leaves
its rate limit):

    h_s(x, delta) = y_max - max s y(t)  over the plan, from t_k to that stop               (V1)

(``y_max - s y(t_k)`` when the output already moves away from that bound with the angle
there). A stop while the angle is still on its way does not count: the output can turn back
towards the bound before the angle arrives (the Prev-CBF's condition (R1) fails behind a slow
actuator), and counting it hides the later, larger peak. The condition of a command ``c`` held
over ``[t_k, t_k + dt)``, with the plan from ``t_k + dt``:

    H_s(c) = y_max - max_{t >= t_k + dt} s y(t)  >=  h_s - dt gamma h_s   (and >= 0 if h_s >= 0)
                                                                                          (V2)

for both bounds; the filter applies the admissible command nearest the legacy command (clipped
to ``|c| <= u_max``). Each bound's admissible commands are found by bisection between the
legacy command and that bound's braking command; the command returned as admissible has been
evaluated and meets (V2) for both bounds.

What holds, and what does not
-----------------------------
For one bound, ``c = u_b^s`` meets (V2) whenever ``h_s >= 0``: the state at ``t_k + dt`` lies
on the plan of ``t_k``, whose rest is the new plan. Both bounds together are not guaranteed:
the two plans brake with the full command in opposite directions, and behind a slow actuator
the angle that one bound's rescue builds up takes ``2 u_max / v_max`` to unwind, so a state can
be reached where each bound needs its own braking command now. No command then meets (V2); the
step is flagged (``EMPTY_SET``, or ``H_NEGATIVE`` outside the set) and the braking command of
the bound with the smaller ``h`` is applied. On the filter's own model (the linear model and
(S1)) the conflict came before the exit it led to in every run measured, so such a run is
flagged first; that is a measured property, not a theorem, and a plant that differs from the
model can leave the band unflagged by its mismatch (``tests/test_servo_filter.py``: on the
linear bicycle with the default parameters at 30 m/s behind the 0.4 rad/s servo the filter is
driven into this conflict and leaves the band; on the identified BMW 320i at 30 m/s it keeps
the band on the roads where the LQR alone leaves it). A plan whose output does not stop
within the preview is flagged ``NO_STOPPING_TIME`` with that bound's braking command.

Discretisation
--------------
The plan is evaluated at the instants ``t_k + j dt`` of the preview (its samples must be spaced
by the control period): the state by the exact discretisation of the model with the angle
linear between the instants (first-order hold: exact on the rate-limited ramps, a second-order
error on the exponential tail) and the disturbance linear between its samples (as
:class:`prevlane.sim.ExactStepper`); each maximum between two instants is that of the cubic
through ``y`` and ``ydot`` at both. ``tests/test_servo_filter.py`` checks (V1) against
``solve_ivp`` integrations of the model with its servo.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.linalg import expm

from prevlane._validation import positive_float
from prevlane.barrier import BarrierEvaluation, BarrierStatus
from prevlane.classk import DEFAULT_GAMMA
from prevlane.errors import ConfigurationError, NonFiniteError, PreviewError
from prevlane.filter import INTERVENTION_TOL, FilterResult, FilterStatus
from prevlane.plants.steering import SteeringServo
from prevlane.prediction import StopStatus
from prevlane.preview import Preview
from prevlane.sim import ExactStepper
from prevlane.system import LinearSystem

__all__ = ["BISECTION_STEPS", "SERVO_FILTER", "ServoPreviewFilter", "servo_angle", "servo_arrival"]

#: The name of this filter in the experiments and on the command line.
SERVO_FILTER = "prev-servo"

#: Bisection steps of a bound's admissible commands: the bracket (at most ``2 u_max``) is
#: halved to below 1e-12 rad for any ``u_max <= 1`` rad.
BISECTION_STEPS = 42

#: Relative tolerance of the preview's sample spacing against the control period.
_SPACING_RTOL = 1e-9


def servo_angle(servo: SteeringServo, delta0: float, command: float, t: Any) -> np.ndarray:
    """The angle (rad) of the servo (S1) at the times ``t`` (s, >= 0, array) from ``delta0``
    (rad) under the held ``command`` (rad): at the rate limit until within ``v T`` of the
    clipped command, then ``exp(-t / T)`` towards it (the closed form of (S1))."""
    target = min(max(command, servo.angle_min), servo.angle_max)
    error0 = target - delta0
    T = servo.time_constant
    rate = servo.rate_max if error0 > 0.0 else -servo.rate_min
    t = np.asarray(t, dtype=float)
    ramp_end = max(abs(error0) - rate * T, 0.0) / rate  # time at the rate limit (s)
    sign = 1.0 if error0 > 0.0 else -1.0
    error1 = sign * rate * T if ramp_end > 0.0 else error0  # error when the ramp ends
    ramp = delta0 + sign * rate * np.minimum(t, ramp_end)
    tail = target - error1 * np.exp(-np.maximum(t - ramp_end, 0.0) / T)
    return np.where(t <= ramp_end, ramp, tail)


def servo_arrival(servo: SteeringServo, angles: np.ndarray, command: float) -> int:
    """The first index of ``angles`` (rad; the servo's angles at the instants under the held
    ``command``, rad, from ``angles[0]``) at which the angle has arrived: within ``v T`` of the
    clipped command, where the ramp at the rate limit ends; ``len(angles)`` if it never does."""
    target = min(max(command, servo.angle_min), servo.angle_max)
    rate = servo.rate_max if target > angles[0] else -servo.rate_min
    near = np.flatnonzero(np.abs(angles - target) <= rate * servo.time_constant * (1 + 1e-9))
    return int(near[0]) if near.size else len(angles)


def _hermite_max(p0: float, p1: float, m0: float, m1: float) -> float:
    """The largest value on ``[0, 1]`` of the cubic with values ``p0, p1`` and slopes ``m0, m1``
    at its ends (the cubic Hermite between two instants)."""
    # h'(r) = a r^2 + b r + c
    a = 6.0 * p0 + 3.0 * m0 - 6.0 * p1 + 3.0 * m1
    b = -6.0 * p0 - 4.0 * m0 + 6.0 * p1 - 2.0 * m1
    best = max(p0, p1)
    for r in np.roots((a, b, m0)) if a != 0.0 or b != 0.0 else ():
        if abs(r.imag) < 1e-12 and 0.0 < r.real < 1.0:
            r = r.real
            r2, r3 = r * r, r * r * r
            value = (
                p0 * (2 * r3 - 3 * r2 + 1)
                + m0 * (r3 - 2 * r2 + r)
                + p1 * (-2 * r3 + 3 * r2)
                + m1 * (r3 - r2)
            )
            best = max(best, value)
    return best


def _peak(
    y: np.ndarray, v: np.ndarray, s: float, start: int, dt: float, settle: int = 0
) -> tuple[float, int, bool]:
    """``(max s y, stop, rising)`` of the sampled output ``y`` (``v = ydot``) from instant
    ``start``: up to the first instant at or after ``settle`` (the angle arrived) with
    ``s ydot <= 0``, each maximum between two instants (where ``s ydot`` turns from > 0 to
    <= 0) refined by the cubic Hermite of ``(y, ydot)``. Without such a stop in the samples:
    ``(max s y, -1, True)`` (the plan goes on past the preview)."""
    p = s * y[start:]
    q = s * v[start:]
    settle = max(settle - start, 0)
    stops = np.flatnonzero(q <= 0.0)
    stops = stops[stops >= settle]
    if stops.size == 0:
        return float(p.max()), -1, True
    j = int(stops[0])
    best = float(p[: j + 1].max())
    turns = np.flatnonzero((q[:j] > 0.0) & (q[1 : j + 1] <= 0.0)) + 1
    for i in turns.tolist():
        best = max(best, _hermite_max(p[i - 1], p[i], q[i - 1] * dt, q[i] * dt))
    return best, start + j, False


class ServoPreviewFilter:
    """The sampled-data Prev-CBF of a plant behind a steering servo (see the module docstring).

    It is its own barrier (:attr:`barrier`), named :data:`SERVO_FILTER` (``filter_name``).

    Parameters
    ----------
    system : the plant's linear model, one input (the servo's angle, rad).
    y_max : the band ``|y| <= y_max`` (units of y), > 0.
    u_max : the command bound ``|c| <= u_max`` (rad), > 0, within the servo's angle limits.
    period : the control period ``dt`` (s), > 0; the preview's samples must be spaced by it.
    servo : the :class:`~prevlane.plants.steering.SteeringServo` between command and plant.
    actuator : ``actuator() -> delta``, the measured angle (rad) at the current instant.
    alpha : the gain ``gamma`` (1/s) of ``alpha(h) = gamma h``, > 0.

    ``step(x, preview, u_legacy)`` returns a :class:`~prevlane.filter.FilterResult`. The filter is
    its own ``barrier`` for :class:`prevlane.loop.ClosedLoop` (``system``, ``u_max``,
    ``period``): its condition (V2) is not linear in the command, so there is no QP.
    """

    uses_nominal_input = True
    n_constraints = 2

    def __init__(
        self,
        system: LinearSystem,
        y_max: float,
        u_max: float,
        period: float,
        servo: SteeringServo,
        actuator: Callable[[], float],
        alpha: float = DEFAULT_GAMMA,
    ) -> None:
        if not isinstance(system, LinearSystem):
            raise ConfigurationError(
                f"system must be a prevlane.LinearSystem, got {type(system).__name__}",
                field="system",
            )
        if system.n_inputs != 1:
            raise ConfigurationError(
                f"ServoPreviewFilter needs one input (the servo's angle), got {system.n_inputs}",
                field="system",
            )
        if not isinstance(servo, SteeringServo):
            raise ConfigurationError(
                f"servo must be a SteeringServo, got {type(servo).__name__}", field="servo"
            )
        if not callable(actuator):
            raise ConfigurationError(
                f"actuator must be a callable actuator() -> angle (rad), got "
                f"{type(actuator).__name__}",
                field="actuator",
            )
        self.system = system
        self.y_max = positive_float("y_max", y_max)
        bound = positive_float("u_max", u_max, unit="rad")
        if not (servo.angle_min <= -bound and bound <= servo.angle_max):
            raise ConfigurationError(
                f"u_max must lie within the servo's angle limits [{servo.angle_min:g}, "
                f"{servo.angle_max:g}] rad, got {bound:g}",
                field="u_max",
            )
        self.u_max = np.array([bound])
        self.u_max.setflags(write=False)
        self.period = positive_float("period", period, unit="s")
        self.gamma = positive_float("alpha", alpha, unit="1/s")
        self.servo = servo
        self.actuator = actuator
        self._bound = bound
        # u_b^+ pushes y down: -braking_direction u_max (prevlane.barrier.BarrierBase)
        self._brake = {1.0: -float(system.braking_direction[0]) * bound}
        self._brake[-1.0] = -self._brake[1.0]
        self._discretise()
        self._responses: dict[int, tuple[np.ndarray, ...]] = {}

    #: The filter's name in the experiments and the environment's info (:data:`SERVO_FILTER`).
    filter_name = SERVO_FILTER

    @property
    def barrier(self) -> ServoPreviewFilter:
        """The filter itself (what :class:`prevlane.loop.ClosedLoop` reads of a barrier)."""
        return self

    def _discretise(self) -> None:
        """The exact one-period matrices with the angle linear over the period."""
        system, dt = self.system, self.period
        n = system.n_states
        block = np.zeros((n + 2, n + 2))
        block[:n, :n] = system.A
        block[:n, n] = system.B[:, 0]
        block[n, n + 1] = 1.0 / dt
        exact = expm(block * dt)
        self._Phi = exact[:n, :n]
        self._G0 = exact[:n, n] - exact[:n, n + 1]  # times delta_j
        self._G1 = exact[:n, n + 1]  # times delta_{j+1}
        self._stepper = ExactStepper(system, dt)
        self._C = system.C.reshape(-1)
        self._Cv = self._C @ system.A
        self._CBd = self._C @ system.Bd

    def _response(self, N: int) -> tuple[np.ndarray, ...]:
        """For ``N`` periods: the rows ``C Phi^j``, ``C A Phi^j`` (j = 0..N) and the responses
        of ``y`` and ``ydot`` to the angle and the disturbance samples, cached per ``N``."""
        cached = self._responses.get(N)
        if cached is not None:
            return cached
        st = self._stepper
        n = self._Phi.shape[0]
        powers = np.empty((N + 1, n, n))
        powers[0] = np.eye(n)
        for j in range(1, N + 1):
            powers[j] = powers[j - 1] @ self._Phi
        rows_y = np.einsum("i,jik->jk", self._C, powers)  # (N + 1, n): C Phi^j
        rows_v = np.einsum("i,jik->jk", self._Cv, powers)  # C A Phi^j
        inputs = np.stack((self._G0, self._G1), axis=1)  # (n, 2)
        disturbances = np.hstack((st.Gd - st.Gs, st.Gs))  # (n, 2 l)
        cached = (
            rows_y,
            rows_v,
            rows_y[:N] @ inputs,
            rows_v[:N] @ inputs,
            rows_y[:N] @ disturbances,
            rows_v[:N] @ disturbances,
        )
        self._responses[N] = cached
        return cached

    def _angles(self, delta0: float, first: float, s: float, N: int, hold: bool) -> np.ndarray:
        """The angles at the N + 1 instants: the command ``first`` over the first period (the
        braking command from the start when ``hold``), then the braking command of ``s``."""
        dt, brake = self.period, self._brake[s]
        if hold:
            return servo_angle(self.servo, delta0, brake, dt * np.arange(N + 1))
        out = np.empty(N + 1)
        out[0] = delta0
        out[1] = float(servo_angle(self.servo, delta0, first, dt))
        out[2:] = servo_angle(self.servo, out[1], brake, dt * np.arange(1, N))
        return out

    def _side(self, base_y, base_v, resp, delta, s: float, start: int) -> tuple[float, int, bool]:
        """``(h_s, first stop, rising at the end)`` (:func:`_peak`) of the angles ``delta`` from
        instant ``start``."""
        _, _, in_y, in_v, _, _ = resp
        y = base_y.copy()
        v = base_v.copy()
        y[1:] += np.convolve(in_y[:, 0], delta[:-1])[: len(y) - 1]
        y[1:] += np.convolve(in_y[:, 1], delta[1:])[: len(y) - 1]
        v[1:] += np.convolve(in_v[:, 0], delta[:-1])[: len(v) - 1]
        v[1:] += np.convolve(in_v[:, 1], delta[1:])[: len(v) - 1]
        settle = servo_arrival(self.servo, delta, self._brake[s])
        peak, stop, rising = _peak(y, v, s, start, self.period, settle)
        return self.y_max - peak, stop, rising

    def _base(self, x: np.ndarray, values: np.ndarray, N: int):
        """The output and its rate at the N + 1 instants with the angle held at 0."""
        resp = self._response(N)
        rows_y, rows_v, _, _, dist_y, dist_v = resp
        base_y = rows_y @ x
        base_v = rows_v @ x
        nd = values.shape[1]
        for i in range(nd):
            now, nxt = values[:-1, i], values[1:, i]
            for base, dist in ((base_y, dist_y), (base_v, dist_v)):
                base[1:] += np.convolve(dist[:, i], now)[:N] + np.convolve(dist[:, nd + i], nxt)[:N]
        base_v += values @ self._CBd  # the disturbance may enter ydot directly
        return base_y, base_v, resp

    def _check_preview(self, preview: Any) -> int:
        """The number of periods ``N`` the ``preview`` reaches; :class:`PreviewError` unless it
        is a :class:`Preview` sampled at the control instants."""
        if not isinstance(preview, Preview):
            raise PreviewError(f"preview must be a prevlane.Preview, got {type(preview).__name__}")
        times = preview.times
        steps = np.diff(times)
        if times[0] != 0.0 or np.max(np.abs(steps - self.period)) > _SPACING_RTOL * self.period:
            raise PreviewError(
                f"ServoPreviewFilter needs the preview sampled at the control instants "
                f"(0, {self.period:g}, 2 x {self.period:g}, ... s), got samples spaced "
                f"{float(steps.min()):g} to {float(steps.max()):g} s from {float(times[0]):g} s"
            )
        return times.size - 1

    def step(self, x: Any, preview: Preview, u_legacy: Any) -> FilterResult:
        """One filter step at the state ``x`` (n,) with the ``preview`` and the legacy command
        ``u_legacy`` (rad; a number or (1,)); the angle is read from ``actuator()``."""
        start_time = time.perf_counter()
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (self.system.n_states,):
            raise ConfigurationError(
                f"x must have shape ({self.system.n_states},), got {x.shape}", field="x"
            )
        k = float(np.asarray(u_legacy, dtype=float).reshape(-1)[0])
        delta0 = float(self.actuator())
        if not (math.isfinite(k) and math.isfinite(delta0) and np.isfinite(x).all()):
            raise NonFiniteError(
                f"x, u_legacy and the measured angle must be finite, got {x.tolist()}, {k}, "
                f"{delta0}"
            )
        N = self._check_preview(preview)
        base_y, base_v, resp = self._base(x, np.asarray(preview.values, dtype=float), N)
        now = {}
        for s in (1.0, -1.0):
            now[s] = self._side(base_y, base_v, resp, self._angles(delta0, 0.0, s, N, True), s, 0)
        h_up, h_lo = now[1.0][0], now[-1.0][0]
        target = {}
        for s in (1.0, -1.0):
            h = now[s][0]
            target[s] = h - self.period * self.gamma * h
            if h >= 0.0:
                target[s] = max(target[s], 0.0)

        def admissible(c: float, s: float) -> bool:
            angles = self._angles(delta0, c, s, N, False)
            return self._side(base_y, base_v, resp, angles, s, 1)[0] >= target[s]

        ydot = float(base_v[0])
        moving = 1.0 if ydot > 0.0 else -1.0
        stop_index = now[moving][1]
        stopping_time = math.nan if stop_index < 0 else stop_index * self.period
        kc = min(max(k, -self._bound), self._bound)
        rising = [s for s in (1.0, -1.0) if now[s][2]]
        if rising:
            u, feasible, status = self._brake[rising[0]], False, FilterStatus.NO_STOPPING_TIME
        else:
            u, feasible = kc, True
            if not admissible(u, 1.0):
                u, feasible = self._boundary(u, 1.0, admissible)
            if feasible and not admissible(u, -1.0):
                # the lower bound moved the command: the upper one is checked again there
                u, feasible = self._boundary(u, -1.0, admissible)
                feasible = feasible and admissible(u, 1.0)
            if feasible:
                status = FilterStatus.OK
            else:
                urgent = 1.0 if h_up <= h_lo else -1.0
                u = self._brake[urgent]
                status = (
                    FilterStatus.H_NEGATIVE if min(h_up, h_lo) < 0.0 else FilterStatus.EMPTY_SET
                )
        evaluation = BarrierEvaluation(
            status=BarrierStatus.CERTIFIED
            if status is not FilterStatus.NO_STOPPING_TIME
            else BarrierStatus.NO_STOPPING_TIME,
            h_up=h_up,
            h_lo=h_lo,
            rows=(),
            bounds=(),
            hdot_offset=(math.nan, math.nan),
            u_brake=np.array([self._brake[moving]]),
            y=float(base_y[0]),
            ydot=ydot,
            stopping_time=stopping_time,
            stop_status=StopStatus.FOUND if stop_index >= 0 else StopStatus.NOT_IN_PREVIEW,
        )
        return FilterResult(
            u=np.array([u]),
            u_legacy=np.array([k]),
            intervened=abs(u - kc) > INTERVENTION_TOL,
            feasible=feasible,
            status=status,
            h_up=h_up,
            h_lo=h_lo,
            stopping_time=stopping_time,
            solve_time=time.perf_counter() - start_time,
            evaluation=evaluation,
        )

    def _boundary(
        self, u: float, s: float, admissible: Callable[[float, float], bool]
    ) -> tuple[float, bool]:
        """The admissible command for bound ``s`` nearest ``u`` (not admissible), between ``u``
        and that bound's braking command; ``(u, False)`` if even that one is not admissible."""
        good = self._brake[s]
        if not admissible(good, s):
            return u, False
        bad = u
        for _ in range(BISECTION_STEPS):
            mid = 0.5 * (good + bad)
            if admissible(mid, s):
                good = mid
            else:
                bad = mid
        return good, True
