"""A deliberately straightforward Prev-CBF filter step for single-input systems.

This is the benchmark baseline and a test oracle for the prevlane core. It shares no code with
``prevlane`` (numpy and scipy only) and takes the simplest exact route at every call:

1. ``s = sgn(ydot)``, ``ydot = C A x + C Bd d(t)``; braking input ``u_b = -s sgn(C A B) u_max``.
2. The preview ``d`` is piecewise linear between its samples. Over one cell the augmented state
   ``z = [x, u, d, d_slope]`` evolves as ``zdot = M z`` with (Van Loan)
   ``M = [[A, B, Bd, 0], [0, 0, 0, 0], [0, 0, 0, I], [0, 0, 0, 0]]``, so the cell propagation
   ``expm(M dt)`` is exact. It is computed with ``scipy.linalg.expm`` at every call (once per
   distinct cell length).
3. Step knot by knot in a Python loop until ``s * ydot <= 0`` (the bracketing cell), then find the
   crossing with ``scipy.optimize.brentq`` on the exact cell solution
   ``f(sigma) = s [C A, 0, C Bd, 0] expm(M sigma) z_k`` (one ``expm`` per evaluation).
   ``T_s = t_k + sigma*`` and ``y_stop = C x(T_s)`` from the same exact solution.
4. ``c_T = C expm(A T_s) B``. Barriers (docs/mathematics.md, section 3): the braking side has
   ``h = y_max - s y_stop``, the other side ``h = y_max + s y``. Constraints of the verified
   envelope form ``hdot = -s c_T (u - u_b) >= -gamma h``:

   - braking side: ``s c_T u <= gamma h + s c_T u_b``;
   - non-braking side: ``0 u <= gamma h + |ydot|``;
   - ``|u| <= u_max``.

5. ``min (u - k)^2`` over that interval is a clip. If the interval is empty, or no stopping time
   exists inside the preview, the braking input ``u_b`` is returned with ``feasible=False``.

``s == 0`` gives ``T_s = 0`` and ``y_stop = y``.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
import scipy.linalg
import scipy.optimize


class StraightforwardResult(NamedTuple):
    """Outcome of :func:`prevcbf_step`.

    u : filtered input (float).
    feasible : False when the constraint interval is empty or no stopping time was found.
    T_s : stopping time (s) relative to now, or None if the output does not stop in the preview.
    h_up, h_lo : upper and lower barrier values (nan for the braking side when ``T_s`` is None).
    c_T : ``C expm(A T_s) B`` (nan when ``T_s`` is None).
    u_brake : the braking input ``u_b``.
    ydot : the output rate now.
    y_stop : predicted output at ``T_s`` under braking (nan when ``T_s`` is None).
    """

    u: float
    feasible: bool
    T_s: float | None
    h_up: float
    h_lo: float
    c_T: float
    u_brake: float
    ydot: float
    y_stop: float


def _augmented_matrix(A: np.ndarray, B: np.ndarray, Bd: np.ndarray) -> np.ndarray:
    n, m = B.shape
    ell = Bd.shape[1]
    size = n + m + 2 * ell
    M = np.zeros((size, size))
    M[:n, :n] = A
    M[:n, n : n + m] = B
    M[:n, n + m : n + m + ell] = Bd
    M[n + m : n + m + ell, n + m + ell :] = np.eye(ell)
    return M


def prevcbf_step(
    A: Any,
    B: Any,
    Bd: Any,
    C: Any,
    x: Any,
    times: Any,
    values: Any,
    u_max: float,
    y_max: float,
    gamma: float,
    u_legacy: float,
) -> StraightforwardResult:
    """One Prev-CBF filter step, computed the straightforward way (see the module docstring).

    Parameters
    ----------
    A (n, n), B (n, 1) or (n,), Bd (n, l) or (n,), C (1, n) or (n,) : the system.
    x (n,) : the state now.
    times (N+1,) : preview sample times relative to now, starting at 0, increasing (s).
    values (N+1,) or (N+1, l) : ``d`` at those times; linear in between.
    u_max : input bound (> 0). y_max : output bound (> 0). gamma : linear class-K gain (1/s).
    u_legacy : the legacy input ``k``.
    """
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    B = np.asarray(B, dtype=float).reshape(n, -1)
    if B.shape[1] != 1:
        raise ValueError(f"B must have one column (single input), got shape {B.shape}")
    Bd = np.asarray(Bd, dtype=float).reshape(n, -1)
    ell = Bd.shape[1]
    C = np.asarray(C, dtype=float).reshape(1, n)
    x = np.asarray(x, dtype=float).reshape(n)
    times = np.asarray(times, dtype=float)
    values = np.asarray(values, dtype=float).reshape(times.size, ell)
    k = float(u_legacy)

    CA = C @ A
    CBd = C @ Bd
    cab = float((CA @ B)[0, 0])

    def rate(xk: np.ndarray, dk: np.ndarray) -> float:
        return float(CA[0] @ xk + CBd[0] @ dk)

    y = float(C[0] @ x)
    ydot = rate(x, values[0])
    s = float(np.sign(ydot))
    u_b = -s * float(np.sign(cab)) * u_max

    M = _augmented_matrix(A, B, Bd)
    # Row that reads ydot = C A x + C Bd d off the augmented state [x, u, d, d_slope].
    rate_row = np.concatenate([CA[0], [0.0], CBd[0], np.zeros(ell)])

    T_s: float | None
    if s == 0.0:
        T_s, y_stop = 0.0, y
    else:
        T_s, y_stop = None, math.nan
        xk = x
        phi = None
        dt_phi = math.nan
        for j in range(times.size - 1):
            dt = times[j + 1] - times[j]
            slope = (values[j + 1] - values[j]) / dt
            zk = np.concatenate([xk, [u_b], values[j], slope])
            if phi is None or abs(dt - dt_phi) > 1e-12 * dt_phi:
                phi = scipy.linalg.expm(M * dt)
                dt_phi = dt
            x_next = (phi @ zk)[:n]
            if s * rate(x_next, values[j + 1]) <= 0.0:

                def f(sigma: float, zk: np.ndarray = zk) -> float:
                    return s * float(rate_row @ (scipy.linalg.expm(M * sigma) @ zk))

                # f(0) = s ydot_k > 0 and f(dt) <= 0 up to rounding of the two expm calls.
                sigma = dt if f(dt) >= 0.0 else scipy.optimize.brentq(f, 0.0, dt, xtol=1e-13)
                z_stop = scipy.linalg.expm(M * sigma) @ zk
                T_s = float(times[j] + sigma)
                y_stop = float(C[0] @ z_stop[:n])
                break
            xk = x_next

    if T_s is None:
        c_T = math.nan
        if s > 0:
            h_up, h_lo = math.nan, y_max + y
        else:
            h_up, h_lo = y_max - y, math.nan
        return StraightforwardResult(u_b, False, None, h_up, h_lo, c_T, u_b, ydot, y_stop)

    c_T = float((C @ scipy.linalg.expm(A * T_s) @ B)[0, 0])
    h_up = y_max - y_stop if s > 0 else y_max - y
    h_lo = y_max + y_stop if s < 0 else y_max + y

    lo, hi = -u_max, u_max
    ok = True
    # Braking side (only when s != 0): s c_T u <= gamma h + s c_T u_b.
    if s != 0.0:
        h_brake = h_up if s > 0 else h_lo
        h_free = h_lo if s > 0 else h_up
        a = s * c_T
        b = gamma * h_brake + s * c_T * u_b
        if a > 0.0:
            hi = min(hi, b / a)
        elif a < 0.0:
            lo = max(lo, b / a)
        elif b < 0.0:
            ok = False
        # Non-braking side: 0 u <= gamma h + |ydot|.
        if gamma * h_free + abs(ydot) < 0.0:
            ok = False
    else:
        # Both sides are non-braking when ydot = 0.
        if gamma * h_up < 0.0 or gamma * h_lo < 0.0:
            ok = False
    if not ok or lo > hi:
        return StraightforwardResult(u_b, False, T_s, h_up, h_lo, c_T, u_b, ydot, y_stop)
    u = min(max(k, lo), hi)
    return StraightforwardResult(u, True, T_s, h_up, h_lo, c_T, u_b, ydot, y_stop)
