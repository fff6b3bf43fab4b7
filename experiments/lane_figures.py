"""Figures of the lane-keeping experiment (analogues of the paper's Fig. 3 and road views).

(a) :func:`figure_lateral`: ``y(t)`` with the bounds ``+-y_max`` per filter, one panel per
``u_max`` (Fig. 3 left); (b) :func:`figure_interventions`: ``u - sat(k(x))`` over time (Fig. 3
right); both mark the latest rescue time ``t*`` of each bound (a vertical line, the records'
``latest_rescue_time``: the last instant from which the LQR-alone run could still be kept in
the band); (c) :func:`figure_top_view`: the road from above with the ego paths and where the LQR
alone leaves the band; (d) :func:`figure_curvature_preview`: ``kappa(s)`` with the preview
window at the first intervention of the Prev-CBF.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from prevlane.roads import Road  # noqa: E402

from prevlane.sim import Trajectory  # noqa: E402

STYLE = {
    "none": {"color": "0.35", "ls": "-", "lw": 1.4, "label": "LQR alone"},
    "standard": {"color": "tab:blue", "ls": "--", "lw": 1.6, "label": "standard CBF"},
    "prev": {"color": "tab:red", "ls": "-", "lw": 1.6, "label": "Prev-CBF"},
    "prev-ct": {"color": "tab:orange", "ls": ":", "lw": 1.2, "label": "Prev-CBF (cont.-time)"},
    "mpc": {"color": "tab:green", "ls": "-.", "lw": 1.4, "label": "MPC safety filter"},
    "prev-servo": {"color": "tab:brown", "ls": "-", "lw": 1.6, "label": "Prev-CBF (servo-aware)"},
}
#: Drawing order of the lateral plots (the dashed standard CBF on top of the Prev-CBF).
ORDER = ("none", "mpc", "prev", "prev-servo", "prev-ct", "standard")
#: Drawing order of the intervention plot (the Prev-CBF on top of the chattering ones).
ORDER_INTERVENTIONS = ("standard", "prev-ct", "mpc", "prev-servo", "prev")
#: The marker of the latest rescue time ``t*`` (a vertical line).
RESCUE_STYLE = {"color": "tab:purple", "ls": (0, (1, 2)), "lw": 1.6}
#: The label of that marker (its legend entry begins with it).
RESCUE_LABEL = "t* (latest rescue)"

Trajectories = dict[tuple[str, float], Trajectory]


def _style(name: str, **overrides: Any) -> dict[str, Any]:
    style = dict(STYLE.get(name, {"color": "k", "ls": "-", "lw": 1.0, "label": name}))
    style.update(overrides)
    return style


def _u_values(records: Sequence[dict[str, Any]]) -> list[float]:
    return sorted({float(r["u_max"]) for r in records})


def highlight_u_max(records: Sequence[dict[str, Any]], preferred: float = 0.18) -> float:
    """The ``u_max`` shown in the single-bound figures: ``preferred`` if run, else the middle."""
    values = _u_values(records)
    if any(abs(u - preferred) < 1e-12 for u in values):
        return preferred
    return values[len(values) // 2]


def _record(records, name: str, u_max: float) -> dict[str, Any] | None:
    for r in records:
        if r["filter"] == name and abs(float(r["u_max"]) - u_max) < 1e-12:
            return r
    return None


def _infeasible_note(ax, records, u_max: float) -> None:
    notes = [
        f"{STYLE.get(r['filter'], {}).get('label', r['filter'])}: infeasible "
        f"(a_max = {r['a_max']:.3g} m/s$^2$)"
        for r in records
        if abs(float(r["u_max"]) - u_max) < 1e-12
        and r.get("feasible") is False
        and r.get("max_abs_y") is None
    ]
    if notes:
        ax.text(
            0.02,
            0.03,
            "\n".join(notes),
            transform=ax.transAxes,
            fontsize=8,
            va="bottom",
            ha="left",
            color="tab:blue",
            bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none"},
        )


def rescue_time(records: Sequence[dict[str, Any]], u_max: float) -> float | None:
    """The records' ``latest_rescue_time`` (s) at ``u_max``: None where none is recorded."""
    for r in records:
        t_star = r.get("latest_rescue_time")
        if abs(float(r["u_max"]) - u_max) < 1e-12 and t_star is not None:
            return float(t_star)
    return None


