"""A short filter comparison on the shoulder exoskeleton: ``prevlane exoskeleton-demo``.

Paper IV-A: ``I_j e'' + B_j e' + K_j e = tau_e + u`` with ``tau_e = 0.43 sin(0.2 pi t)``, legacy
input ``k = 0``, from rest, for 8 s with a 1 ms control period. Each step the filtered input is
held (zero-order hold) and ``tau_e`` is linear over the period, and the plant is propagated exactly
with one matrix exponential of the augmented system ``[x, u, d, d_slope]`` computed once. Filters:
none, the standard CBF (``a_max`` from eq. 18) and the Prev-CBF with a 2 s preview sampled every
10 ms, at ``u_max`` 1.115 and 1.8 (the values of the paper's Fig. 1).

A later experiment module replaces this demo with the full study; keep it small.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

U_MAX_VALUES = (1.115, 1.8)
DURATION = 8.0
DT = 1e-3
HORIZON = 2.0
PREVIEW_DT = 0.01
GAMMA = 10.0
#: |u - k| above this counts as an intervention (DESIGN.md section 5).
INTERVENTION_TOL = 1e-6
#: max |e| above y_max by more than this is reported unsafe.
SAFETY_TOL = 1e-9


@dataclass(frozen=True)
class DemoRow:
    filter: str
    u_max: float | None
    max_abs_e: float
    safe: bool
    first_intervention_time: float | None
    infeasible_steps: int
    filter_us_median: float | None


def _propagator(system: Any, dt: float) -> np.ndarray:
    """``expm(M dt)`` of the augmented first-order-hold system ``[x, u, d, d_slope]``."""
    from scipy.linalg import expm

    n, m, ell = system.n_states, system.n_inputs, system.n_disturbances
    size = n + m + 2 * ell
    M = np.zeros((size, size))
    M[:n, :n] = system.A
    M[:n, n : n + m] = system.B
    M[:n, n + m : n + m + ell] = system.Bd
    M[n + m : n + m + ell, n + m + ell :] = np.eye(ell)
    return expm(M * dt)


def simulate(
    filter_name: str,
    u_max: float | None,
    duration: float = DURATION,
    dt: float = DT,
    gamma: float = GAMMA,
) -> DemoRow:
    """Simulate one configuration (``filter_name`` in ``none``, ``standard``, ``prev-cbf``)."""
    from prevlane import Preview, PreviewCBF, PreviewGrid, SafetyFilter, StandardCBF
    from prevlane.plants import exoskeleton as exo

    params = exo.ExoskeletonParams()
    system = exo.joint_system(params)
    phi = _propagator(system, dt)
    grid = PreviewGrid.uniform(HORIZON, PREVIEW_DT)
    flt = None
    if filter_name == "standard":
        a_max = exo.standard_cbf_a_max(u_max, params)
        cbf = StandardCBF(system, y_max=params.y_max, u_max=u_max, a_max=a_max, alpha=gamma)
        flt = SafetyFilter(cbf, solver="exact")
    elif filter_name == "prev-cbf":
        cbf = PreviewCBF(system, y_max=params.y_max, u_max=u_max, alpha=gamma)
        flt = SafetyFilter(cbf, solver="exact")
    elif filter_name != "none":
        raise ValueError(
            f"filter_name must be 'none', 'standard' or 'prev-cbf', got {filter_name!r}"
        )

    steps = round(duration / dt)
    x = np.zeros(2)
    max_abs_e = 0.0
    first: float | None = None
    infeasible = 0
    times_ns: list[int] = []
    for i in range(steps):
        t = i * dt
        k = 0.0
        u = k
        if flt is not None:
            # The same samples as Preview.from_function(exo.interaction_torque, grid, start=t),
            # taken in one vectorised call.
            preview = Preview(grid, exo.interaction_torque(t + grid.times))
            t0 = time.perf_counter_ns()
            res = flt.step(x, preview, k)
            times_ns.append(time.perf_counter_ns() - t0)
            u = float(np.ravel(res.u)[0])
            infeasible += not res.feasible
            if first is None and abs(u - k) > INTERVENTION_TOL:
                first = t
        d0 = exo.interaction_torque(t)
        d1 = exo.interaction_torque(t + dt)
        z = np.array([x[0], x[1], u, d0, (d1 - d0) / dt])
        x = (phi @ z)[:2]
        max_abs_e = max(max_abs_e, abs(x[0]))
    median_us = float(np.median(times_ns)) / 1e3 if times_ns else None
    return DemoRow(
        filter=filter_name,
        u_max=u_max,
        max_abs_e=max_abs_e,
        safe=max_abs_e <= params.y_max + SAFETY_TOL,
        first_intervention_time=first,
        infeasible_steps=infeasible,
        filter_us_median=median_us,
    )


def run_demo(duration: float = DURATION, dt: float = DT) -> list[DemoRow]:
    """No filter, then standard CBF and Prev-CBF at each of :data:`U_MAX_VALUES`."""
    rows = [simulate("none", None, duration, dt)]
    for u_max in U_MAX_VALUES:
        rows.append(simulate("standard", u_max, duration, dt))
        rows.append(simulate("prev-cbf", u_max, duration, dt))
    return rows


def format_table(rows: list[DemoRow], duration: float = DURATION, dt: float = DT) -> str:
    def fmt(value: float | None, spec: str) -> str:
        return "-" if value is None or math.isnan(value) else format(value, spec)

    lines = [
        f"shoulder exoskeleton (paper IV-A): tau_e = 0.43 sin(0.2 pi t), k = 0, from rest, "
        f"{duration:g} s at dt = {dt * 1e3:g} ms, |e| <= 0.2 rad, alpha(h) = {GAMMA:g} h, "
        f"preview {HORIZON:g} s / {PREVIEW_DT * 1e3:g} ms",
        "",
        f"{'filter':<10}{'u_max':>7}{'max|e| rad':>12}{'safe':>6}{'first interv. s':>17}"
        f"{'infeasible':>12}{'median us':>11}",
    ]
    for r in rows:
        lines.append(
            f"{r.filter:<10}{fmt(r.u_max, '.3f'):>7}{r.max_abs_e:>12.5f}"
            f"{'yes' if r.safe else 'NO':>6}{fmt(r.first_intervention_time, '.3f'):>17}"
            f"{r.infeasible_steps:>12d}{fmt(r.filter_us_median, '.1f'):>11}"
        )
    return "\n".join(lines)


def _run(args: argparse.Namespace) -> int:
    rows = run_demo(args.duration, args.dt)
    print(format_table(rows, args.duration, args.dt))
    return 0


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``prevlane exoskeleton-demo``."""
    parser = subparsers.add_parser(
        "exoskeleton-demo",
        help="short filter comparison on the shoulder exoskeleton (paper IV-A)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    parser.add_argument("--duration", type=float, default=DURATION, help="simulated time (s)")
    parser.add_argument("--dt", type=float, default=DT, help="control period (s)")
    parser.set_defaults(func=_run)
    return parser
