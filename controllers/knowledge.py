"""What the lane-keeping filter knows of the road and the actuator (issue 12), checked once.

A real car knows the curvature only ``preview_horizon`` ahead and only within an error; beyond
that it knows a bound, and its steering acts after a delay. :class:`LaneKnowledge` holds the
three settings of the lane-keeping experiment and the environment, in the road's units:

``curvature_bound`` ``K`` (1/m)
    ``|kappa| <= K`` on the whole road; beyond the preview the filter knows only
    ``r_d in v0 [-K, K]`` (rad/s).
``preview_error`` ``(E0, E1)`` (1/m, 1/m per second of look-ahead)
    the previewed curvature at look-ahead ``sigma`` (s) is off by at most ``E0 + E1 sigma``;
    needs ``K`` and ``E0 + E1 preview_horizon <= K`` (a band wider than the bound would make
    the preview worse than the bound alone). ``preview_error_seed`` (an int >= 0, default 0)
    draws the realisation the controllers see
    (:class:`prevlane.preview_error.PreviewErrorSchedule`).
``input_delay`` ``tau_d`` (s)
    a whole multiple of the control period ``dt``: the steering chosen at ``t`` acts from
    ``t + tau_d``.

Each is None when not given. :meth:`LaneKnowledge.filter_options` converts them to the units of
the disturbance ``r_d = v0 kappa`` for :func:`prevlane.factory.make_filter` (``prev`` then builds
:class:`prevlane.limited.LimitedPreviewCBF`), :meth:`LaneKnowledge.loop_options` to the closed
loop's options (:func:`prevlane.sim.simulate`), :meth:`LaneKnowledge.record` to the record keys.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from prevlane._validation import integer, positive_float
from prevlane.errors import ConfigurationError
from prevlane.loop import delay_steps
from prevlane.preview_error import PreviewErrorSchedule, parse_preview_error
from prevlane.schedule import PreviewSchedule

__all__ = ["KNOWLEDGE_KEYS", "LaneKnowledge"]

#: The record keys (and the experiment's and the environment's parameter names).
KNOWLEDGE_KEYS = ("curvature_bound", "preview_error", "preview_error_seed", "input_delay")

#: A relative slack on the comparisons with the curvature bound, for rounding.
_BOUND_RTOL = 1e-12


def _plain(name: str) -> str:
    return name


@dataclass(frozen=True)
class LaneKnowledge:
    """The checked settings (see the module docstring); build with :meth:`checked`."""

    curvature_bound: float | None = None
    preview_error: tuple[float, float] | None = None
    preview_error_seed: int | None = None
    input_delay: float | None = None

    @classmethod
    def checked(
        cls,
        curvature_bound: Any,
        preview_error: Any,
        preview_error_seed: Any,
        input_delay: Any,
        *,
        dt: float,
        preview_horizon: float,
        key: Callable[[str], str] = _plain,
    ) -> LaneKnowledge:
        """The settings checked against the timing (``dt``, ``preview_horizon`` in s, already
        checked); a bad one raises :class:`~prevlane.errors.ConfigurationError` naming
        ``key(name)`` (``key`` turns a parameter name into the caller's: ``config['...']`` in
        the environment)."""
        bound = None
        if curvature_bound is not None:
            bound = positive_float(key("curvature_bound"), curvature_bound, unit="1/m")
        error = seed = None
        if preview_error is not None:
            error = parse_preview_error(preview_error, key("preview_error"))
            if bound is None:
                raise ConfigurationError(
                    f"{key('preview_error')} needs {key('curvature_bound')}: a preview known "
                    f"only within a band is bounded beyond it by the curvature bound",
                    field=key("preview_error"),
                )
            band = error[0] + error[1] * preview_horizon
            if band > bound * (1.0 + _BOUND_RTOL):
                raise ConfigurationError(
                    f"{key('preview_error')} must keep E0 + E1 preview_horizon <= "
                    f"{key('curvature_bound')} ({bound:g} 1/m), got {error[0]:g} + {error[1]:g} "
                    f"* {preview_horizon:g} = {band:g} 1/m",
                    field=key("preview_error"),
                )
            given = 0 if preview_error_seed is None else preview_error_seed
            seed = integer(key("preview_error_seed"), given, minimum=0)
        elif preview_error_seed is not None:
            raise ConfigurationError(
                f"{key('preview_error_seed')} ({preview_error_seed!r}) applies only with "
                f"{key('preview_error')}; leave it unset",
                field=key("preview_error_seed"),
            )
        delay = None
        if input_delay is not None:
            delay = delay_steps(input_delay, dt, key("input_delay")) * dt
        return cls(bound, error, seed, delay)

    @property
    def given(self) -> bool:
        """True when a curvature bound, a preview error or an input delay is given."""
        return any(
            v is not None for v in (self.curvature_bound, self.preview_error, self.input_delay)
        )

    def check_road(self, max_abs_curvature: float, key: Callable[[str], str] = _plain) -> None:
        """Raise :class:`~prevlane.errors.ConfigurationError` if the road's largest ``|kappa|``
        (1/m) exceeds the curvature bound: the filter's model would be false."""
        bound = self.curvature_bound
        if bound is not None and max_abs_curvature > bound * (1.0 + _BOUND_RTOL):
            raise ConfigurationError(
                f"{key('curvature_bound')} must be >= the road's max |kappa| = "
                f"{max_abs_curvature:.6g} 1/m (the filter assumes |kappa| <= the bound "
                f"everywhere), got {bound:g} 1/m",
                field=key("curvature_bound"),
            )

    def filter_options(self, v0: float) -> dict[str, Any]:
        """The keyword arguments of :func:`prevlane.factory.make_filter` for ``prev`` at the
        speed ``v0`` (m/s): ``disturbance_bounds`` ``v0 (-K, K)`` (rad/s), ``preview_error``
        ``v0 (E0, E1)`` (rad/s, rad/s^2) and ``input_delay`` (s), where given; empty without a
        curvature bound."""
        if self.curvature_bound is None:
            return {}
        r_d = v0 * self.curvature_bound
        options: dict[str, Any] = {"disturbance_bounds": (-r_d, r_d)}
        if self.preview_error is not None:
            options["preview_error"] = (v0 * self.preview_error[0], v0 * self.preview_error[1])
        if self.input_delay is not None:
            options["input_delay"] = self.input_delay
        return options

    def observed(self, schedule: PreviewSchedule, scale: float) -> PreviewErrorSchedule | None:
        """The previews the controllers see of ``schedule`` (a preview of ``scale`` times the
        curvature: ``v0`` for ``r_d``, 1 for ``kappa``), None without a preview error. The same
        seed gives the same realisation at every scale."""
        if self.preview_error is None:
            return None
        error = (scale * self.preview_error[0], scale * self.preview_error[1])
        return PreviewErrorSchedule(schedule, error, self.preview_error_seed)

    def loop_options(self, v0: float) -> dict[str, Any]:
        """The keyword arguments of :func:`prevlane.sim.simulate` at the speed ``v0`` (m/s):
        the plant's ``input_delay`` and the ``observed`` previews of ``r_d``, where given."""
        options: dict[str, Any] = {}
        if self.input_delay is not None:
            options["input_delay"] = self.input_delay
        if self.preview_error is not None:
            options["observed"] = lambda schedule: self.observed(schedule, v0)
        return options

    def record(self) -> dict[str, Any]:
        """The record keys :data:`KNOWLEDGE_KEYS` (None where not given; the error as a list)."""
        error = None if self.preview_error is None else list(self.preview_error)
        return {
            "curvature_bound": self.curvature_bound,
            "preview_error": error,
            "preview_error_seed": self.preview_error_seed,
            "input_delay": self.input_delay,
        }
