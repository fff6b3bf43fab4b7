"""A safety filter between any policy and :class:`~prevlane.envs.LaneKeepingEnv`.

:class:`SafetyFilterWrapper` takes the policy's action as the legacy input ``k``, reads the
exact state and the curvature preview from the environment, and applies
``SafetyFilter(barrier).step(x, preview, k).u`` instead, so an RL agent or a hand-written policy
is filtered exactly as the LQR of the lane-keeping experiment (the same barrier, built the same
way as :func:`controllers.compositions.make_composition`). Filters:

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

What the filter did is reported in ``info`` (keys :data:`prevlane.envs.FILTER_INFO_KEYS`):
``u_legacy`` (the policy's action), ``u`` (applied), ``intervened``, ``feasible``, ``status``
(:class:`prevlane.FilterStatus` value), ``h_up``, ``h_lo``, ``h`` (their minimum, m),
``stopping_time`` (``T_s``, s) and ``filter_time`` (s), all for the step just taken.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from prevlane.classk import DEFAULT_GAMMA
from prevlane.envs.config import real_number
from prevlane.errors import ConfigurationError, ShapeError
from prevlane.filter import FilterResult, SafetyFilter
from prevlane.prevcbf import PreviewCBF
from prevlane.sampled import SampledPreviewCBF
from prevlane.standard import StandardCBF

__all__ = ["WRAPPER_FILTERS", "SafetyFilterWrapper"]

#: Filter names accepted by :class:`SafetyFilterWrapper`.
WRAPPER_FILTERS = ("prev", "prev-ct", "standard")

_LABELS = {
    "prev": "Prev-CBF (sampled-data)",
    "prev-ct": "Prev-CBF (continuous-time)",
    "standard": "standard CBF",
}


#: Barrier class of each filter name (a SafetyFilter given as such is reported by this name).
_KINDS = {"prev": SampledPreviewCBF, "prev-ct": PreviewCBF, "standard": StandardCBF}


class SafetyFilterWrapper(gym.Wrapper):
    """Filter every action through a Prev-CBF or standard CBF safety filter.

    Parameters
    ----------
    env : a :class:`~prevlane.envs.LaneKeepingEnv`, possibly wrapped (``gym.make``).
    filter : one of :data:`WRAPPER_FILTERS`, or a :class:`prevlane.SafetyFilter` (then the
        arguments below stay unset: the filter has its own).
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
        if isinstance(filter, SafetyFilter):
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
        if not isinstance(filter, str) or filter not in WRAPPER_FILTERS:
            from difflib import get_close_matches

            close = get_close_matches(str(filter), WRAPPER_FILTERS, n=1, cutoff=0.5)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigurationError(
                f"unknown filter {filter!r}{hint}; valid filters are {list(WRAPPER_FILTERS)} "
                f"or a prevlane.SafetyFilter"
            )
        bound = base.u_max if u_max is None else real_number("u_max", u_max)
        if not 0.0 < bound <= base.u_max * (1.0 + 1e-12):
            raise ConfigurationError(
                f"u_max must be in (0, {base.u_max:g}] (rad; at most the environment's bound), "
                f"got {u_max!r}"
            )
        if alpha is None:
            alpha = DEFAULT_GAMMA
        if filter != "standard" and (a_max is not None or f0_max is not None):
            raise ConfigurationError(f"a_max and f0_max apply to 'standard' only, not {filter!r}")
        system, params = base.system, base.params
        if filter == "prev":
            barrier = SampledPreviewCBF(system, params.y_max, bound, period=base.dt, alpha=alpha)
        elif filter == "prev-ct":
            barrier = PreviewCBF(system, params.y_max, bound, alpha)
        else:
            if (a_max is None) == (f0_max is None):
                raise ConfigurationError(
                    "the standard CBF needs exactly one of a_max (m/s^2) or f0_max (N), got "
                    f"a_max={a_max!r}, f0_max={f0_max!r}"
                )
            if a_max is None:
                a_max = (params.Cf * bound - real_number("f0_max", f0_max)) / params.M
            barrier = StandardCBF(system, params.y_max, bound, real_number("a_max", a_max), alpha)
        self._use(SafetyFilter(barrier, solver=solver))

    def _use(self, safety_filter: SafetyFilter) -> None:
        barrier = safety_filter.barrier
        name = next((n for n, kind in _KINDS.items() if type(barrier) is kind),
                    type(barrier).__name__)  # fmt: skip
        self.filter_name = name
        self.label = _LABELS.get(name, name)
        self.a_max = float(barrier.a_max) if isinstance(barrier, StandardCBF) else None
        self.u_max = float(np.max(barrier.u_max))
        self.safety_filter = safety_filter
        self.last_result: FilterResult | None = None

    def filter_action(self, action: Any) -> FilterResult:
        """The filter's result for ``action`` at the environment's current state."""
        try:
            k = np.asarray(action, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise ShapeError(f"action must be a steering angle (rad), got {action!r}") from exc
        if k.shape != (1,):
            raise ShapeError(f"action must have shape (1,) (steering, rad), got {k.shape}")
        base = self.env.unwrapped
        return self.safety_filter.step(base.state, base.preview, k)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        res = self.filter_action(action)
        self.last_result = res
        h = float(np.fmin(res.h_up, res.h_lo))
        self.env.unwrapped.set_filter_result({
            "filter": self.filter_name,
            "u_legacy": float(res.u_legacy[0]),
            "intervened": bool(res.intervened),
            "feasible": bool(res.feasible),
            "status": res.status.value,
            "h_up": float(res.h_up),
            "h_lo": float(res.h_lo),
            "h": h,
            "stopping_time": float(res.stopping_time),
            "filter_time": float(res.solve_time),
        })  # fmt: skip
        return self.env.step(res.u)

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self.last_result = None
        obs, info = self.env.reset(**kwargs)
        info = dict(info)
        info["filter"] = self.filter_name
        return obs, info
