"""Assistive shoulder exoskeleton joint (paper Section IV-A, eq. 17).

``I_j e'' + B_j e' + K_j e = tau_e + u``: angular error ``e`` (rad) from the desired trajectory,
joint inertia ``I_j`` (N m s^2/rad), damping ``B_j`` (N m s/rad), stiffness ``K_j`` (N m/rad),
interaction torque ``tau_e`` (N m, the previewable disturbance), control torque ``u`` (N m).
State ``x = [e, e']`` (:class:`JointState`), output ``y = e``, safety ``|e| <= y_max``.

::

    A = [[0, 1], [-K_j/I_j, -B_j/I_j]],  B = Bd = [[0], [1/I_j]],  C = [[1, 0]]

Uncontrolled from rest with ``tau_e = 0.43 sin(0.2 pi t)``, ``|e'|`` peaks at 0.13269 rad/s
(hence ``edot_max = 0.1327`` for the standard CBF, which reproduces the paper's ``a_max`` range
0.0046 to 1.9046 for ``u_max`` 1.1 to 3.0; the paper's text says 0.1326, which gives 0.0048 and
1.9048) and ``|e|`` first exceeds 0.2 rad at 3.1916 s.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from enum import IntEnum
from typing import Any

import control
import numpy as np

from prevlane._validation import positive_float
from prevlane.system import LinearSystem

#: Paper IV-A interaction torque amplitude (N m) and frequency (Hz): ``0.43 sin(0.2 pi t)``.
TAU_AMPLITUDE = 0.43
TAU_FREQUENCY = 0.1

#: Largest ``|e'|`` (rad/s) of the uncontrolled run from rest, used by eq. (18).
EDOT_MAX = 0.1327


class JointState(IntEnum):
    """Indices of the joint state ``[e, e']``."""

    E = 0  #: angular error (rad)
    E_DOT = 1  #: angular error rate (rad/s)


@dataclass(frozen=True)
class ExoskeletonParams:
    """Joint parameters of paper IV-A.

    Attributes
    ----------
    I_j : joint inertia (N m s^2/rad).
    B_j : joint damping (N m s/rad).
    K_j : joint stiffness (N m/rad).
    y_max : safety bound ``delta`` on ``|e|`` (rad).

    Every value must be finite and > 0; a bad value raises
    :class:`prevlane.errors.ConfigurationError` naming the field.
    """

    I_j: float = 1.0
    B_j: float = 2.0
    K_j: float = 2.0
    y_max: float = 0.2

    def __post_init__(self) -> None:
        for field in fields(self):
            value = positive_float(f"ExoskeletonParams.{field.name}", getattr(self, field.name))
            object.__setattr__(self, field.name, value)

    @property
    def A(self) -> np.ndarray:
        """State matrix (2, 2)."""
        return np.array([[0.0, 1.0], [-self.K_j / self.I_j, -self.B_j / self.I_j]])

    @property
    def B(self) -> np.ndarray:
        """Control torque input matrix (2, 1)."""
        return np.array([[0.0], [1.0 / self.I_j]])

    @property
    def Bd(self) -> np.ndarray:
        """Interaction torque matrix (2, 1); the same as ``B``."""
        return np.array([[0.0], [1.0 / self.I_j]])

    @property
    def C(self) -> np.ndarray:
        """Output row (1, 2): ``y = e``."""
        return np.array([[1.0, 0.0]])


def statespace(params: ExoskeletonParams | None = None) -> control.StateSpace:
    """The joint as a continuous-time python-control ``StateSpace`` (input: control torque)."""
    p = ExoskeletonParams() if params is None else params
    return control.ss(p.A, p.B, p.C, np.zeros((1, 1)))


def joint_system(params: ExoskeletonParams | None = None) -> LinearSystem:
    """The joint as a :class:`prevlane.system.LinearSystem` with ``Bd = [[0], [1/I_j]]``."""
    p = ExoskeletonParams() if params is None else params
    return LinearSystem.from_statespace(statespace(p), Bd=p.Bd, output=0)


def interaction_torque(
    t: Any, amplitude: float = TAU_AMPLITUDE, frequency: float = TAU_FREQUENCY
) -> np.ndarray | float:
    """``tau_e(t) = amplitude * sin(2 pi frequency t)`` (N m); default ``0.43 sin(0.2 pi t)``.

    Vectorised: ``t`` (s) may be a scalar (returns a float) or an array (same shape).
    """
    out = amplitude * np.sin(2.0 * np.pi * frequency * np.asarray(t, dtype=float))
    return float(out) if out.ndim == 0 else out


def standard_cbf_a_max(
    u_max: Any,
    params: ExoskeletonParams | None = None,
    edot_max: float = EDOT_MAX,
    e_max: float = 0.2,
    tau_max: float = TAU_AMPLITUDE,
) -> np.ndarray | float:
    """Acceleration bound of the standard CBF, paper eq. (18).

    ``a_max = (u_max - B_j edot_max - K_j e_max - tau_max) / I_j`` (rad/s^2). A value ``<= 0``
    means the standard CBF is infeasible for that ``u_max`` (it is returned, not raised).
    Vectorised over ``u_max``.
    """
    p = ExoskeletonParams() if params is None else params
    u = np.asarray(u_max, dtype=float)
    out = (u - p.B_j * edot_max - p.K_j * e_max - tau_max) / p.I_j
    return float(out) if out.ndim == 0 else out
