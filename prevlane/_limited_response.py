"""The disturbance-radius tube of the limited-preview Prev-CBF: ``G0(r) = int_0^r |g|`` and
``G1(r) = int_0^r G0`` of the output's impulse response to the disturbance,
``g(r) = C e^{A r} Bd`` (``docs/limited_preview.md`` section 2).

The worst-case radius ``R(sigma) = int_0^sigma |g(sigma - tau)| d_r(tau) dtau`` is a combination
of ``G0`` and ``G1`` at ``sigma`` and ``sigma - T_p`` (eq. for ``R`` in section 2). Between the
zeros of ``g`` (a fine scan refined by Brent's method) ``|g| = +-g``, and the integrals of
``e^{A r}`` come from one Van Loan exponential, so both are exact to rounding. Built once per
system and horizon; :mod:`prevlane._limited_plan` lays ``R`` out on a plan's cells.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm
from scipy.optimize import brentq

from prevlane.prediction import MAX_NORM_STEP
from prevlane.system import LinearSystem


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
