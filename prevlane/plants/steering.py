"""The steering actuator of the CommonRoad vehicle plant: a first-order servo with rate and angle
limits that turns a commanded steering angle into the steering rate the vehicle models take.

The lane-keeping filter commands the front-wheel steering angle ``c`` (rad), held over each
control period. The CommonRoad models (:mod:`prevlane.plants.vehicle`) take the steering *rate*
``v_delta`` (rad/s) as their input and carry the angle ``delta`` (rad) as a state. The servo is

    v_delta = sat_[v_min, v_max]( (sat_[delta_min, delta_max](c) - delta) / T )        (S1)

a first-order lag of time constant ``T`` (s) towards the command clipped to the angle limits,
whose rate is then clipped to the parameter set's rate limits (``steering.v_min``,
``steering.v_max``, rad/s). The model applies the same limits again (its
``steering_constraints``), so (S1) never asks it for what it would refuse.

Lag as an input delay
---------------------
While the rate limit is not active, (S1) is ``delta(s) = c(s) / (T s + 1)``. For frequencies
``omega << 1/T`` its phase ``-atan(omega T)`` is ``-omega T`` to first order, the phase of a pure
delay of ``T``: the servo acts as an input delay of about ``T`` (s), and a step of the command
settles to 5 % after ``3 T``. While the rate limit is active the angle moves at ``v_max`` and a
command step ``Delta c`` (rad) arrives only after ``|Delta c| / v_max`` (s), a delay that grows
with the step. The filter's linear model has neither: it assumes the commanded angle is the
wheel angle at once, so both effects are model error, measured by
:mod:`prevlane.experiments.vehicle_study`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from prevlane._validation import finite_float, positive_float
from prevlane.errors import ConfigurationError

__all__ = ["DEFAULT_SERVO_TIME_CONSTANT", "SteeringServo"]

#: Default time constant ``T`` (s) of the steering servo (S1): an electric power-steering
#: position loop of about 3 Hz bandwidth (``1 / (2 pi T)``).
DEFAULT_SERVO_TIME_CONSTANT = 0.05


@dataclass(frozen=True)
class SteeringServo:
    """The steering servo (S1): time constant and the parameter set's steering limits.

    Attributes
    ----------
    time_constant : ``T`` (s), > 0.
    rate_min, rate_max : steering-rate limits ``v_min < 0 < v_max`` (rad/s).
    angle_min, angle_max : steering-angle limits ``delta_min < 0 < delta_max`` (rad).

    Bad values raise :class:`~prevlane.errors.ConfigurationError` naming the field.
    """

    time_constant: float = DEFAULT_SERVO_TIME_CONSTANT
    rate_min: float = -0.4
    rate_max: float = 0.4
    angle_min: float = -1.066
    angle_max: float = 1.066

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "time_constant", positive_float("servo_time_constant", self.time_constant))
        for low, high in (("rate_min", "rate_max"), ("angle_min", "angle_max")):
            lo = finite_float(f"SteeringServo.{low}", getattr(self, low))
            hi = finite_float(f"SteeringServo.{high}", getattr(self, high))
            if not lo < 0.0 < hi:
                raise ConfigurationError(
                    f"SteeringServo.{low} and .{high} must satisfy {low} < 0 < {high}, got "
                    f"{lo} and {hi}",
                    field=f"SteeringServo.{low}",
                )
            set_(self, low, lo)
            set_(self, high, hi)

    @classmethod
    def from_parameters(cls, steering: Any, time_constant: Any) -> SteeringServo:
        """The servo of a CommonRoad parameter set's ``steering`` limits (``min``, ``max``,
        ``v_min``, ``v_max``) with the time constant ``time_constant`` (s)."""
        return cls(
            time_constant=time_constant,
            rate_min=steering.v_min,
            rate_max=steering.v_max,
            angle_min=steering.min,
            angle_max=steering.max,
        )

    def rate(self, angle: float, command: float) -> float:
        """Steering rate (rad/s) of (S1) at the wheel angle ``angle`` (rad) for the held
        ``command`` (rad)."""
        target = min(max(command, self.angle_min), self.angle_max)
        rate = (target - angle) / self.time_constant
        return min(max(rate, self.rate_min), self.rate_max)