def _mark_rescue_time(ax, records: Sequence[dict[str, Any]], u_max: float) -> None:
    """A vertical line at ``t*`` of ``u_max`` labelled with its value (nothing without one)."""
    t_star = rescue_time(records, u_max)
    if t_star is not None:
        ax.axvline(t_star, label=f"{RESCUE_LABEL} = {t_star:.2f} s", **RESCUE_STYLE)


def _figure_legend(fig, axes) -> None:
    """One legend for all panels (a filter may be missing from some of them)."""
    seen: dict[str, Any] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(label, handle)
    if seen:
        fig.legend(
            list(seen.values()),
            list(seen),
            loc="outside lower center",
            ncols=min(len(seen), 2 if len(axes) == 1 else 4),  # one panel is narrow
            fontsize=8,
        )


def _panels(n: int, title: str):
    fig, axes = plt.subplots(
        1, n, figsize=(4.6 * n, 4.0), sharey=True, constrained_layout=True, squeeze=False
    )
    fig.suptitle(title)
    return fig, axes[0]


def figure_lateral(
    trajectories: Trajectories, records: Sequence[dict[str, Any]], y_max: float, path: Path
) -> Path:
    """(a) ``y(t)`` and the bounds ``+-y_max`` for each filter, one panel per ``u_max``, with
    the latest rescue time; saved to ``path``."""
    fig = lateral_figure(trajectories, records, y_max)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def lateral_figure(
    trajectories: Trajectories, records: Sequence[dict[str, Any]], y_max: float
) -> Any:
    """The matplotlib figure of :func:`figure_lateral` (the caller closes it)."""
    u_values = _u_values(records)
    fig, axes = _panels(len(u_values), "lateral offset y(t) and lane bounds")
    for ax, u_max in zip(axes, u_values, strict=True):
        for name in ORDER:
            traj = trajectories.get((name, u_max))
            if traj is not None:
                ax.plot(traj.t, traj.y, **_style(name))
        for sign in (1, -1):
            ax.axhline(sign * y_max, color="k", ls=(0, (4, 3)), lw=1.0)
        _mark_rescue_time(ax, records, u_max)
        _infeasible_note(ax, records, u_max)
        ax.set_title(f"u_max = {u_max:g} rad")
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("y (m)")
    _figure_legend(fig, axes)
    return fig


def figure_interventions(
    trajectories: Trajectories, records: Sequence[dict[str, Any]], path: Path
) -> Path:
    """(b) the intervention ``u - sat(k(x))`` (rad) over time for each filter, with the latest
    rescue time; saved to ``path``."""
    fig = interventions_figure(trajectories, records)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def interventions_figure(trajectories: Trajectories, records: Sequence[dict[str, Any]]) -> Any:
    """The matplotlib figure of :func:`figure_interventions` (the caller closes it)."""
    u_values = _u_values(records)
    fig, axes = _panels(len(u_values), "intervention u - sat(k(x)) of the safety filters")
    for ax, u_max in zip(axes, u_values, strict=True):
        for name in ORDER_INTERVENTIONS:
            traj = trajectories.get((name, u_max))
            if traj is None:
                continue
            du = traj.u[:, 0] - traj.u_nominal[:, 0]
            r = _record(records, name, u_max)
            t1 = None if r is None else r.get("first_intervention_time")
            label = STYLE[name]["label"] + (f", first at {t1:.2f} s" if t1 is not None else "")
            ax.plot(traj.t, du, **_style(name, label=label))
        _mark_rescue_time(ax, records, u_max)
        _infeasible_note(ax, records, u_max)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_title(f"u_max = {u_max:g} rad")
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    axes[0].set_ylabel("u - sat(k) (rad)")
    return fig


