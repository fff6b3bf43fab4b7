"""Road generators: straights, arcs, S-curves and random roads drawn like a road designer would.

Every generator returns a :class:`~roads.geometry.Road`; all share the keyword-only road options
``x0, y0, heading0`` (start pose, m, m, rad), ``lane_width`` (m), ``n_lanes`` and ``name``.

Curvature inside a profile is continuous (see :mod:`roads.profile`), so a curve that starts or
ends *inside* a profile needs a clothoid transition; a curve at the very start or end of a profile
may begin or end abruptly, because the road continues straight past both ends.

Design rules used by :func:`random_road` (and available on their own):

* minimum radius for a design speed ``v`` (AASHTO point-mass formula)
  ``R_min = v^2 / (g (e_max + f_max))`` with superelevation ``e_max = 0.08`` and side friction
  ``f_max = 0.14`` (AASHTO Green Book values for about 70 km/h), ``g = 9.80665 m/s^2``;
* largest curvature rate of a clothoid from a comfortable rate of change of lateral acceleration
  ``j_max = 0.6 m/s^3`` at constant speed: ``d(v^2 kappa)/dt = v^3 dkappa/ds <= j_max``, so
  ``|dkappa/ds| <= j_max / v^3`` (AASHTO's spiral length ``L = v^3 / (R C)`` with ``C = j_max``).

:data:`ROAD_GENERATORS` maps names to generators and :func:`make_road` builds a road by name.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Any, TypedDict, Unpack

import numpy as np
from prevlane.roads._checks import describe, nonnegative_float, number_pair, positive_float
from prevlane.roads.errors import RoadParameterError, UnknownGeneratorError, UnknownParameterError
from prevlane.roads.geometry import Road
from prevlane.roads.profile import CurvatureProfile

from prevlane._validation import did_you_mean, reject_unknown_keys

__all__ = [
    "DEFAULT_E_MAX",
    "DEFAULT_F_MAX",
    "DEFAULT_J_MAX",
    "GRAVITY",
    "ROAD_GENERATORS",
    "ROAD_OPTIONS",
    "RoadOptions",
    "SeedLike",
    "arc",
    "generator_name",
    "generator_parameters",
    "make_road",
    "max_curvature_rate",
    "min_radius",
    "random_road",
    "s_curve",
    "straight",
    "takes_seed",
]

SeedLike = int | np.random.Generator | np.random.SeedSequence

#: Standard gravity (m/s^2).
GRAVITY = 9.80665
#: Default maximum superelevation rate (-), AASHTO rural highways.
DEFAULT_E_MAX = 0.08
#: Default maximum side-friction factor (-), AASHTO for a design speed of about 70 km/h.
DEFAULT_F_MAX = 0.14
#: Default largest rate of change of lateral acceleration (m/s^3), comfort limit.
DEFAULT_J_MAX = 0.6


def min_radius(
    design_speed: float, e_max: float = DEFAULT_E_MAX, f_max: float = DEFAULT_F_MAX
) -> float:
    """Smallest curve radius (m) for ``design_speed`` (m/s): ``v^2 / (g (e_max + f_max))``."""
    v = positive_float("design_speed", design_speed)
    e = nonnegative_float("e_max", e_max)
    f = positive_float("f_max", f_max)
    return v * v / (GRAVITY * (e + f))


def max_curvature_rate(design_speed: float, j_max: float = DEFAULT_J_MAX) -> float:
    """Largest clothoid curvature rate ``|dkappa/ds|`` (1/m^2): ``j_max / v^3``."""
    v = positive_float("design_speed", design_speed)
    return positive_float("j_max", j_max) / v**3


def _rng(seed: Any) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        return seed
    if isinstance(seed, np.random.SeedSequence):
        return np.random.default_rng(seed)
    if isinstance(seed, int | np.integer) and not isinstance(seed, bool) and seed >= 0:
        return np.random.default_rng(int(seed))
    raise RoadParameterError(
        f"seed must be an int >= 0, a numpy.random.Generator or a numpy.random.SeedSequence, "
        f"got {describe(seed)}",
        field="seed",
    )


def _direction(name: str, value: Any) -> float:
    if value == "left":
        return 1.0
    if value == "right":
        return -1.0
    raise RoadParameterError(f"{name} must be 'left' or 'right', got {describe(value)}", field=name)


class _Builder:
    """Appends linear curvature pieces ``(end arc length, end curvature)`` to a profile."""

    def __init__(self, kappa0: float) -> None:
        self.s = [0.0]
        self.kappa = [kappa0]

    @property
    def end(self) -> float:
        return self.s[-1]

    def add(self, length: float, kappa_end: float) -> None:
        if length > 0.0:
            self.s.append(self.s[-1] + length)
            self.kappa.append(kappa_end)

    def profile(self) -> CurvatureProfile:
        return CurvatureProfile(np.array(self.s), np.array(self.kappa))


class RoadOptions(TypedDict, total=False):
    """The keyword-only road options every generator takes; :class:`~roads.geometry.Road` holds
    their defaults and checks them."""

    x0: float
    y0: float
    heading0: float
    lane_width: float
    n_lanes: int
    name: str | None


#: The names of :class:`RoadOptions`.
ROAD_OPTIONS: tuple[str, ...] = tuple(RoadOptions.__annotations__)


def _road(profile: CurvatureProfile, generator: str, options: Mapping[str, Any]) -> Road:
    """The :class:`Road` on ``profile`` with the road ``options`` given to ``generator``; an
    unknown option is a one-line :class:`~roads.errors.UnknownParameterError` listing the
    generator's parameters."""
    reject_unknown_keys(
        f"road generator {generator!r}",
        options,
        generator_parameters(generator),
        what="parameter",
        error=UnknownParameterError,
    )
    return Road(profile, **options)


