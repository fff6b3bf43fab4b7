"""The bound ``F0_max`` of the standard lane-keeping CBF and its ``a_max`` (paper IV-B).

The lateral model satisfies ``M yddot = Cf u - F0`` with
``F0 = Cf (nu + a r)/v0 + Cr (nu - b r)/v0 + M v0 r_d`` (N). The standard CBF of Ames et al.
assumes ``|F0| <= F0_max`` and decelerates the output at most at

    a_max = (Cf u_max - F0_max) / M          (m/s^2; paper IV-B, after eq. 20)

so ``a_max <= 0`` means the baseline has no authority at that ``u_max`` ("infeasible"). Whether
it is feasible at small ``u_max`` depends entirely on how ``F0_max`` is taken
(docs/plants.md); the choice is the named parameter ``f0_bound``:

``"state-bounds"``
    Term by term from assumed bounds on the states, like eq. (18) for the exoskeleton::

        F0_max = (Cf + Cr)/v0 nu_max + |a Cf - b Cr|/v0 r_max + M v0 r_d_max

    with ``r_d_max = v0 max|kappa|`` of the road and bounds ``nu_max`` (m/s), ``r_max``
    (rad/s) on ``|nu|``, ``|r|``. The experiment's default takes ``nu_max`` and ``r_max`` from
    the LQR-alone run on the same road, as the paper takes ``edot_max`` from the uncontrolled
    exoskeleton run. It ignores that the terms cancel in a steady curve, so it is conservative.
``"trajectory"``
    Tight: the largest ``|F0|`` observed along the LQR-alone run on the same road. With the
    ``nu_max``, ``r_max`` of that same run, ``"state-bounds" >= "trajectory"`` always (triangle
    inequality, term by term).
a number
    ``F0_max`` in N, given directly (>= 0).

:func:`standard_a_max` turns the ``a_max`` / ``f0_max`` options of a composition or of the
environment's safety-filter wrapper into the ``a_max`` of :func:`prevlane.factory.make_filter`.
"""

from __future__ import annotations

from typing import Any

from prevlane._validation import did_you_mean, finite_float, is_real, nonnegative_float
from prevlane.errors import ConfigurationError
from prevlane.plants.bicycle import BicycleParams

__all__ = [
    "DEFAULT_F0_BOUND",
    "F0_BOUND_CHOICES",
    "a_max_from_f0",
    "f0_state_bound",
    "parse_f0_bound",
    "standard_a_max",
]

#: The named choices of ``f0_bound`` (a number in N is accepted as well).
F0_BOUND_CHOICES = ("state-bounds", "trajectory")
#: The default ``f0_bound`` of the experiment, the command line and the sweeps.
DEFAULT_F0_BOUND = "state-bounds"


def parse_f0_bound(value: Any) -> str | float:
    """Validate ``f0_bound``: one of :data:`F0_BOUND_CHOICES` or a number ``>= 0`` (N).

    Strings that parse as numbers (``"12000"``, from a command line) are returned as floats.
    """
    allowed = f"one of {list(F0_BOUND_CHOICES)} or a number >= 0 (N)"
    if isinstance(value, str):
        key = value.strip().lower().replace("_", "-")
        if key in F0_BOUND_CHOICES:
            return key
        try:
            value = float(key)
        except ValueError:
            raise ConfigurationError(
                f"f0_bound must be {allowed}, got {value!r}{did_you_mean(key, F0_BOUND_CHOICES)}",
                field="f0_bound",
            ) from None
    if not is_real(value):
        raise ConfigurationError(
            f"f0_bound must be {allowed}, got {value!r} ({type(value).__name__})",
            field="f0_bound",
        )
    return nonnegative_float("f0_bound", value, unit="N")


def f0_state_bound(params: BicycleParams, nu_max: float, r_max: float, r_d_max: float) -> float:
    """``(Cf + Cr)/v0 nu_max + |a Cf - b Cr|/v0 r_max + M v0 r_d_max`` (N) for the bounds
    ``nu_max`` (m/s), ``r_max`` (rad/s) and ``r_d_max`` (rad/s), numbers >= 0."""
    nu_max = nonnegative_float("nu_max", nu_max, unit="m/s")
    r_max = nonnegative_float("r_max", r_max, unit="rad/s")
    r_d_max = nonnegative_float("r_d_max", r_d_max, unit="rad/s")
    p = params
    return float(
        (p.Cf + p.Cr) / p.v0 * nu_max
        + abs(p.a * p.Cf - p.b * p.Cr) / p.v0 * r_max
        + p.M * p.v0 * r_d_max
    )


def a_max_from_f0(u_max: float, f0_max: float, params: BicycleParams) -> float:
    """``a_max = (Cf u_max - F0_max) / M`` (m/s^2) for ``u_max`` (rad) and ``F0_max`` (N), finite
    numbers checked by the caller (:func:`standard_a_max`, the experiment); ``<= 0``: the
    standard CBF is infeasible."""
    return float((params.Cf * float(u_max) - float(f0_max)) / params.M)


def standard_a_max(
    name: str,
    u_max: float,
    params: BicycleParams | None,
    *,
    a_max: Any = None,
    f0_max: Any = None,
) -> Any:
    """The ``a_max`` argument of :func:`prevlane.factory.make_filter` for filter ``name``.

    For ``standard``: exactly one of ``a_max`` (m/s^2, returned as given: the barrier checks it)
    or ``f0_max`` (N, checked here, giving :func:`a_max_from_f0` at ``u_max`` (rad, a number > 0
    checked by the caller) with ``params``, which it needs). For the other filters None, and
    neither may be given.
    """
    if name != "standard":
        if f0_max is not None or a_max is not None:
            raise ConfigurationError(f"f0_max and a_max apply to 'standard' only, not to {name!r}")
        return None
    if (f0_max is None) == (a_max is None):
        raise ConfigurationError(
            "the standard CBF needs exactly one of f0_max (N) or a_max (m/s^2), got "
            f"f0_max={f0_max!r}, a_max={a_max!r}"
        )
    if f0_max is None:
        return a_max
    if params is None:
        raise ConfigurationError(
            "f0_max gives a_max = (Cf u_max - F0_max) / M of the lane-keeping model and needs its "
            "params (BicycleParams); for another plant give a_max"
        )
    return a_max_from_f0(u_max, finite_float("f0_max", f0_max), params)
