"""LQR lane-keeping legacy controller with yaw-rate feedforward (paper Section IV-B).

The legacy controller of the paper (after Ames et al. 2017) is

    u = -K (x - x_ff),   x_ff = [0, 0, 0, r_d]^T,

with the state ``x = [y, nu, psi, r]`` of :mod:`prevlane.plants.bicycle` (m, m/s, rad, rad/s),
the steering angle ``u`` (rad) and the current desired yaw rate ``r_d = v0 * kappa`` (rad/s),
read from the first sample of the preview. ``K`` (1 x 4) is the infinite-horizon LQR gain of
``xdot = A x + B u`` for the cost ``integral (x^T Q x + R u^2) dt`` with ``Q = diag(q)``,
computed with :func:`control.lqr` on the python-control model :func:`~prevlane.plants.bicycle.
statespace`.

The paper gives no weights. The defaults ``q = (1, 0, 0.1, 0)``, ``R = 200`` are a deliberately
soft controller: with only the yaw-rate feedforward it leaves a steady lateral offset in a curve
(about 0.87 m on the default road of :mod:`experiments.lane_keeping`, radius 80 m at 20 m/s), so
that the safety filters have something to do.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import control
import numpy as np

from prevlane._validation import nonnegative_float, positive_float
from prevlane.errors import ConfigurationError, ShapeError
from prevlane.plants.bicycle import BicycleParams, LateralState, statespace
from prevlane.preview import Preview

__all__ = ["DEFAULT_Q", "DEFAULT_R", "LaneKeepingLQR", "LqrWeights", "lane_keeping_lqr"]

#: Default diagonal of ``Q`` for ``[y, nu, psi, r]`` (1/m^2, s^2/m^2, 1/rad^2, s^2/rad^2).
DEFAULT_Q = (1.0, 0.0, 0.1, 0.0)
#: Default input weight ``R`` (1/rad^2).
DEFAULT_R = 200.0
#: The closed loop must have every eigenvalue's real part below ``-STABILITY_MARGIN`` (1/s).
STABILITY_MARGIN = 1e-6


@dataclass(frozen=True)
class LqrWeights:
    """LQR weights: ``Q = diag(q)`` on ``[y, nu, psi, r]`` and the input weight ``r`` (> 0).

    ``q`` holds 4 finite entries >= 0 (``Q`` positive semi-definite), not all zero; ``r > 0``
    (``R`` positive definite). Bad values raise
    :class:`~prevlane.errors.ConfigurationError` naming the field (``LqrWeights.q`` or
    ``LqrWeights.r``).
    """

    q: tuple[float, float, float, float] = DEFAULT_Q
    r: float = DEFAULT_R

    def __post_init__(self) -> None:
        if isinstance(self.q, str) or not hasattr(self.q, "__len__"):
            raise ConfigurationError(
                f"LqrWeights.q must be 4 numbers (diagonal of Q for [y, nu, psi, r]), "
                f"got {self.q!r}"
            )
        if len(self.q) != len(LateralState):
            raise ShapeError(
                f"LqrWeights.q must have {len(LateralState)} entries (diagonal of Q for "
                f"[y, nu, psi, r]), got {len(self.q)}: {list(self.q)!r}"
            )
        q = tuple(nonnegative_float(f"LqrWeights.q[{i}]", v) for i, v in enumerate(self.q))
        if not any(q):
            raise ConfigurationError(
                f"LqrWeights.q must not be all zero, got {list(q)}", field="LqrWeights.q"
            )
        r = positive_float("LqrWeights.r", self.r)
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "r", r)

    @property
    def Q(self) -> np.ndarray:
        """State weight (4, 4)."""
        return np.diag(self.q)

    @property
    def R(self) -> np.ndarray:
        """Input weight (1, 1)."""
        return np.array([[self.r]])


def lane_keeping_lqr(
    params: BicycleParams | None = None, weights: LqrWeights | None = None
) -> np.ndarray:
    """LQR gain ``K`` (1, 4) from :func:`control.lqr` on :func:`bicycle.statespace(params)`.

    Raises :class:`~prevlane.errors.ConfigurationError` if python-control finds no solution or
    the closed loop ``A - B K`` is not asymptotically stable (largest real part of its
    eigenvalues not below :data:`STABILITY_MARGIN`): the lateral model is a double integrator
    in ``(y, psi)``, so ``Q`` must weigh ``y`` (``q[0] > 0``) for the LQR to centre the car.
    """
    p = BicycleParams() if params is None else params
    w = LqrWeights() if weights is None else weights
    try:
        K, _, _ = control.lqr(statespace(p), w.Q, w.R)
    except Exception as exc:  # python-control raises ValueError / ControlArgument / slycot errors
        if w.q[LateralState.Y] == 0.0:  # the Riccati solver may stop at the marginal mode of y
            raise ConfigurationError(
                f"the LQR closed loop for LqrWeights(q={list(w.q)}, r={w.r}) is not "
                f"asymptotically stable (control.lqr: {exc}); LqrWeights.q[0] (the weight on y) "
                f"must be > 0"
            ) from exc
        raise ConfigurationError(
            f"control.lqr found no stabilising gain for LqrWeights(q={list(w.q)}, r={w.r}): {exc}"
        ) from exc
    gain = np.array(K, dtype=float).reshape(1, len(LateralState))
    worst = float(np.max(np.linalg.eigvals(p.A - p.B @ gain).real))
    if not worst < -STABILITY_MARGIN:
        # q[0] = 0 leaves y unweighted (the theoretical cause); otherwise the Riccati solution
        # itself is unreliable, which happens when q and r are orders of magnitude apart.
        fix = (
            "LqrWeights.q[0] (the weight on y) must be > 0"
            if w.q[LateralState.Y] == 0.0
            else "bring LqrWeights.q and LqrWeights.r closer in magnitude"
        )
        raise ConfigurationError(
            f"the LQR closed loop for LqrWeights(q={list(w.q)}, r={w.r}) is not asymptotically "
            f"stable (largest real part of the eigenvalues of A - B K: {worst:.3g} 1/s); {fix}"
        )
    return gain


class LaneKeepingLQR:
    """The legacy controller ``u = -K (x - x_ff)``, ``x_ff = [0, 0, 0, r_d]`` (callable).

    ``K``: gain (1, 4) or (4,). Call as ``controller(t, x, preview)`` (the
    :data:`prevlane.sim.LegacyController` signature): ``x`` (4,), ``preview`` a
    :class:`~prevlane.preview.Preview` of ``r_d`` whose first sample is the current desired yaw
    rate; returns the steering angle (rad) as an array of shape (1,).
    """

    def __init__(self, K: Any) -> None:
        try:
            gain = np.array(K, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ShapeError(f"K must be a numeric 1 x 4 gain, got {K!r}") from exc
        if gain.size != len(LateralState) or gain.ndim not in (1, 2):
            raise ShapeError(f"K must have shape (1, 4) or (4,), got {gain.shape}")
        if not np.all(np.isfinite(gain)):
            raise ConfigurationError(f"K must be finite, got {gain.tolist()}")
        self.K = gain.reshape(1, len(LateralState))
        self.K.setflags(write=False)
        self._k = self.K[0].copy()
        self._k_r = float(self._k[LateralState.R])

    @classmethod
    def from_params(
        cls, params: BicycleParams | None = None, weights: LqrWeights | None = None
    ) -> LaneKeepingLQR:
        """The controller with the gain :func:`lane_keeping_lqr(params, weights)`."""
        return cls(lane_keeping_lqr(params, weights))

    def feedforward_state(self, r_d: float) -> np.ndarray:
        """``x_ff = [0, 0, 0, r_d]`` (4,)."""
        x_ff = np.zeros(len(LateralState))
        x_ff[LateralState.R] = r_d
        return x_ff

    def linear_feedback(self) -> tuple[np.ndarray, np.ndarray]:
        """``(K, k_d)``, (4,) and (1,): this controller is ``u = k_d[0] d(t)[0] - K . x``,
        evaluated as :meth:`__call__` does (the product, then ``np.dot``), so that
        :class:`prevlane.loop.BatchClosedLoop` can evaluate many of them in one call with the
        same rounding (the legacy protocol of :mod:`prevlane.batch_path`)."""
        return self._k.copy(), np.array((self._k_r,))

    def __call__(self, t: float, x: np.ndarray, preview: Preview) -> np.ndarray:
        r_d = float(preview.values[0, 0])
        # -K (x - x_ff) = -K x + K_r r_d
        return np.array((self._k_r * r_d - self._k.dot(x),))

    def __repr__(self) -> str:
        return f"LaneKeepingLQR(K={np.array2string(self.K[0], precision=5)})"
