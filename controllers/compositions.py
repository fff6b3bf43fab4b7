"""The legacy controller alone or wrapped by a safety filter, behind one interface.

============  ==============================================================================
name          composition
============  ==============================================================================
``none``      the LQR alone, saturated at ``|u| <= u_max``
``standard``  LQR + the standard lane-keeping CBF (Ames et al. 2017; paper eq. 20-21) with
              ``a_max = (Cf u_max - F0_max) / M`` (see :mod:`controllers.f0_bound`)
``prev``      LQR + the sampled-data Prev-CBF (:class:`prevlane.sampled.SampledPreviewCBF`,
              period = the control period): the default Prev-CBF; it accounts for the input
              being held over the period and holds the car at the lane edge without chattering
``prev-ct``   LQR + the continuous-time Prev-CBF (:class:`prevlane.PreviewCBF`), the
              straightforward formulation; kept to show that it chatters in a sampled loop
``mpc``       LQR + the MPC predictive safety filter (:class:`prevlane.mpc.MpcSafetyFilter`,
              period = the control period): the reference for how late and how little a filter
              can act
============  ==============================================================================

The filters come from :func:`prevlane.factory.make_filter`, so a composition takes any plant: the
LQR and the vehicle parameters are only the lane-keeping defaults.

>>> from prevlane.plants import bicycle
>>> params = bicycle.BicycleParams()
>>> system = bicycle.lateral_system(params)
>>> comp = make_composition("prev", system, params, u_max=0.18, period=0.01)
>>> comp.name, comp.feasible
('prev', True)
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from prevlane.controllers.f0_bound import standard_a_max
from prevlane.controllers.lqr import LaneKeepingLQR, LqrWeights

from prevlane._validation import positive_float
from prevlane.classk import DEFAULT_GAMMA
from prevlane.errors import ConfigurationError
from prevlane.factory import UnknownFilterError, check_filter_name, make_filter
from prevlane.filter import SafetyFilter
from prevlane.mpc import MpcSafetyFilter
from prevlane.plants.bicycle import BicycleParams, lateral_system
from prevlane.sim import LegacyController, SimulationConfig, Trajectory, simulate
from prevlane.system import LinearSystem

__all__ = [
    "COMPOSITIONS",
    "Composition",
    "UnknownCompositionError",
    "check_composition_name",
    "make_composition",
]

#: Composition names and what they are (read-only).
COMPOSITIONS: Mapping[str, str] = MappingProxyType(
    {
        "none": "LQR alone (saturated at u_max)",
        "standard": "LQR + standard CBF (Ames et al.)",
        "prev": "LQR + Prev-CBF (sampled-data)",
        "prev-ct": "LQR + Prev-CBF (continuous-time)",
        "mpc": "LQR + MPC safety filter",
    }
)


#: A name that is not in :data:`COMPOSITIONS` (a composition is named by its filter).
UnknownCompositionError = UnknownFilterError


def check_composition_name(name: Any) -> str:
    """Return ``name`` if it is a composition name, else raise with the valid ones."""
    return check_filter_name(name, tuple(COMPOSITIONS))


@dataclass(frozen=True, eq=False)
class Composition:
    """A legacy controller with an optional safety filter, ready to simulate.

    ``system``: the plant the filter is built on; ``legacy``: ``(t, x, preview) -> u``;
    ``safety_filter``: None for ``none``; ``u_max``: input bound (rad); ``a_max``: the standard
    CBF's deceleration bound (m/s^2), None for the other compositions.
    """

    name: str
    system: LinearSystem
    legacy: LegacyController
    safety_filter: SafetyFilter | MpcSafetyFilter | None
    u_max: float
    a_max: float | None = None

    @property
    def feasible(self) -> bool:
        """False for the standard CBF with ``a_max <= 0`` (no authority at this ``u_max``)."""
        return self.a_max is None or self.a_max > 0.0

    @property
    def description(self) -> str:
        return COMPOSITIONS[self.name]

    def simulate(
        self,
        x0: Any,
        disturbance: Any,
        config: SimulationConfig,
        *,
        input_delay: Any = 0.0,
        inputs_in_flight0: Any = None,
        observed: Any = None,
    ) -> Trajectory:
        """The closed loop from ``x0`` with ``disturbance`` (see :func:`prevlane.sim.simulate`,
        which takes ``input_delay`` (s), ``inputs_in_flight0`` and ``observed``: the plant's
        input delay and the previews the legacy controller and the filter see); the input bound
        is the filter's, or ``u_max`` without one."""
        u_max = self.u_max if self.safety_filter is None else None
        return simulate(
            self.system,
            x0,
            disturbance,
            self.legacy,
            config,
            self.safety_filter,
            u_max=u_max,
            input_delay=input_delay,
            inputs_in_flight0=inputs_in_flight0,
            observed=observed,
        )

    def __repr__(self) -> str:
        extra = "" if self.a_max is None else f", a_max={self.a_max:g}"
        return f"Composition({self.name!r}, u_max={self.u_max:g}{extra})"


