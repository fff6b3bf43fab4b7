"""The value of preview: how much preview horizon buys how much steering authority (issue 12).

For a set of roads and each preview horizon ``T_p`` of :data:`DEFAULT_HORIZONS`, the Prev-CBF
for a limited preview (:class:`prevlane.limited.LimitedPreviewCBF`: the curvature known exactly
on ``[t, t + T_p]``, only the bound ``|kappa| <= K`` beyond) guards the lane-keeping LQR of
:mod:`experiments.lane_keeping`. Per road and horizon the study reports

- ``u_max_min``: the smallest steering bound (rad) at which the filter stays feasible (every
  step ``ok``) and safe (``|y| <= y_max + SAFE_TOL`` at every control instant), found by
  bisection on ``[0, U_MAX_HIGH]`` to :data:`DEFAULT_RESOLUTION` rad (the bound reported passes;
  one ``resolution`` below it did not, or is 0). Bisection assumes that a bound that passes
  keeps passing when raised (more authority); the upper end is checked first, and a road on
  which even it fails gives None;
- at the common bound ``u_max`` (default :data:`prevlane.plants.bicycle.DEFAULT_U_MAX`): the
  intervention L1 ``int |u - sat(k)| dt`` (rad s), the first intervention time (s) and the
  fraction of steps at which the filter changed the input (the metrics of ``docs/metrics.md``).

Two reference lines, on the same roads: the standard CBF (Ames et al.; no preview, its
``a_max`` from the F0 bound of the experiment) and the full-preview Prev-CBF of the paper
(:class:`prevlane.SampledPreviewCBF` with a 3 s preview and no bound: it assumes the curvature
known exactly as far as the braking manoeuvre lasts, the paper's Assumption 2).

Roads and the curvature bound
-----------------------------
The default lane-keeping road (the S-curve of radius 80 m) and ``roads`` random roads
(:func:`roads.generators.random_road`, seeds ``road_seed, road_seed + 1, ...``, ``road_length``
m, designed for ``design_speed``). The curvature bound is that of the design speed's minimum
radius, ``K = 1 / R_min``, ``R_min = v_d^2 / (g (e_max + f_max))`` (AASHTO point-mass formula,
:func:`roads.generators.min_radius`, ``e_max = 0.08``, ``f_max = 0.14``): the sharpest curve a
road designed for ``v_d`` may have. The default ``v_d = 13 m/s`` (47 km/h) gives ``R_min =
78.3 m``, ``K = 0.01277 1/m``, which the S-curve (``R = 80 m``) and the random roads respect; the
car drives them at ``v0 = 20 m/s``, faster than they were designed for, which is what makes the
filter work. A road sharper than ``K`` is an error (the filter's model would be false).

``T_p = 0`` (no preview) runs with the shortest preview the closed loop carries,
:data:`ZERO_HORIZON_STEPS` control periods (20 ms, 0.4 m at 20 m/s): the current curvature and
the next instant's. The records carry the horizon run (``preview_horizon``) and the study's
(``horizon``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from prevlane.experiments.lane_keeping import LaneKeepingExperiment
from prevlane.experiments.metrics import SAFE_TOL
from prevlane.roads.generators import min_radius

from prevlane._validation import integer, nonnegative_float, positive_float
from prevlane.errors import ConfigurationError
from prevlane.loop import ClosedLoop
from prevlane.plants.bicycle import DEFAULT_U_MAX, DEFAULT_V0
from prevlane.preview import DEFAULT_PREVIEW_HORIZON
from prevlane.schedule import PreviewSchedule
from prevlane.signals import as_signal
from prevlane.sim import DEFAULT_DT, ExactStepper

__all__ = [
    "DEFAULT_DESIGN_SPEED",
    "DEFAULT_HORIZONS",
    "DEFAULT_RESOLUTION",
    "REFERENCES",
    "U_MAX_HIGH",
    "ZERO_HORIZON_STEPS",
    "PreviewStudy",
    "summarise",
]

#: The preview horizons (s) of the study, from none to beyond the braking manoeuvre.
DEFAULT_HORIZONS = (0.0, 0.25, 0.5, 1.0, 2.0, 3.0)
#: Design speed (m/s) of the roads, whose minimum radius gives the curvature bound.
DEFAULT_DESIGN_SPEED = 13.0
#: Length (m) of each random road.
DEFAULT_ROAD_LENGTH = 300.0
#: Resolution (rad) of the bisection on ``u_max``.
DEFAULT_RESOLUTION = 0.002
#: Upper end (rad) of the bisection bracket (about 29 degrees of front-wheel steering).
U_MAX_HIGH = 0.5
#: ``T_p = 0`` runs with a preview of this many control periods (module docstring).
ZERO_HORIZON_STEPS = 2
#: The reference lines: variant name -> (composition, meaning).
REFERENCES = {
    "standard": ("standard", "standard CBF (no preview)"),
    "prev-full": ("prev", f"Prev-CBF, exact {DEFAULT_PREVIEW_HORIZON:g} s preview, no bound"),
}


@dataclass(frozen=True)
class PreviewStudy:
    """Parameters of the study (SI units; see the module docstring).

    ``roads``: number of random roads besides the default road (an int >= 0); ``road_seed``:
    seed of the first; ``road_length`` (m) and ``design_speed`` (m/s, which gives the curvature
    bound) of the random roads; ``horizons``: the preview horizons ``T_p`` (s, >= 0); ``u_max``:
    the steering bound (rad) of the intervention metrics; ``resolution`` (rad) of the bisection;
    ``v0`` (m/s), ``dt`` (s), ``alpha`` (1/s), ``duration`` (s; None: each road's length / v0):
    as :class:`~experiments.lane_keeping.LaneKeepingExperiment` (None: its defaults). Every
    value is checked at construction, here or by the experiments built for it (a one-line
    :class:`~prevlane.errors.ConfigurationError` naming it).
    """

    roads: int = 2
    road_seed: int = 0
    road_length: float = DEFAULT_ROAD_LENGTH
    design_speed: float = DEFAULT_DESIGN_SPEED
    horizons: tuple[float, ...] = DEFAULT_HORIZONS
    u_max: float = DEFAULT_U_MAX
    resolution: float = DEFAULT_RESOLUTION
    v0: float = DEFAULT_V0
    dt: float = DEFAULT_DT
    alpha: float | None = None
    duration: float | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "roads", integer("roads", self.roads, minimum=0))
        set_(self, "road_seed", integer("road_seed", self.road_seed, minimum=0))
        set_(self, "road_length", positive_float("road_length", self.road_length, unit="m"))
        set_(self, "design_speed", positive_float("design_speed", self.design_speed, unit="m/s"))
        set_(self, "u_max", positive_float("u_max", self.u_max, unit="rad"))
        resolution = positive_float("resolution", self.resolution, unit="rad")
        if resolution >= U_MAX_HIGH:
            raise ConfigurationError(
                f"resolution must be < {U_MAX_HIGH:g} rad (the bisection bracket), got "
                f"{resolution:g} rad",
                field="resolution",
            )
        set_(self, "resolution", resolution)
        values = self.horizons
        if isinstance(values, str | bytes) or not hasattr(values, "__iter__"):
            values = (values,)
        horizons = tuple(nonnegative_float("horizons", h, unit="s") for h in values)
        if not horizons or len(set(horizons)) != len(horizons):
            raise ConfigurationError(
                f"horizons must be distinct preview horizons >= 0 (s), got {self.horizons!r}",
                field="horizons",
            )
        set_(self, "horizons", tuple(sorted(horizons)))
        _ = self.experiments  # builds (checks) every experiment and road now

    # -- what is run --------------------------------------------------------------------------

    @property
    def curvature_bound(self) -> float:
        """``K = 1 / R_min(design_speed)`` (1/m)."""
        return 1.0 / min_radius(self.design_speed)

    def road_sources(self) -> list[dict[str, Any]]:
        """The road keys of every road: the default road, then the random ones."""
        sources: list[dict[str, Any]] = [{}]
        for i in range(self.roads):
            sources.append(
                {
                    "road": "random",
                    "road_seed": self.road_seed + i,
                    "road_params": {"length": self.road_length, "design_speed": self.design_speed},
                }
            )
        return sources

    def run_horizon(self, horizon: float) -> float:
        """The preview horizon (s) a study horizon runs with (``T_p = 0``: the shortest)."""
        return horizon if horizon > 0.0 else ZERO_HORIZON_STEPS * self.dt

    def variants(self) -> list[tuple[str, float | None]]:
        """``(variant, horizon)``: ``("prev", T_p)`` per horizon, then the references (None)."""
        return [("prev", h) for h in self.horizons] + [(name, None) for name in REFERENCES]

    @cached_property
    def experiments(self) -> dict[tuple[int, str, float | None], LaneKeepingExperiment]:
        """The experiment of every ``(road index, variant, horizon)``, built (checked)."""
        bound = self.curvature_bound
        out = {}
        for i, source in enumerate(self.road_sources()):
            for variant, horizon in self.variants():
                common = dict(source, v0=self.v0, dt=self.dt, u_max_values=(self.u_max,))
                if self.alpha is not None:
                    common["alpha"] = self.alpha
                if self.duration is not None:
                    common["duration"] = self.duration
                if variant == "prev":
                    options = dict(preview_horizon=self.run_horizon(horizon), curvature_bound=bound)
                else:
                    options = {}
                name = REFERENCES[variant][0] if variant in REFERENCES else variant
                try:
                    experiment = LaneKeepingExperiment(
                        **common, **options, filters=(name,), rescue_time=False
                    )
                except ConfigurationError as exc:
                    if exc.field != "curvature_bound":
                        raise
                    raise ConfigurationError(
                        f"design_speed = {self.design_speed:g} m/s gives the curvature bound "
                        f"1/R_min = {bound:.4g} 1/m, but road {i} is sharper: {exc}",
                        field="design_speed",
                    ) from None
                out[(i, variant, horizon)] = experiment
        return out

    # -- one episode, stopped at the first failure ----------------------------------------------

    @staticmethod
    def passes(experiment: LaneKeepingExperiment, name: str, u_max: float) -> bool:
        """True if composition ``name`` at ``u_max`` (rad) is feasible at every step and keeps
        ``|y| <= y_max + SAFE_TOL`` at every control instant of ``experiment``'s run; the run
        stops at the first step that fails. The loop is the experiment's (its road, initial
        state, timing, delay and observed previews)."""
        composition = experiment.composition(name, u_max)
        if not composition.feasible:
            return False
        config = experiment.config()
        schedule = PreviewSchedule(
            as_signal(experiment.disturbance), config.grid, 0.0, config.dt, config.n_steps
        )
        options = experiment.knowledge.loop_options(experiment.v0)
        observed = options.pop("observed", None)
        loop = ClosedLoop(
            ExactStepper(experiment.system, config.dt),
            schedule,
            experiment.x0,
            legacy=composition.legacy,
            safety_filter=composition.safety_filter,
            observed=None if observed is None else observed(schedule),
            **options,
        )
        limit = experiment.params.y_max + SAFE_TOL
        for _ in range(config.n_steps):
            record = loop.step()
            if not record.result.feasible or abs(float(record.x_next[0])) > limit:
                return False
        return True

    def smallest_u_max(self, experiment: LaneKeepingExperiment, name: str) -> float | None:
        """The smallest ``u_max`` (rad) that :meth:`passes`, by bisection to ``resolution`` on
        ``[0, U_MAX_HIGH / 2]`` if its upper end passes, else on ``[U_MAX_HIGH / 2,
        U_MAX_HIGH]``; None if even ``U_MAX_HIGH`` fails."""
        low, high = 0.0, 0.5 * U_MAX_HIGH
        if not self.passes(experiment, name, high):
            low, high = high, U_MAX_HIGH
            if not self.passes(experiment, name, high):
                return None
        while high - low > self.resolution:
            middle = 0.5 * (low + high)
            if self.passes(experiment, name, middle):
                high = middle
            else:
                low = middle
        return high

    # -- the study ----------------------------------------------------------------------------

    def run(self, progress: Callable[[int, int], None] | None = None) -> list[dict[str, Any]]:
        """One record per road and variant: the lane-keeping record at ``u_max`` (its metrics
        and parameters) with ``variant``, ``horizon`` (the study's ``T_p``, s; None for the
        references), ``road_index``, ``u_max_min`` (rad or None) and ``resolution``.
        ``progress(done, total)`` after each record."""
        records = []
        items = list(self.experiments.items())
        for done, ((i, variant, horizon), experiment) in enumerate(items, start=1):
            name = experiment.filters[0]
            record, _ = experiment.run_one(name, self.u_max)
            record.update(
                variant=variant,
                horizon=horizon,
                road_index=i,
                u_max_min=self.smallest_u_max(experiment, name),
                resolution=self.resolution,
                design_speed=self.design_speed,
            )
            records.append(record)
            if progress is not None:
                progress(done, len(items))
        return records


def _mean(values: Sequence[float | None]) -> float | None:
    given = [v for v in values if v is not None]
    return float(np.mean(given)) if given else None


def summarise(records: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per variant and horizon (in the order of the records) over the roads:
    ``u_max_min_max`` (the bound that works on every road; None if one road has none),
    ``u_max_min_mean``, and the means of ``intervention_l1``, ``first_intervention_time`` (over
    the roads where the filter intervened), ``active_fraction``; ``roads``, ``unsafe`` and
    ``infeasible`` count the roads (the last two at ``u_max``)."""
    groups: dict[tuple[str, float | None], list[dict[str, Any]]] = {}
    for record in records:
        groups.setdefault((record["variant"], record["horizon"]), []).append(record)
    rows = []
    for (variant, horizon), group in groups.items():
        minima = [r["u_max_min"] for r in group]
        rows.append(
            {
                "variant": variant,
                "horizon": horizon,
                "label": REFERENCES[variant][1] if variant in REFERENCES else "Prev-CBF, limited",
                "roads": len(group),
                "u_max": group[0]["u_max"],
                "v0": group[0]["v0"],
                "u_max_min_max": None if None in minima else max(minima),
                "u_max_min_mean": _mean(minima),
                "intervention_l1": _mean([r["intervention_l1"] for r in group]),
                "first_intervention_time": _mean([r["first_intervention_time"] for r in group]),
                "active_fraction": _mean([r["active_fraction"] for r in group]),
                "unsafe": sum(r["safe"] is False for r in group),
                "infeasible": sum(r["feasible"] is False for r in group),
            }
        )
    return rows


