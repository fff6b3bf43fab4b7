"""Independent oracles and self-contained plant definitions for the core tests.

Nothing here uses prevlane's prediction code: the plants are written out from
docs/plants.md, trajectories come from ``scipy.integrate.solve_ivp`` (DOP853) or from the matrix
exponential of a first-order-hold augmented matrix built here, and the QP oracle is an
exhaustive active-set enumeration.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from scipy.linalg import expm

# --------------------------------------------------------------------------------- plants

EXO_A = np.array([[0.0, 1.0], [-2.0, -2.0]])
EXO_B = np.array([[0.0], [1.0]])
EXO_BD = np.array([[0.0], [1.0]])
EXO_C = np.array([[1.0, 0.0]])
EXO_Y_MAX = 0.2
EXO_U_MAX = 1.2


def exo_torque(t: float | np.ndarray) -> float | np.ndarray:
    """Paper IV-A interaction torque ``0.43 sin(0.2 pi t)`` (N m)."""
    return 0.43 * np.sin(0.2 * np.pi * np.asarray(t, dtype=float))


LK = {"M": 1650.0, "Iz": 2315.3, "a": 1.11, "b": 1.59, "Cf": 98800.0, "Cr": 133000.0, "v0": 20.0}
LK_Y_MAX = 0.6
LK_U_MAX = 0.18


def lane_matrices(v0: float = LK["v0"]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Paper IV-B lateral bicycle model, state ``[y, nu, psi, r]``, input steering angle."""
    M, Iz, a, b, Cf, Cr = (LK[k] for k in ("M", "Iz", "a", "b", "Cf", "Cr"))
    A = np.array(
        [
            [0.0, 1.0, v0, 0.0],
            [0.0, -(Cf + Cr) / (M * v0), 0.0, (b * Cr - a * Cf) / (M * v0) - v0],
            [0.0, 0.0, 0.0, 1.0],
            [0.0, (b * Cr - a * Cf) / (Iz * v0), 0.0, -(a * a * Cf + b * b * Cr) / (Iz * v0)],
        ]
    )
    B = np.array([[0.0], [Cf / M], [0.0], [a * Cf / Iz]])
    Bd = np.array([[0.0], [0.0], [-1.0], [0.0]])
    C = np.array([[1.0, 0.0, 0.0, 0.0]])
    return A, B, Bd, C


# ----------------------------------------------------------------------- random systems