def _departure(traj: Trajectory, y_max: float) -> int | None:
    out = np.flatnonzero(np.abs(traj.y) > y_max)
    return int(out[0]) if out.size else None


def _draw_road(ax, road: Road, s: np.ndarray, y_max: float) -> None:
    half = 0.5 * road.lane_width
    ax.plot(*road.position(s, 0.0), color="0.6", lw=0.8, ls=(0, (6, 4)), label="centre line")
    for sign in (1, -1):
        ax.plot(
            *road.position(s, sign * half),
            color="k",
            lw=1.2,
            label="lane edges" if sign > 0 else None,
        )
    xs_up, ys_up = road.position(s, y_max)
    xs_lo, ys_lo = road.position(s, -y_max)
    ax.fill(
        np.concatenate([xs_up, xs_lo[::-1]]),
        np.concatenate([ys_up, ys_lo[::-1]]),
        color="tab:green",
        alpha=0.15,
        lw=0,
        label=f"|y| <= {y_max:g} m",
    )


def figure_top_view(
    road: Road,
    v0: float,
    trajectories: Trajectories,
    records: Sequence[dict[str, Any]],
    y_max: float,
    path: Path,
    zoom_length: float = 30.0,
) -> Path:
    """(c) The road from above, the ego paths ``road.position(v0 t, y(t))`` and the point where
    the LQR alone leaves the band (left: whole road; right: zoom around that point)."""
    u_max = highlight_u_max(records)
    fig, (ax_all, ax_zoom) = plt.subplots(
        1, 2, figsize=(13, 5.2), constrained_layout=True, gridspec_kw={"width_ratios": [1.3, 1.0]}
    )
    s_end = max(road.length, max((tr.t[-1] * v0 for tr in trajectories.values()), default=0.0))
    s = np.linspace(0.0, s_end, max(400, int(s_end / 0.5)))
    none = trajectories.get(("none", u_max))
    k_out = None if none is None else _departure(none, y_max)
    s_out = None if k_out is None else float(v0 * none.t[k_out])
    if s_out is None:  # no departure: zoom on the largest offset of the LQR alone (or the middle)
        s_out = float(v0 * none.t[np.argmax(np.abs(none.y))]) if none is not None else s_end / 2
    for ax, (lo, hi) in (
        (ax_all, (0.0, s_end)),
        (ax_zoom, (s_out - 0.25 * zoom_length, s_out + 0.75 * zoom_length)),
    ):
        window = s[(s >= lo) & (s <= hi)]
        _draw_road(ax, road, window, y_max)
        for name in ORDER:
            traj = trajectories.get((name, u_max))
            if traj is None:
                continue
            s_ego = v0 * traj.t
            keep = (s_ego >= lo) & (s_ego <= hi)
            ax.plot(*road.position(s_ego[keep], traj.y[keep]), **_style(name))
        if k_out is not None:
            ax.plot(
                *road.position(float(v0 * none.t[k_out]), float(none.y[k_out])),
                "kx",
                ms=10,
                mew=2,
                label=f"LQR alone leaves the band (t = {none.t[k_out]:.2f} s)",
            )
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
        ax.grid(alpha=0.3)
    x0, y0 = road.position(s_out - 0.25 * zoom_length, 0.0)
    x1, y1 = road.position(s_out + 0.75 * zoom_length, 0.0)
    ax_all.plot([x0, x1], [y0, y1], color="tab:purple", lw=6, alpha=0.3, label="zoomed part")
    ax_all.set_ylabel("y (m)")
    ax_all.set_title(f"road from above (u_max = {u_max:g} rad)")
    ax_zoom.set_title(f"zoom: {zoom_length:g} m of road around the departure")
    ax_zoom.legend(fontsize=7, loc="upper left", framealpha=0.9)
    ax_all.legend(fontsize=7, loc="best")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_curvature_preview(
    road: Road,
    v0: float,
    preview_horizon: float,
    trajectories: Trajectories,
    records: Sequence[dict[str, Any]],
    y_max: float,
    path: Path,
) -> Path:
    """(d) ``kappa(s)`` with the preview window ``[s_ego, s_ego + v0 T_p]`` at the first
    intervention of the Prev-CBF, above ``y(s)`` of the runs."""
    u_max = highlight_u_max(records)
    fig, (ax_k, ax_y) = plt.subplots(
        2,
        1,
        figsize=(10, 6.2),
        sharex=True,
        constrained_layout=True,
        gridspec_kw={"height_ratios": [1.2, 1.0]},
    )
    s_end = max(road.length, max((tr.t[-1] * v0 for tr in trajectories.values()), default=0.0))
    s = np.linspace(-0.02 * s_end, 1.02 * s_end, 2000)
    ax_k.plot(s, road.curvature(s), color="k", lw=1.5, label="curvature kappa(s)")
    prev_name = next((n for n in ("prev", "prev-ct") if (n, u_max) in trajectories), None)
    r = None if prev_name is None else _record(records, prev_name, u_max)
    t1 = None if r is None else r.get("first_intervention_time")
    for name in ORDER:
        traj = trajectories.get((name, u_max))
        if traj is not None:
            ax_y.plot(v0 * traj.t, traj.y, **_style(name))
    for sign in (1, -1):
        ax_y.axhline(sign * y_max, color="k", ls=(0, (4, 3)), lw=1.0)
    if t1 is not None:
        s_ego = v0 * t1
        for ax in (ax_k, ax_y):
            ax.axvspan(
                s_ego,
                s_ego + v0 * preview_horizon,
                color="tab:red",
                alpha=0.12,
                label=f"preview window {v0 * preview_horizon:g} m" if ax is ax_k else None,
            )
            ax.axvline(
                s_ego,
                color="tab:red",
                lw=1.2,
                label=(
                    f"ego at first {STYLE[prev_name]['label']} intervention "
                    f"(t = {t1:.2f} s, s = {s_ego:.1f} m)"
                )
                if ax is ax_k
                else None,
            )
    else:
        ax_k.text(0.5, 0.9, "the Prev-CBF never intervened", transform=ax_k.transAxes, ha="center")
    ax_k.axhline(0.0, color="0.5", lw=0.6)
    ax_k.set_ylabel("kappa (1/m)")
    ax_k.set_title(
        f"road curvature and the preview at the first Prev-CBF intervention (u_max = {u_max:g} rad)"
    )
    ax_k.legend(fontsize=8, loc="best")
    ax_k.grid(alpha=0.3)
    ax_y.set_xlabel("arc length s (m)")
    ax_y.set_ylabel("y (m)")
    ax_y.legend(fontsize=7, loc="best")
    ax_y.grid(alpha=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def all_figures(experiment, records, trajectories, out: Path) -> list[Path]:
    """The four figures of :class:`~experiments.lane_keeping.LaneKeepingExperiment` in ``out``."""
    y_max = experiment.params.y_max
    road = experiment.road_geometry
    return [
        figure_lateral(trajectories, records, y_max, out / "lane_lateral.png"),
        figure_interventions(trajectories, records, out / "lane_interventions.png"),
        figure_top_view(
            road, experiment.v0, trajectories, records, y_max, out / "lane_top_view.png"
        ),
        figure_curvature_preview(
            road,
            experiment.v0,
            experiment.preview_horizon,
            trajectories,
            records,
            y_max,
            out / "lane_curvature_preview.png",
        ),
    ]
