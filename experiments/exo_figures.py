"""Figures of the exoskeleton experiment (analogues of the paper's Fig. 1 and Fig. 2)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from prevlane.sim import Trajectory  # noqa: E402

STYLE = {
    "none": {"color": "0.35", "ls": "-", "label": "no filter"},
    "standard": {"color": "tab:blue", "ls": "--", "label": "standard CBF"},
    "prev": {"color": "tab:red", "ls": "-", "label": "Prev-CBF"},
    "mpc": {"color": "tab:green", "ls": "-.", "label": "MPC safety filter"},
}
#: The filters whose first interventions are plotted against ``u_max``.
INTERVENING = ("standard", "prev", "mpc")


def _violation_time(records: list[dict[str, Any]]) -> float | None:
    for r in records:
        if r["filter"] == "none" and r.get("first_violation_time") is not None:
            return r["first_violation_time"]
    return None


def figure_trajectories(
    trajectories: dict[tuple[str, float], Trajectory],
    records: list[dict[str, Any]],
    y_max: float,
    path: Path,
    u_max_values: tuple[float, ...] = (1.115, 1.8),
) -> Path:
    """Fig. 1 analogue: e(t) with the bounds (left) and u(t) (right)."""
    fig, (ax_e, ax_u) = plt.subplots(1, 2, figsize=(12, 4.2), constrained_layout=True)
    none = next((tr for (name, _), tr in trajectories.items() if name == "none"), None)
    if none is not None:
        ax_e.plot(none.t, none.y, **_style("none"))
        ax_u.plot(none.t, none.u[:, 0], **_style("none"))
    widths = {u: 1.0 + 0.8 * i for i, u in enumerate(u_max_values)}
    for (name, u_max), traj in sorted(trajectories.items()):
        if name == "none" or u_max not in widths:
            continue
        style = _style(name, f" u_max={u_max:g}")
        style["lw"] = widths[u_max]
        ax_e.plot(traj.t, traj.y, **style)
        ax_u.plot(traj.t, traj.u[:, 0], **style)
    for sign in (1, -1):
        ax_e.axhline(sign * y_max, color="k", ls=":", lw=1.2)
    t_violation = _violation_time(records)
    for ax in (ax_e, ax_u):
        if t_violation is not None:
            ax.axvline(t_violation, color="0.5", ls="-.", lw=1)
            ax.annotate(
                f"first violation\nwithout filter: {t_violation:.3f} s",
                (t_violation, 0.97),
                xycoords=("data", "axes fraction"),
                ha="left",
                va="top",
                fontsize=8,
            )
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3)
    ax_e.set_ylabel("angular error e (rad)")
    ax_u.set_ylabel("input u (N m)")
    ax_e.legend(fontsize=8, loc="lower left")
    ax_e.set_title("angular error and bounds")
    ax_u.set_title("input (legacy k = 0, so u is the intervention)")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def figure_interventions(
    records: list[dict[str, Any]],
    trajectories: dict[tuple[str, float], Trajectory],
    path: Path,
    u_range: tuple[float, float] = (1.0, 2.0),
) -> Path:
    """Fig. 2 analogue: first intervention time vs u_max, and stopping times as box plots."""
    fig, (ax_t, ax_s) = plt.subplots(1, 2, figsize=(12, 4.2), constrained_layout=True)
    for name in INTERVENING:
        rows = [
            r for r in records if r["filter"] == name and u_range[0] <= r["u_max"] <= u_range[1]
        ]
        pts = [
            (r["u_max"], r["first_intervention_time"])
            for r in rows
            if r.get("first_intervention_time") is not None
        ]
        if pts:
            u, t = zip(*pts, strict=True)
            ax_t.plot(u, t, marker="o", **_style(name))
        infeasible = [
            r["u_max"] for r in rows if r.get("feasible") is False and r.get("max_abs_y") is None
        ]
        if infeasible:
            ax_t.plot(
                infeasible,
                [0.0] * len(infeasible),
                "x",
                color=STYLE[name]["color"],
                label=f"{STYLE[name]['label']} infeasible",
            )
    t_violation = _violation_time(records)
    if t_violation is not None:
        ax_t.axhline(t_violation, color="0.5", ls="-.", lw=1, label="violation without filter")
    ax_t.set_xlabel("u_max (N m)")
    ax_t.set_ylabel("first intervention time (s)")
    ax_t.grid(alpha=0.3)
    ax_t.legend(fontsize=8)
    u_values = sorted({u for (_, u) in trajectories if u_range[0] <= u <= u_range[1]})
    offsets = {"standard": -0.18, "prev": 0.18}
    for name in ("standard", "prev"):
        data, pos = [], []
        for i, u in enumerate(u_values):
            traj = trajectories.get((name, u))
            if traj is None:
                continue
            st = traj.stopping_time[np.isfinite(traj.stopping_time) & (traj.stopping_time > 0)]
            if st.size:
                data.append(st)
                pos.append(i + offsets[name])
        if data:
            box = ax_s.boxplot(
                data,
                positions=pos,
                widths=0.3,
                patch_artist=True,
                showfliers=False,
                manage_ticks=False,
                whis=(5, 95),
            )
            for patch in box["boxes"]:
                patch.set_facecolor(STYLE[name]["color"])
                patch.set_alpha(0.45)
            ax_s.plot(
                [], [], color=STYLE[name]["color"], lw=6, alpha=0.45, label=STYLE[name]["label"]
            )
    ax_s.set_xticks(range(len(u_values)), [f"{u:g}" for u in u_values])
    ax_s.set_xlabel("u_max (N m)")
    ax_s.set_ylabel("stopping time T_s (s)")
    ax_s.grid(alpha=0.3)
    ax_s.legend(fontsize=8)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _style(name: str, suffix: str = "") -> dict[str, Any]:
    s = dict(STYLE[name])
    s["label"] = s["label"] + suffix
    return s
