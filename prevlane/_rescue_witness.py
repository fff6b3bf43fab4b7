r"""A cheap sufficient test for the feasibility problem of :mod:`prevlane.rescue`.

The question "does some input ``|u_i| <= u_max`` keep ``|y_i| <= y_max`` for ``i = 1 .. j``?"
is answered yes, without an LP, when one particular admissible sequence does: the inputs of
a linear tracking law

    u_i = -K x_i + G d_i                                                  (W1)

on the exact sampled-data model of :class:`prevlane.sim.ExactStepper`. Its closed loop

    x_{i+1} = A_cl x_i + E d_i + Gs d_{i+1},   A_cl = Phi - Gu K,   E = Gd - Gs + Gu G     (W2)

is linear, so its outputs and inputs over ``j`` periods are affine in the start state ``x_0``
and the disturbance samples ``d_0 .. d_j``:

    y = F_y x_0 + D_y d,    u = F_u x_0 + D_u d                           (W3)

with ``F_y`` rows ``C A_cl^i`` (``i = 1 .. j``), ``F_u`` rows ``-K A_cl^i`` (``i = 0 .. j-1``)
and block-Toeplitz ``D_y``, ``D_u``: the sample ``d_q`` enters ``y_i`` as
``C A_cl^(i-1-q) E`` (``q <= i - 1``) plus ``C A_cl^(i-q) Gs`` (``1 <= q <= i``), and ``u_i``
likewise through ``-K`` plus ``G`` at ``q = i``. The matrices do not depend on the start
instant, so those of ``j`` periods are the leading blocks of the longest built. Checking
(W3) against the bounds costs two matrix-vector products; when both hold (the inputs inside
the box, the outputs inside the band to :data:`prevlane.rescue.FEASIBILITY_TOL`) the
sequence is a witness and the answer is exact. When they do not, nothing follows and the LP
decides.

``K`` is the discrete LQR gain of ``(Phi, Gu)`` with the output weight ``C^T C / y_max^2``
(plus ``1e-6 I`` for the hidden modes) and input weight ``rho / u_max^2``, for each ``rho`` of
:data:`WITNESS_RHO` (a softer and a stiffer law, tried in turn); ``G`` gives the input of the
steady state ``A x + B u + Bd d = 0``, ``C x = 0`` under (W1) (least squares where it is not
unique). Any ``K``, ``G`` would keep the test exact; these make it succeed where the output is
not about to leave the band. A plant for which the Riccati equation has no stabilising
solution gets no witness.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.linalg as sla

__all__ = ["MAX_WITNESS_STEPS", "WITNESS_RHO", "LinearWitness", "open_loop_response"]

#: Input weights ``rho`` of the laws tried, in order (see the module docstring).
WITNESS_RHO = (10.0, 100.0)
#: Longest horizon (periods) with a witness: the matrices (W3) hold ``2 j (j + 1)`` numbers
#: per input and disturbance.
MAX_WITNESS_STEPS = 1000


class _Law:
    """The matrices (W3) of one law (W1) for up to ``steps`` periods."""

    def __init__(self, stepper, K: np.ndarray, G: np.ndarray, steps: int) -> None:
        system = stepper.system
        n, m, nd = system.n_states, system.n_inputs, system.n_disturbances
        C = system.C[:1]
        a_cl = stepper.Phi - stepper.Gu @ K
        E = stepper.Gd - stepper.Gs + stepper.Gu @ G
        powers = np.empty((steps + 1, n, n))
        powers[0] = np.eye(n)
        for i in range(1, steps + 1):
            powers[i] = a_cl @ powers[i - 1]
        through_e = powers[:steps] @ E  # A_cl^q E, q = 0 .. steps-1: (steps, n, l)
        through_s = powers @ stepper.Gs  # A_cl^q Gs, q = 0 .. steps: (steps + 1, n, l)
        self.Fy = (C @ powers[1:])[:, 0, :]  # (steps, n)
        self.Fu = (-K @ powers[:steps]).reshape(steps * m, n)
        rows = np.arange(steps)[:, None]  # y row r is y_{r+1}; u row r is u_r
        cols = np.arange(steps + 1)[None, :]
        dy = self._toeplitz(C @ through_e, C @ through_s, rows + 1, cols)  # (J, J + 1, 1, l)
        self.Dy = dy.reshape(steps, (steps + 1) * nd)
        du = self._toeplitz(-K @ through_e, -K @ through_s, rows, cols)  # (J, J + 1, m, l)
        du[np.arange(steps), np.arange(steps)] += G
        self.Du = du.transpose(0, 2, 1, 3).reshape(steps * m, (steps + 1) * nd)
        self.steps, self.m, self.nd = steps, m, nd

    @staticmethod
    def _toeplitz(by_e: np.ndarray, by_s: np.ndarray, i: np.ndarray, q: np.ndarray) -> np.ndarray:
        """``out[r, q] = by_e[i_r - 1 - q] [q <= i_r - 1] + by_s[i_r - q] [1 <= q <= i_r]``:
        the blocks (a, l) by which the sample ``d_q`` enters the row of instant ``i_r``."""
        lag_e, lag_s = i - 1 - q, i - q
        valid_e = (lag_e >= 0)[..., None, None]
        valid_s = ((q >= 1) & (lag_s >= 0))[..., None, None]
        out = np.where(valid_e, by_e[np.clip(lag_e, 0, len(by_e) - 1)], 0.0)
        return out + np.where(valid_s, by_s[np.clip(lag_s, 0, len(by_s) - 1)], 0.0)

    def keeps(self, x0: np.ndarray, d: np.ndarray, u_max: np.ndarray, y_limit: Any) -> bool:
        """Whether the law's inputs stay in ``|u| <= u_max`` and its outputs in ``|y_i| <=
        y_limit`` (a number or (j,)) for ``j = len(d) - 1`` periods from ``x0`` (n,) with the
        samples ``d``."""
        j = d.shape[0] - 1
        samples = d.reshape(-1)
        width = (j + 1) * self.nd
        y = self.Fy[:j] @ x0 + self.Dy[:j, :width] @ samples
        if np.any(np.abs(y) > y_limit):
            return False
        u = (self.Fu[: j * self.m] @ x0 + self.Du[: j * self.m, :width] @ samples).reshape(
            j, self.m
        )
        return bool(np.all(np.abs(u) <= u_max))


class LinearWitness:
    """The laws (W1) of :data:`WITNESS_RHO` for a feasibility LP's plant, bound and period.

    ``stepper``: the :class:`prevlane.sim.ExactStepper`; ``u_max`` (m,); ``y_max``: the band.
    :meth:`keeps` is the test of the module docstring (True: feasible; False: unknown).
    """

    def __init__(self, stepper, u_max: np.ndarray, y_max: float) -> None:
        system = stepper.system
        self.stepper = stepper
        self.u_max = np.asarray(u_max, dtype=float)
        self.y_max = float(y_max)
        n, m = system.n_states, system.n_inputs
        C = system.C[:1]
        q = C.T @ C / self.y_max**2 + 1e-6 * np.eye(n)
        lhs = np.block([[system.A, system.B], [C, np.zeros((1, m))]])
        rhs = np.vstack([-system.Bd, np.zeros((1, system.n_disturbances))])
        steady = np.linalg.lstsq(lhs, rhs, rcond=None)[0]  # (n + m, l): x_ss, u_ss per unit d
        self._gains = []
        for rho in WITNESS_RHO:
            r = rho * np.diag(1.0 / self.u_max**2)
            try:
                p = sla.solve_discrete_are(stepper.Phi, stepper.Gu, q, r)
            except (np.linalg.LinAlgError, ValueError):
                continue
            K = np.linalg.solve(r + stepper.Gu.T @ p @ stepper.Gu, stepper.Gu.T @ p @ stepper.Phi)
            if np.max(np.abs(np.linalg.eigvals(stepper.Phi - stepper.Gu @ K))) >= 1.0:
                continue
            G = steady[n:] + K @ steady[:n]
            self._gains.append((K, G))
        self._laws: list[_Law] = []
        self._steps = 0

    def keeps(
        self, x0: np.ndarray, d: np.ndarray, tol: float, margin: np.ndarray | None = None
    ) -> bool:
        """True if one of the laws keeps ``|u| <= u_max`` and ``|y_i| <= y_max + tol``,
        ``i = 1 .. j``, from ``x0`` (n,) with the samples ``d`` (j + 1, l); with ``margin``
        (j,), ``|y_i| <= y_max - margin_i + tol`` (the law's inputs, computed from ``d``, then
        keep the band against every disturbance that moves ``y_i`` by at most ``margin_i``)."""
        steps = d.shape[0] - 1
        if not self._gains or steps > MAX_WITNESS_STEPS:
            return False
        if steps > self._steps:
            self._laws = [_Law(self.stepper, K, G, steps) for K, G in self._gains]
            self._steps = steps
        limit = self.y_max + tol if margin is None else self.y_max + tol - margin
        return any(law.keeps(x0, d, self.u_max, limit) for law in self._laws)


def open_loop_response(stepper, steps: int) -> np.ndarray:
    """The map (steps, (steps + 1) l) from the disturbance samples ``d_0 .. d_j`` (flattened,
    sample by sample) to the outputs ``y_1 .. y_j`` with the inputs held fixed: the law (W1)
    with no feedback (the exact discretisation's ``C Phi^q (Gd - Gs)`` and ``C Phi^q Gs``)."""
    system = stepper.system
    zero_k = np.zeros((system.n_inputs, system.n_states))
    zero_g = np.zeros((system.n_inputs, system.n_disturbances))
    return _Law(stepper, zero_k, zero_g, steps).Dy
