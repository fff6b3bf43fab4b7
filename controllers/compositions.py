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
============  ==============================================================================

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
from difflib import get_close_matches
from types import MappingProxyType
from typing import Any

from controllers.f0_bound import a_max_from_f0
from controllers.lqr import LaneKeepingLQR, LqrWeights
from prevlane._validation import positive_float
from prevlane.classk import DEFAULT_GAMMA
from prevlane.errors import ConfigurationError
from prevlane.filter import SafetyFilter
from prevlane.plants.bicycle import BicycleParams, lateral_system
from prevlane.prevcbf import PreviewCBF
from prevlane.sampled import SampledPreviewCBF
from prevlane.sim import LegacyController, SimulationConfig, Trajectory, simulate
from prevlane.standard import StandardCBF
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
    }
)


class UnknownCompositionError(ConfigurationError):
    """A composition name that is not in :data:`COMPOSITIONS`."""


def check_composition_name(name: Any) -> str:
    """Return ``name`` if it is a composition name, else raise with the valid ones."""
    if isinstance(name, str) and name in COMPOSITIONS:
        return name
    close = get_close_matches(str(name), list(COMPOSITIONS), n=1, cutoff=0.5)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise UnknownCompositionError(
        f"unknown filter/composition {name!r}{hint}; valid names are {list(COMPOSITIONS)}"
    )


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
    safety_filter: SafetyFilter | None
    u_max: float
    a_max: float | None = None

    @property
    def feasible(self) -> bool:
        """False for the standard CBF with ``a_max <= 0`` (no authority at this ``u_max``)."""
        return self.a_max is None or self.a_max > 0.0

    @property
    def description(self) -> str:
        return COMPOSITIONS[self.name]

    def simulate(self, x0: Any, disturbance: Any, config: SimulationConfig) -> Trajectory:
        """The closed loop from ``x0`` with ``disturbance`` (see :func:`prevlane.sim.simulate`)."""
        return simulate(
            self.system, x0, disturbance, self.legacy, config, self.safety_filter,
            u_max=self.u_max,
        )  # fmt: skip

    def __repr__(self) -> str:
        extra = "" if self.a_max is None else f", a_max={self.a_max:g}"
        return f"Composition({self.name!r}, u_max={self.u_max:g}{extra})"


def make_composition(
    name: str,
    system: LinearSystem | None,
    params: BicycleParams,
    u_max: float,
    *,
    legacy: LegacyController | None = None,
    weights: LqrWeights | None = None,
    alpha: Any = DEFAULT_GAMMA,
    period: float | None = None,
    f0_max: float | None = None,
    a_max: float | None = None,
) -> Composition:
    """Build the composition ``name`` (one of :data:`COMPOSITIONS`).

    Parameters
    ----------
    system : the lateral model (None: :func:`~prevlane.plants.bicycle.lateral_system(params)`).
    params : vehicle parameters (``y_max``, and ``Cf``, ``M`` for ``a_max``).
    u_max : steering bound (rad), > 0.
    legacy : the legacy controller; default :class:`~controllers.lqr.LaneKeepingLQR` with
        ``weights`` (default :class:`~controllers.lqr.LqrWeights`).
    alpha : class-K gain or function of the barrier condition.
    period : control period (s); required by ``prev``.
    f0_max, a_max : for ``standard``, exactly one: ``F0_max`` (N), giving
        ``a_max = (Cf u_max - F0_max) / M``, or ``a_max`` (m/s^2) directly. ``a_max <= 0`` gives
        a composition with :attr:`Composition.feasible` False (its filter flags every step).
    """
    name = check_composition_name(name)
    u_max = positive_float("u_max", u_max)
    if system is None:
        system = lateral_system(params)
    if legacy is None:
        legacy = LaneKeepingLQR.from_params(params, weights)
    y_max = params.y_max
    if name != "standard" and (f0_max is not None or a_max is not None):
        raise ConfigurationError(f"f0_max and a_max apply to 'standard' only, not to {name!r}")
    if name == "none":
        return Composition(name, system, legacy, None, u_max)
    if name == "standard":
        if (f0_max is None) == (a_max is None):
            raise ConfigurationError(
                "the standard CBF needs exactly one of f0_max (N) or a_max (m/s^2), got "
                f"f0_max={f0_max!r}, a_max={a_max!r}"
            )
        if a_max is None:
            a_max = a_max_from_f0(u_max, f0_max, params)
        barrier = StandardCBF(system, y_max, u_max, a_max, alpha)
        return Composition(name, system, legacy, SafetyFilter(barrier), u_max, float(a_max))
    if name == "prev":
        if period is None:
            raise ConfigurationError(
                "the sampled-data Prev-CBF ('prev') needs period = the control period (s)"
            )
        barrier = SampledPreviewCBF(system, y_max, u_max, period=period, alpha=alpha)
        return Composition(name, system, legacy, SafetyFilter(barrier), u_max)
    barrier = PreviewCBF(system, y_max, u_max, alpha)
    return Composition(name, system, legacy, SafetyFilter(barrier), u_max)
