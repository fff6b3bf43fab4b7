"""The filter's linear model identified from a CommonRoad parameter set, against independent
linearisations of the package's own models (finite differences), and the plant's input checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from vehiclemodels.utils.tire_model import formula_lateral
from vehiclemodels.vehicle_dynamics_st import vehicle_dynamics_st

from prevlane.errors import ConfigurationError
from prevlane.plants.identify import axle_loads, identified_params
from prevlane.plants.vehicle import VehicleModel, check_friction, vehicle_parameters

STEP = 1e-6  # central-difference step in beta (rad), r (rad/s) and delta (rad)


def _st_jacobian(parameters, v0: float) -> np.ndarray:
    """d(state')/d(state) of vehicle_dynamics_st at straight driving (central differences)."""
    x0 = np.array([0.0, 0.0, 0.0, v0, 0.0, 0.0, 0.0])
    jac = np.zeros((7, 7))
    for j in range(7):
        e = np.zeros(7)
        e[j] = STEP
        hi = np.array(vehicle_dynamics_st(list(x0 + e), [0.0, 0.0], parameters))
        lo = np.array(vehicle_dynamics_st(list(x0 - e), [0.0, 0.0], parameters))
        jac[:, j] = (hi - lo) / (2 * STEP)
    return jac


@pytest.mark.parametrize("vehicle", [1, 2, 3])
@pytest.mark.parametrize("v0", [10.0, 20.0, 30.0])
def test_identified_model_is_the_st_linearisation(vehicle: int, v0: float) -> None:
    parameters = vehicle_parameters(vehicle)
    p = identified_params(parameters, v0)
    J = _st_jacobian(parameters, v0)
    # st state indices: 1 s_y, 2 delta, 4 Psi, 5 Psi', 6 beta; nu = v0 beta on a road along x
    SY, DELTA, PSI, R, BETA = 1, 2, 4, 5, 6
    lin = np.zeros((4, 4))
    lin[0, 1] = J[SY, BETA] / v0
    lin[0, 2] = J[SY, PSI]
    lin[1, 1] = J[BETA, BETA]
    lin[1, 3] = v0 * J[BETA, R]
    lin[2, 3] = J[PSI, R]
    lin[3, 1] = J[R, BETA] / v0
    lin[3, 3] = J[R, R]
    b = np.array([0.0, v0 * J[BETA, DELTA], 0.0, J[R, DELTA]])
    np.testing.assert_allclose(lin, p.A, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(b, p.B[:, 0], rtol=1e-6, atol=1e-9)
    # the entries the model does not couple are zero in both
    assert J[BETA, PSI] == 0.0 and J[R, PSI] == 0.0


@pytest.mark.parametrize("vehicle", [1, 2, 3])
def test_cornering_stiffness_is_the_pacejka_slope_at_zero_slip(vehicle: int) -> None:
    parameters = vehicle_parameters(vehicle)
    p = identified_params(parameters, 20.0)
    for load, stiffness in zip(axle_loads(parameters), (p.Cf, p.Cr), strict=True):
        h = 1e-7
        slope = (
            formula_lateral(h, 0.0, load, parameters.tire)[0]
            - formula_lateral(-h, 0.0, load, parameters.tire)[0]
        ) / (2 * h)
        # the package's slip angle is (beta + a r / v) - delta: the force is -slope * alpha
        assert -slope == pytest.approx(stiffness, rel=1e-6)


def test_friction_scales_the_peak_not_the_slope() -> None:
    dry, wet = vehicle_parameters(2, 1.0), vehicle_parameters(2, 0.6)
    assert identified_params(dry, 20.0) == identified_params(wet, 20.0)
    load = axle_loads(dry)[0]
    slip = np.linspace(0.0, 0.3, 301)
    peak_dry = max(abs(formula_lateral(a, 0.0, load, dry.tire)[0]) for a in slip)
    peak_wet = max(abs(formula_lateral(a, 0.0, load, wet.tire)[0]) for a in slip)
    assert peak_wet / peak_dry == pytest.approx(0.6, rel=1e-3)
    assert VehicleModel(friction=0.6).slip_limit == pytest.approx(
        0.6 * VehicleModel().slip_limit, rel=1e-12
    )
    # the package's own parameter object is left unscaled
    assert vehicle_parameters(2).tire.p_dy1 == dry.tire.p_dy1


@pytest.mark.parametrize(
    ("kwargs", "field", "fragment"),
    [
        ({"model": "sd"}, "plant", "did you mean"),
        ({"model": "ks"}, "plant", "st, std, mb"),
        ({"model": 1}, "plant", "got 1"),
        ({"vehicle": 4}, "vehicle", "got 4"),
        ({"vehicle": 2.0}, "vehicle", "integer"),
        ({"vehicle": True}, "vehicle", "integer"),
        ({"friction": 0}, "friction", "> 0"),
        ({"friction": -0.5}, "friction", "> 0"),
        ({"friction": math.nan}, "friction", "finite"),
        ({"friction": True}, "friction", "bool"),
        ({"friction": "1"}, "friction", "str"),
        ({"friction": 2.5}, "friction", "(0, 2]"),
        ({"servo_time_constant": 0.0}, "servo_time_constant", "> 0"),
        ({"speed_gain": -1.0}, "speed_gain", "> 0"),
        ({"steering_rate_limit": 0.0}, "steering_rate_limit", "> 0 (rad/s)"),
    ],
)
def test_bad_vehicle_values_name_the_field(kwargs: dict, field: str, fragment: str) -> None:
    with pytest.raises(ConfigurationError) as info:
        VehicleModel(**kwargs)
    message = str(info.value)
    assert info.value.field == field
    assert message.startswith(field) and "\n" not in message
    assert fragment in message


def test_numpy_numbers_are_accepted() -> None:
    model = VehicleModel(vehicle=np.int64(1), friction=np.float32(0.6))
    assert model.vehicle == 1 and type(model.vehicle) is int
    assert model.friction == 0.6
    assert check_friction(np.float64(1.0)) == 1.0