def straight(
    length: float = 200.0,
    **options: Unpack[RoadOptions],
) -> Road:
    """A straight road of ``length`` (m). Deterministic."""
    length = positive_float("length", length)
    profile = CurvatureProfile([0.0, length], [0.0, 0.0])
    return _road(profile, "straight", options)


def _curve_lengths(
    kappa: float, transition_length: float, angle: float | None, length: float | None
) -> float:
    """Length (m) of the circular part of a curve with two transitions of ``transition_length``."""
    if angle is not None and length is not None:
        raise RoadParameterError(
            f"give either angle or length, not both (got angle = {angle}, length = {length})",
            field="angle",
        )
    if length is not None:
        length = positive_float("length", length)
        arc_length = length - 2.0 * transition_length
        if arc_length < 0.0:
            raise RoadParameterError(
                f"length must be >= 2 * transition_length = {2.0 * transition_length:g} m, "
                f"got {length:g} m",
                field="length",
            )
        return arc_length
    angle = positive_float("angle", math.pi / 2 if angle is None else angle)
    arc_length = angle / kappa - transition_length
    if arc_length < -1e-12 * transition_length:
        raise RoadParameterError(
            f"angle must be >= transition_length / radius = {kappa * transition_length:g} rad "
            f"(the heading change of the two transitions), got {angle:g} rad",
            field="angle",
        )
    return max(arc_length, 0.0)


