"""What a barrier tells the safety filter at one instant: values, constraint rows, braking input."""

from __future__ import annotations

import math
from enum import Enum
from typing import Any, NamedTuple, Protocol

import numpy as np

from prevlane._validation import positive_float, positive_vector
from prevlane.classk import as_class_k
from prevlane.errors import NonFiniteError, PreviewError, ShapeError
from prevlane.prediction import StopStatus
from prevlane.preview import Preview
from prevlane.system import LinearSystem


class BarrierStatus(Enum):
    """Whether the barrier could certify the current state."""

    CERTIFIED = "certified"
    """Barrier values and constraint rows are defined."""
    NO_STOPPING_TIME = "no_stopping_time"
    """The braking input cannot stop the output within the preview: no barrier value exists."""
    NO_AUTHORITY = "no_authority"
    """The barrier has no input authority at this input bound (standard CBF with a_max <= 0)."""


class BarrierEvaluation(NamedTuple):
    """A barrier evaluated at one state and preview.

    ``G`` (k, m) and ``b`` (k,) give the linear condition ``G u <= b`` equivalent to
    ``hdot_i(u) >= -alpha(h_i)`` for the two barriers (rows 0: upper, 1: lower) and any extra
    input restrictions (further rows); they are stored as ``rows`` (k rows of m numbers) and
    ``bounds`` (k numbers), which the one-input filter reads without building arrays.
    ``hdot_offset[i]`` is ``hdot_i`` at ``u = 0``, so ``hdot_i(u) = hdot_offset[i] - G[i] u``
    for the two barrier rows. ``u_brake`` (m,) is the braking input of ``sgn(ydot)``.
    ``stopping_time`` (s) is NaN when none exists; it, ``stop_status`` and ``y_stop`` (the braked
    extreme) describe the Prev-CBF's braking prediction and may be left out by other barriers.
    """

    status: BarrierStatus
    h_up: float
    h_lo: float
    rows: Any
    bounds: Any
    hdot_offset: tuple[float, float]
    u_brake: np.ndarray
    y: float
    ydot: float
    stopping_time: float = math.nan
    stop_status: StopStatus | None = None
    y_stop: float = math.nan

    @classmethod
    def uncertified(
        cls,
        status: BarrierStatus,
        h_up: float,
        h_lo: float,
        m: int,
        u_brake: np.ndarray,
        y: float,
        ydot: float,
        stopping_time: float = math.nan,
        stop_status: StopStatus | None = StopStatus.NOT_IN_PREVIEW,
        y_stop: float = math.nan,
    ) -> BarrierEvaluation:
        """An evaluation with no condition to impose (``status`` is not CERTIFIED): no rows
        (shape (0, m)), no bounds, NaN offsets; the filter falls back to its recovery input."""
        nan = math.nan
        return cls(
            status=status,
            h_up=h_up,
            h_lo=h_lo,
            rows=np.zeros((0, m)),
            bounds=np.zeros(0),
            hdot_offset=(nan, nan),
            u_brake=u_brake,
            y=y,
            ydot=ydot,
            stopping_time=stopping_time,
            stop_status=stop_status,
            y_stop=y_stop,
        )

    @classmethod
    def not_in_preview(
        cls, y_max: float, s: int, m: int, u_brake: np.ndarray, y: float, ydot: float
    ) -> BarrierEvaluation:
        """NO_STOPPING_TIME for a braking prediction that finds no stop in the preview, braking
        in direction ``s`` (+1: toward ``+y_max``): the braking side's barrier is NaN, the other
        side keeps ``y_max + s y``."""
        h_free = y_max + s * y
        h_up, h_lo = (math.nan, h_free) if s > 0 else (h_free, math.nan)
        return cls.uncertified(BarrierStatus.NO_STOPPING_TIME, h_up, h_lo, m, u_brake, y, ydot)

    @property
    def G(self) -> np.ndarray:
        """Constraint matrix (k, m) of ``G u <= b``."""
        return np.asarray(self.rows, dtype=float).reshape(len(self.rows), self.u_brake.size)

    @property
    def b(self) -> np.ndarray:
        """Constraint bounds (k,) of ``G u <= b``."""
        return np.asarray(self.bounds, dtype=float).reshape(len(self.rows))

    @property
    def certified(self) -> bool:
        return self.status is BarrierStatus.CERTIFIED

    @property
    def h(self) -> float:
        """``min(h_up, h_lo)``: the certified set is ``h >= 0``."""
        return min(self.h_up, self.h_lo)

    def hdot(self, u: np.ndarray) -> tuple[float, float]:
        """``(hdot_up, hdot_lo)`` under input ``u`` (m,), from the constraint rows."""
        g_u = self.G[:2] @ np.asarray(u, dtype=float).reshape(-1)
        return (self.hdot_offset[0] - float(g_u[0]), self.hdot_offset[1] - float(g_u[1]))


