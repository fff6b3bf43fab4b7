"""Named lane-keeping scenarios: a road, a speed, an input bound, an initial state and a driver.

Where the preview matters is a question of physics. On a slow drift to the edge the lateral
speed is tiny when the bound is reached, and every filter intervenes at the same moment. The
preview pays when the car approaches the edge with speed, or when the road ahead will help (a
reversal that brings the car back) or hurt (a curve that pushes it out), and when the input
bound is tight: the standard CBF then budgets for the worst lateral force the state bounds
allow (``F0_max``), the Prev-CBF for the road it sees.

:data:`SCENARIOS` (``prevlane lane-keeping --scenario NAME``):

``curve-entry``
    A straight, a 30 m clothoid into a 120 m radius left curve (0.8 rad) and out, at 25 m/s
    (5.2 m/s^2 in the curve), steering bound 0.14 rad, the LQR. The soft LQR drifts to the
    outside on entry. The main job: the standard CBF's ``a_max`` is small at this bound, so it
    brakes the lateral motion early and long; the Prev-CBF acts close to the latest rescue time.
``s-curve-reversal``
    A 100 m radius S-curve (0.5 rad each way, 30 m clothoids, one reversal clothoid) at 22 m/s,
    0.14 rad, the LQR: the car leaves the first curve on its outside just as the reversal
    starts.
``drift-to-edge``
    A gentle 150 m radius curve at 20 m/s, 0.14 rad; the driver holds the wheel from 3 s to
    5 s (:class:`controllers.drivers.InattentiveDriver`) on the curve entry: the
    lane-departure-warning case. The car drifts slowly out, and the filters act alike.
``straight``
    A 300 m straight at 20 m/s, 0.14 rad, starting 0.4 m off centre with a driver who reacts
    0.25 s late (:class:`controllers.drivers.DelayedDriver`): a control case, where the filters
    have (almost) nothing to do.

Each scenario runs the filters ``none standard prev mpc`` by default.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from prevlane._validation import did_you_mean
from prevlane.errors import ConfigurationError

__all__ = ["SCENARIOS", "SCENARIO_FILTERS", "Scenario", "get_scenario"]

#: Compositions of a scenario run (the MPC safety filter is the optimal reference).
SCENARIO_FILTERS = ("none", "standard", "prev", "mpc")


@dataclass(frozen=True)
class Scenario:
    """A named setting of :class:`~experiments.lane_keeping.LaneKeepingExperiment`: road
    (generator and parameters), ``v0`` (m/s), ``u_max_values`` (rad), ``initial_state``
    ``[y, nu, psi, r]`` (None: zeros), ``legacy_driver`` and ``legacy_seed``."""

    name: str
    description: str
    road: str
    road_params: Mapping[str, Any]
    v0: float
    u_max_values: tuple[float, ...]
    legacy_driver: str = "lqr"
    legacy_seed: int | None = None
    initial_state: tuple[float, float, float, float] | None = None
    filters: tuple[str, ...] = field(default=SCENARIO_FILTERS)

    def experiment_kwargs(self) -> dict[str, Any]:
        """The experiment's keyword arguments (fields of ``LaneKeepingExperiment``)."""
        kwargs: dict[str, Any] = {
            "road": self.road,
            "road_params": dict(self.road_params),
            "v0": self.v0,
            "u_max_values": self.u_max_values,
            "filters": self.filters,
            "legacy_driver": self.legacy_driver,
        }
        if self.legacy_seed is not None:
            kwargs["legacy_seed"] = self.legacy_seed
        if self.initial_state is not None:
            kwargs["initial_state"] = self.initial_state
        return kwargs

    def experiment(self, **overrides: Any) -> Any:
        """The :class:`~experiments.lane_keeping.LaneKeepingExperiment` of this scenario, with
        ``overrides`` (experiment fields) replacing its values. A road given in ``overrides``
        (``road`` or ``road_file``) replaces the scenario's road and its parameters."""
        from prevlane.experiments.lane_keeping import LaneKeepingExperiment

        kwargs = self.experiment_kwargs()
        if any(k in overrides for k in ("road", "road_file")):
            kwargs.pop("road")
            kwargs.pop("road_params")
        kwargs.update(overrides)
        return LaneKeepingExperiment(**kwargs)


SCENARIOS: Mapping[str, Scenario] = {
    s.name: s
    for s in (
        Scenario(
            "curve-entry",
            "curve entry at speed: 120 m radius at 25 m/s, 0.14 rad, LQR",
            "arc",
            {
                "radius": 120.0,
                "angle": 0.8,
                "transition_length": 30.0,
                "lead_in": 60.0,
                "lead_out": 60.0,
            },
            25.0,
            (0.14,),
        ),
        Scenario(
            "s-curve-reversal",
            "S-curve reversal: 100 m radius at 22 m/s, 0.14 rad, LQR",
            "s-curve",
            {
                "radius": 100.0,
                "angle": 0.5,
                "transition_length": 30.0,
                "lead_in": 40.0,
                "lead_out": 80.0,
            },
            22.0,
            (0.14,),
        ),
        Scenario(
            "drift-to-edge",
            "drift to the edge: the driver holds the wheel 3-5 s entering a 150 m curve at "
            "20 m/s, 0.14 rad",
            "arc",
            {
                "radius": 150.0,
                "angle": 0.8,
                "transition_length": 30.0,
                "lead_in": 60.0,
                "lead_out": 60.0,
            },
            20.0,
            (0.14,),
            legacy_driver="hold",
        ),
        Scenario(
            "straight",
            "straight: 0.4 m off centre, a driver 0.25 s late, 20 m/s, 0.14 rad",
            "straight",
            {"length": 300.0},
            20.0,
            (0.14,),
            legacy_driver="delayed",
            initial_state=(0.4, 0.0, 0.0, 0.0),
        ),
    )
}


def get_scenario(name: Any, key: str = "--scenario") -> Scenario:
    """The scenario ``name`` of :data:`SCENARIOS`; a :class:`ConfigurationError` naming
    ``key``, the value and the choices otherwise."""
    if not isinstance(name, str) or name not in SCENARIOS:
        raise ConfigurationError(
            f"{key} must be one of {', '.join(SCENARIOS)}, got {name!r}"
            f"{did_you_mean(name, SCENARIOS)}",
            field=key,
        )
    return SCENARIOS[name]