def random_rd2_system(
    rng: np.random.Generator,
    n: int,
    m: int = 1,
    n_dist: int = 1,
    lam_max: float = 5.0,
    re_max: float = 1.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A random relative-degree-2 system ``(A, B, Bd, C)``.

    ``A = Q T Q^T`` with ``Q`` random orthogonal and ``T`` block diagonal (real eigenvalues and
    2x2 rotation-scaling blocks) so that every eigenvalue has ``|lambda| <= lam_max`` and real
    part ``<= re_max``; ``C`` a random unit row; the columns of ``B`` random vectors projected
    onto the null space of ``C`` (so ``C B = 0`` up to rounding), redrawn until
    ``|C A B| >= 0.1 ||A||`` for some column (clearly relative degree 2).
    """
    for _ in range(1000):
        T = np.zeros((n, n))
        i = 0
        while i < n:
            if i + 1 < n and rng.random() < 0.5:
                radius = rng.uniform(0.2, lam_max)
                angle = rng.uniform(0.1, np.pi - 0.1)
                re, im = radius * np.cos(angle), radius * np.sin(angle)
                re = min(re, re_max)
                T[i : i + 2, i : i + 2] = [[re, im], [-im, re]]
                i += 2
            else:
                T[i, i] = rng.uniform(-lam_max, re_max)
                i += 1
        Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
        A = Q @ T @ Q.T
        C = rng.normal(size=(1, n))
        C /= np.linalg.norm(C)
        P = np.eye(n) - C.T @ C
        B = P @ rng.normal(size=(n, m))
        B /= np.linalg.norm(B, axis=0)
        B = P @ B  # re-project so that C B is zero to rounding
        Bd = rng.normal(size=(n, n_dist))
        cab = C @ A @ B
        if np.max(np.abs(cab)) >= 0.1 * np.linalg.norm(A, 2):
            return A, B, Bd, C
    raise RuntimeError("could not draw a relative-degree-2 system")


def random_grid(rng: np.random.Generator, uniform: bool):
    """A preview grid of 1, 2 or 3 s: uniform (10-100 ms) or 5-80 random knots."""
    from prevlane import PreviewGrid

    horizon = float(rng.choice([1.0, 2.0, 3.0]))
    if uniform:
        return PreviewGrid.uniform(horizon, float(rng.choice([0.01, 0.025, 0.05, 0.1])))
    inner = np.sort(rng.uniform(0.0, horizon, size=int(rng.integers(5, 80))))
    times = np.unique(np.concatenate([[0.0], inner, [horizon]]))
    times = times[np.concatenate([[True], np.diff(times) > 1e-4])]
    times[-1] = horizon
    return PreviewGrid(times)


def random_values(rng: np.random.Generator, times: np.ndarray, n_dist: int) -> np.ndarray:
    """A sum of three random sines per disturbance at ``times``, shape (N+1, n_dist)."""
    freq = rng.uniform(0.0, 2.0, size=(3, n_dist))
    phase = rng.uniform(0, 2 * np.pi, size=(3, n_dist))
    amp = rng.uniform(0.0, 1.0, size=(3, n_dist))
    return np.sum(amp * np.sin(2 * np.pi * freq * times[:, None, None] + phase), axis=1)


def random_stopping_case(seed: int, n: int, n_dist: int = 1, uniform: bool = False):
    """``(system, u_max, preview, states)`` of the random stopping-time test for these
    hypothesis arguments: braking deceleration ``|C A B| u_max`` log-uniform in [0.1, 20] and
    three states of log-uniform scale in [0.05, 3]."""
    from prevlane import LinearSystem, Preview

    rng = np.random.default_rng(seed)
    A, B, Bd, C = random_rd2_system(rng, n, n_dist=n_dist)
    system = LinearSystem(A, B, Bd, C)
    u_max = math.exp(rng.uniform(math.log(0.1), math.log(20.0))) / abs(float(system.CAB[0, 0]))
    grid = random_grid(rng, uniform)
    preview = Preview(grid, random_values(rng, grid.times, n_dist))
    states = [
        rng.normal(0.0, 1.0, size=n) * math.exp(rng.uniform(math.log(0.05), math.log(3.0)))
        for _ in range(3)
    ]
    return system, u_max, preview, states


# ---------------------------------------------------------------- ODE stopping-time oracle


@dataclass
class OdeStop:
    """Oracle result: ``t_stop`` is None when ``s ydot`` never crosses 0 inside the preview."""

    t_stop: float | None
    y_stop: float
    yddot_stop: float  # s * yddot at the stop (transversality: clearly < 0)
    s_ydot_end: float  # s * ydot at the end of the preview when no stop was found


def ode_stop(
    A: np.ndarray,
    B: np.ndarray,
    Bd: np.ndarray,
    C: np.ndarray,
    x0: np.ndarray,
    times: np.ndarray,
    values: np.ndarray,
    u_b: np.ndarray,
    rtol: float = 1e-12,
    atol: float = 1e-14,
    scan: float = 1e-3,
) -> OdeStop:
    """First zero of ``ydot = C A x + C Bd d`` under the held input ``u_b``.

    ``d`` is the piecewise-linear interpolation of ``values`` (N+1, l) on ``times`` (N+1,); the
    integration runs cell by cell (DOP853, dense output) so no kink of ``d`` lies inside a step.
    ``s ydot`` (``s = sgn(ydot(0))``) is scanned on the dense output every ``scan`` seconds and
    its first sign change is refined by ``brentq`` on the dense output: unlike a solver event,
    which only compares the ends of each step, this also finds a crossing that enters and
    leaves inside one solver step (a dip wider than ``scan``).
    """
    from scipy.optimize import brentq

    x = np.asarray(x0, dtype=float).copy()
    values = np.asarray(values, dtype=float).reshape(times.size, -1)
    CA = (C @ A)[0]
    CBd = (C @ Bd)[0]
    c = C[0]
    bu = B @ np.asarray(u_b, dtype=float).reshape(-1)
    s = math.copysign(1.0, CA @ x + CBd @ values[0])
    for j in range(times.size - 1):
        t0, t1 = float(times[j]), float(times[j + 1])
        v0 = values[j]
        slope = (values[j + 1] - values[j]) / (t1 - t0)

        def rhs(t, z, v0=v0, slope=slope, t0=t0):
            return A @ z + bu + Bd @ (v0 + slope * (t - t0))

        sol = solve_ivp(rhs, (t0, t1), x, method="DOP853", rtol=rtol, atol=atol, dense_output=True)

        def f(t, sol=sol, v0=v0, slope=slope, t0=t0):
            t = np.atleast_1d(t)
            z = sol.sol(t)
            d = v0[:, None] + slope[:, None] * (t - t0)
            return s * (CA @ z + CBd @ d)

        grid = np.linspace(t0, t1, max(2, math.ceil((t1 - t0) / scan) + 1))
        grid = np.unique(np.concatenate([grid, sol.t]))
        values_f = f(grid)
        below = np.flatnonzero(values_f[1:] <= 0.0)
        if below.size:
            k = int(below[0])
            a, b = float(grid[k]), float(grid[k + 1])
            t_e = (
                b
                if values_f[k + 1] == 0.0
                else brentq(
                    lambda t: float(f(t)[0]), a, b, xtol=1e-15, rtol=4 * np.finfo(float).eps
                )
            )
            z = sol.sol(t_e)
            d_e = v0 + slope * (t_e - t0)
            yddot = CA @ (A @ z + bu + Bd @ d_e) + CBd @ slope
            return OdeStop(t_e, float(c @ z), float(s * yddot), math.nan)
        x = sol.y[:, -1]
    end = s * (CA @ x + CBd @ values[-1])
    return OdeStop(None, math.nan, math.nan, float(end))


# ------------------------------------------------------- exact first-order-hold propagation


def foh_matrix(A: np.ndarray, B: np.ndarray, Bd: np.ndarray, h: float) -> np.ndarray:
    """``expm`` of the augmented ``[[A, B, Bd, 0], [0, 0, 0, 0], [0, 0, 0, I], [0, 0, 0, 0]]``.

    Applied to ``[x; u; d(t0); d'(t0)]`` it gives ``x(t0 + h)`` for a constant ``u`` and a
    linear ``d`` on the interval (built here independently of prevlane).
    """
    n, m = B.shape
    q = Bd.shape[1]
    dim = n + m + 2 * q
    M = np.zeros((dim, dim))
    M[:n, :n] = A
    M[:n, n : n + m] = B
    M[:n, n + m : n + m + q] = Bd
    M[n + m : n + m + q, n + m + q :] = np.eye(q)
    return expm(M * h)[:n, :]


class PiecewiseLinear:
    """A globally piecewise-linear disturbance ``d(t)`` (scalar) on known knots."""

    def __init__(self, knots: np.ndarray, values: np.ndarray) -> None:
        self.knots = np.asarray(knots, dtype=float)
        self.values = np.asarray(values, dtype=float)

    def __call__(self, t: float | np.ndarray) -> float | np.ndarray:
        return np.interp(t, self.knots, self.values)

    def slope(self, t: float) -> float:
        """Right-hand slope at ``t``."""
        j = int(np.searchsorted(self.knots, t, side="right")) - 1
        j = min(max(j, 0), self.knots.size - 2)
        return float((self.values[j + 1] - self.values[j]) / (self.knots[j + 1] - self.knots[j]))

    def exact_grid(self, t: float, horizon: float, step: float) -> np.ndarray:
        """Relative times ``0, step, ..., horizon`` plus every knot in ``(t, t + horizon)``.

        The preview sampled on this grid interpolates ``d`` exactly on ``[t, t + horizon]``.
        Uniform points closer than 1e-9 s to a knot are replaced by the knot.
        """
        uniform = np.arange(round(horizon / step) + 1) * step
        inside = self.knots[(self.knots > t) & (self.knots < t + horizon)] - t
        keep = [u for u in uniform[1:-1] if np.min(np.abs(inside - u), initial=1.0) > 1e-9]
        return np.unique(np.concatenate([[0.0], keep, inside, [horizon]]))

    def propagate(
        self,
        A: np.ndarray,
        B: np.ndarray,
        Bd: np.ndarray,
        x0: np.ndarray,
        u: np.ndarray,
        t0: float,
        t1: float,
    ) -> np.ndarray:
        """Exact ``x(t1)`` from ``x(t0)`` under constant ``u`` (FOH exact since d is linear)."""
        cuts = self.knots[(self.knots > t0) & (self.knots < t1)]
        edges = np.concatenate([[t0], cuts, [t1]])
        x = np.asarray(x0, dtype=float)
        for a, b in itertools.pairwise(edges):
            if b <= a:
                continue
            z = np.concatenate([x, u, [self(a)], [self.slope(a)]])
            x = foh_matrix(A, B, Bd, b - a) @ z
        return x


def forced_response_integral(
    A: np.ndarray, Bd: np.ndarray, d: PiecewiseLinear, t: float, T: float
) -> np.ndarray:
    """``int_0^T e^{A (T - sigma)} Bd d(t + sigma) dsigma`` (exact, cell by cell)."""
    n = A.shape[0]
    zero_b = np.zeros((n, 1))
    return d.propagate(A, zero_b, Bd, np.zeros(n), np.zeros(1), t, t + T)


# ----------------------------------------------------------------------------- QP oracle


def brute_force_qp(
    k: np.ndarray, G: np.ndarray, b: np.ndarray, u_max: np.ndarray, tol: float = 1e-10
) -> np.ndarray | None:
    """``argmin 1/2 |u - k|^2`` s.t. ``G u <= b``, ``|u| <= u_max`` by active-set enumeration.

    Every subset of at most ``m`` constraints (linearly independent rows) is made active, the
    equality-constrained projection is computed, and the feasible candidate closest to ``k``
    wins. Exact for small ``m`` (the minimiser of a strictly convex QP is the projection onto
    the face of some active set). Returns None when no candidate is feasible.
    """
    m = k.size
    rows = [g for g in G] + [e for e in np.eye(m)] + [-e for e in np.eye(m)]
    rhs = list(b) + list(u_max) + list(u_max)
    Gall = np.array(rows)
    hall = np.array(rhs)
    scale = np.maximum(1.0, np.abs(hall))
    best, best_cost = None, math.inf
    for size in range(m + 1):
        for active in itertools.combinations(range(len(rows)), size):
            if size:
                Ga = Gall[list(active)]
                if np.linalg.matrix_rank(Ga) < size:
                    continue
                # u = k - Ga^T lam with Ga u = ha
                lam = np.linalg.solve(Ga @ Ga.T, Ga @ k - hall[list(active)])
                u = k - Ga.T @ lam
            else:
                u = k.copy()
            if np.all(Gall @ u - hall <= tol * scale):
                cost = float(np.sum((u - k) ** 2))
                if cost < best_cost - 1e-15:
                    best, best_cost = u, cost
    return best


def sat(k: np.ndarray, u_max: np.ndarray) -> np.ndarray:
    return np.clip(k, -u_max, u_max)


Disturbance = Callable[[float], float]


def expected_recovery(ev, CAB: np.ndarray, u_max: np.ndarray) -> np.ndarray:
    """The input the filter must apply when its condition cannot be met (independent rule):
    full input toward the inside of the bound at risk. The bound at risk is the one with the
    smaller barrier value, or, when a barrier value is undefined (no stopping time, no
    authority), the side ``sgn(ydot)`` is moving to (``sgn(y)`` at rest)."""
    inward = -np.sign(np.asarray(CAB, dtype=float).ravel()) * np.asarray(u_max, dtype=float)
    if math.isfinite(ev.h_up) and math.isfinite(ev.h_lo):
        side = 1.0 if ev.h_up <= ev.h_lo else -1.0
    else:
        side = float(np.sign(ev.ydot) or np.sign(ev.y) or 1.0)
    return side * inward
