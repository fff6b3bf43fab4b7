"""Safety filters by name, for any plant: the one place that builds them.

============  ======================================================================================
name          filter
============  ======================================================================================
``none``      no filter (None): the legacy input alone, for callers that compose it with the rest
``standard``  :class:`prevlane.StandardCBF` (Ames et al.; paper eq. 18-21), needs ``a_max``
``prev``      :class:`prevlane.SampledPreviewCBF` with ``period`` = the control period: the default
              Prev-CBF; it accounts for the input being held over the period. Given a
              disturbance bound beyond the preview, a preview error or an input delay,
              :class:`prevlane.limited.LimitedPreviewCBF` instead: the Prev-CBF for what is
              known (``docs/limited_preview.md``)
``prev-ct``   :class:`prevlane.PreviewCBF`, the continuous-time Prev-CBF (chatters when sampled)
``mpc``       :class:`prevlane.mpc.MpcSafetyFilter` with ``period`` = the control period: the MPC
              predictive safety filter, the reference for how late and how little a filter can act
============  ======================================================================================

One name, ``prev``, covers both Prev-CBFs: with a preview that covers the braking manoeuvre,
no error and no delay, ``LimitedPreviewCBF`` gives ``SampledPreviewCBF``'s inputs (its
section 9), so the knowledge the caller declares, not a second name, selects the formulation,
and a run that declares nothing more is today's ``prev``, unchanged.

The plant is any :class:`prevlane.LinearSystem` of relative degree 2 with a previewed
disturbance; what is plant-specific comes in as numbers: the output bound ``y_max`` and, for
``standard``, its deceleration bound ``a_max`` (computed by the plant's own formula, e.g.
:func:`controllers.f0_bound.a_max_from_f0` for lane keeping or
:func:`prevlane.plants.exoskeleton.standard_cbf_a_max`).

>>> from prevlane.plants import exoskeleton as exo
>>> make_filter("prev", exo.joint_system(), y_max=0.2, u_max=1.2, period=0.01).barrier.period
0.01
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from prevlane._validation import did_you_mean
from prevlane.barrier import BarrierBase
from prevlane.classk import DEFAULT_GAMMA
from prevlane.errors import ConfigurationError
from prevlane.filter import SafetyFilter
from prevlane.limited import LimitedPreviewCBF
from prevlane.mpc import MpcSafetyFilter
from prevlane.prevcbf import PreviewCBF
from prevlane.sampled import SampledPreviewCBF
from prevlane.standard import StandardCBF
from prevlane.system import LinearSystem

__all__ = [
    "FILTER_LABELS",
    "FILTER_NAMES",
    "LIMITED_OPTIONS",
    "UnknownFilterError",
    "check_filter_name",
    "filter_name_of",
    "make_filter",
]

#: Short label of each filter name (read-only), in the order of :data:`FILTER_NAMES`.
FILTER_LABELS: Mapping[str, str] = MappingProxyType(
    {
        "none": "no filter",
        "standard": "standard CBF",
        "prev": "Prev-CBF (sampled-data)",
        "prev-ct": "Prev-CBF (continuous-time)",
        "mpc": "MPC safety filter",
    }
)

#: Every filter name: ``("none", "standard", "prev", "prev-ct", "mpc")``.
FILTER_NAMES: tuple[str, ...] = tuple(FILTER_LABELS)

#: The barrier class each name builds (exactly: ``SampledPreviewCBF`` is also a ``PreviewCBF``).
_BARRIERS: Mapping[str, type[BarrierBase]] = MappingProxyType(
    {"standard": StandardCBF, "prev": SampledPreviewCBF, "prev-ct": PreviewCBF}
)


class UnknownFilterError(ConfigurationError):
    """A filter name that is not among the names a caller accepts."""


def check_filter_name(name: Any, names: tuple[str, ...] = FILTER_NAMES, also: str = "") -> str:
    """Return ``name`` if it is one of ``names`` (default :data:`FILTER_NAMES`), else raise
    :class:`UnknownFilterError` listing them, with the closest as a hint; ``also`` is appended to
    the list of valid names (e.g. ``" or a prevlane.SafetyFilter"``)."""
    if isinstance(name, str) and name in names:
        return name
    raise UnknownFilterError(
        f"unknown filter {name!r}{did_you_mean(name, names)}; valid names are {list(names)}{also}",
        field="filter",
    )


#: The settings of what is known that select :class:`~prevlane.limited.LimitedPreviewCBF`.
LIMITED_OPTIONS = ("disturbance_bounds", "preview_error", "input_delay")


def filter_name_of(barrier: object) -> str | None:
    """The name whose filter has exactly ``barrier``'s class (``prev`` for a
    :class:`~prevlane.limited.LimitedPreviewCBF` too), None for another barrier."""
    if type(barrier) is LimitedPreviewCBF:
        return "prev"
    return next((name for name, kind in _BARRIERS.items() if type(barrier) is kind), None)


def make_filter(
    name: str,
    system: LinearSystem,
    y_max: float,
    u_max: float | np.ndarray,
    *,
    alpha: Any = DEFAULT_GAMMA,
    period: float | None = None,
    a_max: float | None = None,
    solver: str = "auto",
    disturbance_bounds: Any = None,
    preview_error: Any = None,
    input_delay: Any = None,
) -> SafetyFilter | MpcSafetyFilter | None:
    """The safety filter ``name`` (one of :data:`FILTER_NAMES`) for ``system``; None for ``none``.

    Parameters
    ----------
    system : the plant, a :class:`prevlane.LinearSystem` (``y = C x`` of relative degree 2).
    y_max : output bound ``|y| <= y_max`` (units of y), > 0.
    u_max : input bound ``|u| <= u_max``, a number or (m,) numbers > 0.
    alpha : class-K gain ``gamma`` (1/s) of ``alpha(h) = gamma h``, or a class-K function
        (the barriers' condition; ``mpc`` has none and does not use it).
    period : the control period (s): the sampled-data barrier of ``prev`` and the plan of
        ``mpc`` hold each input for it, so both require it; the continuous-time barriers do not
        use it.
    a_max : ``standard`` only, required there: the deceleration bound of the output (units of
        y / s^2); ``a_max <= 0`` builds a filter without authority (it flags every step).
    solver : :class:`prevlane.SafetyFilter` solver (``"auto"``: exact closed form for one input);
        ``mpc`` always solves its plan with OSQP, with the defaults of
        :class:`~prevlane.mpc.MpcSafetyFilter` (plan of :data:`prevlane.mpc.DEFAULT_HORIZON` s,
        the Prev-CBF terminal set).
    disturbance_bounds, preview_error, input_delay : ``prev`` only; any of them given builds
        :class:`~prevlane.limited.LimitedPreviewCBF` (which checks them): ``(d_lo, d_hi)`` the
        disturbance beyond the preview (units of d; required with the other two), ``e0`` or
        ``(e0, e1)`` the preview error ``e0 + e1 sigma`` (units of d, d/s), ``input_delay`` (s,
        a whole multiple of ``period``). None: not declared.

    Bad arguments raise :class:`~prevlane.errors.ConfigurationError` naming them.
    """
    name = check_filter_name(name)
    if name != "standard" and a_max is not None:
        raise ConfigurationError(f"a_max applies to 'standard' only, not to {name!r}")
    declared = (disturbance_bounds, preview_error, input_delay)
    limited = {
        key: value
        for key, value in zip(LIMITED_OPTIONS, declared, strict=True)
        if value is not None
    }
    if limited and name != "prev":
        raise ConfigurationError(
            f"{', '.join(limited)} apply to 'prev' only (the Prev-CBF for a limited preview), "
            f"not to {name!r}",
            field=next(iter(limited)),
        )
    if limited and disturbance_bounds is None:
        raise ConfigurationError(
            f"{', '.join(limited)} need disturbance_bounds (d_lo, d_hi): what is known of the "
            f"disturbance beyond the preview",
            field="disturbance_bounds",
        )
    if name == "none":
        return None
    if name in ("prev", "mpc") and period is None:
        raise ConfigurationError(
            f"{FILTER_LABELS[name]} ({name!r}) needs period = the control period (s)"
        )
    if name == "mpc":
        return MpcSafetyFilter(system, y_max, u_max, period)
    if name == "standard":
        if a_max is None:
            raise ConfigurationError("the standard CBF needs a_max (units of y / s^2)")
        barrier = StandardCBF(system, y_max, u_max, a_max, alpha)
    elif name == "prev" and limited:
        barrier = LimitedPreviewCBF(
            system,
            y_max,
            u_max,
            period,
            disturbance_bounds,
            preview_error=0.0 if preview_error is None else preview_error,
            input_delay=0.0 if input_delay is None else input_delay,
            alpha=alpha,
        )
    elif name == "prev":
        barrier = SampledPreviewCBF(system, y_max, u_max, period=period, alpha=alpha)
    else:
        barrier = PreviewCBF(system, y_max, u_max, alpha)
    return SafetyFilter(barrier, solver=solver)
