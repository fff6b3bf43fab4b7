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

Limitation: one input (``m = 1``); ``A`` with eigenvalues 0 or of negative real part, ``p <= 2``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.linalg import expm, schur, solve_continuous_lyapunov, solve_sylvester
from scipy.optimize import brentq

from prevlane._validation import (
    _describe,
    finite_float,
    is_real,
    nonnegative_float,
    positive_float,
)
from prevlane.barrier import BarrierBase, BarrierEvaluation, BarrierStatus
from prevlane.cell_roots import derivatives, horner, interior_minimum
from prevlane.classk import DEFAULT_GAMMA
from prevlane.errors import ConfigurationError, NonFiniteError
from prevlane.prediction import MAX_NORM_STEP, StopStatus, _taylor_order, augmented_matrix
from prevlane.preview import Preview, PreviewGrid
from prevlane.system import LinearSystem

#: An input meets a condition when ``sup V_i - Y_i <= SUP_TOL`` (units of y).
SUP_TOL = 1e-12
#: Newton steps for a stationary point in a cell stop below this step (s).
ROOT_TOL = 1e-10
#: Most Newton cuts on the admissible interval in one evaluation.
MAX_CUTS = 40
#: Default ``tail_horizon``: this many time constants of the slowest stable mode of ``A``.
TAIL_TIME_CONSTANTS = 10.0
#: Default ``tail_horizon`` (s) when ``A`` has no stable modes.
TAIL_WITHOUT_MODES = 2.0
#: An eigenvalue of ``A`` counts as zero below this times ``max(1, ||A||)``.
ZERO_EIGENVALUE_RTOL = 1e-9
#: ``input_delay / period`` within this relative distance of an integer counts as whole.
DELAY_RTOL = 1e-9
#: Knots closer than this (relative to the horizon) are merged.
KNOT_RTOL = 1e-11
#: Preview cells per chunk of the per-step product: a knot's centre output depends on the
#: samples before it only, so the product runs chunk by chunk from the state at each start.
CHUNK_SAMPLES = 50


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


