"""The sweep report's figures (:mod:`.report`): safe fraction and intervention L1 against
``u_max``, ECDFs of per-run values, filter compute time; one panel per condition."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from prevlane.experiments.sweep.frame import (
    FILTER_COLORS,
    FILTER_LABELS,
    FILTER_STYLES,
    U_MAX_UNITS,
    _fmt,
    _nanmedian,
    _simulated,
    numeric_column,
    wilson_interval,
)

__all__ = ["ecdf_steps", "save_figure"]


def _panels(frame: Any, conditions: list[str]) -> list[tuple[str, Any]]:
    if not conditions:
        return [("", frame)]
    out = []
    for values, group in frame.groupby(conditions, dropna=False, sort=True):
        values = values if isinstance(values, tuple) else (values,)
        title = ", ".join(f"{c} = {_fmt(v)}" for c, v in zip(conditions, values, strict=True))
        out.append((title, group))
    return out


def _figure(n_panels: int, width: float = 4.6, height: float = 3.4):
    import matplotlib.pyplot as plt

    cols = min(3, n_panels)
    rows = math.ceil(n_panels / cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(width * cols, height * rows), squeeze=False, constrained_layout=True
    )
    for ax in axes.flat[n_panels:]:
        ax.set_visible(False)
    return fig, list(axes.flat[:n_panels])


def _u_label(frame: Any) -> str:
    plants = list(frame["plant"].dropna().unique()) if "plant" in frame else []
    unit = U_MAX_UNITS.get(plants[0]) if len(plants) == 1 else None
    return f"input bound u_max ({unit})" if unit else "input bound u_max"


def save_figure(fig: Any, path: Path, pdf: bool) -> Path:
    """Write ``fig`` to ``path`` (PNG, 150 dpi; also PDF beside it if ``pdf``) and close it."""
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=150)
    if pdf:
        fig.savefig(path.with_suffix(".pdf"))
    plt.close(fig)
    return path


def _plot_band(ax: Any, name: str, x: Any, middle: Any, low: Any, high: Any) -> None:
    """The curve ``middle`` against ``x`` of the filter ``name`` (its colour, marker, line style
    and label) over the shaded band from ``low`` to ``high``."""
    color = FILTER_COLORS.get(name)
    marker, line = FILTER_STYLES.get(name, ("o", "-"))
    ax.plot(
        x,
        middle,
        marker=marker,
        linestyle=line,
        color=color,
        markersize=5,
        label=FILTER_LABELS.get(name, name),
    )
    ax.fill_between(x, low, high, color=color, alpha=0.15, linewidth=0)


def _label_panel(ax: Any, xlabel: str, ylabel: str, title: str) -> None:
    """The axis labels, the title and the grid of one panel."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)


def _fig_safe(panels, filters, u_label, path, pdf) -> Path:
    fig, axes = _figure(len(panels))
    for ax, (title, group) in zip(axes, panels, strict=True):
        for name in filters:
            sub = _simulated(group[group["filter"] == name])
            if sub.empty:
                continue
            us, frac, lo, hi = [], [], [], []
            for u, g in sub.groupby("u_max", sort=True):
                k, n = int(np.nansum(numeric_column(g, "safe"))), len(g)
                a, b = wilson_interval(k, n)
                us.append(u)
                frac.append(k / n)
                lo.append(a)
                hi.append(b)
            _plot_band(ax, name, us, frac, lo, hi)
        ax.set_ylim(-0.03, 1.03)
        _label_panel(
            ax, u_label, "fraction of runs safe", title or "fraction safe (95 % Wilson interval)"
        )
    axes[0].legend(fontsize=8)
    return save_figure(fig, path, pdf)


