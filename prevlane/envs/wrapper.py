"""A safety filter between any policy and :class:`~prevlane.envs.LaneKeepingEnv`.

:class:`SafetyFilterWrapper` takes the policy's action as the legacy input ``k``, reads the
exact state and the curvature preview from the environment, and applies
``SafetyFilter(barrier).step(x, preview, k).u`` instead, so an RL agent or a hand-written policy
is filtered exactly as the LQR of the lane-keeping experiment (the same barrier, built by the
same :func:`prevlane.factory.make_filter` as :func:`controllers.compositions.make_composition`).
Filters:

============  ======================================================================================
``prev``      :class:`prevlane.sampled.SampledPreviewCBF` with ``period = dt`` (default Prev-CBF)
``prev-ct``   :class:`prevlane.PreviewCBF`, the continuous-time Prev-CBF (chatters when sampled)
``standard``  :class:`prevlane.StandardCBF` (Ames et al.), needs ``a_max`` (m/s^2) or ``f0_max``
              (N, giving ``a_max = (Cf u_max - F0_max) / M``)
============  ======================================================================================

``filter`` may also be a :class:`prevlane.SafetyFilter` built elsewhere (for example the
``safety_filter`` of :func:`controllers.compositions.make_composition`); the environment checks
that it fits (:meth:`~prevlane.envs.LaneKeepingEnv.check_filter`: the same model, ``u_max`` within
the action bound, and a sampled-data barrier built for the control period ``dt``).

What the filter did is added by the wrapper to the environment's ``info`` (keys
:data:`FILTER_INFO_KEYS`; the environment's own ``info`` does not have them):
``u_legacy`` (the policy's action), ``u`` (applied), ``intervened``, ``feasible``, ``status``
(:class:`prevlane.FilterStatus` value), ``h_up``, ``h_lo``, ``h`` (their minimum, m),
``stopping_time`` (``T_s``, s) and ``filter_time`` (s), all for the step just taken.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from prevlane._validation import positive_float
from prevlane.classk import DEFAULT_GAMMA
from prevlane.controllers.f0_bound import standard_a_max
from prevlane.errors import ConfigurationError, ShapeError
from prevlane.factory import FILTER_LABELS, check_filter_name, filter_name_of, make_filter
from prevlane.filter import FilterResult, SafetyFilter
from prevlane.mpc import MpcSafetyFilter
from prevlane.standard import StandardCBF

__all__ = ["FILTER_INFO_KEYS", "WRAPPER_FILTERS", "SafetyFilterWrapper", "is_safety_filter"]


def is_safety_filter(value: Any) -> bool:
    """Whether ``value`` is a safety filter built elsewhere: a :class:`prevlane.SafetyFilter`,
    a :class:`prevlane.mpc.MpcSafetyFilter`, or any object with their interface (``barrier``
    and ``step(x, preview, u_legacy) -> FilterResult``), such as a
    :class:`prevlane.scheduled.ScheduledFilter` or a
    :class:`prevlane.servo_filter.ServoPreviewFilter`."""
    if isinstance(value, SafetyFilter | MpcSafetyFilter):
        return True
    return (
        not isinstance(value, str)
        and callable(getattr(value, "step", None))
        and (hasattr(value, "barrier"))
    )


#: Filter names accepted by :class:`SafetyFilterWrapper`.
WRAPPER_FILTERS = ("prev", "prev-ct", "standard", "mpc")


#: The info keys this wrapper adds to every step's ``info`` (and that the frames draw).
FILTER_INFO_KEYS = (
    "filter",
    "u_legacy",
    "intervened",
    "feasible",
    "status",
    "h_up",
    "h_lo",
    "h",
    "stopping_time",
    "filter_time",
)


class SafetyFilterWrapper(gym.Wrapper):
    """Filter every action through a Prev-CBF or standard CBF safety filter.

    Parameters
    ----------
    env : a :class:`~prevlane.envs.LaneKeepingEnv`, possibly wrapped (``gym.make``).
    filter : one of :data:`WRAPPER_FILTERS`, or a :class:`prevlane.SafetyFilter` or
        :class:`prevlane.mpc.MpcSafetyFilter` (then the arguments below stay unset: the filter
        has its own).
    u_max : the filter's steering bound (rad), at most the environment's (default: the env's).
    alpha : gain of ``alpha(h) = gamma h`` (1/s) or a class-K function (default
        :data:`prevlane.classk.DEFAULT_GAMMA`).
    a_max, f0_max : for ``standard``, exactly one (m/s^2 or N).
    solver : :class:`prevlane.SafetyFilter` solver (``"auto"``: exact closed form).
    """

    def __init__(
        self,
        env: gym.Env,
        filter: str | SafetyFilter = "prev",  # noqa: A002 - the natural name here
        *,
        u_max: float | None = None,
        alpha: Any = None,
        a_max: float | None = None,
        f0_max: float | None = None,
        solver: str = "auto",
    ) -> None:
        super().__init__(env)
        from prevlane.envs.lane_keeping import LaneKeepingEnv

        base = env.unwrapped
        if not isinstance(base, LaneKeepingEnv):
            raise ConfigurationError(
                f"SafetyFilterWrapper needs a LaneKeepingEnv (prevlane/LaneKeeping-v0), got "
                f"{type(base).__name__}"
            )
        if is_safety_filter(filter):
            options = {"u_max": u_max, "alpha": alpha, "a_max": a_max, "f0_max": f0_max}
            given = [name for name, value in options.items() if value is not None]
            given += ["solver"] if solver != "auto" else []
            if given:
                raise ConfigurationError(
                    f"{', '.join(given)} configure a filter given by name; a SafetyFilter "
                    f"instance comes with its own (got filter={filter!r})"
                )
            base.check_filter(filter)
            self._use(filter)
            return
        name = check_filter_name(filter, WRAPPER_FILTERS, " or a prevlane.SafetyFilter")
        bound = base.u_max if u_max is None else positive_float("u_max", u_max)
        a_max = standard_a_max(name, bound, base.params, a_max=a_max, f0_max=f0_max)
        safety_filter = make_filter(
            name,
            base.system,
            base.y_max,
            bound,
            alpha=DEFAULT_GAMMA if alpha is None else alpha,
            period=base.dt,
            a_max=a_max,
            solver=solver,
            **(base.filter_options() if name == "prev" else {}),
        )
        base.check_filter(safety_filter)  # its u_max within the action bound
        self._use(safety_filter)

    def _use(self, safety_filter: SafetyFilter) -> None:
        barrier = safety_filter.barrier
        if isinstance(safety_filter, MpcSafetyFilter):
            name = "mpc"  # its barrier is the Prev-CBF whose set is its terminal set
        else:  # a barrier may name itself (the servo-aware Prev-CBF)
            name = getattr(barrier, "filter_name", None) or filter_name_of(barrier)
            name = name or type(barrier).__name__
        self.filter_name = name
        self.label = FILTER_LABELS.get(name, name)
        self.a_max = float(barrier.a_max) if isinstance(barrier, StandardCBF) else None
        self.u_max = float(np.max(barrier.u_max))
        self.safety_filter = safety_filter
        self.last_result: FilterResult | None = None
        self._fields: dict[str, Any] | None = None  # of last_result, for info and the scene

    def filter_action(self, action: Any) -> FilterResult:
        """The filter's result for ``action`` at the environment's current state."""
        try:
            k = np.asarray(action, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise ShapeError(f"action must be a steering angle (rad), got {action!r}") from exc
        if k.shape != (1,):
            raise ShapeError(f"action must have shape (1,) (steering, rad), got {k.shape}")
        base = self.env.unwrapped
        barrier = self.safety_filter.barrier
        if base.input_delay > 0.0 and hasattr(barrier, "inputs_in_flight"):
            barrier.inputs_in_flight = base.inputs_in_flight  # a delay-aware barrier
        return self.safety_filter.step(base.state, base.preview, k)

    def _filter_fields(self, res: FilterResult) -> dict[str, Any]:
        """The info fields of ``res`` (keys :data:`FILTER_INFO_KEYS`)."""
        return {
            "filter": self.filter_name,
            "u_legacy": float(res.u_legacy[0]),
            "intervened": bool(res.intervened),
            "feasible": bool(res.feasible),
            "status": res.status.value,
            "h_up": float(res.h_up),
            "h_lo": float(res.h_lo),
            "h": float(np.fmin(res.h_up, res.h_lo)),
            "stopping_time": float(res.stopping_time),
            "filter_time": float(res.solve_time),
        }

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        self.last_result = self.filter_action(action)
        self._fields = self._filter_fields(self.last_result)
        obs, reward, terminated, truncated, info = self.env.step(self.last_result.u)
        return obs, reward, terminated, truncated, {**info, **self._fields}

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self.last_result = self._fields = None
        obs, info = self.env.reset(**kwargs)
        # this episode's frames draw the fields of the step being taken
        self.env.unwrapped.show_filter(lambda: self._fields)
        return obs, {**info, "filter": self.filter_name}
