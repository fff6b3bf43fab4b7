"""Benchmark of one safety-filter step on the lane-keeping model: ``prevlane bench core``.

Setup (defaults): lateral bicycle model at ``v0 = 20 m/s``, ``y_max = 0.6 m``, ``u_max = 0.18 rad``,
``alpha(h) = 10 h``, a 3 s preview of ``d = v0 kappa`` sampled every 10 ms (N = 300 cells). Each
case is a road window in which a curve of radius 100-400 m (either direction) enters the preview
through a clothoid-like linear curvature ramp, and a state within 15 cm of a lane edge, moving
towards it at up to 1 m/s (or away at up to 0.2 m/s). The legacy input is a soft LQR plus a
uniform random steering perturbation of up to ``u_max`` (a distracted driver, an RL policy), so
that the filter intervenes in about a fifth of the cases and finds about a tenth already outside
the certified set (``h < 0``). Cases come from ``numpy.random.default_rng(seed)``.

Timed per call with ``time.perf_counter_ns``, with the garbage collector paused and BLAS limited
to one thread (``threadpoolctl``); the first ``warmup`` cases are run but not timed:

(a) ``prevlane`` Prev-CBF filter step (``SafetyFilter(PreviewCBF(...), solver="exact").step``);
(b) the straightforward implementation :func:`experiments.straightforward.prevcbf_step`;
(c) ``prevlane`` standard CBF step (``SafetyFilter(StandardCBF(...), solver="exact").step``);
(d) OSQP ``update`` + ``solve`` of the same one-input QP alone (set up once, polishing off);
(e) (a) with the braking prediction in pure Python (``BrakingPlan._predict_python``, the
    reference of the compiled kernel ``prevlane._kernel``), to show what the kernel buys;
(f) the MPC predictive safety filter step (:class:`prevlane.mpc.MpcSafetyFilter` at the control
    period ``DT``, its default plan and terminal set) on the first :data:`MPC_STEPS` timed cases
    of (a) (same states, previews and legacy inputs; after the same warm-up), with the ratio of
    its median to (a)'s median on those cases. Its OSQP warm start carries over between the
    unrelated cases, as it would not in a closed loop;
(g) ``prev``, the sampled-data Prev-CBF step (``SafetyFilter(SampledPreviewCBF(..., period=DT))``,
    the default filter) on the cases of (a);
(h) the limited-preview Prev-CBF step (``SafetyFilter(LimitedPreviewCBF(...))``, issue 12) on the
    same states and legacy inputs with the first :data:`LIMITED_HORIZON` seconds of each preview
    window and the curvature bound :data:`LIMITED_KAPPA_MAX` beyond it (no preview error, no
    delay), with the ratio of its median to (g)'s: :data:`TARGET_LIMITED_RATIO` at most.

The standard CBF needs ``a_max = (Cf u_max - F0_max) / M``. Here ``F0_max = M v0^2 / R_min`` with
``R_min = 100 m`` is the road term of ``F0`` alone at the sharpest curve of the benchmark: a
deliberately tight bound (it ignores the state terms) chosen only so that the baseline is feasible
and exercised; it is reported with the results.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np
from prevlane.experiments.bench_common import (
    TargetCheck,
    add_benchmark_parser,
    check_counts,
    gc_paused,
    report,
    single_threaded_blas,
    software,
)
from prevlane.experiments.straightforward import prevcbf_step

from prevlane.classk import DEFAULT_GAMMA
from prevlane.plants.bicycle import DEFAULT_U_MAX, DEFAULT_V0, DEFAULT_Y_MAX
from prevlane.preview import DEFAULT_PREVIEW_HORIZON
from prevlane.sim import DEFAULT_DT

#: The benchmark setup: the library's lane-keeping defaults (speed, band, bound, gain, horizon),
#: with the preview sampled at the control period ``DT`` (s).
V0, Y_MAX, U_MAX, GAMMA = DEFAULT_V0, DEFAULT_Y_MAX, DEFAULT_U_MAX, DEFAULT_GAMMA
HORIZON = DEFAULT_PREVIEW_HORIZON
DT = DEFAULT_DT
R_MIN, R_MAX = 100.0, 400.0
WARMUP = 50
#: Most cases the MPC filter (f) is timed on: its step is a QP solve, a hundred times (a)'s.
MPC_STEPS = 300

#: Targets printed with PASS/FAIL.
TARGET_MEDIAN_US = 25.0
TARGET_P99_US = 60.0
TARGET_SPEEDUP = 8.0
#: Agreement required between (a) and (b) on u (rad).
TARGET_MAX_DU = 1e-6
#: (h): the preview horizon (s) and the curvature bound beyond it (1/m) of the limited-preview
#: Prev-CBF, and the most its median step may take relative to (g)'s.
LIMITED_HORIZON = 1.0
LIMITED_KAPPA_MAX = 0.01
TARGET_LIMITED_RATIO = 2.0


def _curvature_window(rng: np.random.Generator, tau: np.ndarray) -> np.ndarray:
    """Curvature (1/m) at look-ahead times ``tau``: a curve entering the preview."""
    radius = rng.uniform(R_MIN, R_MAX)
    sign = rng.choice([-1.0, 1.0])
    t_in = rng.uniform(0.0, 2.0)  # s until the transition starts
    t_ramp = rng.uniform(0.3, 1.5)  # s of linear curvature ramp (clothoid)
    return sign / radius * np.clip((tau - t_in) / t_ramp, 0.0, 1.0)


def make_cases(steps: int, seed: int, u_max: float = U_MAX) -> dict[str, Any]:
    """Random states, previews and legacy inputs for the benchmark (deterministic in ``seed``)."""
    import control

    from prevlane.plants import bicycle

    params = bicycle.BicycleParams(v0=V0, y_max=Y_MAX)
    sys_ss = bicycle.statespace(params)
    K, _, _ = control.lqr(sys_ss, np.diag([1.0, 0.1, 1.0, 0.1]), np.array([[50.0]]))
    K = np.asarray(K, dtype=float)
    rng = np.random.default_rng(seed)
    cells = round(HORIZON / DT)
    tau = np.arange(cells + 1) * DT
    xs = np.empty((steps, 4))
    ds = np.empty((steps, cells + 1))
    ks = np.empty(steps)
    for i in range(steps):
        d = params.v0 * _curvature_window(rng, tau)
        side = rng.choice([-1.0, 1.0])
        y = side * (params.y_max - rng.uniform(0.0, 0.15))  # within 15 cm of an edge
        ydot = side * rng.uniform(-0.2, 1.0)  # m/s, towards that edge when positive
        nu = rng.normal(0.0, 0.05)
        r = d[0] + rng.normal(0.0, 0.01)
        psi = (ydot - nu) / params.v0  # ydot = nu + v0 psi (C Bd = 0)
        x = np.array([y, nu, psi, r])
        x_ff = np.array([0.0, 0.0, 0.0, d[0]])
        xs[i] = x
        ds[i] = d
        # Soft LQR plus a random steering perturbation (a distracted driver, an RL policy).
        ks[i] = float(-(K @ (x - x_ff))[0]) + rng.uniform(-u_max, u_max)
    return {"params": params, "tau": tau, "x": xs, "d": ds, "k": ks, "u_max": u_max}


def _stats(ns: list[int]) -> tuple[float, float]:
    us = np.asarray(ns, dtype=float) / 1e3
    return float(np.median(us)), float(np.percentile(us, 99))


def _time_calls(fn: Any, n: int, warmup: int) -> tuple[list[Any], list[int]]:
    """Call ``fn(i)`` for ``i < n``; return the results and the times (ns) of calls ``>= warmup``,
    with the garbage collector paused (:func:`~experiments.bench_common.gc_paused`)."""
    out: list[Any] = []
    ns: list[int] = []
    clock = time.perf_counter_ns
    with gc_paused():
        for i in range(n):
            t0 = clock()
            res = fn(i)
            t1 = clock()
            out.append(res)
            if i >= warmup:
                ns.append(t1 - t0)
    return out, ns


def _time_alternately(
    first: Any, second: Any, n: int, warmup: int
) -> tuple[tuple[list[Any], list[int]], tuple[list[Any], list[int]]]:
    """:func:`_time_calls` of ``first`` and ``second``, called in turn on each ``i < n`` (the
    ratio of their times is then measured under the same load)."""
    outs: tuple[list[Any], list[Any]] = ([], [])
    times: tuple[list[int], list[int]] = ([], [])
    clock = time.perf_counter_ns
    with gc_paused():
        for i in range(n):
            t0 = clock()
            a = first(i)
            t1 = clock()
            b = second(i)
            t2 = clock()
            outs[0].append(a)
            outs[1].append(b)
            if i >= warmup:
                times[0].append(t1 - t0)
                times[1].append(t2 - t1)
    return (outs[0], times[0]), (outs[1], times[1])


def run_core_benchmark(
    steps: int = 2000, seed: int = 0, u_max: float = U_MAX, gamma: float = GAMMA
) -> dict[str, Any]:
    """Time (a)-(h) of the module docstring on ``steps`` cases; return a JSON-ready dict."""
    check_counts(steps=steps)
    with single_threaded_blas():
        result = _run_core_benchmark(steps, seed, u_max, gamma)
    result["blas_threads"] = 1
    return result


def _run_core_benchmark(steps: int, seed: int, u_max: float, gamma: float) -> dict[str, Any]:
    import osqp
    import scipy
    import scipy.sparse as sp

    from prevlane import (
        Preview,
        PreviewCBF,
        PreviewGrid,
        SafetyFilter,
        SampledPreviewCBF,
        StandardCBF,
    )
    from prevlane.limited import LimitedPreviewCBF
    from prevlane.mpc import MpcSafetyFilter
    from prevlane.plants import bicycle
    from prevlane.prediction import KERNEL_DESCRIPTION

    warmup = min(WARMUP, max(steps // 10, 1)) if steps > 1 else 0
    total = steps + warmup
    cases = make_cases(total, seed, u_max)
    params: bicycle.BicycleParams = cases["params"]
    system = bicycle.lateral_system(params)
    grid = PreviewGrid.uniform(HORIZON, DT)
    tau = grid.times
    previews = [Preview(grid, d) for d in cases["d"]]
    xs, ds, ks = cases["x"], cases["d"], cases["k"]

    f0_max = params.M * params.v0**2 / R_MIN
    a_max = (params.Cf * u_max - f0_max) / params.M

    # (a) prevlane Prev-CBF.
    prev_filter = SafetyFilter(
        PreviewCBF(system, y_max=params.y_max, u_max=u_max, alpha=gamma), solver="exact"
    )
    res_a, ns_a = _time_calls(lambda i: prev_filter.step(xs[i], previews[i], ks[i]), total, warmup)

    # (e) (a) on the pure-Python prediction.
    class _PythonPreviewCBF(PreviewCBF):
        def predict_braking(self, x, preview):
            return self.plan(preview)._predict_python(x, preview.values)

    python_filter = SafetyFilter(
        _PythonPreviewCBF(system, y_max=params.y_max, u_max=u_max, alpha=gamma), solver="exact"
    )
    res_e, ns_e = _time_calls(
        lambda i: python_filter.step(xs[i], previews[i], ks[i]), total, warmup
    )

    # (b) straightforward.
    A, B, Bd, C = params.A, params.B, params.Bd, params.C

    def straight(i: int) -> Any:
        return prevcbf_step(A, B, Bd, C, xs[i], tau, ds[i], u_max, params.y_max, gamma, ks[i])

    res_b, ns_b = _time_calls(straight, total, warmup)

    # (c) prevlane standard CBF.
    std_filter = SafetyFilter(
        StandardCBF(system, y_max=params.y_max, u_max=u_max, a_max=a_max, alpha=gamma),
        solver="exact",
    )
    res_c, ns_c = _time_calls(lambda i: std_filter.step(xs[i], previews[i], ks[i]), total, warmup)

    # (d) OSQP update + solve of the same 1-D QP: rows [braking constraint; box].
    rows = []
    for r, k in zip(res_b, ks, strict=True):
        s = float(np.sign(r.ydot))
        if r.T_s is None or s == 0.0:
            a_coef, b_val = 0.0, 0.0
        else:
            h_brake = r.h_up if s > 0 else r.h_lo
            a_coef, b_val = s * r.c_T, gamma * h_brake + s * r.c_T * r.u_brake
        rows.append((k, a_coef, b_val))
    qp = osqp.OSQP()
    qp.setup(
        P=sp.csc_matrix(np.array([[1.0]])),
        q=np.array([0.0]),
        A=sp.csc_matrix(np.array([[1.0], [1.0]])),
        l=np.array([-np.inf, -u_max]),
        u=np.array([np.inf, u_max]),
        verbose=False,
        polishing=False,
        eps_abs=1e-9,
        eps_rel=1e-9,
    )

    def osqp_solve(i: int) -> Any:
        k, a_coef, b_val = rows[i]
        qp.update(q=np.array([-k]), Ax=np.array([a_coef, 1.0]), u=np.array([b_val, u_max]))
        return qp.solve(raise_error=False)

    res_d, ns_d = _time_calls(osqp_solve, total, warmup)

    # (g) and (h), timed after (f).
    sampled_filter = SafetyFilter(
        SampledPreviewCBF(system, params.y_max, u_max, period=DT, alpha=gamma), solver="exact"
    )
    kappa = LIMITED_KAPPA_MAX * params.v0
    limited_filter = SafetyFilter(
        LimitedPreviewCBF(
            system, params.y_max, u_max, period=DT, disturbance_bounds=(-kappa, kappa), alpha=gamma
        ),
        solver="exact",
    )
    limited_grid = PreviewGrid.uniform(LIMITED_HORIZON, DT)
    limited_previews = [Preview(limited_grid, d[: limited_grid.n_samples]) for d in ds]

    # (f) the MPC safety filter on the first timed cases of (a).
    mpc_filter = MpcSafetyFilter(system, params.y_max, u_max, period=DT)
    mpc_steps = min(steps, MPC_STEPS)
    res_f, ns_f = _time_calls(
        lambda i: mpc_filter.step(xs[i], previews[i], ks[i]), warmup + mpc_steps, warmup
    )

    # (g) prev, the sampled-data Prev-CBF, and (h) the limited-preview Prev-CBF on its cases,
    # case by case in turn, so that a change of the machine's load weighs on both alike.
    (res_g, ns_g), (res_h, ns_h) = _time_alternately(
        lambda i: sampled_filter.step(xs[i], previews[i], ks[i]),
        lambda i: limited_filter.step(xs[i], limited_previews[i], ks[i]),
        total,
        warmup,
    )

    # Agreement of (a) and (b), over the timed cases.
    timed = range(warmup, total)
    du = [abs(float(np.ravel(res_a[i].u)[0]) - res_b[i].u) for i in timed]
    feas_mismatch = sum(bool(res_a[i].feasible) != res_b[i].feasible for i in timed)
    dts = [
        abs(float(res_a[i].stopping_time) - res_b[i].T_s)
        for i in timed
        if res_b[i].T_s is not None and np.isfinite(res_a[i].stopping_time)
    ]
    ts_mismatch = sum(
        (res_b[i].T_s is None) != (not np.isfinite(res_a[i].stopping_time)) for i in timed
    )
    osqp_du = [
        abs(float(res_d[i].x[0]) - res_b[i].u)
        for i in timed
        if res_b[i].feasible and res_d[i].info.status == "solved"
    ]

    a_med, a_p99 = _stats(ns_a)
    b_med, b_p99 = _stats(ns_b)
    c_med, c_p99 = _stats(ns_c)
    d_med, d_p99 = _stats(ns_d)
    e_med, e_p99 = _stats(ns_e)
    f_med, f_p99 = _stats(ns_f)
    a_med_same, _ = _stats(ns_a[:mpc_steps])  # (a) on the cases of (f)
    du_python = [abs(float(res_a[i].u[0]) - float(res_e[i].u[0])) for i in timed]
    g_med, g_p99 = _stats(ns_g)
    h_med, h_p99 = _stats(ns_h)
    return {
        "prevcbf_us_median": a_med,
        "prevcbf_us_p99": a_p99,
        "straightforward_us_median": b_med,
        "straightforward_us_p99": b_p99,
        "standard_us_median": c_med,
        "standard_us_p99": c_p99,
        "osqp_us_median": d_med,
        "osqp_us_p99": d_p99,
        "prevcbf_python_us_median": e_med,
        "prevcbf_python_us_p99": e_p99,
        "max_abs_du_compiled_vs_python": float(max(du_python)),
        "mpc_us_median": f_med,
        "mpc_us_p99": f_p99,
        "mpc_steps": mpc_steps,
        "mpc_horizon_steps": mpc_filter.horizon_steps,
        "mpc_vs_prevcbf_median_ratio": f_med / a_med_same,
        "mpc_intervened_fraction": float(np.mean([r.intervened for r in res_f[warmup:]])),
        "mpc_infeasible_fraction": float(np.mean([not r.feasible for r in res_f[warmup:]])),
        "prev_sampled_us_median": g_med,
        "prev_sampled_us_p99": g_p99,
        "limited_us_median": h_med,
        "limited_us_p99": h_p99,
        "limited_vs_prev_median_ratio": h_med / g_med,
        "limited_vs_prevcbf_median_ratio": h_med / a_med,
        "limited_horizon": LIMITED_HORIZON,
        "limited_kappa_max": LIMITED_KAPPA_MAX,
        "limited_intervened_fraction": float(np.mean([res_h[i].intervened for i in timed])),
        "limited_infeasible_fraction": float(np.mean([not res_h[i].feasible for i in timed])),
        "target_limited_vs_prev_median_ratio_le": TARGET_LIMITED_RATIO,
        "kernel": KERNEL_DESCRIPTION,
        "speedup_vs_straightforward": b_med / a_med,
        "max_abs_du_vs_straightforward": float(max(du)),
        "feasibility_mismatches_vs_straightforward": int(feas_mismatch),
        "max_abs_dTs_vs_straightforward": float(max(dts)) if dts else None,
        "stopping_time_mismatches_vs_straightforward": int(ts_mismatch),
        "osqp_max_abs_du_vs_exact": float(max(osqp_du)) if osqp_du else None,
        "prevcbf_intervened_fraction": float(np.mean([res_a[i].intervened for i in timed])),
        "prevcbf_infeasible_fraction": float(np.mean([not res_a[i].feasible for i in timed])),
        "standard_intervened_fraction": float(np.mean([res_c[i].intervened for i in timed])),
        "standard_infeasible_fraction": float(np.mean([not res_c[i].feasible for i in timed])),
        "targets": {
            "prevcbf_median_le_us": TARGET_MEDIAN_US,
            "prevcbf_p99_le_us": TARGET_P99_US,
            "speedup_ge": TARGET_SPEEDUP,
            "max_abs_du_le": TARGET_MAX_DU,
        },
        "steps": steps,
        "warmup": warmup,
        "seed": seed,
        "N": grid.n_samples - 1,
        "dt": DT,
        "horizon": HORIZON,
        "u_max": u_max,
        "y_max": params.y_max,
        "v0": params.v0,
        "gamma": gamma,
        "F0_max": f0_max,
        "standard_a_max": a_max,
        **software(scipy=scipy.__version__, osqp=getattr(osqp, "__version__", "unknown")),
    }


def target_checks(result: dict[str, Any]) -> list[TargetCheck]:
    """(description, passed, measured) for each target line."""
    return [
        (
            f"Prev-CBF median <= {TARGET_MEDIAN_US:g} us",
            result["prevcbf_us_median"] <= TARGET_MEDIAN_US,
            f"{result['prevcbf_us_median']:.1f} us",
        ),
        (
            f">= {TARGET_SPEEDUP:g}x faster than straightforward",
            result["speedup_vs_straightforward"] >= TARGET_SPEEDUP,
            f"{result['speedup_vs_straightforward']:.1f}x",
        ),
        (
            f"Prev-CBF p99 <= {TARGET_P99_US:g} us",
            result["prevcbf_us_p99"] <= TARGET_P99_US,
            f"{result['prevcbf_us_p99']:.1f} us",
        ),
        (
            f"agrees with straightforward, max |du| <= {TARGET_MAX_DU:g}",
            result["max_abs_du_vs_straightforward"] <= TARGET_MAX_DU,
            f"{result['max_abs_du_vs_straightforward']:.2e}",
        ),
        (
            f"limited-preview step median <= {TARGET_LIMITED_RATIO:g}x prev's",
            result["limited_vs_prev_median_ratio"] <= TARGET_LIMITED_RATIO,
            f"{result['limited_vs_prev_median_ratio']:.2f}x",
        ),
    ]


def format_report(result: dict[str, Any]) -> str:
    """A readable table of the timings and the target lines."""
    lines = [
        f"prevlane core benchmark: lane keeping, v0 = {result['v0']:g} m/s, "
        f"u_max = {result['u_max']:g} rad, y_max = {result['y_max']:g} m, "
        f"preview {result['horizon']:g} s / {result['dt'] * 1e3:g} ms (N = {result['N']}), "
        f"{result['steps']} steps, seed {result['seed']}",
        f"python {result['python']}, numpy {result['numpy']}, scipy {result['scipy']}, "
        f"osqp {result['osqp']}, BLAS threads: {result['blas_threads']}, "
        f"kernel: {result['kernel']}",
        "",
        f"{'name':<34}{'median us':>12}{'p99 us':>12}",
    ]
    for label, key in (
        ("Prev-CBF step (prevlane, exact)", "prevcbf"),
        ("Prev-CBF step (straightforward)", "straightforward"),
        ("standard CBF step (prevlane)", "standard"),
        ("OSQP update+solve (1-D QP)", "osqp"),
        ("Prev-CBF step, pure-Python predict", "prevcbf_python"),
        ("MPC safety filter step (OSQP)", "mpc"),
        ("prev step (sampled-data Prev-CBF)", "prev_sampled"),
        (f"limited-preview step ({result['limited_horizon']:g} s)", "limited"),
    ):
        lines.append(
            f"{label:<34}{result[key + '_us_median']:>12.1f}{result[key + '_us_p99']:>12.1f}"
        )
    lines += [
        "",
        f"speedup vs straightforward: {result['speedup_vs_straightforward']:.1f}x; "
        f"max |du| = {result['max_abs_du_vs_straightforward']:.2e} rad, "
        f"feasibility mismatches = {result['feasibility_mismatches_vs_straightforward']}; "
        f"compiled vs pure-Python max |du| = {result['max_abs_du_compiled_vs_python']:.1e} rad",
        f"Prev-CBF intervened in {100 * result['prevcbf_intervened_fraction']:.0f} % of steps, "
        f"infeasible in {100 * result['prevcbf_infeasible_fraction']:.1f} %; standard CBF "
        f"(a_max = {result['standard_a_max']:.3f} m/s^2 from F0_max = {result['F0_max']:.0f} N) "
        f"intervened in {100 * result['standard_intervened_fraction']:.0f} %",
        f"MPC safety filter (N = {result['mpc_horizon_steps']} periods) on the first "
        f"{result['mpc_steps']} cases: median {result['mpc_vs_prevcbf_median_ratio']:.0f}x the "
        f"Prev-CBF's on the same cases; intervened in "
        f"{100 * result['mpc_intervened_fraction']:.0f} %, infeasible in "
        f"{100 * result['mpc_infeasible_fraction']:.1f} %",
        f"limited-preview Prev-CBF ({result['limited_horizon']:g} s preview, kappa_max = "
        f"{result['limited_kappa_max']:g} 1/m beyond it): median "
        f"{result['limited_vs_prev_median_ratio']:.2f}x prev's, "
        f"p99 {result['limited_us_p99'] / result['prev_sampled_us_p99']:.2f}x; intervened in "
        f"{100 * result['limited_intervened_fraction']:.0f} %, infeasible in "
        f"{100 * result['limited_infeasible_fraction']:.1f} %",
    ]
    return report(lines, target_checks(result))


#: ``prevlane bench core`` lives in the ``bench`` group of :mod:`experiments.cli`.
COMMAND_GROUP = "bench"


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``core`` under ``prevlane bench``."""
    return add_benchmark_parser(
        subparsers,
        "core",
        doc=__doc__,
        help="time one filter step (Prev-CBF, straightforward, standard CBF, OSQP, MPC, "
        "sampled-data and limited-preview Prev-CBF)",
        options=(
            ("--steps", int, 2000, "timed steps"),
            ("--seed", int, 0, "seed of the cases"),
            ("--u-max", float, U_MAX, "input bound (rad)"),
        ),
        benchmark=run_core_benchmark,
        format_report=format_report,
        target_checks=target_checks,
    )