def _fig_l1(panels, filters, u_label, path, pdf) -> Path:
    fig, axes = _figure(len(panels))
    for ax, (title, group) in zip(axes, panels, strict=True):
        for name in filters:
            if name == "none":
                continue
            sub = _simulated(group[group["filter"] == name])
            if sub.empty:
                continue
            stats = []
            for u, g in sub.groupby("u_max", sort=True):
                v = numeric_column(g, "intervention_l1")
                v = v[~np.isnan(v)]
                if v.size:
                    stats.append((u, *np.percentile(v, [25, 50, 75])))
            if not stats:
                continue
            u, q1, q2, q3 = np.array(stats).T
            _plot_band(ax, name, u, q2, q1, q3)
        _label_panel(
            ax,
            u_label,
            "intervention L1 = integral |u - k| dt",
            title or "intervention (median, interquartile range)",
        )
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    return save_figure(fig, path, pdf)


def ecdf_steps(values: np.ndarray, total: int) -> tuple[np.ndarray, np.ndarray]:
    """The empirical distribution of the finite entries of ``values`` over ``total`` runs, as
    step vertices ``(x, F)`` for ``step(where="post")``: ``F(x) = #{v <= x} / total`` from
    :func:`scipy.stats.ecdf`, starting at 0 at the smallest value. Runs without a value (NaN)
    count in ``total``, so the curve ends at ``#values / total``; empty arrays when there is no
    value."""
    from scipy import stats

    values = values[~np.isnan(values)]
    if values.size == 0 or total == 0:
        return np.empty(0), np.empty(0)
    cdf = stats.ecdf(values).cdf
    x = cdf.quantiles
    y = cdf.probabilities * (values.size / total)
    return np.concatenate([[x[0]], x]), np.concatenate([[0.0], y])


def _ecdf(ax, values: np.ndarray, total: int, **kwargs: Any) -> None:
    if total == 0:
        return
    x, y = ecdf_steps(values, total)
    if x.size == 0:
        ax.plot([], [], **kwargs)
        return
    ax.step(x, y, where="post", **kwargs)


def _fig_ecdf(
    panels, filters, column, xlabel, ylabel, title0, path, pdf, skip=("none",), of_all: bool = True
) -> Path:
    fig, axes = _figure(len(panels))
    for ax, (title, group) in zip(axes, panels, strict=True):
        for name in filters:
            if name in skip:
                continue
            sub = _simulated(group[group["filter"] == name])
            values = numeric_column(sub, column)
            n_with = int(np.count_nonzero(~np.isnan(values)))
            total = len(sub) if of_all else n_with
            if total == 0:
                continue
            label = f"{FILTER_LABELS.get(name, name)} ({n_with}/{len(sub)})"
            _ecdf(
                ax,
                values,
                total,
                color=FILTER_COLORS.get(name),
                label=label,
                linestyle=FILTER_STYLES.get(name, ("o", "-"))[1],
            )
        ax.set_ylim(-0.03, 1.03)
        _label_panel(ax, xlabel, ylabel, title or title0)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    return save_figure(fig, path, pdf)


def _fig_filter_time(frame, filters, path, pdf) -> Path:
    fig, axes = _figure(1, width=6.0)
    ax = axes[0]
    data, labels, p99 = [], [], []
    for name in filters:
        sub = _simulated(frame[frame["filter"] == name])
        med = numeric_column(sub, "filter_us_median")
        med = med[~np.isnan(med)]
        if med.size == 0:
            continue
        data.append(med)
        labels.append(FILTER_LABELS.get(name, name))
        tail = numeric_column(sub, "filter_us_p99")
        p99.append(_nanmedian(tail))
    if data:
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=8)
        ax.plot(
            range(1, len(p99) + 1),
            p99,
            "D",
            color="tab:red",
            label="median over runs of the per-run p99",
        )
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no filter timings", ha="center", va="center", transform=ax.transAxes)
    ax.set_ylabel("filter time per step (us): per-run median")
    ax.set_title("filter compute time", fontsize=9)
    ax.grid(alpha=0.3, axis="y")
    return save_figure(fig, path, pdf)