class _Modes:
    """What bounds the braked worst case beyond the horizon: ``A = V diag(N, H) V^-1``.

    ``N`` (n0, n0) holds the eigenvalues 0 (nilpotent), ``H`` the stable ones; ``p`` is the least
    power with ``C V_N N^p = 0``; ``P`` solves ``H^T P + P H = -I``, so ``e^{H r}`` does not grow
    in the norm ``||z||_P = ||P^(1/2) z||``.
    """

    def __init__(self, system: LinearSystem) -> None:
        A, C = system.A, system.C
        n = A.shape[0]
        scale = max(1.0, float(np.linalg.norm(A, 2)))
        tol = ZERO_EIGENVALUE_RTOL * scale
        eig = np.linalg.eigvals(A)
        zero = np.abs(eig) <= tol
        bad = eig[~zero & (eig.real >= -tol)]
        if bad.size:
            raise ConfigurationError(
                f"system: LimitedPreviewCBF bounds the worst case beyond its horizon through the "
                f"modes of A, which must be 0 or have a negative real part; A has eigenvalues "
                f"{np.round(bad, 6).tolist()}",
                field="system",
            )
        T, Z, n0 = schur(A, output="real", sort=lambda re, im: abs(complex(re, im)) <= tol)
        if n0 != int(np.count_nonzero(zero)):
            raise ConfigurationError(
                f"system: the eigenvalues 0 of A could not be separated from the others "
                f"(eigenvalues {np.round(eig, 9).tolist()})",
                field="system",
            )
        X = np.zeros((n0, n - n0))
        if 0 < n0 < n:
            X = solve_sylvester(T[:n0, :n0], -T[n0:, n0:], -T[:n0, n0:])
        split = np.eye(n)
        split[:n0, n0:] = X
        unsplit = np.eye(n)
        unsplit[:n0, n0:] = -X
        V, Vinv = Z @ split, unsplit @ Z.T
        self.n0 = n0
        self.N, self.H = T[:n0, :n0], T[n0:, n0:]
        self.V_N, self.V_H, self.T_N, self.T_H = V[:, :n0], V[:, n0:], Vinv[:n0], Vinv[n0:]
        CN = C @ self.V_N
        power, p = CN, 0
        reference = max(float(np.linalg.norm(C)) * float(np.linalg.norm(self.V_N)), 1e-300)
        while p <= n0 and float(np.linalg.norm(power)) > 1e-9 * reference * scale**p:
            power = power @ self.N
            p += 1
        if p > 2:
            raise ConfigurationError(
                f"system: the output integrates {p} times through zero eigenvalues of A; "
                f"LimitedPreviewCBF bounds the tail for at most 2 (lane keeping has 2)",
                field="system",
            )
        self.p = p
        nH = n - n0
        self.nH = nH
        if nH:
            P = solve_continuous_lyapunov(self.H.T, -np.eye(nH))
            P = 0.5 * (P + P.T)
            w, U = np.linalg.eigh(P)
            self.P_sqrt = (U * np.sqrt(w)) @ U.T
            self.P_isqrt = (U / np.sqrt(w)) @ U.T
            #: decay rate (1/s) of ``||e^{H r} z||_P``
            self.rate = 1.0 / (2.0 * float(w.max()))
            self.slowest = float(-np.max(np.linalg.eigvals(self.H).real))
        else:
            self.P_sqrt = self.P_isqrt = np.zeros((0, 0))
            self.rate = math.inf
            self.slowest = math.nan
        CVH = C @ self.V_H
        Hp = np.linalg.matrix_power(self.H, p) if nH else np.zeros((0, 0))
        #: ``beta_p = ||C V_H H^p P^(-1/2)||``: the Hurwitz modes' share of ``V^(p)``
        self.beta = float(np.linalg.norm(CVH @ Hp @ self.P_isqrt, 2)) if nH else 0.0
        #: row ``c`` with ``c w`` the steady ``y^(p)`` under a constant input ``w = B u + Bd d``
        if p >= 1:
            self.steady = (CN @ np.linalg.matrix_power(self.N, p - 1) @ self.T_N)[0]
        else:
            self.steady = -(CVH @ np.linalg.solve(self.H, self.T_H))[0] if nH else np.zeros(n)
        #: ``P^(1/2) T_H``: a state's Hurwitz part in P-coordinates
        self.to_p = self.P_sqrt @ self.T_H if nH else np.zeros((0, n))
        #: ``-P^(1/2) H^-1 T_H``: the steady Hurwitz part under a constant input, P-coordinates
        self.steady_p = -self.P_sqrt @ np.linalg.solve(self.H, self.T_H) if nH else self.to_p
        self._CVH = CVH
        Bd = system.Bd
        #: the polynomial part of g per channel: coefficients of r^0 .. r^(p-1)
        self.g_poly = np.array(
            [
                (CN @ np.linalg.matrix_power(self.N, k) @ self.T_N @ Bd)[0] / math.factorial(k)
                for k in range(p)
            ]
        ).reshape(p, Bd.shape[1])
        self._THBd = self.T_H @ Bd

    def g_hurwitz_bound(self, order: int, rho: float) -> np.ndarray:
        """``sup_{r >= rho} |d^order/dr^order gH_j(r)|`` per channel, ``gH`` the Hurwitz part of
        ``g``: at most ``||C V_H H^order P^(-1/2)|| ||P^(1/2) e^{H rho} T_H Bd_j||``."""
        if not self.nH:
            return np.zeros(self._THBd.shape[1])
        gain = float(
            np.linalg.norm(self._CVH @ np.linalg.matrix_power(self.H, order) @ self.P_isqrt, 2)
        )
        state = self.P_sqrt @ expm(self.H * rho) @ self._THBd
        return gain * np.linalg.norm(state, axis=0)


