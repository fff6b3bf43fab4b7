"""The safety filter's QP ``min 1/2 ||u - k||^2 s.t. G u <= b, |u| <= u_max`` (paper eq. 16).

Two solvers: :func:`solve_interval` (exact, one input) returns ``u``, or None when the
constraint set is empty; :class:`OsqpProjection` (any number of inputs, OSQP set up
once and updated per solve) returns ``(u, status)`` with status ``"solved"``, ``"infeasible"``
or ``"failed"`` (no solution and no certificate, e.g. the iteration limit).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import osqp
import scipy.sparse as sp

#: Slack (relative to u_max) within which an empty interval counts as a single point.
FEASIBILITY_TOL = 1e-12


def solve_interval(k: float, rows: Sequence, bounds: Sequence[float], u_max: float) -> float | None:
    """Exact projection of ``k`` onto ``{u : g_i u <= b_i, |u| <= u_max}`` (one input), where
    ``rows[i][0] = g_i`` and ``bounds[i] = b_i``; None when the set is empty."""
    lo, hi = -u_max, u_max
    for row, bi in zip(rows, bounds):  # noqa: B905 (equal lengths by construction; hot path)
        gi = row[0]
        if gi > 0.0:
            bound = bi / gi
            if bound < hi:
                hi = bound
        elif gi < 0.0:
            bound = bi / gi
            if bound > lo:
                lo = bound
        elif bi < 0.0:
            return None
    if lo > hi:
        return None if lo - hi > FEASIBILITY_TOL * u_max else hi
    return lo if k < lo else hi if k > hi else k


def quiet_osqp(P, q, A, lower, upper, **settings) -> osqp.OSQP:
    """An OSQP solver set up once for repeated solves that are updated in place: warm-started,
    without polishing and without output. ``P``, ``A``: scipy sparse (CSC) matrices; ``q``,
    ``lower``, ``upper``: vectors; ``settings``: further OSQP settings (tolerances, limits)."""
    solver = osqp.OSQP()
    solver.setup(
        P=P,
        q=q,
        A=A,
        l=lower,
        u=upper,
        verbose=False,
        polishing=False,
        warm_starting=True,
        **settings,
    )
    return solver


class OsqpProjection:
    """OSQP solver for the filter QP with ``n_rows`` barrier rows and ``m`` inputs.

    Set up once (P = I, constraint matrix ``[G; I]`` with a fixed dense pattern for G); each
    :meth:`solve` updates ``q``, the G values and the bounds, warm-starts and solves. Polishing
    is off and OSQP prints nothing. Rows of G are normalised to unit length first (the QP is
    unchanged; OSQP's tolerances then mean the same thing for every row).
    """

    def __init__(
        self,
        n_rows: int,
        u_max: np.ndarray,
        eps_abs: float = 1e-10,
        eps_rel: float = 1e-10,
        max_iter: int = 20000,
    ) -> None:
        m = u_max.size
        self.n_rows, self.m = n_rows, m
        self.u_max = np.asarray(u_max, dtype=float)
        dense = np.vstack([np.ones((n_rows, m)), np.eye(m)])
        self._A = sp.csc_matrix(dense)  # all G entries stored: the pattern never changes
        self._g_slots = self._A.indices < n_rows  # data entries that belong to G
        self._data = self._A.data.copy()
        self._lower = np.concatenate([np.full(n_rows, -np.inf), -self.u_max])
        self._upper = np.concatenate([np.zeros(n_rows), self.u_max])
        self._solver = quiet_osqp(
            sp.identity(m, format="csc"),
            np.zeros(m),
            self._A,
            self._lower,
            self._upper,
            eps_abs=eps_abs,
            eps_rel=eps_rel,
            max_iter=max_iter,
        )

    def solve(self, k: np.ndarray, G: np.ndarray, b: np.ndarray) -> tuple[np.ndarray | None, str]:
        """Minimiser (None unless solved) and ``"solved"``, ``"infeasible"`` or ``"failed"``."""
        norms = np.sqrt(np.einsum("ij,ij->i", G, G))
        upper = self._upper.copy()
        g_unit = np.zeros_like(G)
        for i, norm in enumerate(norms):
            if norm > 0.0 and math.isfinite(b[i] / norm):
                g_unit[i] = G[i] / norm
                upper[i] = b[i] / norm
            elif norm > 0.0:
                g_unit[i] = G[i] / norm
                upper[i] = np.inf if b[i] > 0 else -np.inf
            elif b[i] < 0.0:
                return None, "infeasible"
            else:
                upper[i] = np.inf
        # data are stored column by column: G[:, j] then the identity entry
        self._data[self._g_slots] = g_unit.T.reshape(-1)
        self._solver.update(q=-np.asarray(k, dtype=float), Ax=self._data, u=upper)
        result = self._solver.solve(raise_error=False)
        status = result.info.status
        if status in ("solved", "solved inaccurate"):
            return np.clip(result.x, -self.u_max, self.u_max), "solved"
        if status in ("primal infeasible", "primal infeasible inaccurate"):
            return None, "infeasible"
        return None, "failed"
