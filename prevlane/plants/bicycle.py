"""Linear lateral bicycle model for lane keeping (paper Section IV-B, after Ames et al. 2017).

State ``x = [y, nu, psi, r]`` (:class:`LateralState`): lateral offset from the lane centre (m),
lateral velocity (m/s), heading error (rad), yaw rate (rad/s). Input: front steering angle
``u`` (rad). Previewable disturbance: the desired yaw rate ``d = r_d = v0 * kappa`` (rad/s), with
``kappa`` the road curvature (1/m) ahead. Output ``y = C x`` with ``C = [1, 0, 0, 0]``.

::

    xdot = A x + B u + Bd d,   Bd = [0, 0, -1, 0]^T   (psidot = r - r_d)

    A = [[0, 1,                   v0, 0                                 ],
         [0, -(Cf + Cr)/(M v0),   0,  (b Cr - a Cf)/(M v0) - v0         ],
         [0, 0,                   0,  1                                 ],
         [0, (b Cr - a Cf)/(Iz v0), 0, -(a^2 Cf + b^2 Cr)/(Iz v0)       ]]
    B = [0, Cf/M, 0, a Cf/Iz]^T

The output has relative degree 2: ``C B = 0``, ``C A B = Cf/M``, and ``C Bd = 0``. Its second
derivative is ``M yddot = Cf u - F0`` with ``F0 = Cf (nu + a r)/v0 + Cr (nu - b r)/v0 + M v0 r_d``
(:func:`lateral_force_offset`), the relation the standard lane-keeping CBF bounds.

The paper gives no ``v0``; the default 20 m/s (72 km/h) is ours.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from enum import IntEnum
from typing import Any

import control
import numpy as np

from prevlane._validation import positive_float
from prevlane.system import LinearSystem

#: Default speed (m/s) of the model and of every lane-keeping run (the experiment, the environment,
#: the sweeps, the benchmarks): 72 km/h; the paper gives none.
DEFAULT_V0 = 20.0
#: Default half-width (m) of the admissible lateral band ``|y| <= y_max``.
DEFAULT_Y_MAX = 0.6
#: Default steering bound (rad) of a single lane-keeping run (the environment, ``prevlane render``,
#: the benchmarks): the middle one of the paper's Fig. 3 bounds.
DEFAULT_U_MAX = 0.18


class LateralState(IntEnum):
    """Indices of the lateral state ``[y, nu, psi, r]``."""

    Y = 0  #: lateral offset from the lane centre (m)
    NU = 1  #: lateral velocity (m/s)
    PSI = 2  #: heading error relative to the lane (rad)
    R = 3  #: yaw rate (rad/s)


@dataclass(frozen=True)
class BicycleParams:
    """Vehicle parameters (SI units), from Ames et al. 2017 Section V-B as used by the paper.

    Attributes
    ----------
    M : vehicle mass (kg).
    Iz : yaw moment of inertia about the centre of mass (kg m^2).
    a : distance from the centre of mass to the front axle (m).
    b : distance from the centre of mass to the rear axle (m).
    Cf : front cornering stiffness (N/rad).
    Cr : rear cornering stiffness (N/rad).
    v0 : constant longitudinal speed (m/s); not given by the paper, default ours.
    y_max : half the admissible lateral band, ``|y| <= y_max`` (m).

    Every value must be finite and > 0; a bad value raises
    :class:`prevlane.errors.ConfigurationError` naming the field.
    """

    M: float = 1650.0
    Iz: float = 2315.3
    a: float = 1.11
    b: float = 1.59
    Cf: float = 98800.0
    Cr: float = 133000.0
    v0: float = DEFAULT_V0
    y_max: float = DEFAULT_Y_MAX

    def __post_init__(self) -> None:
        for field in fields(self):
            value = positive_float(f"BicycleParams.{field.name}", getattr(self, field.name))
            object.__setattr__(self, field.name, value)

    @property
    def A(self) -> np.ndarray:
        """State matrix (4, 4), paper IV-B."""
        M, Iz, a, b, Cf, Cr, v0 = self.M, self.Iz, self.a, self.b, self.Cf, self.Cr, self.v0
        return np.array(
            [
                [0.0, 1.0, v0, 0.0],
                [0.0, -(Cf + Cr) / (M * v0), 0.0, (b * Cr - a * Cf) / (M * v0) - v0],
                [0.0, 0.0, 0.0, 1.0],
                [0.0, (b * Cr - a * Cf) / (Iz * v0), 0.0, -(a**2 * Cf + b**2 * Cr) / (Iz * v0)],
            ]
        )

    @property
    def B(self) -> np.ndarray:
        """Steering input matrix (4, 1)."""
        return np.array([[0.0], [self.Cf / self.M], [0.0], [self.a * self.Cf / self.Iz]])

    @property
    def Bd(self) -> np.ndarray:
        """Disturbance matrix (4, 1) for ``d = r_d = v0 * kappa``."""
        return np.array([[0.0], [0.0], [-1.0], [0.0]])

    @property
    def C(self) -> np.ndarray:
        """Output row (1, 4): ``y`` is the lateral offset."""
        return np.array([[1.0, 0.0, 0.0, 0.0]])


def statespace(params: BicycleParams | None = None) -> control.StateSpace:
    """The lateral model as a continuous-time python-control ``StateSpace`` (input: steering).

    ``A``, ``B`` as in paper IV-B, ``C = [1, 0, 0, 0]``, ``D = 0``. The disturbance is not an
    input of this model; see :func:`lateral_system` and :attr:`BicycleParams.Bd`.
    """
    p = BicycleParams() if params is None else params
    return control.ss(p.A, p.B, p.C, np.zeros((1, 1)))


def lateral_system(params: BicycleParams | None = None) -> LinearSystem:
    """The lateral model as a :class:`prevlane.system.LinearSystem` with ``Bd = [0, 0, -1, 0]^T``.

    Built from :func:`statespace` via :meth:`LinearSystem.from_statespace`.
    """
    p = BicycleParams() if params is None else params
    return LinearSystem.from_statespace(statespace(p), Bd=p.Bd, output=0)


def yaw_rate_disturbance(kappa: Any, params: BicycleParams | None = None) -> np.ndarray | float:
    """``d = r_d = v0 * kappa`` (rad/s) for road curvature ``kappa`` (1/m); vectorised."""
    p = BicycleParams() if params is None else params
    out = p.v0 * np.asarray(kappa, dtype=float)
    return float(out) if out.ndim == 0 else out


def lateral_force_offset(x: Any, r_d: Any, params: BicycleParams | None = None) -> Any:
    """``F0 = Cf (nu + a r)/v0 + Cr (nu - b r)/v0 + M v0 r_d`` (N), so that ``M yddot = Cf u - F0``.

    ``x`` has shape (4,) or (..., 4); ``r_d`` (rad/s) broadcasts against ``x[..., 0]``.
    """
    p = BicycleParams() if params is None else params
    xs = np.asarray(x, dtype=float)
    nu = xs[..., LateralState.NU]
    r = xs[..., LateralState.R]
    out = (
        p.Cf * (nu + p.a * r) / p.v0
        + p.Cr * (nu - p.b * r) / p.v0
        + p.M * p.v0 * np.asarray(r_d, dtype=float)
    )
    return float(out) if np.ndim(out) == 0 else out