def make_composition(
    name: str,
    system: LinearSystem | None,
    params: BicycleParams | None,
    u_max: float,
    *,
    legacy: LegacyController | None = None,
    weights: LqrWeights | None = None,
    alpha: Any = DEFAULT_GAMMA,
    period: float | None = None,
    f0_max: float | None = None,
    a_max: float | None = None,
    y_max: float | None = None,
    disturbance_bounds: Any = None,
    preview_error: Any = None,
    input_delay: Any = None,
) -> Composition:
    """Build the composition ``name`` (one of :data:`COMPOSITIONS`) on any plant.

    Every argument is checked here (``u_max``, ``f0_max``) or by the filter it goes to; a caller
    holding checked values (the lane-keeping experiment) may build :class:`Composition` itself.
    The filter comes from :func:`prevlane.factory.make_filter`. For lane keeping, ``params``
    supplies the defaults of ``system``, ``legacy`` and ``y_max``; for another plant (any
    :class:`~prevlane.system.LinearSystem` with a previewed disturbance) pass ``params=None``
    and give ``system``, ``legacy`` and ``y_max`` (and ``a_max`` for ``standard``).

    Parameters
    ----------
    system : the plant (None: :func:`~prevlane.plants.bicycle.lateral_system(params)`).
    params : vehicle parameters (:class:`~prevlane.plants.bicycle.BicycleParams`) or None.
    u_max : input bound (rad for lane keeping), > 0.
    legacy : the legacy controller; default :class:`~controllers.lqr.LaneKeepingLQR` with
        ``weights`` (default :class:`~controllers.lqr.LqrWeights`).
    alpha : class-K gain or function of the barrier condition.
    period : control period (s); required by ``prev`` and ``mpc``.
    f0_max, a_max : for ``standard``, exactly one: ``F0_max`` (N, lane keeping only), giving
        ``a_max = (Cf u_max - F0_max) / M``, or ``a_max`` (units of y / s^2) directly.
        ``a_max <= 0`` gives a composition with :attr:`Composition.feasible` False (its filter
        flags every step).
    y_max : output bound (units of y; default ``params.y_max``).
    disturbance_bounds, preview_error, input_delay : ``prev`` only: what is known beyond the
        preview, the preview's error and the input delay the filter predicts with (units of the
        disturbance, rad/s for lane keeping; see :func:`prevlane.factory.make_filter`); any of
        them builds :class:`prevlane.limited.LimitedPreviewCBF`. The plant's delay is the
        simulation's (:meth:`Composition.simulate`).
    """
    name = check_composition_name(name)
    u_max = positive_float("u_max", u_max)
    if params is None:
        missing = [
            n for n, v in (("system", system), ("legacy", legacy), ("y_max", y_max)) if v is None
        ]
        if missing:
            raise ConfigurationError(
                f"without params (the lane-keeping BicycleParams) give the plant's "
                f"{', '.join(missing)}"
            )
    if system is None:
        system = lateral_system(params)
    if legacy is None:
        legacy = LaneKeepingLQR.from_params(params, weights)
    if y_max is None:
        y_max = params.y_max
    a_max = standard_a_max(name, u_max, params, a_max=a_max, f0_max=f0_max)
    safety_filter = make_filter(
        name,
        system,
        y_max,
        u_max,
        alpha=alpha,
        period=period,
        a_max=a_max,
        disturbance_bounds=disturbance_bounds,
        preview_error=preview_error,
        input_delay=input_delay,
    )
    a_max = None if a_max is None else safety_filter.barrier.a_max
    return Composition(name, system, legacy, safety_filter, u_max, a_max)