class _AbsResponse:
    """``G0(r) = int_0^r |g|`` and ``G1(r) = int_0^r G0`` per disturbance channel, exact to
    rounding: between the zeros of ``g = C e^{A r} Bd`` (found on a fine scan, refined by Brent's
    method) ``|g| = +-g`` and the integrals of ``e^{A r}`` come from one Van Loan exponential."""

    def __init__(self, system: LinearSystem, horizon: float) -> None:
        A, C, Bd = system.A, system.C[0], system.Bd
        n, nd = A.shape[0], Bd.shape[1]
        self._A, self._C, self._Bd, self._n, self._nd = A, C, Bd, n, nd
        block = np.zeros((3 * n, 3 * n))
        block[:n, :n] = A
        block[:n, n : 2 * n] = np.eye(n)
        block[n : 2 * n, 2 * n :] = np.eye(n)
        self._block = block
        step = MAX_NORM_STEP / (4.0 * max(float(np.linalg.norm(A, 2)), 1e-12))
        count = max(8, math.ceil(horizon / step))
        rho = np.linspace(0.0, horizon, count + 1)
        E = expm(A * (rho[1] - rho[0]))
        state = Bd.copy()
        samples = [C @ state]
        for _ in range(count):
            state = E @ state
            samples.append(C @ state)
        g = np.array(samples)  # (count + 1, nd)
        self.zeros: list[np.ndarray] = []
        self.signs: list[np.ndarray] = []
        for j in range(nd):
            column = g[:, j]
            small = 1e-12 * max(float(np.max(np.abs(column))), 1e-300)
            sign = np.where(np.abs(column) <= small, 0.0, np.sign(column))
            roots = []
            last = 0
            for k in range(1, count + 1):
                if sign[k] == 0.0:
                    continue
                if sign[last] != 0.0 and sign[k] != sign[last]:
                    roots.append(
                        brentq(
                            lambda r, j=j: float(self._g(r)[j]),
                            rho[last],
                            rho[k],
                            xtol=1e-15,
                            rtol=1e-15,
                        )
                    )
                last = k
            self.zeros.append(np.array(roots))
            # sign of g on each piece between consecutive zeros (0: g vanishes there)
            edges = np.concatenate(([0.0], roots, [horizon]))
            mids = 0.5 * (edges[:-1] + edges[1:])
            piece = [
                float(np.sign(self._g(m)[j])) if abs(float(self._g(m)[j])) > small else 0.0
                for m in mids
            ]
            self.signs.append(np.array(piece))
        self.horizon = horizon
        # G0, G1, int g, int int g at the piece starts (zeros), per channel
        self._starts = []
        for j in range(nd):
            starts = np.concatenate(([0.0], self.zeros[j]))
            values = []
            G0 = G1 = 0.0
            previous = None
            for k, a in enumerate(starts):
                i1, i2 = self._integrals(a)
                if previous is not None:
                    pa, pi1, pi2 = previous
                    s = self.signs[j][k - 1]
                    G1 = G1 + (a - pa) * (G0 - s * pi1[j]) + s * (i2[j] - pi2[j])
                    G0 = G0 + s * (i1[j] - pi1[j])
                values.append((a, G0, G1, i1[j], i2[j]))
                previous = (a, i1, i2)
            self._starts.append(values)

    def all_zeros(self) -> np.ndarray:
        """The zeros of every channel of ``g`` in ``(0, horizon)`` (s), sorted."""
        return np.unique(np.concatenate([z for z in self.zeros] + [np.zeros(0)]))

    def _g(self, r: float) -> np.ndarray:
        return self._C @ expm(self._A * r) @ self._Bd

    def _integrals(self, r: float) -> tuple[np.ndarray, np.ndarray]:
        """``(C int_0^r e^{A s} ds Bd, C int_0^r int_0^s e^{A v} dv ds Bd)``, each (nd,)."""
        n = self._n
        F = expm(self._block * r)
        return self._C @ F[:n, n : 2 * n] @ self._Bd, self._C @ F[:n, 2 * n :] @ self._Bd

    def sign_after(self, r: float) -> np.ndarray:
        """The sign (nd,) of each channel of ``g`` on the piece between its zeros that holds
        ``r`` (at a zero: the piece that starts there)."""
        out = np.empty(self._nd)
        for j in range(self._nd):
            k = int(np.searchsorted(self.zeros[j], r, side="right"))
            out[j] = self.signs[j][k]
        return out

    def evaluate(self, rs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(G0, G1, E)`` at the sorted times ``rs`` (K,): (K, nd), (K, nd) and ``e^{A r}``
        (K, n, n). The exponentials are chained from one knot to the next."""
        n, nd = self._n, self._nd
        count = rs.size
        G0 = np.empty((count, nd))
        G1 = np.empty((count, nd))
        E = np.empty((count, n, n))
        F = np.eye(3 * n)
        previous = 0.0
        for k, r in enumerate(rs.tolist()):
            if r != previous:
                F = F @ expm(self._block * (r - previous))
                previous = r
            E[k] = F[:n, :n]
            i1 = self._C @ F[:n, n : 2 * n] @ self._Bd
            i2 = self._C @ F[:n, 2 * n :] @ self._Bd
            for j in range(nd):
                starts = self._starts[j]
                piece = int(np.searchsorted(self.zeros[j], r, side="right"))
                a, G0a, G1a, i1a, i2a = starts[piece]
                s = self.signs[j][piece]
                G0[k, j] = G0a + s * (i1[j] - i1a)
                G1[k, j] = G1a + (r - a) * (G0a - s * i1a) + s * (i2[j] - i2a)
        return G0, G1, E


def _merge(knots: np.ndarray, tol: float) -> np.ndarray:
    """Sorted knots with those closer than ``tol`` to the previous one dropped."""
    knots = np.sort(knots)
    keep = [float(knots[0])]
    for k in knots[1:].tolist():
        if k - keep[-1] > tol:
            keep.append(k)
    return np.array(keep)


def _interval_of_ball(aa: float, ab: float, bb: float, radius: float):
    """``{u : ||a + u b|| <= radius}`` as ``(lo, hi)`` (possibly infinite), or None if empty,
    from ``aa = a.a``, ``ab = a.b`` and ``bb = b.b``."""
    if radius < 0.0:
        return None
    excess = aa - radius * radius
    if bb == 0.0:
        return (-math.inf, math.inf) if excess <= 0.0 else None
    disc = ab * ab - bb * excess
    if disc < 0.0:
        return None
    root = math.sqrt(disc)
    return (-ab - root) / bb, (-ab + root) / bb


class _Sup(NamedTuple):
    """The supremum of ``V_i`` over a region: ``value``; ``cell`` and ``offset`` (s into it) where
    it is attained (``offset`` 0: at the cell's start knot; ``cell`` == number of cells: at
    ``S``)."""

    value: float
    cell: int
    offset: float


class _Chunk(NamedTuple):
    """A run of internal cells computed from the state at its start: ``matrix`` maps ``[state
    at its start; inputs in flight; its preview samples]`` to its rows (the layout's five rows
    over ``count`` cells from ``first``, type by type) and the state at its end;
    ``samples`` is the slice of the flattened preview samples it reads."""

    matrix: np.ndarray
    sample_start: int
    sample_stop: int
    first: int
    count: int


class _Plan:
    """Everything about one preview grid that does not depend on the state (cached per grid).

    Knots ``sigma_k`` from ``tau_d`` to ``S``; ``cells`` = their number minus one. The chunks'
    matrices give, from ``[x; inputs in flight; preview samples]``, the centre output with zero
    candidate input and no braking: ``y`` at the knots and ``y'``, ``y''`` at each cell's start
    (right limit) and end (left limit), and the state at ``S``. The candidate input, the
    braking input of the upper bound and the centre beyond the window add the constant rows
    ``b u``, ``m`` and ``c``; ``R`` and its derivatives are laid out the same way. Layout
    ``(5, cells + 1)``: 0 ``y`` at the knots, 1 ``y'`` start, 2 ``y'`` end, 3 ``y''`` start,
    4 ``y''`` end (rows 1-4 padded with a 0 at index ``cells``). Per cell, the polynomial of the
    centre output (``taylor_core``, on its chunk's variables) and of the constant parts.
    """

    def __init__(self, barrier: LimitedPreviewCBF, grid: PreviewGrid) -> None:
        system = barrier.system
        A, B, Bd, C = system.A, system.B, system.Bd, system.C[0]
        n, nd = system.n_states, system.n_disturbances
        tau, q = barrier.period, barrier._q
        theta = grid.times
        Tp = float(theta[-1])
        e0, e1, dr = barrier._e0, barrier._e1, barrier._d_radius
        worst = e0 + e1 * Tp
        if np.any(worst > dr * (1.0 + 1e-12)):
            j = int(np.argmax(worst - dr))
            raise ConfigurationError(
                f"preview_error e0 + e1 T_p = {worst[j]:g} at the preview horizon T_p = {Tp:g} s "
                f"exceeds the half-width {dr[j]:g} of disturbance_bounds: the error band must "
                f"lie within the disturbance bound (shorten the preview or lower the error)",
                field="preview_error",
            )
        self.grid = grid
        hold_start, hold_end = q * tau, (q + 1) * tau
        S = max(Tp, hold_end) + barrier.tail_horizon
        response = barrier._response_for(S)
        zeros = response.all_zeros()
        zeros = zeros[zeros < S]
        span = max(1.0, S)
        knots = np.concatenate(
            [theta, np.arange(q + 2) * tau, [S], zeros, Tp + zeros[Tp + zeros < S]]
        )
        knots = _merge(knots[knots <= S + KNOT_RTOL * span], KNOT_RTOL * span)
        knots[-1] = S
        norm_a = float(np.linalg.norm(A, 2))
        pieces = [knots[:1]]
        for a, b in zip(knots[:-1].tolist(), knots[1:].tolist(), strict=True):
            parts = max(1, math.ceil(norm_a * (b - a) / MAX_NORM_STEP - 1e-12))
            pieces.append(a + (b - a) * np.arange(1, parts + 1) / parts)
        knots = np.concatenate(pieces)
        knots[-1] = S
        k0 = int(np.argmin(np.abs(knots - hold_start)))
        k1 = int(np.argmin(np.abs(knots - hold_end)))
        self.knots = knots[k0:].copy()
        self.lengths = np.diff(self.knots)
        self.cells = self.lengths.size
        self.after_start = k1 - k0
        self.S, self.Tp = S, Tp
        M_aug = augmented_matrix(system)
        J = _taylor_order(M_aug, float(np.max(np.diff(knots))))
        self.order = J
        ub = float(barrier.braking_input[0])
        taylor_rows = [np.zeros(M_aug.shape[0])]
        taylor_rows[0][:n] = C
        for j in range(1, J + 1):
            taylor_rows.append(taylor_rows[-1] @ M_aug / j)
        taylor_rows = np.array(taylor_rows)
        CA = system.CA[0]
        CA2, CAB, CABd, CBd = CA @ A, float(CA @ B[:, 0]), CA @ Bd, C @ Bd
        steps: dict[float, np.ndarray] = {}
        N1 = theta.size
        # the preview cell of each internal cell (-1 beyond the window) and the chunks: runs of
        # cells that start at every CHUNK_SAMPLES-th preview sample, at T_p and at the end
        mids = 0.5 * (knots[:-1] + knots[1:])
        preview_cell = np.where(
            mids < Tp, np.minimum(np.searchsorted(theta, mids, side="right") - 1, N1 - 2), -1
        )
        chunk_edges = set(np.flatnonzero(np.diff(preview_cell // CHUNK_SAMPLES) != 0) + 1)
        chunk_edges |= {0, int(np.count_nonzero(preview_cell >= 0)), knots.size - 1}
        chunk_edges = sorted(chunk_edges)
        # columns of a chunk: its start state | in flight | its preview samples | then the
        # constants u, brake (upper bound), centre beyond (carried from chunk to chunk)
        n_const = 2 + nd
        rows_const = np.zeros((5, self.cells + 1, n_const))
        taylor_const = np.zeros((self.cells, J + 1, n_const))
        self.chunks: list[_Chunk] = []
        self.taylor_core: list[np.ndarray] = [np.zeros(0)] * self.cells
        self.chunk_of = np.zeros(self.cells, dtype=int)
        x_const = np.zeros((n, n_const))
        for first, last in zip(chunk_edges[:-1], chunk_edges[1:], strict=True):
            cells_here = preview_cell[first:last]
            inside = cells_here[cells_here >= 0]
            s0, s1 = (int(inside.min()), int(inside.max()) + 2) if inside.size else (0, 0)
            local = n + q + (s1 - s0) * nd
            w = local + n_const
            col_u, col_brake, col_dc = local, local + 1, local + 2
            x_sym = np.zeros((n, w))
            x_sym[:, :n] = np.eye(n)
            x_sym[:, local:] = x_const
            k_first = max(first - k0, 0)
            count = max(last - k0, 0) - k_first
            chunk_rows = np.zeros((5, count, local))
            for c in range(first, last):
                lo, hi = float(knots[c]), float(knots[c + 1])
                h = hi - lo
                u_sym = np.zeros((1, w))
                period_index = int(mids[c] // tau)
                if period_index < q:
                    u_sym[0, n + period_index] = 1.0
                elif period_index == q:
                    u_sym[0, col_u] = 1.0
                else:
                    u_sym[0, col_brake] = ub
                d_start, d_end, slope = (np.zeros((nd, w)) for _ in range(3))
                i = int(preview_cell[c])
                if i >= 0:
                    width = theta[i + 1] - theta[i]
                    for j in range(nd):
                        a_col = n + q + (i - s0) * nd + j
                        b_col = a_col + nd
                        for d_sym, sigma in ((d_start, lo), (d_end, hi)):
                            lam = (sigma - theta[i]) / width
                            d_sym[j, a_col] += 1.0 - lam
                            d_sym[j, b_col] += lam
                        slope[j, a_col] -= 1.0 / width
                        slope[j, b_col] += 1.0 / width
                else:
                    d_start[:, col_dc:] = d_end[:, col_dc:] = np.eye(nd)
                z_aug = np.vstack([x_sym, u_sym, d_start, slope])
                step = steps.get(h)
                if step is None:
                    step = steps[h] = expm(M_aug * h)[:n, :]
                x_end = step @ z_aug
                k = c - k0
                if k >= 0:
                    cell_rows = (
                        C @ x_sym,
                        CA @ x_sym + CBd @ d_start,
                        CA @ x_end + CBd @ d_end,
                        CA2 @ x_sym + CAB * u_sym[0] + CABd @ d_start + CBd @ slope,
                        CA2 @ x_end + CAB * u_sym[0] + CABd @ d_end + CBd @ slope,
                    )
                    for t, row in enumerate(cell_rows):
                        chunk_rows[t, k - k_first] = row[:local]
                        rows_const[t, k] = row[local:]
                    taylor = taylor_rows @ z_aug
                    padded = np.zeros((J + 3, local))
                    padded[: J + 1] = taylor[:, :local]
                    self.taylor_core[k] = padded
                    taylor_const[k] = taylor[:, local:]
                    self.chunk_of[k] = len(self.chunks)
                x_sym = x_end
            x_const = x_sym[:, local:]
            matrix = np.vstack([chunk_rows.reshape(5 * count, local), x_sym[:, :local]])
            self.chunks.append(
                _Chunk(np.ascontiguousarray(matrix), s0 * nd, s1 * nd, k_first, count)
            )
        rows_const[0, self.cells] = C @ x_const
        dc = barrier._d_centre
        self.layout = (5, self.cells + 1)
        self.b = rows_const[:, :, 0].copy()
        self.m = rows_const[:, :, 1].copy()
        self.c = rows_const[:, :, 2:] @ dc
        x_b, x_m, x_c = x_const[:, 0], x_const[:, 1], x_const[:, 2:] @ dc
        self._build_r(barrier, response, J)
        # per cell polynomials (J + 3 coefficients) of the constant parts:
        # V_i = s (y_core + c + b u) + m + R, and with u the braking input for the barrier now
        width = J + 3
        t_const = np.zeros((self.cells, width, n_const))
        t_const[:, : J + 1] = taylor_const
        t_b = t_const[:, :, 0]
        t_c = t_const[:, :, 2:] @ dc
        t_after = t_const[:, :, 1] + self.t_r
        self.signs = (1.0, -1.0)
        signs = np.array(self.signs)
        self.signs2, self.signs3 = signs[:, None], signs[:, None, None]
        self.t_b = signs[:, None, None] * t_b
        self.t_after = signs[:, None, None] * t_c + t_after
        self.t_now = self.t_after + ub * t_b
        self.k_after = self.m + self.r
        self.k_now = self.k_after + ub * self.b
        self.ub = ub
        # knot conditions after the hold: a_i + s b u <= top_i
        slope = signs[:, None] * self.b[0, self.after_start :]
        self.rising, self.falling = slope > 0.0, slope < 0.0
        self.any_falling = bool(self.falling.any())
        flat = ~(self.rising | self.falling)
        self.flat_knots = flat if flat.any() else None
        with np.errstate(divide="ignore"):
            self.inv_slope = np.where(flat, 0.0, 1.0 / np.where(flat, 1.0, slope))
        self.c_row, self.ca_row, self.cbd_row = C.copy(), CA.copy(), CBd.copy()
        # the tail beyond S: P-coordinates of the Hurwitz modes' distance from steady state
        modes = barrier._modes
        w_brake = B[:, 0] * ub  # the upper bound's braking input as a constant input
        w_centre = Bd @ dc
        self.tail_gain = modes.to_p  # applied to x(S) of the core columns
        self.tail_shift = modes.to_p @ x_c - modes.steady_p @ w_centre
        self.tail_beta = modes.to_p @ x_b
        self.tail_gamma = modes.to_p @ x_m - modes.steady_p @ w_brake
        beta, gamma = self.tail_beta, self.tail_gamma
        self.tail_products = (float(beta @ beta), float(gamma @ gamma), float(beta @ gamma))
        r_bar = self._tail_r_bar(barrier, modes, response)
        steady_brake, steady_centre = float(modes.steady @ w_brake), float(modes.steady @ w_centre)
        #: ``c_p + Rbar_p`` for each bound: the steady p-th derivative of ``V_i`` under the centre
        #: disturbance plus the bound on the radius's part (``R^(p)``) beyond ``S``
        self.tail_level = (
            steady_brake + steady_centre + r_bar,
            steady_brake - steady_centre + r_bar,
        )

    def _build_r(self, barrier: LimitedPreviewCBF, response: _AbsResponse, J: int) -> None:
        """``R`` and its derivatives on the layout, and its polynomial on each cell."""
        e0, e1, dr = barrier._e0, barrier._e1, barrier._d_radius
        Tp = self.Tp
        Bd = barrier.system.Bd
        C = barrier.system.C[0]
        A = barrier.system.A
        powers = [C]
        for _ in range(J):
            powers.append(powers[-1] @ A)
        powers = np.array(powers)  # (J + 1, n): rows C A^j
        width = J + 3
        fact = np.array([math.factorial(k) for k in range(width + 1)], dtype=float)

        starts = self.knots[:-1]
        mids = starts + 0.5 * self.lengths
        beyond = mids >= Tp
        shifted = np.maximum(starts[beyond] - Tp, 0.0)
        G0, G1, E = response.evaluate(starts)
        G0s, G1s, Es = response.evaluate(shifted)

        def expansions(G0k, G1k, Ek, sign) -> tuple[np.ndarray, np.ndarray]:
            """Taylor coefficients (width, nd) of ``G0`` and ``G1`` from their values, ``e^{A r}``
            and the sign of ``g`` on the cell."""
            g = powers @ Ek @ Bd  # (J + 1, nd): g^(k)(r)
            c0 = np.zeros((width, G0k.size))
            c1 = np.zeros((width, G0k.size))
            c0[0], c1[0], c1[1] = G0k, G1k, G0k
            c0[1 : J + 2] += sign * g / fact[1 : J + 2, None]
            c1[2 : J + 3] += sign * g / fact[2 : J + 3, None]
            return c0, c1

        t_r = np.zeros((self.cells, width))
        shift_index = 0
        for k in range(self.cells):
            A0, A1 = expansions(G0[k], G1[k], E[k], response.sign_after(float(mids[k])))
            if not beyond[k]:
                t_r[k] = A0 @ e0 + A1 @ e1
                continue
            sign = response.sign_after(float(mids[k]) - Tp)
            B0, B1 = expansions(G0s[shift_index], G1s[shift_index], Es[shift_index], sign)
            shift_index += 1
            t_r[k] = (A0 - B0) @ e0 + (A1 - B1 - Tp * B0) @ e1 + B0 @ dr
        self.t_r = t_r
        r = np.zeros(self.layout)
        powers_of = np.arange(width)
        for k in range(self.cells):
            co = t_r[k]
            h = float(self.lengths[k])
            hp = h**powers_of
            r[0, k] = co[0]
            r[1, k] = co[1]
            r[3, k] = 2.0 * co[2]
            r[2, k] = float(np.sum(powers_of[1:] * co[1:] * hp[:-1]))
            r[4, k] = float(np.sum(powers_of[2:] * (powers_of[2:] - 1) * co[2:] * hp[:-2]))
        last = t_r[-1]
        r[0, self.cells] = float(np.sum(last * float(self.lengths[-1]) ** powers_of))
        self.r = r

    def _tail_r_bar(self, barrier: LimitedPreviewCBF, modes: _Modes, response: _AbsResponse):
        """``Rbar_p >= sup_{sigma >= S} R^(p)(sigma)`` (see the module docstring)."""
        e0, e1, dr = barrier._e0, barrier._e1, barrier._d_radius
        p, S, Tp = modes.p, self.S, self.Tp
        if p == 0:
            G0_end = response.evaluate(np.array([S]))[0][0]
            beyond = modes.g_hurwitz_bound(0, S) / modes.rate if modes.nH else 0.0
            return float(np.sum(dr * (G0_end + beyond)))
        g0 = modes.g_hurwitz_bound(0, S - Tp)
        if p == 1:
            return float(np.sum(dr * (np.abs(modes.g_poly[0]) + g0)))
        g1 = modes.g_hurwitz_bound(1, S - Tp)
        delta = dr - e0 - e1 * Tp
        return float(np.sum(dr * np.abs(modes.g_poly[1]) + (e0 + delta) * g1 + 2.0 * e1 * g0))


#: Plans shared by every :class:`LimitedPreviewCBF` in the process, keyed on its parameters and
#: the preview grid (least recently used dropped first).
_SHARED_PLANS: dict[tuple, _Plan] = {}
_SHARED_SIZE = 16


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
        self._e0, self._e1 = self._parse_error(preview_error, nd)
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
        self._plan_key = system_key + (np.concatenate(numbers).tobytes(),)
        self._responses: _AbsResponse | None = None
        self._u_max_scalar = float(self.u_max[0])
        self._signs = np.array([1.0, -1.0])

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

    @staticmethod
    def _parse_error(value: object, nd: int) -> tuple[np.ndarray, np.ndarray]:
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
        if not np.all(np.isfinite(array)):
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
        plan = _SHARED_PLANS.pop(key, None)
        if plan is None:
            plan = _Plan(self, grid)
            if len(_SHARED_PLANS) >= _SHARED_SIZE:
                _SHARED_PLANS.pop(next(iter(_SHARED_PLANS)))
        _SHARED_PLANS[key] = plan  # most recently used last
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
        step = _Step(self, plan, x, preview.values, flight)
        return step.evaluation(u0)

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
        b, plan = self.barrier, self.plan
        (h_up, h_lo), where = self.barrier_now()
        nan = math.nan
        # the bound at risk: the one without a finite barrier, else the smaller barrier
        risk = 0 if math.isnan(h_up) or (not math.isnan(h_lo) and h_up <= h_lo) else 1
        u_brake = np.array((plan.ub * plan.signs[risk],))
        if math.isnan(h_up) or math.isnan(h_lo):
            return BarrierEvaluation.uncertified(
                BarrierStatus.NO_STOPPING_TIME, h_up, h_lo, 1, u_brake, self.y, self.ydot
            )
        stop = where[risk]
        t_stop = float(plan.knots[stop.cell] + stop.offset)
        y_stop = stop.value if risk == 0 else -stop.value
        targets = (b._target(h_up), b._target(h_lo))
        outcome = self._project(u0, targets)
        if outcome is None:  # no input after which the worst case is certified to turn back
            return BarrierEvaluation.uncertified(
                BarrierStatus.NO_STOPPING_TIME,
                h_up,
                h_lo,
                1,
                u_brake,
                self.y,
                self.ydot,
                t_stop,
                StopStatus.FOUND,
                y_stop,
            )
        u_ref, active, H, gradients = outcome
        if u_ref is None:
            rows, bounds = ((0.0,), (0.0,)), (-1.0, -1.0)  # empty: no input meets both
            H = (nan, nan)
        else:
            # H_i(u_ref) + g_i (u - u_ref) >= target_i  <=>  -g_i u <= slack_i - g_i u_ref
            slacks = [max(H[0] - targets[0], 0.0), max(H[1] - targets[1], 0.0)]
            gradients = list(gradients)
            if active >= 0:
                slacks[active] = 0.0
                moved = 1.0 if u_ref > u0 else -1.0
                if not gradients[active] * moved > 0.0:
                    gradients[active] = moved  # a row that excludes u0 whatever the local slope
            rows = ((-gradients[0],), (-gradients[1],))
            bounds = (slacks[0] - gradients[0] * u_ref, slacks[1] - gradients[1] * u_ref)
        tau = b.period
        offsets = ((H[0] - h_up) / tau, (H[1] - h_lo) / tau)  # difference quotients at u_ref
        return BarrierEvaluation(
            BarrierStatus.CERTIFIED,
            h_up,
            h_lo,
            rows,
            bounds,
            offsets,
            u_brake,
            self.y,
            self.ydot,
            t_stop,
            StopStatus.FOUND,
            y_stop,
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
