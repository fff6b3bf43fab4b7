"""Linear relative-degree-2 systems with a previewable disturbance (paper eq. 1)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from prevlane._validation import as_float_array, expect_shape
from prevlane.errors import RelativeDegreeError, ShapeError

#: Relative tolerance for the relative-degree test: ``|C B|`` counts as zero when it is below
#: ``RELATIVE_DEGREE_RTOL * ||C|| ||B||`` and ``C A B`` counts as non-zero when some entry exceeds
#: ``RELATIVE_DEGREE_RTOL * ||C|| ||A|| ||B||``.
RELATIVE_DEGREE_RTOL = 1e-10


@dataclass(frozen=True, eq=False)
class LinearSystem:
    """``xdot = A x + B u + Bd d``, scalar output ``y = C x`` of relative degree 2 (paper eq. 1).

    Parameters
    ----------
    A : (n, n) state matrix (1/s).
    B : (n, m) input matrix.
    Bd : (n, l) disturbance matrix.
    C : (1, n) output row; ``y`` is a scalar.

    The output must have relative degree 2 with respect to ``u``: ``C B = 0`` and ``C A B != 0``
    (Section II-B), checked with a scale-aware tolerance (:data:`RELATIVE_DEGREE_RTOL`). The
    disturbance may enter ``ydot`` directly (``C Bd != 0`` is allowed).
    """

    A: np.ndarray
    B: np.ndarray
    Bd: np.ndarray
    C: np.ndarray

    def __init__(self, A: Any, B: Any, Bd: Any, C: Any) -> None:
        a = as_float_array("A", A, 2)
        b = as_float_array("B", B, 2)
        bd = as_float_array("Bd", Bd, 2)
        c = as_float_array("C", C, 2)
        n = a.shape[0]
        expect_shape("A", a, (n, n), "square state matrix")
        if b.shape[0] != n:
            raise ShapeError(
                f"B must have shape ({n}, m) to match A of shape {a.shape}, got {b.shape}"
            )
        if bd.shape[0] != n:
            raise ShapeError(
                f"Bd must have shape ({n}, l) to match A of shape {a.shape}, got {bd.shape}"
            )
        expect_shape("C", c, (1, n), "one output row; prevlane filters a scalar output y")
        if b.shape[1] == 0:
            raise ShapeError(f"B must have at least one column (input), got shape {b.shape}")
        if bd.shape[1] == 0:
            raise ShapeError(
                f"Bd must have at least one column; use np.zeros(({n}, 1)) for no disturbance"
            )
        cb = c @ b
        cab = c @ a @ b
        scale_cb = RELATIVE_DEGREE_RTOL * np.linalg.norm(c) * np.linalg.norm(b)
        scale_cab = scale_cb * max(np.linalg.norm(a), np.finfo(float).tiny)
        if np.max(np.abs(cb)) > scale_cb:
            raise RelativeDegreeError(
                "relative degree 1: C B must be 0 for relative degree 2, got "
                f"C B = {cb.ravel().tolist()}"
            )
        if np.max(np.abs(cab)) <= scale_cab:
            raise RelativeDegreeError(
                "relative degree is not 2: C A B must be non-zero, got "
                f"C A B = {cab.ravel().tolist()} (relative degree 3 or more, or u does not reach y)"
            )
        object.__setattr__(self, "A", a)
        object.__setattr__(self, "B", b)
        object.__setattr__(self, "Bd", bd)
        object.__setattr__(self, "C", c)

    @classmethod
    def from_statespace(cls, sys: Any, Bd: Any, output: int = 0) -> LinearSystem:
        """Build from a python-control ``StateSpace`` (continuous time).

        ``sys.B`` is the control input matrix; ``Bd`` (n, l) is given separately because the
        disturbance is not a control input; ``output`` selects the row of ``sys.C`` that is ``y``.
        A non-zero feedthrough ``D`` for that output is rejected (y must not depend on u directly).
        """
        dt = getattr(sys, "dt", 0)
        if dt not in (0, None):
            raise ShapeError(f"sys must be a continuous-time StateSpace (dt = 0), got dt = {dt}")
        c_all = np.asarray(sys.C, dtype=float)
        if not 0 <= output < c_all.shape[0]:
            raise ShapeError(
                f"output must index a row of sys.C (0 to {c_all.shape[0] - 1}), got {output}"
            )
        d_all = np.asarray(sys.D, dtype=float)
        if np.any(d_all[output] != 0.0):
            raise RelativeDegreeError(
                f"relative degree 0: sys.D[{output}] must be zero, got {d_all[output].tolist()}"
            )
        return cls(sys.A, sys.B, Bd, c_all[output : output + 1])

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        return self.B.shape[1]

    @property
    def n_disturbances(self) -> int:
        return self.Bd.shape[1]

    @cached_property
    def CA(self) -> np.ndarray:
        """``C A`` (1, n): ``ydot = C A x + C Bd d``."""
        return self.C @ self.A

    @cached_property
    def CAB(self) -> np.ndarray:
        """``C A B`` (1, m): the input's gain on ``yddot``."""
        return self.C @ self.A @ self.B

    @cached_property
    def braking_direction(self) -> np.ndarray:
        """``diag(sgn(C A B))`` as a vector (m,).

        The braking input is ``u_b = -sgn(ydot) * braking_direction * u_max``.
        """
        return np.sign(self.CAB.ravel())

    def output(self, x: np.ndarray) -> float:
        """``y = C x``."""
        return float(self.C[0] @ x)

    def __repr__(self) -> str:
        return (
            f"LinearSystem(n_states={self.n_states}, n_inputs={self.n_inputs}, "
            f"n_disturbances={self.n_disturbances})"
        )