def figure(rows: Sequence[dict[str, Any]], path: Any) -> Any:
    """Four panels against ``T_p`` (s): the smallest feasible and safe ``u_max`` (the largest
    over the roads, and their mean), the intervention L1, the first intervention time and the
    fraction of intervening steps at the common ``u_max``; the references as horizontal lines.
    Written to ``path`` (PNG); returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    limited = [r for r in rows if r["variant"] == "prev"]
    references = [r for r in rows if r["variant"] != "prev"]
    horizons = [r["horizon"] for r in limited]
    panels = (
        ("u_max_min_max", "smallest safe u_max (rad)"),
        ("intervention_l1", "intervention L1 (rad s)"),
        ("first_intervention_time", "first intervention (s)"),
        ("active_fraction", "intervening steps (fraction)"),
    )
    styles = {"standard": ("tab:blue", "--"), "prev-full": ("tab:red", ":")}
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    u_common = rows[0]["u_max"] if rows else math.nan
    for ax, (key, title) in zip(axes.flat, panels, strict=True):
        values = [math.nan if r[key] is None else r[key] for r in limited]
        ax.plot(horizons, values, "o-", color="tab:red", label="Prev-CBF, limited preview")
        if key == "u_max_min_max":
            means = [
                math.nan if r["u_max_min_mean"] is None else r["u_max_min_mean"] for r in limited
            ]
            ax.plot(horizons, means, "o", mfc="none", color="tab:red", label="mean over roads")
        for r in references:
            if r[key] is not None:
                color, ls = styles.get(r["variant"], ("k", "-"))
                ax.axhline(r[key], color=color, ls=ls, lw=1.4, label=r["label"])
        ax.set_title(title if key == "u_max_min_max" else f"{title} at u_max = {u_common:g}")
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("preview horizon T_p (s)")
    axes[0, 0].legend(fontsize=8)
    n_roads = rows[0]["roads"] if rows else 0
    v0 = rows[0]["v0"] if rows else math.nan
    fig.suptitle(f"The value of preview: lane keeping on {n_roads} road(s) at {v0:g} m/s")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