def arc(
    radius: float = 200.0,
    angle: float | None = None,
    *,
    length: float | None = None,
    direction: str = "left",
    transition_length: float = 0.0,
    lead_in: float = 0.0,
    lead_out: float = 0.0,
    **options: Unpack[RoadOptions],
) -> Road:
    """A circular curve of ``radius`` (m), optionally with clothoid transitions. Deterministic.

    Parameters
    ----------
    radius:
        Radius of the circular part (m), > 0.
    angle, length:
        Give at most one: ``angle`` is the total heading change of the curve (rad, > 0,
        transitions included); ``length`` is the total length of the curve (m, transitions
        included). Default: ``angle = pi / 2``.
    direction:
        ``'left'`` (positive curvature) or ``'right'``.
    transition_length:
        Length (m, >= 0) of each clothoid, entry (curvature 0 to ``1/radius``) and exit. Each
        transition turns by ``transition_length / (2 radius)``. 0 gives a pure arc.
    lead_in, lead_out:
        Straights (m, >= 0) before and after the curve. They need ``transition_length > 0``
        because the curvature is continuous inside a profile.
    """
    radius = positive_float("radius", radius)
    sign = _direction("direction", direction)
    lt = nonnegative_float("transition_length", transition_length)
    lead_in = nonnegative_float("lead_in", lead_in)
    lead_out = nonnegative_float("lead_out", lead_out)
    if lt == 0.0 and (lead_in > 0.0 or lead_out > 0.0):
        raise RoadParameterError(
            f"lead_in = {lead_in:g} m and lead_out = {lead_out:g} m need transition_length > 0: "
            "the curvature must be continuous inside a profile (the road already continues "
            "straight past both ends)",
            field="lead_in",
        )
    kappa = sign / radius
    arc_length = _curve_lengths(1.0 / radius, lt, angle, length)
    builder = _Builder(0.0 if lt > 0.0 else kappa)
    builder.add(lead_in, 0.0)
    builder.add(lt, kappa)
    builder.add(arc_length, kappa)
    builder.add(lt, 0.0)
    builder.add(lead_out, 0.0)
    return _road(builder.profile(), "arc", options)


def s_curve(
    radius: float = 200.0,
    angle: float = 0.5,
    *,
    transition_length: float = 80.0,
    between: float = 0.0,
    first: str = "left",
    lead_in: float = 0.0,
    lead_out: float = 0.0,
    **options: Unpack[RoadOptions],
) -> Road:
    """Two opposite curves of equal ``radius`` and ``angle``: the road ends parallel to its start.

    Curvature: clothoid 0 -> ``+-1/radius`` (``transition_length``), arc, reversal, arc, clothoid
    back to 0. With ``between = 0`` the reversal is one clothoid from ``+1/radius`` to
    ``-1/radius`` of length ``2 transition_length`` (the same curvature rate); otherwise it is a
    clothoid to 0, a straight of ``between`` m and a clothoid to the opposite curvature.
    Deterministic.

    Parameters
    ----------
    radius:
        Radius of both arcs (m), > 0.
    angle:
        Heading change of each curve (rad), transitions included; >= ``transition_length /
        radius``.
    transition_length:
        Length of each clothoid from 0 to ``1/radius`` (m), > 0. The defaults (200 m, 0.5 rad,
        80 m) respect the curvature-rate bound :func:`max_curvature_rate` at 20 m/s.
    between:
        Straight between the two curves (m), >= 0.
    first:
        Direction of the first curve, ``'left'`` or ``'right'``.
    lead_in, lead_out:
        Straights before and after (m), >= 0.
    """
    radius = positive_float("radius", radius)
    angle = positive_float("angle", angle)
    sign = _direction("first", first)
    lt = positive_float("transition_length", transition_length)
    between = nonnegative_float("between", between)
    lead_in = nonnegative_float("lead_in", lead_in)
    lead_out = nonnegative_float("lead_out", lead_out)
    kappa = sign / radius
    arc_length = _curve_lengths(1.0 / radius, lt, angle, None)
    builder = _Builder(0.0)
    builder.add(lead_in, 0.0)
    builder.add(lt, kappa)
    builder.add(arc_length, kappa)
    if between > 0.0:
        builder.add(lt, 0.0)
        builder.add(between, 0.0)
        builder.add(lt, -kappa)
    else:
        builder.add(2.0 * lt, -kappa)
    builder.add(arc_length, -kappa)
    builder.add(lt, 0.0)
    builder.add(lead_out, 0.0)
    return _road(builder.profile(), "s-curve", options)


