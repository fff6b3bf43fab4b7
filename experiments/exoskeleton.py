"""Reproduction of the paper's Section IV-A: the shoulder exoskeleton with torque preview.

For each input bound ``u_max`` and each filter (``none``, ``standard``, ``prev``; ``mpc``, the
MPC predictive safety filter of :mod:`prevlane.mpc`, on request) the joint is simulated from
rest with ``tau_e = 0.43 sin(0.2 pi t)`` and the legacy input ``k = 0``; the records carry the
metrics of docs/metrics.md plus the run's parameters. The standard CBF's ``a_max`` comes from
eq. (18); where it is not positive the standard CBF is infeasible for that
``u_max`` and appears as such, without a trajectory (as in the paper).

The ``mpc`` filter plans :data:`EXOSKELETON_MPC_HORIZON` ahead (its terminal set, the
polyhedral Prev-CBF set over the rest of the preview, keeps any plan length recursively
feasible, see :mod:`prevlane.mpc`); at the 1 ms period its QP has one output row per period of
the preview, so it runs far slower than the barrier filters.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from prevlane.experiments.metrics import empty_metrics, trajectory_metrics
from prevlane.experiments.records import run_pairs

from prevlane._validation import bounds, names, nonnegative_float, positive_float
from prevlane.classk import DEFAULT_GAMMA
from prevlane.errors import ConfigurationError
from prevlane.factory import check_filter_name
from prevlane.filter import SafetyFilter
from prevlane.mpc import MpcSafetyFilter
from prevlane.plants import exoskeleton as exo
from prevlane.prevcbf import PreviewCBF
from prevlane.preview import DEFAULT_PREVIEW_HORIZON, DEFAULT_PREVIEW_STEP
from prevlane.signals import Signal, as_signal
from prevlane.sim import SimulationConfig, Trajectory, simulate
from prevlane.standard import StandardCBF
from prevlane.system import LinearSystem

#: Every filter name: ``none``, ``standard``, ``prev`` (the paper's) and ``mpc``.
FILTERS = ("none", "standard", "prev", "mpc")
#: The filters run by default (the paper's three).
DEFAULT_FILTERS = ("none", "standard", "prev")
#: The input bounds of the paper's Section IV-A claims.
PAPER_U_MAX = (1.0, 1.05, 1.1, 1.115, 1.2, 1.5, 1.8, 2.0, 3.0)
#: Control period (s) of this experiment, finer than :data:`prevlane.sim.DEFAULT_DT`: the paper's
#: exoskeleton filter is the continuous-time Prev-CBF, whose overshoot in a sampled loop grows
#: with the period; 1 ms keeps it within the tolerance the paper's claims are checked at.
EXOSKELETON_DT = 1e-3
#: Plan length (s) of the ``mpc`` filter: 50 periods of :data:`EXOSKELETON_DT`.
EXOSKELETON_MPC_HORIZON = 0.05


@dataclass(frozen=True)
class ExoskeletonExperiment:
    """Parameters of the exoskeleton comparison (SI units).

    ``u_max_values``: torque bounds (N m), a sequence or one number. ``filters``: names among
    :data:`FILTERS`. ``alpha``: gain of ``alpha(h) = gamma h`` (1/s). ``dt``, ``duration``,
    ``preview_horizon``, ``preview_step`` (s): as :class:`prevlane.sim.SimulationConfig`.
    ``edot_max``: bound on ``|e'|`` (rad/s) for eq. (18); None derives it from the uncontrolled
    run (0.13269 rad/s, the paper's 0.1326 rounded up). ``tau_amplitude`` (N m) of the default
    torque ``tau_amplitude sin(0.2 pi t)``, also its bound ``tau_max`` in eq. (18).

    Every parameter is checked at construction (before any run); a bad one raises
    :class:`~prevlane.errors.ConfigurationError` naming it: bounds, ``alpha`` and the timing
    finite and > 0 (the timing as :class:`~prevlane.sim.SimulationConfig`), ``edot_max`` and
    ``tau_amplitude`` finite and >= 0, ``params`` an :class:`ExoskeletonParams
    <prevlane.plants.exoskeleton.ExoskeletonParams>`, ``interaction`` a torque
    :func:`prevlane.signals.as_signal` accepts.
    """

    u_max_values: tuple[float, ...] = PAPER_U_MAX
    filters: tuple[str, ...] = DEFAULT_FILTERS
    alpha: float = DEFAULT_GAMMA
    dt: float = EXOSKELETON_DT
    duration: float = 20.0
    preview_horizon: float = DEFAULT_PREVIEW_HORIZON
    preview_step: float = DEFAULT_PREVIEW_STEP
    params: exo.ExoskeletonParams = field(default_factory=exo.ExoskeletonParams)
    edot_max: float | None = exo.EDOT_MAX
    tau_amplitude: float = exo.TAU_AMPLITUDE
    #: The interaction torque ``tau_e(t)`` (N m): None for ``tau_amplitude sin(0.2 pi t)``, or any
    #: callable ``d(t)`` / :class:`prevlane.signals.Signal` / ``(times, values)`` samples.
    interaction: Any = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        values = bounds("u_max_values", self.u_max_values, "u_max", "torque bounds > 0 (N m)")
        set_(self, "u_max_values", values)
        set_(
            self,
            "filters",
            names("filters", self.filters, FILTERS, lambda name: check_filter_name(name, FILTERS)),
        )
        set_(self, "alpha", positive_float("alpha", self.alpha))
        if not isinstance(self.params, exo.ExoskeletonParams):
            raise ConfigurationError(
                f"params must be an ExoskeletonParams, got {self.params!r}", field="params"
            )
        if self.edot_max is not None:
            set_(
                self,
                "edot_max",
                nonnegative_float("edot_max", self.edot_max, unit="rad/s", or_none=True),
            )
        set_(
            self,
            "tau_amplitude",
            nonnegative_float("tau_amplitude", self.tau_amplitude, unit="N m"),
        )
        if self.interaction is not None:
            try:
                _ = self.signal
            except ConfigurationError as exc:
                raise type(exc)(f"interaction: {exc}") from exc
        timing = self.config()  # checks dt, duration and the preview grid
        for name in ("dt", "duration", "preview_horizon", "preview_step"):
            set_(self, name, getattr(timing, name))

    def config(self) -> SimulationConfig:
        """The timing of every run (built, and so checked, once)."""
        return self._timing

    @cached_property
    def _timing(self) -> SimulationConfig:
        return SimulationConfig(self.dt, self.duration, self.preview_horizon, self.preview_step)

    @cached_property
    def signal(self) -> Signal:
        """The previewable interaction torque as a :class:`prevlane.signals.Signal`."""
        if self.interaction is None:
            return as_signal(
                lambda t: (
                    self.tau_amplitude * np.sin(2.0 * np.pi * exo.TAU_FREQUENCY * np.asarray(t))
                )
            )
        return as_signal(self.interaction)

    def torque(self, t: Any) -> Any:
        """``tau_e(t)`` (N m), vectorised over ``t``."""
        return self.signal.sample(np.atleast_1d(np.asarray(t, dtype=float)))[:, 0]

    @cached_property
    def tau_max(self) -> float:
        """Bound on ``|tau_e|`` for eq. (18): the amplitude, or the largest sample of a given
        torque over the run (sampled every control period)."""
        if self.interaction is None:
            return float(self.tau_amplitude)
        times = self.dt * np.arange(self.config().n_steps + 1)
        return float(np.max(np.abs(self.signal.sample(times))))

    @cached_property
    def derived_edot_max(self) -> float:
        """``edot_max`` used by eq. (18): given, or the uncontrolled run's largest ``|e'|``."""
        if self.edot_max is not None:
            return float(self.edot_max)
        traj = self.run_trajectory("none", 1.0)
        return float(np.max(np.abs(traj.x[:, exo.JointState.E_DOT])))

    def a_max(self, u_max: float) -> float:
        """Eq. (18): ``(u_max - B_j edot_max - K_j e_max - tau_max) / I_j``."""
        return float(
            exo.standard_cbf_a_max(
                u_max,
                self.params,
                edot_max=self.derived_edot_max,
                e_max=self.params.y_max,
                tau_max=self.tau_max,
            )
        )

    def make_filter(self, name: str, u_max: float) -> SafetyFilter | MpcSafetyFilter | None:
        """The filter ``name`` at the bound ``u_max`` (N m); None for ``none``."""
        system = self.system
        if name == "none":
            return None
        if name == "mpc":
            steps = max(1, round(EXOSKELETON_MPC_HORIZON / self.dt))
            return MpcSafetyFilter(system, self.params.y_max, u_max, self.dt, horizon_steps=steps)
        if name == "standard":
            barrier = StandardCBF(system, self.params.y_max, u_max, self.a_max(u_max), self.alpha)
        else:
            barrier = PreviewCBF(system, self.params.y_max, u_max, self.alpha)
        return SafetyFilter(barrier, solver="exact")

    @cached_property
    def system(self) -> LinearSystem:
        return exo.joint_system(self.params)

    def run_trajectory(self, name: str, u_max: float) -> Trajectory:
        if name == "none":  # k = 0 is never saturated: one run serves every u_max
            return self._uncontrolled
        return self._simulate(name, u_max)

    @cached_property
    def _uncontrolled(self) -> Trajectory:
        return self._simulate("none", 1.0)

    def _simulate(self, name: str, u_max: float) -> Trajectory:
        flt = self.make_filter(name, u_max)  # the barrier checks u_max; without one, the loop
        return simulate(
            self.system,
            np.zeros(2),
            self.signal,
            lambda t, x, p: np.zeros(1),
            self.config(),
            flt,
            u_max=u_max if flt is None else None,
        )

    def run_one(self, name: str, u_max: float) -> tuple[dict[str, Any], Trajectory | None]:
        """One record (metrics and parameters) and its trajectory (None if infeasible).

        Every record has the same keys; ``feasible`` is None for ``none`` (no filter), and a
        standard CBF without authority (``reason = "a_max <= 0"``) is not simulated: its metrics
        are None.
        """
        record: dict[str, Any] = {
            "plant": "exoskeleton",
            "filter": name,
            "u_max": u_max,
            "y_max": self.params.y_max,
            "alpha": self.alpha,
            "dt": self.dt,
            "duration": self.duration,
            "preview_horizon": self.preview_horizon,
            "preview_step": self.preview_step,
            "a_max": self.a_max(u_max) if name == "standard" else None,
            "edot_max": self.derived_edot_max if name == "standard" else None,
        }
        if name == "standard" and record["a_max"] <= 0.0:
            record.update(feasible=False, reason="a_max <= 0", **empty_metrics())
            return record, None
        traj = self.run_trajectory(name, u_max)
        metrics = trajectory_metrics(traj, self.params.y_max)
        feasible = None if name == "none" else metrics["infeasible_steps"] == 0
        record.update(feasible=feasible, reason=None, **metrics)
        return record, traj

    def run(
        self,
        progress: Callable[[int, int], None] | None = None,
        on_record: Callable[[dict[str, Any]], None] | None = None,
    ) -> tuple[list[dict[str, Any]], dict[tuple[str, float], Trajectory]]:
        """Every (u_max, filter) pair; ``on_record(record)`` and ``progress(done, total)`` are
        called after each run."""
        pairs = [(u, f) for u in self.u_max_values for f in self.filters]
        return run_pairs(pairs, self.run_one, progress, on_record)