class Barrier(Protocol):
    """What :class:`prevlane.filter.SafetyFilter` needs from a barrier: implement this to plug
    in a barrier of your own (the README has a worked example, tested with the README).

    Attributes
    ----------
    system : the :class:`LinearSystem` the barrier is built on (the filter reads its
        ``n_inputs`` and ``braking_direction``).
    u_max : (m,) float array, > 0: the input box ``|u| <= u_max``.
    y_max : the output bound (units of y).
    n_constraints : the number of rows ``evaluate`` returns when certified (OSQP's constraint
        pattern is set up once for this many rows).
    uses_nominal_input : optional, default False. If True, ``evaluate`` takes the legacy input
        saturated to the box as a third argument (a float for one input with the exact solver,
        an (m,) array otherwise), for barriers whose rows are linearised near it.

    Methods
    -------
    evaluate(x, preview[, u_nominal]) -> BarrierEvaluation : at state ``x`` (n,) with the
        preview. ``status`` CERTIFIED with ``rows``/``bounds`` giving ``G u <= b``, or
        NO_STOPPING_TIME / NO_AUTHORITY (no rows; the filter then applies its recovery input).
    recovery_input(x, preview) -> (m,) array : optional. The input to apply when the condition
        cannot be met; without it the filter applies full input toward the inside of the bound
        with the smaller barrier value (or, when one is undefined, the side ``sgn(ydot)`` moves
        to).
    """

    system: LinearSystem
    u_max: np.ndarray
    y_max: float
    n_constraints: int

    def evaluate(self, x: np.ndarray, preview: Preview) -> BarrierEvaluation: ...


class BarrierBase:
    """Validated parameters and input checks shared by the barriers.

    ``system``: a :class:`LinearSystem`; ``y_max`` (> 0): the output bound ``|y| <= y_max``;
    ``u_max`` (> 0, scalar or (m,)): the input box ``|u| <= u_max``; ``alpha``: a gain
    ``gamma > 0`` of ``alpha(h) = gamma h`` or an extended class-K callable.
    """

    n_constraints = 2
    #: True if ``evaluate`` takes the saturated legacy input as a third argument: an (m,) array,
    #: or a float for one input (what :class:`prevlane.SafetyFilter`'s exact path passes).
    uses_nominal_input = False

    def __init__(self, system: LinearSystem, y_max: float, u_max: object, alpha: object) -> None:
        if not isinstance(system, LinearSystem):
            raise ShapeError(f"system must be a prevlane.LinearSystem, got {type(system).__name__}")
        self.system = system
        self.y_max = positive_float("y_max", y_max)
        self.u_max = positive_vector("u_max", u_max, system.n_inputs)
        self.alpha = as_class_k(alpha)  # type: ignore[arg-type]
        self.braking_input = -system.braking_direction * self.u_max  # u_b for ydot > 0
        self._state_shape = (system.n_states,)
        self._nd = system.n_disturbances

    def _state(self, x: Any, preview: Any) -> np.ndarray:
        """``x`` itself if it is a float64 state of the right shape and ``preview`` a matching
        :class:`Preview` (the per-step case, no copy); otherwise :meth:`_check_inputs` without
        the finiteness check (each barrier detects a non-finite state in its own arithmetic)."""
        if (
            x.__class__ is not np.ndarray
            or x.shape != self._state_shape
            or x.dtype != np.float64
            or preview.__class__ is not Preview
            or preview.values.shape[1] != self._nd
        ):
            return self._check_inputs(x, preview, finite=False)  # converts, or says what is wrong
        return x

    def _check_inputs(self, x: object, preview: object, finite: bool = True) -> np.ndarray:
        """``x`` as a float vector of the right shape, checked finite unless ``finite`` is
        False (the Prev-CBF's prediction detects non-finite states itself, for free)."""
        if type(x) is not np.ndarray or x.dtype != np.float64:
            try:
                x = np.asarray(x, dtype=float)
            except (TypeError, ValueError) as exc:
                raise ShapeError(f"x must be a numeric state vector, got {x!r}") from exc
        if x.shape != self._state_shape:
            raise ShapeError(f"x must have shape ({self.system.n_states},), got {x.shape}")
        if finite and not math.isfinite(x.sum()):
            raise NonFiniteError(f"x must be finite, got {x.tolist()}")
        if not isinstance(preview, Preview):
            raise PreviewError(f"preview must be a prevlane.Preview, got {type(preview).__name__}")
        if preview.values.shape[1] != self.system.n_disturbances:
            raise ShapeError(
                f"preview must carry {self.system.n_disturbances} disturbance(s) per sample to "
                f"match Bd, got {preview.values.shape[1]}"
            )
        return x
