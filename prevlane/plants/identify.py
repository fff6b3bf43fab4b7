"""The filter's linear bicycle model identified from a CommonRoad parameter set.

The CommonRoad single-track models (:mod:`prevlane.plants.vehicle`) share the vehicle's mass
``m`` (kg), yaw inertia ``I_z`` (kg m^2), the distances ``a``, ``b`` (m) from the centre of mass
to the front and rear axles and the Pacejka lateral coefficients of their tyres. Their lateral
tyre force per axle is, in the linear range (small slip angle ``alpha``, no camber, no
longitudinal slip),

    F_y = K_y alpha,   K_y = -p_ky1 F_z                                                  (I1)

(``formula_lateral`` of the package: ``K_y = F_z p_ky1``; its slip angle has the opposite sign,
hence the minus) with the static axle loads of the single-track model, all mass on the axles,

    F_zf = m g b / (a + b),   F_zr = m g a / (a + b),   g = 9.81 m/s^2.                  (I2)

The ``st`` model's tyre is exactly (I1) (``mu C_S = -p_ky1``, so its force is
``mu C_S F_z alpha``), ``std``'s Pacejka curve has slope (I1) at ``alpha = 0``, and the
``mb`` model's four tyres sum to (I1) per axle (its loads differ from (I2) only by how the
unsprung masses are split). So the linear bicycle of :mod:`prevlane.plants.bicycle` with

    M = m,  Iz = I_z,  a = a,  b = b,  Cf = K_y(F_zf),  Cr = K_y(F_zr)                  (I3)

is the linearisation of the ``st`` model at straight driving, speed ``v0``, ``beta = 0``, with
``nu = v0 beta`` (``tests/test_vehicle_identify.py`` checks it against finite differences of
``vehicle_dynamics_st``). Friction does not enter (I3): scaling it scales the tyre's peak, not
its slope (:func:`prevlane.plants.vehicle.vehicle_parameters`).
"""

from __future__ import annotations

from typing import Any

from prevlane.plants.bicycle import DEFAULT_Y_MAX, BicycleParams

__all__ = ["GRAVITY", "axle_loads", "cornering_stiffnesses", "identified_params"]

#: Gravity (m/s^2), the value the CommonRoad models use.
GRAVITY = 9.81


def axle_loads(parameters: Any) -> tuple[float, float]:
    """Static axle loads ``(F_zf, F_zr)`` (N) of (I2) for a CommonRoad parameter set."""
    m, a, b = parameters.m, parameters.a, parameters.b
    return m * GRAVITY * b / (a + b), m * GRAVITY * a / (a + b)


def cornering_stiffnesses(parameters: Any) -> tuple[float, float]:
    """Front and rear cornering stiffnesses ``(Cf, Cr)`` (N/rad) of (I1) at the loads (I2)."""
    front, rear = axle_loads(parameters)
    k = -parameters.tire.p_ky1
    return k * front, k * rear


def identified_params(parameters: Any, v0: float, y_max: float = DEFAULT_Y_MAX) -> BicycleParams:
    """The linear bicycle (I3) of a CommonRoad parameter set at speed ``v0`` (m/s) with the band
    ``|y| <= y_max`` (m), as a checked :class:`~prevlane.plants.bicycle.BicycleParams`."""
    cf, cr = cornering_stiffnesses(parameters)
    return BicycleParams(
        M=parameters.m,
        Iz=parameters.I_z,
        a=parameters.a,
        b=parameters.b,
        Cf=cf,
        Cr=cr,
        v0=v0,
        y_max=y_max,
    )
