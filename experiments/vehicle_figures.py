"""Figures of the vehicle study (:mod:`experiments.vehicle_study`): where the guarantee ends.

(a) :func:`figure_excess`: for every run, the worst excess beyond the band (m, log scale; a run
inside the band is drawn on the axis floor) against the largest lateral acceleration the car
reached (m/s^2), a marker per filter, one panel per (plant model, v0, u_max); the friction limit
``mu p_dy1 g`` of the runs is the dashed vertical line. The runs that leave the band and how
hard the car was cornering then show where the linear model stops being a safe stand-in.
(b) :func:`figure_speed_profile`: a scenario that slows for curves: the road's curvature and the
reference speed over the station with the lateral acceleration ``v_ref^2 |kappa|`` it asks for.

Both take the study's records (or a scenario) as they are; nothing is simulated here.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from prevlane.experiments.lane_figures import STYLE  # noqa: E402

__all__ = [
    "EXCESS_FLOOR",
    "excess_figure",
    "figure_excess",
    "figure_speed_profile",
    "vehicle_figures",
]

#: Where a run that stays in the band is drawn on the log axis of the excess (m).
EXCESS_FLOOR = 1e-7
_MARKERS = {"none": "x", "standard": "s", "prev": "o", "prev-servo": "D", "prev-ct": "^"}


def _panel_keys(records: Sequence[dict[str, Any]]) -> list[tuple[str, float, float]]:
    keys = {
        (r["plant_model"], r["v0"], r["u_max"]) for r in records if r.get("violations") is not None
    }
    return sorted(keys)


def _margin_label(record: dict[str, Any]) -> str:
    """``""`` without a margin, else ``", margin auto"`` or ``", margin M m"`` (hollow marks)."""
    choice = record.get("model_margin_choice", "none")
    if choice in ("none", None) or (record["filter"] == "none"):
        return ""
    return ", margin auto" if choice == "auto" else f", margin {float(choice):g} m"


def figure_excess(records: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """Figure (a) of the module docstring (:func:`excess_figure`) saved to ``path`` (.png)."""
    fig = excess_figure(records)
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def excess_figure(records: Sequence[dict[str, Any]]) -> Any:
    """Figure (a) of the module docstring from the study's ``records`` (a matplotlib Figure,
    one scatter per filter and margin). Runs that were not made (``violations`` None: refused
    margins, no authority) are left out and counted in the panel's title; no run made at all is
    a ``ValueError``."""
    keys = _panel_keys(records)
    if not keys:
        raise ValueError("no run of the records was made: nothing to draw")
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.6), squeeze=False)
    for ax, (model, v0, u_max) in zip(axes[0], keys, strict=True):
        runs = [r for r in records if (r["plant_model"], r["v0"], r["u_max"]) == (model, v0, u_max)]
        made = [r for r in runs if r.get("violations") is not None]
        series = dict.fromkeys((r["filter"], _margin_label(r)) for r in made)
        for number, (name, margin) in enumerate(series):
            mine = [r for r in made if (r["filter"], _margin_label(r)) == (name, margin)]
            x = np.array([r["max_lateral_acceleration"] for r in mine])
            y = np.maximum([r["worst_excess"] for r in mine], EXCESS_FLOOR)
            style = STYLE.get(name, {"color": f"C{number}", "label": name})
            bad = sum(1 for r in mine if r["violations"])
            marker = _MARKERS.get(name, "o")
            colour = style["color"]
            if marker == "x":  # a line marker has no face to leave hollow
                colours = {"color": colour}
            else:
                colours = {"facecolors": colour if margin == "" else "none", "edgecolors": colour}
            ax.scatter(
                x,
                y,
                s=14,
                marker=marker,
                alpha=0.7,
                label=f"{style['label']}{margin} ({bad}/{len(mine)} leave)",
                **colours,
            )
        limits = {r["friction_limit"] for r in made}
        for limit in sorted(limits):
            ax.axvline(limit, color="0.4", ls="--", lw=1.0)
        ax.set_yscale("log")
        ax.set_xlabel("max lateral acceleration reached (m/s$^2$)")
        ax.set_ylabel("worst excess beyond the band (m)")
        skipped = len(runs) - len(made)
        title = f"{model}, v0 = {v0:g} m/s, u_max = {u_max:g} rad"
        ax.set_title(title + (f"\n({skipped} runs not made)" if skipped else ""), fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.suptitle(
        f"in-band runs at {EXCESS_FLOOR:g} m; dashed: friction limit; hollow: with a margin",
        fontsize=8,
    )
    fig.tight_layout()
    return fig


def figure_speed_profile(scenario: Any, path: str | Path) -> Path:
    """Figure (b) of the module docstring of a
    :class:`~experiments.vehicle_study.VehicleScenario` that slows for curves, to ``path``."""
    profile = scenario.speed_profile
    if profile is None:
        raise ValueError("the scenario drives at a constant speed: it has no speed profile")
    s = profile.stations
    kappa = np.asarray(scenario.road.curvature(s), dtype=float)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7.0, 4.6), sharex=True)
    top.plot(s, kappa * 1e3, color="0.3", lw=1.2)
    top.set_ylabel("curvature (1/km)")
    top.set_title(
        f"road {scenario.road_label}: slowing for curves to "
        f"{scenario.curve_lateral_acceleration:g} m/s$^2$ from {scenario.v0:g} m/s",
        fontsize=9,
    )
    bottom.plot(s, profile.speeds, color="tab:blue", lw=1.4, label="reference speed (m/s)")
    bottom.plot(
        s,
        profile.speeds**2 * np.abs(kappa),
        color="tab:red",
        lw=1.2,
        label="v$^2$|kappa| (m/s$^2$)",
    )
    bottom.set_xlabel("station s (m)")
    bottom.legend(fontsize=8)
    for ax in (top, bottom):
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def vehicle_figures(
    records: Sequence[dict[str, Any]], out_dir: str | Path, scenario: Any = None
) -> list[Path]:
    """The study's figures in ``out_dir`` (made if missing): ``vehicle_excess.png`` of
    ``records``, and ``vehicle_speed_profile.png`` of ``scenario`` when it slows for curves."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [figure_excess(records, out / "vehicle_excess.png")]
    if scenario is not None and scenario.speed_profile is not None:
        paths.append(figure_speed_profile(scenario, out / "vehicle_speed_profile.png"))
    return paths
