"""The paper's Section IV-B: lane keeping with road-curvature preview on generated roads.

The ego car drives a road at constant speed ``v0`` from ``s = 0`` with the lateral bicycle model
of :mod:`prevlane.plants.bicycle`, starting on the centre line (``x0 = 0``; ``initial_state``
otherwise). The previewable
disturbance is the desired yaw rate ``d(t) = r_d(t) = v0 * kappa(v0 t)`` (rad/s); the preview
covers ``[t, t + T_p]``, i.e. the road from ``s_ego`` to ``s_ego + v0 T_p``. For each input bound
``u_max`` and each composition (:mod:`controllers.compositions`: ``none``, ``standard``,
``prev``, ``prev-ct``, ``mpc``) one run gives one record: the metrics of docs/metrics.md plus the
parameters, and the latest rescue time ``t*`` of the LQR alone at that bound with each filter's
margin before it, and how long before the run left the band the early departure warning first
fired (:meth:`LaneKeepingExperiment.run_one`).

Defaults (ours; the paper gives no road, speed or weights)
----------------------------------------------------------
- ``v0 = 20 m/s`` (72 km/h), ``y_max = 0.6 m``, control period ``dt = 10 ms``
  (:data:`prevlane.sim.DEFAULT_DT`), preview ``T_p = 3 s`` sampled every 10 ms (60 m of road
  ahead), ``alpha(h) = 10 h``.
- Road: an S-curve (``make_road('s-curve', radius=80, angle=1.0, transition_length=40,
  lead_in=40, lead_out=100)``): 40 m straight, clothoid to 1/80 1/m over 40 m, left arc,
  reversal clothoid over 80 m, right arc, clothoid out, 100 m straight; 380 m, 19 s at 20 m/s;
  lateral acceleration ``v0^2 / R = 5 m/s^2`` in the arcs.
- LQR weights ``Q = diag(1, 0, 0.1, 0)``, ``R = 200`` (:mod:`controllers.lqr`): soft, so with
  the yaw-rate feedforward alone the car drifts to the outside of each arc; it leaves the band
  ``|y| <= 0.6 m`` (max ``|y|`` about 0.87 m) without a filter.
- ``f0_bound = "state-bounds"`` with ``nu_max``, ``r_max`` from the LQR-alone run (see
  :mod:`controllers.f0_bound`). On the default road this makes the standard CBF infeasible at
  ``u_max = 0.1`` (as in the paper) and feasible at 0.18 and 0.5; with ``"trajectory"`` it is
  feasible at all three.
- ``duration``: the time to drive the road at ``v0`` (``length / v0``), capped at
  :data:`MAX_DURATION`.

Other generators get the parameters of :data:`ROAD_DEFAULTS` unless ``road_params`` is given
(then exactly those are passed to :func:`roads.make_road`).

What the filter knows (issue 12, ``docs/limited_preview.md``)
-------------------------------------------------------------
By default the Prev-CBF knows the curvature exactly for ``preview_horizon`` and the steering acts
at once. Three settings, each None (not given) by default, model a real car:

- ``curvature_bound`` ``K`` (1/m): ``|kappa| <= K`` everywhere, so beyond the preview
  ``r_d in v0 [-K, K]``; the road must respect it (checked).
- ``preview_error`` ``(E0, E1)`` (1/m and 1/m per second of look-ahead; needs
  ``curvature_bound``): the previewed curvature at look-ahead ``sigma`` is off by at most
  ``E0 + E1 sigma``, with ``E0 + E1 preview_horizon <= K``. The legacy controller and the
  filters see one seeded realisation inside the band
  (:class:`prevlane.preview_error.PreviewErrorSchedule`, seed ``preview_error_seed``, default
  0); the plant drives the true road.
- ``input_delay`` ``tau_d`` (s, a whole multiple of ``dt``): every run's steering acts
  ``tau_d`` after it is chosen (zeros before the start), whatever the filter; ``prev`` then
  predicts from ``t + tau_d`` under the inputs in flight (with ``curvature_bound``, required).

Given any of them, ``prev`` is :class:`prevlane.limited.LimitedPreviewCBF` with
``disturbance_bounds = v0 (-K, K)``, ``preview_error = v0 (E0, E1)`` (rad/s, rad/s^2) and the
delay; the other compositions are unchanged (they know neither the bound nor the delay).

Allowed speeds: ``v0 >= V0_MIN`` (1 m/s). The linear bicycle model divides by ``v0``: its tyre
slip angles are ``(nu + a r) / v0`` and ``(nu - b r) / v0``, linearised for slip angles of a few
degrees, so it needs lateral velocities small against ``v0``; at walking pace a lateral velocity
of a few cm/s already leaves that range (the slow, slipless regime is the kinematic model's), and
as ``v0 -> 0`` the model is singular.

Input bound: a curve of curvature ``kappa`` needs the steady-state steering angle of
:func:`steady_state_on_curve` to be driven on the centre line. When the road's sharpest curve needs
more than ``u_max``, no controller can follow it within the bound: running the experiment warns
(:class:`BeyondInputBoundWarning`, once per :meth:`~LaneKeepingExperiment.run` or
:meth:`~LaneKeepingExperiment.run_one`) and marks the records (``steering_demand``,
``beyond_input_bound``).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from prevlane.controllers.compositions import Composition, check_composition_name
from prevlane.controllers.drivers import check_driver_name, make_driver
from prevlane.controllers.f0_bound import (
    DEFAULT_F0_BOUND,
    a_max_from_f0,
    f0_state_bound,
    parse_f0_bound,
)
from prevlane.controllers.knowledge import KNOWLEDGE_KEYS, LaneKnowledge
from prevlane.controllers.lqr import LaneKeepingLQR, LqrWeights, lane_keeping_lqr
from prevlane.experiments.metrics import empty_metrics, first_time, trajectory_metrics
from prevlane.experiments.records import run_pairs
from prevlane.roads import ROAD_GENERATORS, Road, RoadSource
from prevlane.roads.defaults import DEFAULT_ROAD, MAX_DURATION, ROAD_DEFAULTS, drive_time
from prevlane.roads.generators import takes_seed
from prevlane.roads.preview import RoadCurvatureSignal

from prevlane import rescue
from prevlane._validation import (
    bounds,
    finite_float,
    names,
    nonnegative_float,
    positive_float,
    reject_unknown_keys,
)
from prevlane.classk import DEFAULT_GAMMA
from prevlane.errors import ConfigurationError, ShapeError
from prevlane.factory import make_filter
from prevlane.plants import bicycle
from prevlane.plants.bicycle import DEFAULT_V0, BicycleParams, LateralState
from prevlane.preview import DEFAULT_PREVIEW_HORIZON, DEFAULT_PREVIEW_STEP
from prevlane.sim import DEFAULT_DT, SimulationConfig, Trajectory, simulate, simulate_batch
from prevlane.system import LinearSystem

__all__ = [
    "DEFAULT_FILTERS",
    "DEFAULT_ROAD",
    "DEPARTURE_TOL",
    "FILTERS",
    "MAX_DURATION",
    "PAPER_U_MAX",
    "ROAD_DEFAULTS",
    "V0_MIN",
    "BeyondInputBoundWarning",
    "LaneKeepingExperiment",
    "RoadCurvatureSignal",
    "steady_state_on_curve",
]

#: Every composition name (:data:`controllers.compositions.COMPOSITIONS`).
FILTERS = ("none", "standard", "prev", "prev-ct", "mpc")
#: The compositions run by default (the paper's three).
DEFAULT_FILTERS = ("none", "standard", "prev")
#: The input bounds (rad) of the paper's Fig. 3.
PAPER_U_MAX = (0.1, 0.18, 0.5)

#: ``departure_time`` is the first time ``|y| > y_max + DEPARTURE_TOL`` (m): unlike the metric
#: ``first_violation_time`` (``|y| > y_max``) it ignores rounding at the edge (a filter holding
#: the car at ``y_max`` may read ``y_max + 1e-16``).
DEPARTURE_TOL = 1e-6
#: Lowest speed (m/s) of the linear bicycle model (see the module docstring).
V0_MIN = 1.0


class BeyondInputBoundWarning(UserWarning):
    """The road has a curve that needs more steady-state steering than ``u_max`` allows."""


def steady_state_on_curve(params: BicycleParams, kappa: float) -> tuple[np.ndarray, float]:
    """The state ``x`` (4,) and steering angle ``u`` (rad) that hold the linear bicycle on a curve
    of constant curvature ``kappa`` (1/m, > 0 to the left) at ``params.v0`` with ``y = 0``.

    Solves ``A x + B u + Bd d = 0`` with ``d = r_d = v0 kappa`` and ``C x = 0`` (n + 1 equations
    in ``x`` and ``u``) from the model's matrices.
    """
    kappa = finite_float("kappa", kappa)
    n = len(LateralState)
    lhs = np.zeros((n + 1, n + 1))
    lhs[:n, :n] = params.A
    lhs[:n, n:] = params.B
    lhs[n, :n] = params.C[0]
    rhs = np.zeros(n + 1)
    rhs[:n] = -params.Bd[:, 0] * params.v0 * kappa
    solution = np.linalg.solve(lhs, rhs)
    return solution[:n], float(solution[n])


@dataclass(frozen=True)
class LaneKeepingExperiment:
    """Parameters of the lane-keeping comparison (SI units; see the module docstring).

    Road (a :class:`roads.RoadSource`, shared with the environment's configuration): ``road``
    (generator name of :data:`roads.ROAD_GENERATORS`; None: :data:`DEFAULT_ROAD`) with
    ``road_seed`` (random roads only) and ``road_params`` (None: :data:`ROAD_DEFAULTS`), or
    ``road_file`` (a JSON road file; then ``road``, ``road_seed`` and ``road_params`` must be
    left unset). ``u_max_values``: steering bounds (rad). ``filters``: composition names.
    ``alpha``: gain of ``alpha(h) = gamma h`` (1/s). ``dt``: control period (s). ``duration``:
    simulated time (s), None: ``min(road.length / v0, MAX_DURATION)``. ``preview_horizon``,
    ``preview_step`` (s). ``lqr``: :class:`~controllers.lqr.LqrWeights`. ``f0_bound``:
    ``"state-bounds"``, ``"trajectory"`` or ``F0_max`` in N (:mod:`controllers.f0_bound`);
    ``nu_max`` (m/s), ``r_max`` (rad/s): the state bounds of ``"state-bounds"`` (None: the
    largest ``|nu|``, ``|r|`` of the LQR-alone run on the road). ``curvature_bound`` (1/m),
    ``preview_error`` (``E0`` or ``(E0, E1)``: 1/m, 1/m per s), ``preview_error_seed`` (an int
    >= 0, only with ``preview_error``; None: 0) and ``input_delay`` (s): what the filter knows
    (module docstring), None: not given. ``rescue_time``: compute the latest rescue time and
    the early warning's lead (:meth:`run_one`; feasibility LPs, often the costliest part of a
    record); False leaves them None.
    ``legacy_driver``: the legacy driver, ``"lqr"`` (default) or a driver of
    :mod:`controllers.drivers` built on the LQR (``"hold"``, ``"pure-pursuit"``,
    ``"delayed"``), with ``legacy_seed`` (an int >= 0, ``hold`` and ``delayed`` only; None: their
    fixed defaults) drawing its timing. ``initial_state``: ``[y, nu, psi, r]`` at the start of
    every run (m, m/s, rad, rad/s; None: zeros).

    Every parameter is checked once, at construction (before any run), here or by what it
    builds; a bad one raises :class:`~prevlane.errors.ConfigurationError` naming it: the road
    keys by :class:`roads.RoadSource` and the generator; ``v0 >= V0_MIN``; ``dt``,
    ``duration``, ``preview_horizon``, ``preview_step`` as :class:`prevlane.sim.SimulationConfig`
    (finite and > 0, the step dividing the horizon, the horizon exceeding ``dt``, the duration at
    least ``dt``); ``road_seed`` only for a random road; ``lqr`` must give a stabilising gain
    (:func:`~controllers.lqr.lane_keeping_lqr`). A road whose sharpest curve needs more steering
    than some ``u_max`` is not an error: running it gives a :class:`BeyondInputBoundWarning`
    (building it does not, so a sweep spec loads quietly).
    """

    road: str | None = None
    road_seed: int | None = None
    road_params: Mapping[str, Any] | None = None
    road_file: str | None = None
    v0: float = DEFAULT_V0
    u_max_values: tuple[float, ...] = PAPER_U_MAX
    filters: tuple[str, ...] = DEFAULT_FILTERS
    alpha: float = DEFAULT_GAMMA
    dt: float = DEFAULT_DT
    duration: float | None = None
    preview_horizon: float = DEFAULT_PREVIEW_HORIZON
    preview_step: float = DEFAULT_PREVIEW_STEP
    lqr: LqrWeights = field(default_factory=LqrWeights)
    f0_bound: str | float = DEFAULT_F0_BOUND
    nu_max: float | None = None
    r_max: float | None = None
    curvature_bound: float | None = None
    preview_error: tuple[float, float] | None = None
    preview_error_seed: int | None = None
    input_delay: float | None = None
    rescue_time: bool = True
    legacy_driver: str = "lqr"
    legacy_seed: int | None = None
    initial_state: tuple[float, float, float, float] | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if isinstance(self.road, Road):
            raise ConfigurationError(
                "road must be a generator name; give a Road as a road file (roads.save_road), so "
                "that the records can name it",
                field="road",
            )
        source = RoadSource(self.road, self.road_seed, self.road_params, self.road_file)
        if source.road_seed is not None and not source.random:
            raise ConfigurationError(
                f"road_seed ({source.road_seed!r}) does not apply to road {source.road!r}, which "
                f"is not random; leave road_seed unset (random roads: "
                f"{[n for n in ROAD_GENERATORS if takes_seed(n)]})",
                field="road_seed",
            )
        set_(self, "_road_source", source)
        for name in ("road", "road_seed", "road_params", "road_file"):
            set_(self, name, getattr(source, name))
        v0 = positive_float("v0", self.v0)
        if v0 < V0_MIN:
            raise ConfigurationError(
                f"v0 must be >= {V0_MIN:g} m/s for the linear bicycle model (its slip angles "
                f"divide by v0), got {v0:g} m/s",
                field="v0",
            )
        set_(self, "v0", v0)
        values = bounds("u_max_values", self.u_max_values, "u_max", "steering bounds > 0 (rad)")
        set_(self, "u_max_values", values)
        set_(self, "filters", names("filters", self.filters, FILTERS, check_composition_name))
        set_(self, "alpha", positive_float("alpha", self.alpha))
        if not isinstance(self.rescue_time, bool):
            raise ConfigurationError(
                f"rescue_time must be true or false, got {self.rescue_time!r}",
                field="rescue_time",
            )
        if not isinstance(self.lqr, LqrWeights):
            raise ConfigurationError(f"lqr must be an LqrWeights, got {self.lqr!r}", field="lqr")
        set_(self, "f0_bound", parse_f0_bound(self.f0_bound))
        for name, unit in (("nu_max", "m/s"), ("r_max", "rad/s")):
            if getattr(self, name) is not None:
                set_(
                    self,
                    name,
                    nonnegative_float(name, getattr(self, name), unit=unit, or_none=True),
                )
        # Build what checks the other parameters, so that they are reported at construction: the
        # road (its generator checks road_params), the LQR gain and the timing (SimulationConfig).
        _ = self.road_geometry
        _ = self.gain
        timing = self.config()
        for name in ("dt", "preview_horizon", "preview_step"):
            set_(self, name, getattr(timing, name))
        if self.duration is not None:
            set_(self, "duration", timing.duration)
        self._check_knowledge()
        self._check_legacy()

    def _check_legacy(self) -> None:
        """Check ``legacy_driver``, ``legacy_seed`` and ``initial_state`` (the driver is built,
        so its own parameters are checked: the pure-pursuit look-ahead against the preview)."""
        if self.initial_state is not None:
            given = self.initial_state
            if isinstance(given, str) or not hasattr(given, "__len__") or len(given) != 4:
                raise ShapeError(
                    f"initial_state must be 4 numbers [y, nu, psi, r], got {given!r}",
                    field="initial_state",
                )
            values = tuple(finite_float(f"initial_state[{i}]", v) for i, v in enumerate(given))
            object.__setattr__(self, "initial_state", values)
        _ = self.legacy

    def _check_knowledge(self) -> None:
        """Check ``curvature_bound``, ``preview_error``, ``preview_error_seed`` and
        ``input_delay`` (module docstring) against the timing, the road and the filters."""
        knowledge = LaneKnowledge.checked(
            self.curvature_bound,
            self.preview_error,
            self.preview_error_seed,
            self.input_delay,
            dt=self.dt,
            preview_horizon=self.preview_horizon,
        )
        knowledge.check_road(self.road_geometry.profile.max_abs_curvature)
        unbounded = knowledge.curvature_bound is None
        if knowledge.input_delay is not None and unbounded and "prev" in self.filters:
            raise ConfigurationError(
                "input_delay with the filter prev needs curvature_bound: the delay-aware "
                "Prev-CBF predicts from t + input_delay and bounds the road beyond the preview "
                "by it",
                field="input_delay",
            )
        object.__setattr__(self, "_knowledge", knowledge)
        for name in KNOWLEDGE_KEYS:
            object.__setattr__(self, name, getattr(knowledge, name))

    # -- construction from a mapping ------------------------------------------------------------

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> LaneKeepingExperiment:
        """Build from a mapping of field names (``lqr`` may be ``{"q": [...], "r": ...}``).

        Unknown keys are rejected with the list of valid ones.
        """
        reject_unknown_keys("LaneKeepingExperiment", data, cls.__dataclass_fields__, what="field")
        kwargs = dict(data)
        if isinstance(kwargs.get("lqr"), Mapping):
            kwargs["lqr"] = LqrWeights(**kwargs["lqr"])
        for key in ("u_max_values", "filters", "preview_error"):
            if isinstance(kwargs.get(key), list):
                kwargs[key] = tuple(kwargs[key])
        return cls(**kwargs)

    # -- derived objects ------------------------------------------------------------------------

    @property
    def road_source(self) -> RoadSource:
        """The road keys as one :class:`roads.RoadSource` (it builds the road)."""
        return self._road_source  # type: ignore[attr-defined]

    @cached_property
    def road_geometry(self) -> Road:
        """The :class:`roads.Road` driven (generated or loaded)."""
        return self.road_source.build()

    @property
    def road_kwargs(self) -> dict[str, Any]:
        """Generator parameters passed to :func:`roads.make_road` (empty for a road file)."""
        return self.road_source.kwargs

    @property
    def road_label(self) -> str:
        """Short description of the road for headers and records."""
        return self.road_source.label(self.road_geometry)

    @cached_property
    def params(self) -> BicycleParams:
        return BicycleParams(v0=self.v0)

    @cached_property
    def system(self) -> LinearSystem:
        return bicycle.lateral_system(self.params)

    @cached_property
    def gain(self) -> np.ndarray:
        """LQR gain ``K`` (1, 4)."""
        return lane_keeping_lqr(self.params, self.lqr)

    @cached_property
    def legacy(self) -> Callable[..., np.ndarray]:
        """The legacy driver ``legacy_driver`` (:func:`controllers.drivers.make_driver`): the
        LQR by default, whose gain the other drivers build on."""
        return make_driver(
            check_driver_name(self.legacy_driver, "legacy_driver"),
            LaneKeepingLQR(self.gain),
            self.params,
            seed=self.legacy_seed,
            preview_horizon=self.preview_horizon,
        )

    @property
    def x0(self) -> np.ndarray:
        """The initial state ``[y, nu, psi, r]`` (4,) of every run: ``initial_state`` or 0."""
        if self.initial_state is None:
            return np.zeros(len(LateralState))
        return np.array(self.initial_state)

    @cached_property
    def disturbance(self) -> RoadCurvatureSignal:
        """``d(t) = v0 kappa(v0 t)`` (rad/s)."""
        return RoadCurvatureSignal(self.road_geometry, self.v0)

    @property
    def derived_duration(self) -> float:
        """``duration``, or ``min(road.length / v0, MAX_DURATION)`` (s)."""
        if self.duration is not None:
            return self.duration
        return drive_time(self.road_geometry.length, self.v0)

    def config(self) -> SimulationConfig:
        """The timing of every run (built, and so checked, once)."""
        return self._timing

    @cached_property
    def _timing(self) -> SimulationConfig:
        return SimulationConfig(
            self.dt, self.derived_duration, self.preview_horizon, self.preview_step
        )

    @property
    def r_d_max(self) -> float:
        """``v0 max |kappa|`` of the road (rad/s)."""
        return self.v0 * self.road_geometry.profile.max_abs_curvature

    @cached_property
    def steering_demand(self) -> float:
        """The steady-state steering angle (rad) of the road's sharpest curve at ``v0``
        (:func:`steady_state_on_curve` at ``max |kappa|``): the least ``u_max`` that can hold
        the car on the centre line there."""
        kappa = self.road_geometry.profile.max_abs_curvature
        return abs(steady_state_on_curve(self.params, kappa)[1])

    # -- the LQR-alone reference run and the F0 bound ---------------------------------------------

    @property
    def knowledge(self) -> LaneKnowledge:
        """What the filter knows (:class:`controllers.knowledge.LaneKnowledge`)."""
        return self._knowledge  # type: ignore[attr-defined]

    @cached_property
    def reference(self) -> Trajectory:
        """The LQR alone, unsaturated, on the road (with the input delay and the previews of
        the runs): source of the derived F0 bounds."""
        return simulate(
            self.system,
            self.x0,
            self.disturbance,
            self.legacy,
            self.config(),
            **self.knowledge.loop_options(self.v0),
        )

    @cached_property
    def lqr_reference(self) -> Trajectory:
        """The LQR alone, unsaturated: :attr:`reference` for the default ``legacy_driver``, else
        its own run; the derived F0 bounds come from it whatever the driver (a driver who
        leaves the road would otherwise set them)."""
        if self.legacy_driver == "lqr":
            return self.reference
        return simulate(
            self.system,
            self.x0,
            self.disturbance,
            LaneKeepingLQR(self.gain),
            self.config(),
            **self.knowledge.loop_options(self.v0),
        )

    @property
    def state_bounds(self) -> tuple[float, float]:
        """``(nu_max, r_max)`` of ``"state-bounds"``: given, or the LQR-alone run's largest."""
        x = self.lqr_reference.x
        nu = float(np.max(np.abs(x[:, LateralState.NU]))) if self.nu_max is None else self.nu_max
        r = float(np.max(np.abs(x[:, LateralState.R]))) if self.r_max is None else self.r_max
        return nu, r

    def f0_max_for(self, f0_bound: str | float) -> float:
        """``F0_max`` (N) under the bound ``f0_bound`` (any choice, not only this experiment's)."""
        choice = parse_f0_bound(f0_bound)
        if choice == "state-bounds":
            nu, r = self.state_bounds
            return f0_state_bound(self.params, nu, r, self.r_d_max)
        if choice == "trajectory":
            ref = self.lqr_reference
            f0 = bicycle.lateral_force_offset(ref.x[:-1], ref.d[:, 0], self.params)
            return float(np.max(np.abs(f0)))
        return float(choice)

    @cached_property
    def f0_max(self) -> float:
        """``F0_max`` (N) under this experiment's ``f0_bound``."""
        return self.f0_max_for(self.f0_bound)

    def a_max(self, u_max: float, f0_max: float | None = None) -> float:
        """``(Cf u_max - F0_max) / M`` (m/s^2)."""
        return a_max_from_f0(u_max, self.f0_max if f0_max is None else f0_max, self.params)

    # -- runs -----------------------------------------------------------------------------------

    def composition(self, name: str, u_max: float) -> Composition:
        """The composition ``name`` (:data:`FILTERS`) at the steering bound ``u_max`` (rad)."""
        return self._composition(check_composition_name(name), positive_float("u_max", u_max))

    def _composition(self, name: str, u_max: float) -> Composition:
        """:meth:`composition` of a checked name and bound; the filter checks the experiment's
        own (checked) parameters again, as the core does for every barrier."""
        a_max = self.a_max(u_max) if name == "standard" else None
        safety_filter = make_filter(
            name,
            self.system,
            self.params.y_max,
            u_max,
            alpha=self.alpha,
            period=self.dt,
            a_max=a_max,
            **(self.knowledge.filter_options(self.v0) if name == "prev" else {}),
        )
        return Composition(name, self.system, self.legacy, safety_filter, u_max, a_max)

    def run_trajectory(self, name: str, u_max: float) -> Trajectory:
        if name == "none" and float(np.max(np.abs(self.reference.u_legacy))) <= u_max:
            return self.reference  # never saturated: the same run
        return self._composition(name, u_max).simulate(
            self.x0,
            self.disturbance,
            self.config(),
            **self.knowledge.loop_options(self.v0),
        )

    def base_record(self, name: str, u_max: float) -> dict[str, Any]:
        """The parameters of one run (no metrics)."""
        nu, r = self.state_bounds
        road = self.road_geometry
        return {
            "plant": "lane-keeping",
            "filter": name,
            "road": self.road if self.road_file is None else "file",
            "road_seed": self.road_seed,
            "road_file": self.road_file,
            "road_name": road.name,
            "road_params": self.road_kwargs or None,
            "road_length": road.length,
            "v0": self.v0,
            "u_max": u_max,
            "y_max": self.params.y_max,
            "alpha": self.alpha,
            "dt": self.dt,
            "duration": self.config().n_steps * self.dt,
            "preview_horizon": self.preview_horizon,
            "preview_step": self.preview_step,
            **self.knowledge.record(),
            "f0_bound": self.f0_bound,
            "f0_max": self.f0_max,
            "f0_nu_max": nu if self.f0_bound == "state-bounds" else None,
            "f0_r_max": r if self.f0_bound == "state-bounds" else None,
            "r_d_max": self.r_d_max,
            "steering_demand": self.steering_demand,
            "beyond_input_bound": self.steering_demand > u_max,
            "a_max": self.a_max(u_max) if name == "standard" else None,
            "lqr_q": list(self.lqr.q),
            "lqr_r": self.lqr.r,
            "lqr_gain": self.gain[0].tolist(),
            "legacy": self.legacy_driver,
            "legacy_seed": self.legacy_seed,
            "initial_state": list(self.x0),
        }

    def _warn_beyond_input_bound(self, u_max_values: tuple[float, ...]) -> None:
        """One :class:`BeyondInputBoundWarning`, at the caller of :meth:`run` or :meth:`run_one`,
        if the road needs more steering than some of ``u_max_values`` (rad) allow."""
        beyond = [u for u in u_max_values if u < self.steering_demand]
        if beyond:
            warnings.warn(
                f"road {self.road_label} needs a steady-state steering angle of "
                f"{self.steering_demand:.3g} rad (max |kappa| = "
                f"{self.road_geometry.profile.max_abs_curvature:.3g} 1/m at v0 = {self.v0:g} m/s), "
                f"more than u_max = {', '.join(f'{u:g}' for u in beyond)} rad: no controller can "
                f"follow it within the input bound",
                BeyondInputBoundWarning,
                stacklevel=3,
            )

    def run_one(self, name: str, u_max: float) -> tuple[dict[str, Any], Trajectory | None]:
        """One record (metrics and parameters) and its trajectory (None if infeasible).

        Every record has the same keys. ``feasible``: the filter met its condition at every step
        (None for ``none``, which has no filter); ``reason``: why not, when the run was not
        simulated (``"a_max <= 0"``: the standard CBF has no authority at this ``u_max``; then
        the metrics are None). ``latest_rescue_time``: :meth:`latest_rescue_time` at ``u_max``
        (s), the same on every record of that bound; ``rescue_margin``: ``latest_rescue_time -
        first_intervention_time`` (s; >= 0 when the filter intervened no later than the last
        instant a rescue was possible), None where either is None. ``warning_lead_time``:
        ``departure_time`` minus :meth:`first_warning_time` of this run (s: how long before it
        left the band the early departure warning first fired), None when it never left the
        band. With ``rescue_time`` False the three are None and no LP is solved. Warns
        (:class:`BeyondInputBoundWarning`) if the road needs more steering than ``u_max``.
        """
        name = check_composition_name(name)
        u_max = positive_float("u_max", u_max)
        self._warn_beyond_input_bound((u_max,))
        return self._run_one(name, u_max)

    def latest_rescue_time(self, u_max: float) -> float | None:
        """The latest rescue time ``t*`` (s) of the LQR alone saturated at ``u_max`` (rad): the
        latest instant of the ``none`` run from which some input ``|u| <= u_max`` still keeps
        ``|y| <= y_max`` over the preview horizon (:func:`prevlane.rescue.latest_rescue_time`;
        with ``input_delay``, the latest instant at which such a rescue can be decided, ``t*``
        of the undelayed problem minus the delay). None when that run never leaves the band,
        or when not even its start can be rescued (then its ``departure_time`` is not None).
        Computed once per ``u_max``."""
        return self._rescue_time(positive_float("u_max", u_max))

    def _rescue_time(self, u_max: float) -> float | None:
        """:meth:`latest_rescue_time` for a bound already checked (the runs' own path)."""
        t_star = self._raw_rescue_time(u_max)
        return None if t_star is None or math.isnan(t_star) else t_star

    def _raw_rescue_time(self, u_max: float) -> float | None:
        """:func:`prevlane.rescue.latest_rescue_time` of the ``none`` run at ``u_max`` (NaN
        kept: not even its start can be rescued), computed once per bound."""
        if u_max not in self._rescue_times:
            traj = self.run_trajectory("none", u_max)
            self._rescue_times[u_max] = rescue.latest_rescue_time(
                *self._lp_args(traj, u_max), input_delay=self.knowledge.input_delay or 0.0
            )
        return self._rescue_times[u_max]

    def _lp_args(self, traj: Trajectory, u_max: float) -> tuple:
        """The arguments of :func:`prevlane.rescue.latest_rescue_time` and
        :func:`~prevlane.rescue.first_warning_time` for the run ``traj`` at ``u_max``: a
        rescue must keep the car in the band for the preview horizon."""
        return (
            self.system,
            traj.x,
            traj.t,
            self.disturbance,
            u_max,
            self.params.y_max,
            self.dt,
            self.preview_horizon,
        )

    @cached_property
    def _rescue_times(self) -> dict[float, float | None]:
        """:func:`prevlane.rescue.latest_rescue_time` of the ``none`` run by ``u_max`` (filled
        as the runs need it)."""
        return {}

    def first_warning_time(self, name: str, u_max: float, traj: Trajectory) -> float | None:
        """The first instant (s) of the run ``traj`` of composition ``name`` at ``u_max`` at
        which the early departure warning fires: the first state from which no input ``|u| <=
        u_max`` keeps ``|y| <= y_max`` over the preview horizon
        (:func:`prevlane.rescue.first_warning_time`; for ``none``, the instant after
        :meth:`latest_rescue_time`, from the same LPs). None when the run never leaves the
        band."""
        if name == "none":
            t_star = self._raw_rescue_time(u_max)
            if t_star is None:
                return None
            if math.isnan(t_star):
                return float(traj.t[0])
            return float(traj.t[int(np.flatnonzero(traj.t == t_star)[0]) + 1])
        return rescue.first_warning_time(
            *self._lp_args(traj, u_max), input_delay=self.knowledge.input_delay or 0.0
        )

    def _run_one(self, name: str, u_max: float) -> tuple[dict[str, Any], Trajectory | None]:
        record, t_star, simulated = self._start_record(name, u_max)
        if not simulated:
            return record, None
        traj = self.run_trajectory(name, u_max)
        return self._finish_record(record, name, u_max, t_star, traj), traj

    def _start_record(self, name: str, u_max: float) -> tuple[dict[str, Any], float | None, bool]:
        """The parameters of a run, its latest rescue time and whether it is simulated; a run
        that is not has its whole record."""
        record = self.base_record(name, u_max)
        t_star = self._rescue_time(u_max) if self.rescue_time else None
        if name == "standard" and record["a_max"] <= 0.0:
            record.update(
                feasible=False, reason="a_max <= 0", **empty_metrics(), departure_time=None
            )
            record.update(latest_rescue_time=t_star, rescue_margin=None, warning_lead_time=None)
            return record, t_star, False
        return record, t_star, True

    def run_records(self, pairs: list[tuple[str, float]]) -> list[dict[str, Any]]:
        """The records of :meth:`run_one` for the runs ``pairs`` (``(filter, u_max)``), without
        their trajectories: the filtered runs are stepped together
        (:func:`prevlane.sim.simulate_batch`, each recording only its metric columns,
        ``record="metrics"``), the others one by one. Every record is the one :meth:`run_one`
        gives (the timing metrics aside). A legacy driver with memory of its past calls (a
        ``reset`` method) is not shared by episodes stepped together: then every run goes one
        by one. Raises what a run raises (the caller may run them one by one to find it).
        Warns once (:class:`BeyondInputBoundWarning`) as :meth:`run`.
        """
        return run_records_together([(self, pairs)])[0]

    def _pending_records(
        self, pairs: list[tuple[str, float]]
    ) -> tuple[list[dict[str, Any] | None], list[tuple]]:
        """The records of ``pairs`` that need no batch (done), None for the others, and the
        others as ``(index, filter, u_max, record, t_star, composition)``."""
        pairs = [(check_composition_name(f), positive_float("u_max", u)) for f, u in pairs]
        self._warn_beyond_input_bound(tuple(dict.fromkeys(u for _, u in pairs)))
        records: list[dict[str, Any] | None] = [None] * len(pairs)
        pending: list[tuple] = []
        shareable = not hasattr(self.legacy, "reset")
        for i, (name, u_max) in enumerate(pairs):
            record, t_star, simulated = self._start_record(name, u_max)
            if not simulated:
                records[i] = record
            elif name == "none" or not shareable:
                traj = self.run_trajectory(name, u_max)
                records[i] = self._finish_record(record, name, u_max, t_star, traj)
            else:
                pending.append((i, name, u_max, record, t_star, self._composition(name, u_max)))
        return records, pending

    def _batch_key(self) -> tuple:
        """Experiments with equal keys can step their filtered runs in one batch: the same
        plant model and timing, the same loop options."""
        return (
            self.system.A.tobytes(),
            self.system.B.tobytes(),
            self.system.Bd.tobytes(),
            self.system.C.tobytes(),
            self.config(),
            self.knowledge.input_delay,
            self.knowledge.preview_error,
            self.knowledge.preview_error_seed,
        )

    def _finish_record(
        self,
        record: dict[str, Any],
        name: str,
        u_max: float,
        t_star: float | None,
        traj: Trajectory,
    ) -> dict[str, Any]:
        """``record`` (from :meth:`_start_record`) completed with the metrics of ``traj``."""
        y_max = self.params.y_max
        metrics = trajectory_metrics(traj, y_max)
        feasible = None if name == "none" else metrics["infeasible_steps"] == 0
        record.update(feasible=feasible, reason=None, **metrics)
        record["departure_time"] = first_time(traj.t, np.abs(traj.y) > y_max + DEPARTURE_TOL)
        first = metrics["first_intervention_time"]
        record["latest_rescue_time"] = t_star
        record["rescue_margin"] = None if t_star is None or first is None else t_star - first
        departure = record["departure_time"]
        warned = None
        if self.rescue_time and departure is not None:
            warned = self.first_warning_time(name, u_max, traj)
        record["warning_lead_time"] = None if warned is None else departure - warned
        return record

    def pairs(self) -> list[tuple[float, str]]:
        return [(u, f) for u in self.u_max_values for f in self.filters]

    def run(
        self,
        progress: Callable[[int, int], None] | None = None,
        on_record: Callable[[dict[str, Any]], None] | None = None,
    ) -> tuple[list[dict[str, Any]], dict[tuple[str, float], Trajectory]]:
        """Every (u_max, filter) pair; ``on_record(record)`` and ``progress(done, total)`` are
        called after each run. Warns once (:class:`BeyondInputBoundWarning`, naming every
        ``u_max`` concerned) if the road needs more steering than some ``u_max``."""
        self._warn_beyond_input_bound(self.u_max_values)
        return run_pairs(self.pairs(), self._run_one, progress, on_record)


