"""The modes of ``A`` that bound the limited-preview Prev-CBF's braked worst case beyond its
prediction horizon (``docs/limited_preview.md`` section 6), and the interval of inputs a
ball constraint on them leaves.

``A = V diag(N, H) V^-1`` (a real Schur form reordered, the coupling removed by a Sylvester
equation) with ``N`` nilpotent (the eigenvalues 0) and ``H`` Hurwitz; ``p`` is the least power
with ``C V_N N^p = 0`` (0 for a stable plant, 2 for lane keeping) and ``P`` solves
``H^T P + P H = -I``. Built once per system, used by :mod:`prevlane._limited_plan` (the tail
rows of a plan) and :mod:`prevlane._limited_step` (the tail certificate of a step).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm, schur, solve_continuous_lyapunov, solve_sylvester

from prevlane.errors import ConfigurationError
from prevlane.system import LinearSystem

#: An eigenvalue of ``A`` counts as zero below this times ``max(1, ||A||)``.
ZERO_EIGENVALUE_RTOL = 1e-9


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