def random_road(
    length: float,
    seed: SeedLike,
    design_speed: float = 20.0,
    *,
    e_max: float = DEFAULT_E_MAX,
    f_max: float = DEFAULT_F_MAX,
    j_max: float = DEFAULT_J_MAX,
    straight_length: tuple[float, float] = (30.0, 200.0),
    deflection: tuple[float, float] = (0.2, 1.2),
    radius_factor: tuple[float, float] = (1.0, 4.0),
    transition_factor: tuple[float, float] = (1.0, 1.5),
    **options: Unpack[RoadOptions],
) -> Road:
    """A random road of exactly ``length`` m: straights and clothoid-transitioned curves.

    With ``v = design_speed``, ``R_min = min_radius(v, e_max, f_max)`` and
    ``rate_max = max_curvature_rate(v, j_max)``, the road is built from ``s = 0`` by repeating:

    1. a straight of length ``~ Uniform(straight_length)`` (m);
    2. a curve, turning left or right with probability 1/2 each, of radius
       ``R = R_min * F`` with ``F`` log-uniform on ``radius_factor`` (so ``R >= R_min``);
       clothoid transitions of length ``L_t = T * (1/R) / rate_max`` with
       ``T ~ Uniform(transition_factor)`` (so ``|dkappa/ds| <= rate_max``); a circular part of
       length ``max(0, D R - L_t)`` where the target deflection ``D ~ Uniform(deflection)`` (rad):
       the curve turns by ``max(D, L_t / R)``.

    A curve is only added if it and a following straight of at least ``straight_length[0]`` fit
    before ``length``; otherwise the road is completed by a straight. So the road starts and ends
    with zero curvature (continuous with the straight continuations), ``max |kappa| <= 1/R_min``,
    ``max |dkappa/ds| <= rate_max`` and the last knot is exactly ``length``. A short road may have
    no curve. Draw order per step: straight length, direction, ``F``, ``T``, ``D``.

    Parameters
    ----------
    length:
        Road length (m), > 0.
    seed:
        int >= 0, ``numpy.random.Generator`` (used and advanced in place) or ``SeedSequence``.
        The same seed gives the same road.
    design_speed:
        ``v`` (m/s), > 0.
    e_max, f_max:
        Superelevation (>= 0) and side friction (> 0) factors of :func:`min_radius`.
    j_max:
        Rate of change of lateral acceleration (m/s^3), > 0, of :func:`max_curvature_rate`.
    straight_length:
        ``(lo, hi)`` m, ``0 < lo <= hi``.
    deflection:
        ``(lo, hi)`` rad, ``0 < lo <= hi <= pi``.
    radius_factor:
        ``(lo, hi)``, ``1 <= lo <= hi``.
    transition_factor:
        ``(lo, hi)``, ``1 <= lo <= hi``.
    """
    total = positive_float("length", length)
    rng = _rng(seed)
    r_min = min_radius(design_speed, e_max, f_max)
    rate_max = max_curvature_rate(design_speed, j_max)
    st_lo, st_hi = number_pair("straight_length", straight_length, minimum=0.0)
    de_lo, de_hi = number_pair("deflection", deflection, minimum=0.0, maximum=math.pi)
    rf_lo, rf_hi = number_pair("radius_factor", radius_factor, minimum=1.0, strict=False)
    tf_lo, tf_hi = number_pair("transition_factor", transition_factor, minimum=1.0, strict=False)

    builder = _Builder(0.0)
    while True:
        straight_len = rng.uniform(st_lo, st_hi)
        sign = 1.0 if rng.random() < 0.5 else -1.0
        radius = r_min * math.exp(rng.uniform(math.log(rf_lo), math.log(rf_hi)))
        lt = rng.uniform(tf_lo, tf_hi) / (radius * rate_max)
        arc_length = max(0.0, rng.uniform(de_lo, de_hi) * radius - lt)
        curve_end = builder.end + straight_len + 2.0 * lt + arc_length
        if curve_end + st_lo > total:
            break
        kappa = sign / radius
        builder.add(straight_len, 0.0)
        builder.add(lt, kappa)
        builder.add(arc_length, kappa)
        builder.add(lt, 0.0)
    # Final straight, ending exactly at ``length``.
    builder.s.append(total)
    builder.kappa.append(0.0)
    return _road(builder.profile(), "random", options)