def run_records_together(
    jobs: Sequence[tuple[LaneKeepingExperiment, list[tuple[str, float]]]],
) -> list[list[dict[str, Any]]]:
    """:meth:`LaneKeepingExperiment.run_records` of several experiments (each with its
    ``(filter, u_max)`` pairs): the filtered runs of experiments with the same plant model,
    timing and loop options (different roads, legacy controllers and bounds) are stepped in
    one batch (:func:`prevlane.sim.simulate_batch`, ``record="metrics"``), where the runs of
    the ``prev`` filter take the vectorised path (:mod:`prevlane.batch_path`). Returns the
    records of each job, in order; each is what :meth:`LaneKeepingExperiment.run_one` gives
    (the timing metrics aside). Raises what a run raises."""
    results = []
    groups: dict[tuple, list[tuple[int, list[tuple]]]] = {}
    for j, (experiment, pairs) in enumerate(jobs):
        records, pending = experiment._pending_records(pairs)
        results.append(records)
        if pending:
            groups.setdefault(experiment._batch_key(), []).append((j, pending))
    for members in groups.values():
        entries = [(j, entry) for j, pending in members for entry in pending]
        experiments = [jobs[j][0] for j, _ in entries]
        first = experiments[0]
        trajectories = simulate_batch(
            first.system,
            np.array([e.x0 for e in experiments]),
            [e.disturbance for e in experiments],
            [e.legacy for e in experiments],
            first.config(),
            [entry[5].safety_filter for _, entry in entries],
            **first.knowledge.loop_options(first.v0),
            record="metrics",
        )
        for (j, entry), experiment, traj in zip(entries, experiments, trajectories, strict=True):
            i, name, u_max, record, t_star, _ = entry
            results[j][i] = experiment._finish_record(record, name, u_max, t_star, traj)
    return results  # type: ignore[return-value]