#: Road generators by name (read-only).
ROAD_GENERATORS: Mapping[str, Callable[..., Road]] = MappingProxyType(
    {"straight": straight, "arc": arc, "s-curve": s_curve, "random": random_road}
)


def generator_name(name: object) -> str:
    """The name under which ``name`` is registered in :data:`ROAD_GENERATORS`, matched
    case-insensitively with ``_`` read as ``-`` (``'S_Curve'`` is ``'s-curve'``); else
    :class:`~roads.errors.UnknownGeneratorError` with the closest names."""
    if not isinstance(name, str):
        raise UnknownGeneratorError(
            f"road generator name must be a string, got {describe(name)}; "
            f"valid names are {sorted(ROAD_GENERATORS)}",
            field="generator",
        )
    key = name.strip().lower().replace("_", "-")
    if key not in ROAD_GENERATORS:
        raise UnknownGeneratorError(
            f"unknown road generator {name!r}{did_you_mean(key, ROAD_GENERATORS, n=2)}; valid "
            f"names are {sorted(ROAD_GENERATORS)}",
            field="generator",
        )
    return key


def generator_parameters(name: str) -> tuple[str, ...]:
    """The keyword parameters of the generator registered as ``name`` (:func:`generator_name`),
    its road options (:data:`ROAD_OPTIONS`) included and ``seed`` left out."""
    signature = inspect.signature(ROAD_GENERATORS[generator_name(name)]).parameters.values()
    own = [p.name for p in signature if p.kind is not p.VAR_KEYWORD and p.name != "seed"]
    return (*own, *ROAD_OPTIONS)


def takes_seed(name: str) -> bool:
    """Whether the generator registered as ``name`` (:func:`generator_name`) is random: it
    takes a ``seed`` and needs one."""
    return "seed" in inspect.signature(ROAD_GENERATORS[generator_name(name)]).parameters


def make_road(generator: str, /, seed: SeedLike | None = None, **params: Any) -> Road:
    """Build a road with the generator registered as ``generator`` in :data:`ROAD_GENERATORS`.

    Names are matched case-insensitively, with ``_`` read as ``-`` (``'s_curve'`` works).
    ``generator`` is positional-only, so every generator parameter, the road option ``name``
    included, can be given as a keyword. ``seed`` is passed to generators that take one
    (``'random'``, where it is required) and ignored by the deterministic ones. ``params`` are the
    generator's keyword parameters; unknown ones are rejected with the list of valid ones.
    """
    key = generator_name(generator)
    build = ROAD_GENERATORS[key]
    signature = inspect.signature(build)
    valid = generator_parameters(key)
    reject_unknown_keys(
        f"road generator {key!r}", params, valid, what="parameter", error=UnknownParameterError
    )
    if "seed" in signature.parameters:
        if seed is None:
            raise RoadParameterError(
                f"road generator {key!r} is random and needs seed (an int >= 0 or a "
                "numpy.random.Generator), got None",
                field="seed",
            )
        params = {**params, "seed": seed}
    missing = [
        p.name
        for p in signature.parameters.values()
        if p.default is p.empty and p.kind is not p.VAR_KEYWORD and p.name not in params
    ]
    if missing:
        raise RoadParameterError(
            f"road generator {key!r} needs parameter(s) {missing}; valid parameters are "
            f"{list(valid)}",
            field=missing[0],
        )
    return build(**params)
