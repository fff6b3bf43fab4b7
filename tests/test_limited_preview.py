"""The limited-preview, inexact-preview, delayed-input Prev-CBF (prevlane.limited) against
independent oracles (an LP over the disturbance, brute-force simulation of adversarial
realisations), against SampledPreviewCBF where they must agree, and in closed loop."""

from __future__ import annotations

import control
import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize import brentq, linprog

from prevlane import (
    ConfigurationError,
    FilterStatus,
    Preview,
    PreviewGrid,
    SafetyFilter,
    SampledPreviewCBF,
)
from prevlane.errors import NonFiniteError
from prevlane.limited import LimitedPreviewCBF
from prevlane.plants import bicycle, exoskeleton
from prevlane.sampled import BOUNDARY_TOL
from prevlane.sim import ExactStepper, SimulationConfig, simulate

DT = 0.01
V0 = 20.0
KAPPA_MAX = 0.01  # 1/m
LANE = bicycle.lateral_system(bicycle.BicycleParams(v0=V0))
EXO = exoskeleton.joint_system()
LANE_BOUNDS = (-V0 * KAPPA_MAX, V0 * KAPPA_MAX)  # r_d = v0 kappa (rad/s)
EXO_BOUNDS = (-exoskeleton.TAU_AMPLITUDE, exoskeleton.TAU_AMPLITUDE)  # N m


def _lane_case(horizon: float = 1.0):
    grid = PreviewGrid.uniform(horizon, DT)
    values = V0 * np.clip((V0 * grid.times - 5.0) / 40.0, 0.0, 1.0) / 150.0
    x = np.array([0.4, 0.3, 0.01, 0.05])
    return LANE, 0.6, 0.18, grid, values, x, LANE_BOUNDS, (0.02, 0.05)


def _exo_case():
    grid = PreviewGrid.uniform(2.0, DT)
    values = exoskeleton.interaction_torque(1.0 + grid.times)
    return EXO, 0.2, 1.5, grid, values, np.array([0.1, 0.1]), EXO_BOUNDS, (0.05, 0.05)


CASES = {"lane": _lane_case, "exoskeleton": _exo_case}


# -- independent oracles ----------------------------------------------------------------------


def _impulse(system, r: float) -> float:
    """``g(r) = C e^{A r} Bd`` (one disturbance)."""
    return float(system.C[0] @ expm(system.A * r) @ system.Bd[:, 0])


def _free_output(system, x, segments, sigma: float) -> float:
    """Output at ``sigma`` with ``d = 0`` and the piecewise constant inputs ``segments``
    ``[(t0, t1, u), ...]`` (the last one runs on to ``sigma``)."""
    n = system.n_states
    block = np.zeros((n + 1, n + 1))
    block[:n, :n], block[:n, n] = system.A, system.B[:, 0]
    z = np.asarray(x, dtype=float)
    for t0, t1, u in segments:
        t1 = min(t1, sigma)
        if t1 > t0:
            z = (expm(block * (t1 - t0)) @ np.concatenate((z, [u])))[:n]
    return float(system.C[0] @ z)


def _lp_extremes(system, x, segments, band, sigma, cells=300):
    """``(max, min)`` of ``y(sigma)`` over every admissible disturbance by an LP (HiGHS): ``d``
    piecewise linear, discontinuous between cells whose knots include the preview samples,
    ``T_p`` and the zeros of ``g(sigma - tau)``, within ``band(tau, inside) -> (lo, hi)``. The
    two segments lists are for the upper and the lower bound's braking input."""
    A, Bd, C = system.A, system.Bd[:, 0], system.C[0]
    times, horizon = band.times, band.horizon
    knots = list(np.linspace(0.0, sigma, cells + 1)) + [t for t in times if t < sigma]
    if horizon < sigma:
        knots.append(horizon)
    rs = np.linspace(0.0, sigma, 2001)
    gs = [_impulse(system, r) for r in rs]
    for a, b, ga, gb in zip(rs[:-1], rs[1:], gs[:-1], gs[1:], strict=True):
        if ga * gb < 0.0:
            knots.append(sigma - brentq(lambda r: _impulse(system, r), a, b, xtol=1e-15))
    knots = np.unique(np.clip(knots, 0.0, sigma))
    n = system.n_states
    block = np.zeros((3 * n, 3 * n))
    block[:n, :n], block[:n, n : 2 * n], block[n : 2 * n, 2 * n :] = A, np.eye(n), np.eye(n)
    weights, lows, highs = [], [], []
    for a, b in zip(knots[:-1], knots[1:], strict=True):
        h = b - a
        F = expm(block * h)
        I1, I2 = F[:n, n : 2 * n], F[:n, 2 * n :]  # int_0^h e^{A(h-s)} (1, s) ds
        back = C @ expm(A * (sigma - b))
        weights += [back @ (I1 - I2 / h) @ Bd, back @ (I2 / h) @ Bd]
        inside = 0.5 * (a + b) < horizon
        for t in (a, b):
            lo, hi = band(t, inside)
            lows.append(lo)
            highs.append(hi)
    weights = np.array(weights)
    out = []
    for side, segs in zip((1.0, -1.0), segments, strict=True):
        tolerances = dict(primal_feasibility_tolerance=1e-10, dual_feasibility_tolerance=1e-10)
        res = linprog(
            -side * weights,
            bounds=list(zip(lows, highs, strict=True)),
            method="highs-ds",
            options=tolerances,
        )
        assert res.status == 0
        out.append(_free_output(system, x, segs, sigma) - side * res.fun)
    return out


class _Band:
    """The admissible interval of ``d`` at ``tau``: the preview +- ``e0 + e1 tau`` inside the
    window, the bounds beyond."""

    def __init__(self, grid, values, error, bounds):
        self.times, self.values, self.error, self.bounds = grid.times, values, error, bounds
        self.horizon = float(grid.times[-1])

    def __call__(self, tau: float, inside: bool) -> tuple[float, float]:
        if not inside:
            return self.bounds
        centre = float(np.interp(tau, self.times, self.values))
        radius = self.error[0] + self.error[1] * tau
        return centre - radius, centre + radius


@pytest.mark.parametrize("plant", ["lane", "exoskeleton"])
def test_worst_case_equals_an_lp_over_the_disturbance(plant):
    """At every future instant the formula's worst case (``y_c +- int |g| d_r``) is the maximum
    (minimum) an LP finds over all admissible disturbances, with an error band inside the window,
    the bounds beyond it and three inputs in flight."""
    system, y_max, u_max, grid, values, x, bounds, error = CASES[plant]()
    q = 3
    cbf = LimitedPreviewCBF(
        system,
        y_max,
        u_max,
        period=DT,
        disturbance_bounds=bounds,
        preview_error=error,
        input_delay=q * DT,
    )
    flight = np.array([0.7, -0.4, 0.2]) * u_max
    u = 0.3 * u_max
    sigma, high, low = cbf.worst_case_tube(x, Preview(grid, values), u, flight)
    brake = float(cbf.braking_input[0])
    held = [(j * DT, (j + 1) * DT, flight[j]) for j in range(q)] + [(q * DT, (q + 1) * DT, u)]
    segments = [held + [((q + 1) * DT, np.inf, s * brake)] for s in (1.0, -1.0)]
    band = _Band(grid, values, error, bounds)
    worst = 0.0
    for k in np.linspace(0, sigma.size - 1, 5).astype(int):
        top, bottom = _lp_extremes(system, x, segments, band, float(sigma[k]))
        worst = max(worst, abs(top - high[k]), abs(bottom - low[k]))
    assert worst <= 1e-12 * max(1.0, np.max(np.abs(high))), worst


def _realisation_bounds(band, tc, h):
    """Bounds of a piecewise constant ``d`` on cells of width ``h`` centred at ``tc`` that stays
    admissible over the whole cell."""
    lo = np.empty_like(tc)
    hi = np.empty_like(tc)
    for k, t in enumerate(tc.tolist()):
        inside = t < band.horizon
        a, b = band(t - h / 2, inside), band(min(t + h / 2, band.horizon), inside)
        lo[k], hi[k] = max(a[0], b[0]), min(a[1], b[1])
    return lo, hi


def _simulate_braked(system, x, inputs, d, h, period):
    """Outputs at ``h, 2h, ...``: ``inputs`` held one period each, then the last entry on;
    ``d`` piecewise constant per step."""
    stepper = ExactStepper(system, h)
    per = round(period / h)
    ys = np.empty(d.size)
    for k in range(d.size):
        u = inputs[min(k // per, len(inputs) - 1)]
        x = stepper.step(x, np.array([u]), d[k : k + 1], d[k : k + 1])
        ys[k] = system.C[0] @ x
    return ys


@pytest.mark.parametrize("plant", ["lane", "exoskeleton"])
def test_adversarial_realisations_never_exceed_the_worst_case(plant):
    """Bang-bang disturbances at the admissible bounds with random switching, the worst-case
    sign pattern of a random instant, and random values inside the band, simulated exactly with
    the inputs in flight, the held input and each bound's braking input, for the horizon and 2 s
    of the tail beyond it: the output never passes the predicted worst case (tail included)."""
    system, y_max, u_max, grid, values, x, bounds, error = CASES[plant]()
    q = 2
    cbf = LimitedPreviewCBF(
        system,
        y_max,
        u_max,
        period=DT,
        disturbance_bounds=bounds,
        preview_error=error,
        input_delay=q * DT,
    )
    flight = np.array([-0.5, 0.8]) * u_max
    u = -0.2 * u_max
    preview = Preview(grid, values)
    sigma, _, _ = cbf.worst_case_tube(x, preview, u, flight)
    top, bottom = cbf.worst_case(x, preview, u, flight)
    assert np.isfinite(top) and np.isfinite(bottom)
    h = 0.002
    steps = int(round((sigma[-1] + 2.0) / h))
    tc = (np.arange(steps) + 0.5) * h
    band = _Band(grid, values, error, bounds)
    lo, hi = _realisation_bounds(band, tc, h)
    # g on the simulation grid by recursion (for the worst-case sign pattern)
    step_matrix = expm(system.A * h)
    state, g = system.Bd[:, 0].copy(), []
    for _ in range(steps + 1):
        g.append(float(system.C[0] @ state))
        state = step_matrix @ state
    g = np.array(g)
    rng = np.random.default_rng(17)
    brake = float(cbf.braking_input[0])
    keep = (np.arange(1, steps + 1) * h) >= sigma[0] - 1e-12
    worst_gap = -np.inf
    for trial in range(12):
        kind = trial % 3
        if kind == 0:
            flips = rng.random(steps) < rng.uniform(0.002, 0.2)
            d = np.where(np.cumsum(flips) % 2 == 0, hi, lo)
        elif kind == 1:
            k_star = int(rng.integers(int(sigma[0] / h), steps))
            d = np.where(g[np.clip(k_star - np.arange(steps), 0, None)] > 0.0, hi, lo)
            if rng.random() < 0.5:
                d = lo + hi - d
        else:
            d = rng.uniform(lo, hi)
        for side in (1.0, -1.0):
            inputs = list(flight) + [u, side * brake]
            ys = _simulate_braked(system, x.copy(), inputs, d, h, DT)[keep]
            gap = ys.max() - top if side > 0 else bottom - ys.min()
            worst_gap = max(worst_gap, gap)
    assert worst_gap <= 1e-9, worst_gap


def test_the_worst_case_sign_pattern_attains_the_worst_case():
    """Lane keeping (``g = -v0 r`` has one sign): the realisation at the band's edge that pushes
    the output up is piecewise linear on the preview samples, so an exact simulation of it
    reaches the predicted worst case at every knot, not just stays below it."""
    system, y_max, u_max, grid, values, x, bounds, error = CASES["lane"]()
    cbf = LimitedPreviewCBF(
        system, y_max, u_max, period=DT, disturbance_bounds=bounds, preview_error=error
    )
    u = 0.05
    sigma, high, _ = cbf.worst_case_tube(x, Preview(grid, values), u)
    # g < 0: the upper worst case takes the lower edge of the band, then d_lo; simulated
    # exactly from knot to knot (d is linear on each cell of the knots)
    radius = error[0] + error[1] * grid.times
    edge = values - radius
    brake = float(cbf.braking_input[0])
    steppers: dict[float, ExactStepper] = {}
    z, t, ys = x.copy(), 0.0, []
    for target in sigma.tolist():
        h = target - t
        if h > 1e-12:
            stepper = steppers.setdefault(round(h, 12), ExactStepper(system, h))
            inside = 0.5 * (t + target) < grid.horizon
            d_now = np.interp(t, grid.times, edge) if inside else bounds[0]
            d_next = np.interp(target, grid.times, edge) if inside else bounds[0]
            u_now = u if t < DT - 1e-12 else brake
            z = stepper.step(z, np.array([u_now]), np.array([d_now]), np.array([d_next]))
        t = target
        ys.append(float(system.C[0] @ z))
    assert np.max(np.abs(high - np.array(ys))) <= 1e-11


# -- agreement with SampledPreviewCBF ------------------------------------------------------------


def _converged(prev: SampledPreviewCBF, x, preview, k: float, result) -> tuple[float, float]:
    """``prev``'s condition solved to convergence from ``prev``'s own input, with its own
    barriers and gradients, and ``|dH/du|`` of the condition it lies on (inf when ``prev`` did
    not intervene): ``prev`` stops its Newton steps once its input is within its
    ``BOUNDARY_TOL`` of the boundary (in ``H``), which leaves the input up to
    ``BOUNDARY_TOL / |dH/du|`` from it."""
    u = float(result.u[0])
    if not result.intervened:
        return u, np.inf
    now = prev.evaluate(x, preview, k)
    targets = (prev._target(now.h_up), prev._target(now.h_lo))
    u_max = float(prev.u_max[0])
    slope = np.inf
    for _ in range(6):
        (H_up, g_up), (H_lo, g_lo) = prev._barriers_after_hold(u, x, preview)
        margins, slopes = (H_up - targets[0], H_lo - targets[1]), (g_up, g_lo)
        i = 0 if abs(margins[0]) <= abs(margins[1]) else 1
        slope = abs(slopes[i])
        new = min(max(u - margins[i] / slopes[i], -u_max), u_max)
        if new == u:
            break
        u = new
    return u, slope


def _lane_states(rng, grid, count):
    for _ in range(count):
        side = rng.choice([-1.0, 1.0])
        x = np.array(
            [
                side * rng.uniform(0.45, 0.6),
                side * rng.uniform(0.0, 1.0),
                rng.uniform(-0.03, 0.03),
                rng.normal(0.0, 0.05),
            ]
        )
        s = V0 * grid.times
        kappa = np.clip((s - rng.uniform(0, 30)) / 40, 0, 1) / rng.uniform(100, 300)
        # a legacy input that pushes toward that edge (u > 0 pushes y up) two times in three
        k = side * rng.uniform(-0.09, 0.18)
        yield x, Preview(grid, V0 * kappa * rng.choice([-1.0, 1.0])), k


def _exo_states(rng, grid, count):
    for _ in range(count):
        side = rng.choice([-1.0, 1.0])
        x = np.array([side * rng.uniform(0.15, 0.2), side * rng.uniform(0.0, 0.4)])
        torque = exoskeleton.interaction_torque(rng.uniform(0.0, 10.0) + grid.times)
        yield x, Preview(grid, torque), side * rng.uniform(-0.75, 1.5)


@pytest.mark.parametrize("plant", ["lane", "exoskeleton"])
def test_gives_the_sampled_prev_cbf_inputs_with_a_full_preview(plant):
    """With a preview longer than every braking manoeuvre (3 s), no error and no delay, on
    states whose braked trajectory has a single extreme inside the preview, the filter gives
    prev's inputs (prev's condition solved to convergence) to 1e-12, the same status and the
    same barriers; prev's own inputs are within its tolerance of them."""
    grid = PreviewGrid.uniform(3.0, DT)
    rng = np.random.default_rng(3)
    if plant == "lane":
        system, y_max, u_max, bounds, states = LANE, 0.6, 0.18, LANE_BOUNDS, _lane_states
    else:
        system, y_max, u_max, bounds, states = EXO, 0.2, 1.5, EXO_BOUNDS, _exo_states
    limited = SafetyFilter(
        LimitedPreviewCBF(system, y_max, u_max, period=DT, disturbance_bounds=bounds)
    )
    prev_cbf = SampledPreviewCBF(system, y_max, u_max, period=DT)
    prev = SafetyFilter(prev_cbf)
    compared = intervened = 0
    for x, preview, k in states(rng, grid, 120):
        ours, theirs = limited.step(x, preview, k), prev.step(x, preview, k)
        assert ours.status is theirs.status, (x.tolist(), ours.status, theirs.status)
        assert ours.h_up == pytest.approx(theirs.h_up, abs=1e-12)
        assert ours.h_lo == pytest.approx(theirs.h_lo, abs=1e-12)
        if theirs.status is not FilterStatus.OK:
            continue
        # a single extreme inside the preview: prev's braked stop lies well inside it
        stop = theirs.stopping_time
        assert not stop > 0.5 * grid.horizon
        exact, slope = _converged(prev_cbf, x, preview, k, theirs)
        assert abs(float(ours.u[0]) - exact) <= 1e-12, (x.tolist(), ours.u, exact, theirs.u)
        assert abs(float(ours.u[0] - theirs.u[0])) <= 1.01 * BOUNDARY_TOL / slope + 1e-12
        compared += 1
        intervened += theirs.intervened
    assert compared >= 80 and intervened >= 25, (compared, intervened)


# -- closed loop -------------------------------------------------------------------------------

_GAIN = np.asarray(
    control.lqr(
        bicycle.statespace(bicycle.BicycleParams(v0=V0)), np.diag([1.0, 0.0, 0.1, 0.0]), [[200.0]]
    )[0]
)


def _road(rng, kind: int, samples: np.ndarray, toward: float) -> np.ndarray:
    """Curvature (1/m) at the arc lengths ``samples``. ``toward``: the edge the hurting
    curvature pushes the car to (``r_d`` of the opposite sign: ``y'' = ... - v0 r_d``)."""
    hurt = -toward * KAPPA_MAX
    if kind == 0:  # straight, then the hurting curvature from a distance seen only once in view
        return np.where(samples >= rng.uniform(5.0, 60.0), hurt, 0.0)
    if kind == 1:  # bang-bang at +-kappa_max, random switching distances
        switches = np.cumsum(rng.exponential(30.0, 200))
        flips = np.searchsorted(switches, samples) % 2
        return np.where(flips == 0, 1.0, -1.0) * rng.choice([-1.0, 1.0]) * KAPPA_MAX
    # the other way first, then the hurting curvature
    return np.where(samples >= rng.uniform(5.0, 40.0), hurt, -hurt * rng.uniform(0.0, 1.0))


def _episode(rng, cbf: LimitedPreviewCBF, grid, errors: str, steps: int) -> tuple[bool, float]:
    """One closed-loop episode on the exact plant: a legacy LQR biased toward an edge, a road
    that hurts at that edge, a preview that is exact, off by the worst admissible error (it
    underestimates the hurting curvature) or by random admissible errors. Returns (feasible at
    every step, max |y(t_k)| - y_max over the steps)."""
    flt = SafetyFilter(cbf)
    stepper = ExactStepper(LANE, DT)
    toward = rng.choice([-1.0, 1.0])
    times = np.arange(steps + grid.n_samples + 1) * DT
    d_true = V0 * _road(rng, int(rng.integers(3)), V0 * times, toward)
    radius = cbf._e0[0] + cbf._e1[0] * grid.times
    x = np.zeros(4)
    bias = toward * rng.uniform(0.3, 1.0) * float(cbf.u_max[0])
    feasible, worst = True, -np.inf
    for k in range(steps):
        window = d_true[k : k + grid.n_samples]
        if errors == "worst":
            window = window + toward * radius  # the hurting r_d has the sign of -toward
        elif errors == "random":
            window = window + rng.uniform(-1.0, 1.0, grid.n_samples) * radius
        legacy = float(-(_GAIN @ (x - np.array([0.0, 0.0, 0.0, d_true[k]])))[0]) + bias
        result = flt.step(x, Preview(grid, window), legacy)
        feasible &= result.status is FilterStatus.OK
        x = stepper.step(x, result.u, d_true[k : k + 1], d_true[k + 1 : k + 2])
        worst = max(worst, abs(float(x[0])) - 0.6)
    return feasible, worst


#: (u_max, preview error (e0, e1)) of each preview kind: the error is a tenth of the bound's
#: half-width plus a fifth of it per second of look-ahead.
_ERRORS = {
    "none": (0.18, (0.0, 0.0)),
    "worst": (0.18, (0.1 * V0 * KAPPA_MAX, 0.2 * V0 * KAPPA_MAX)),
    "random": (0.3, (0.1 * V0 * KAPPA_MAX, 0.2 * V0 * KAPPA_MAX)),
}


def _closed_loop(episodes: int, horizon: float, seed: int, steps: int) -> None:
    """``episodes`` episodes with a ``horizon`` (s) preview, cycling through the preview kinds:
    no violation beyond 1e-9 in the episodes feasible throughout, nine in ten feasible, and the
    car held at the edge in most."""
    rng = np.random.default_rng(seed)
    grid = PreviewGrid.uniform(horizon, DT)
    barriers = {
        kind: LimitedPreviewCBF(
            LANE, 0.6, u_max, period=DT, disturbance_bounds=LANE_BOUNDS, preview_error=error
        )
        for kind, (u_max, error) in _ERRORS.items()
    }
    feasible_count = at_edge = 0
    for episode in range(episodes):
        kind = tuple(_ERRORS)[episode % len(_ERRORS)]
        feasible, worst = _episode(rng, barriers[kind], grid, kind, steps)
        at_edge += worst > -0.01
        if feasible:
            feasible_count += 1
            assert worst <= 1e-9, (horizon, kind, episode, worst)
    assert feasible_count >= 0.9 * episodes, (feasible_count, episodes)
    assert at_edge >= 0.5 * episodes, (at_edge, episodes)


@pytest.mark.parametrize("horizon", [0.5, 1.0, 2.0])
def test_closed_loop_is_safe_against_adversarial_roads_and_preview_errors(horizon):
    """10 seeded episodes for each T_p (30 in all): exact, worst-error and random-error
    previews; roads that switch to the hurting curvature just past the window, bang-bang roads
    at +-kappa_max; a legacy input biased toward the edge they hurt at."""
    _closed_loop(episodes=10, horizon=horizon, seed=int(horizon * 10), steps=250)


@pytest.mark.slow
@pytest.mark.parametrize("horizon", [0.5, 1.0, 2.0])
def test_closed_loop_is_safe_over_many_episodes(horizon):
    """500 seeded episodes of 4 s for each T_p."""
    _closed_loop(episodes=500, horizon=horizon, seed=100 + int(horizon * 10), steps=400)


def _legacy(t, x, preview):
    return -(_GAIN @ (x - np.array([0.0, 0.0, 0.0, preview.values[0, 0]])))


def test_holds_the_edge_of_a_steady_arc_without_chattering():
    """A 40 s hold on an R = 110 m arc (curvature within kappa_max) with a 1 s preview: the soft
    LQR drifts out, the filter holds the car at the edge with a handful of on/off switches, as
    SampledPreviewCBF does with the full preview."""

    def arc(s):
        return np.clip((s - 40.0) / 40.0, 0.0, 1.0) / 110.0

    config = SimulationConfig(dt=DT, duration=40.0, preview_horizon=1.0, preview_step=DT)
    cbf = LimitedPreviewCBF(LANE, 0.6, 0.1, period=DT, disturbance_bounds=LANE_BOUNDS)
    traj = simulate(
        LANE,
        np.zeros(4),
        lambda t: V0 * arc(V0 * np.asarray(t)),
        _legacy,
        config,
        SafetyFilter(cbf),
        u_max=0.1,
    )
    active = np.abs(traj.u - traj.u_nominal)[:, 0] > 1e-6
    assert np.all(traj.feasible)
    assert active.mean() > 0.8  # the filter holds the car at the edge most of the run
    assert np.count_nonzero(active[1:] != active[:-1]) <= 4
    assert np.max(np.abs(traj.y)) <= 0.6 + 1e-9


# -- the input delay ---------------------------------------------------------------------------


def _delayed_run(barrier, aware: bool, u_max: float, delay_steps: int):
    """The default lane-keeping S-curve (R = 80 m) with the LQR, a filter, and a plant that
    applies each input ``delay_steps`` periods after it was chosen. Returns (max |y| - y_max,
    statuses)."""
    from prevlane.experiments.lane_keeping import LaneKeepingExperiment

    exp = LaneKeepingExperiment(u_max_values=(u_max,), filters=("prev",))
    grid = PreviewGrid.uniform(2.0, DT)
    steps = int(round(exp.derived_duration / DT))
    d = np.asarray(exp.disturbance(np.arange(steps + grid.n_samples + 1) * DT)).reshape(-1)
    stepper = ExactStepper(exp.system, DT)
    flt = SafetyFilter(barrier)
    x, queue, worst, statuses = np.zeros(4), [0.0] * delay_steps, -np.inf, set()
    for k in range(steps):
        preview = Preview(grid, d[k : k + grid.n_samples])
        if aware:
            barrier.inputs_in_flight = queue
        legacy = float(np.asarray(exp.legacy(k * DT, x, preview)).reshape(-1)[0])
        result = flt.step(x, preview, legacy)
        statuses.add(result.status)
        queue.append(float(result.u[0]))
        x = stepper.step(x, np.array([queue.pop(0)]), d[k : k + 1], d[k + 1 : k + 2])
        worst = max(worst, abs(float(x[0])) - 0.6)
    return worst, statuses, exp.road_geometry.profile.max_abs_curvature


def test_a_100_ms_delay_is_safe_when_predicted_and_violates_when_not():
    """tau_d = 100 ms: SampledPreviewCBF fed the delayed plant leaves the lane by centimetres;
    the delay-aware filter, predicting from t + tau_d under the inputs in flight, stays inside
    and feasible throughout."""
    u_max, delay_steps = 0.18, 10
    unaware, _, kappa = _delayed_run(
        SampledPreviewCBF(LANE, 0.6, u_max, period=DT), False, u_max, delay_steps
    )
    assert unaware > 0.02, unaware  # the violation the delay-aware filter prevents
    bounds = (-V0 * kappa, V0 * kappa)
    aware_cbf = LimitedPreviewCBF(
        LANE, 0.6, u_max, period=DT, disturbance_bounds=bounds, input_delay=delay_steps * DT
    )
    aware, statuses, _ = _delayed_run(aware_cbf, True, u_max, delay_steps)
    assert statuses == {FilterStatus.OK}, statuses
    assert aware <= 1e-9, aware


def test_inputs_in_flight_are_required_with_a_delay_and_predicted_from():
    """With a delay the inputs in flight must be given; the barrier predicts under them (the
    worst case moves with them) and rejects a wrong count."""
    system, y_max, u_max, grid, values, x, bounds, _ = CASES["lane"]()
    cbf = LimitedPreviewCBF(
        system, y_max, u_max, period=DT, disturbance_bounds=bounds, input_delay=np.int64(2) * DT
    )
    preview = Preview(grid, values)
    with pytest.raises(ConfigurationError, match="inputs_in_flight must be given"):
        cbf.evaluate(x, preview, 0.0)
    with pytest.raises(ConfigurationError, match="inputs_in_flight must hold 2 inputs"):
        cbf.inputs_in_flight = [0.0]
    with pytest.raises(NonFiniteError, match="inputs_in_flight must be finite"):
        cbf.inputs_in_flight = [0.0, np.nan]
    cbf.inputs_in_flight = [u_max, u_max]
    pushed_up = cbf.worst_case(x, preview, 0.0)
    cbf.inputs_in_flight = [-u_max, -u_max]
    pushed_down = cbf.worst_case(x, preview, 0.0)
    assert pushed_up[0] > pushed_down[0] and pushed_up[1] > pushed_down[1]
    assert cbf.worst_case(x, preview, 0.0, [u_max, u_max]) == pushed_up


# -- flagged outcomes ----------------------------------------------------------------------------


def test_no_finite_barrier_when_the_disturbance_demands_more_than_braking_gives():
    """kappa_max = 0.06 1/m at 20 m/s demands 24 m/s^2 of lateral acceleration, more than
    u_max = 0.18 rad can brake with: no braked worst case turns back, the status is
    no_stopping_time and the filter applies the barrier's recovery input."""
    system, y_max, u_max, grid, values, x, _, _ = CASES["lane"]()
    cbf = LimitedPreviewCBF(
        system, y_max, u_max, period=DT, disturbance_bounds=(-V0 * 0.06, V0 * 0.06)
    )
    preview = Preview(grid, values)
    result = SafetyFilter(cbf).step(x, preview, 0.0)
    assert result.status is FilterStatus.NO_STOPPING_TIME and not result.feasible
    assert result.u[0] == cbf.recovery_input(x, preview)[0]
    assert cbf.worst_case(x, preview, 0.0) == (np.inf, -np.inf)


def test_a_horizon_that_ends_before_the_worst_case_turns_back_has_no_barrier():
    """A car drifting at 1.5 m/s toward the edge needs about 0.1 s of braking: a 50 ms preview
    with a 20 ms tail ends before the worst case turns back, and the barrier says so
    (no_stopping_time) instead of returning a value; with the default tail it is certified and
    the barrier is the worst case simulated 3 s ahead."""
    grid = PreviewGrid.uniform(0.05, DT)
    preview = Preview(grid, np.zeros(grid.n_samples))
    x = np.array([0.2, 1.5, 0.0, 0.0])
    short = LimitedPreviewCBF(
        LANE, 0.6, 0.18, period=DT, disturbance_bounds=LANE_BOUNDS, tail_horizon=0.02
    )
    evaluation = short.evaluate(x, preview)
    assert evaluation.status.value == "no_stopping_time" and np.isnan(evaluation.h_up)
    assert short.worst_case(x, preview, 0.0)[0] == np.inf
    full = LimitedPreviewCBF(LANE, 0.6, 0.18, period=DT, disturbance_bounds=LANE_BOUNDS)
    evaluation = full.evaluate(x, preview)
    assert evaluation.certified
    # the upper worst case brakes from now under the preview (exact here), then d_lo: simulated
    # every 1 ms for 3 s, then at 0.5 us around the largest sample
    brake = np.array([float(full.braking_input[0])])
    coarse, fine = ExactStepper(LANE, 1e-3), ExactStepper(LANE, 5e-7)
    states = [x.copy()]
    for k in range(3000):
        d = np.array([0.0 if k < 50 else LANE_BOUNDS[0]])
        states.append(coarse.step(states[-1], brake, d, d))
    k = int(np.argmax([z[0] for z in states]))
    assert 50 < k < 2999  # the extreme lies beyond the preview
    z, top = states[k - 1], -np.inf
    d = np.array([LANE_BOUNDS[0]])
    for _ in range(4000):
        z = fine.step(z, brake, d, d)
        top = max(top, float(z[0]))
    assert 0.6 - top == pytest.approx(evaluation.h_up, abs=1e-11)


def test_both_bounds_at_risk_give_a_flagged_empty_set():
    """A narrow band, a fast drift toward the lower edge and a large preview error: pushing up
    hard enough for the lower bound lets the worst case reach the upper one, so the two
    conditions exclude each other although both barriers are positive. The filter says
    empty_set and applies the extreme with the larger worst-case barrier after one hold."""
    grid = PreviewGrid.uniform(0.5, DT)
    kappa = 0.04
    cbf = LimitedPreviewCBF(
        LANE,
        0.2,
        0.3,
        period=DT,
        disturbance_bounds=(-V0 * kappa, V0 * kappa),
        preview_error=10 * kappa,
    )
    x = np.array(
        [-0.1709009107839796, -0.2700078918437157, -0.0007931568453142088, -0.03747435556950648]
    )
    preview = Preview(grid, np.full(grid.n_samples, -0.643141191749592))
    result = SafetyFilter(cbf).step(x, preview, 0.0)
    assert result.h_up > 0.0 and result.h_lo > 0.0
    assert result.status is FilterStatus.EMPTY_SET and not result.feasible
    target_up = result.h_up - DT * 10.0 * result.h_up
    target_lo = result.h_lo - DT * 10.0 * result.h_lo
    top, bottom = cbf.worst_case(x, preview, 0.3)  # the lower bound's braking input
    assert 0.2 + bottom >= target_lo  # meets the lower condition on its own
    assert 0.2 - top < target_up  # but not the upper one
    margins = [
        min(0.2 - t, 0.2 + b) for t, b in (cbf.worst_case(x, preview, u) for u in (0.3, -0.3))
    ]
    assert result.u[0] == (0.3 if margins[0] >= margins[1] else -0.3)


# -- parameters ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(preview_error=-0.01), "preview_error must be >= 0"),
        (dict(preview_error=(0.01, -0.1)), "preview_error must be >= 0"),
        (dict(preview_error=0.3), "preview_error e0 = 0.3 exceeds the half-width 0.2"),
        (dict(preview_error="big"), "preview_error must be e0 or"),
        (dict(input_delay=-0.1), "input_delay must be >= 0"),
        (dict(input_delay=0.015), "input_delay must be 0 or a whole multiple of period"),
        (dict(input_delay=True), "input_delay must be a number"),
        (dict(disturbance_bounds=(0.2, -0.2)), "disturbance_bounds must have d_lo <= d_hi"),
        (dict(disturbance_bounds=0.2), "disturbance_bounds must be a pair"),
        (dict(disturbance_bounds=(-0.2, np.inf)), "disturbance_bounds must be finite"),
        (dict(tail_horizon=0.0), "tail_horizon must be > 0"),
        (dict(period=0.0), "period must be > 0"),
    ],
)
def test_bad_values_give_one_line_errors_naming_the_parameter(kwargs, message):
    arguments = dict(period=DT, disturbance_bounds=LANE_BOUNDS) | kwargs
    with pytest.raises(ConfigurationError, match=message) as info:
        LimitedPreviewCBF(LANE, 0.6, 0.18, **arguments)
    assert "\n" not in str(info.value)
    assert info.value.field == next(iter(kwargs))


def test_an_error_bound_beyond_the_disturbance_bound_at_the_horizon_is_rejected():
    """e0 + e1 T_p must not exceed the half-width of the bound: checked against the preview's
    horizon when it is first seen, before any prediction."""
    cbf = LimitedPreviewCBF(
        LANE, 0.6, 0.18, period=DT, disturbance_bounds=LANE_BOUNDS, preview_error=(0.1, 0.1)
    )
    cbf.evaluate(np.zeros(4), Preview(PreviewGrid.uniform(1.0, DT), np.zeros(101)))
    with pytest.raises(ConfigurationError, match="preview_error e0 \\+ e1 T_p = 0.3") as info:
        cbf.evaluate(np.zeros(4), Preview(PreviewGrid.uniform(2.0, DT), np.zeros(201)))
    assert info.value.field == "preview_error"


def test_non_finite_states_and_inputs_are_rejected():
    system, y_max, u_max, grid, values, x, bounds, _ = CASES["lane"]()
    cbf = LimitedPreviewCBF(system, y_max, u_max, period=DT, disturbance_bounds=bounds)
    preview = Preview(grid, values)
    with pytest.raises(NonFiniteError, match="x must be finite"):
        cbf.evaluate(np.array([np.nan, 0.0, 0.0, 0.0]), preview)
    with pytest.raises(NonFiniteError, match="u_nominal must be finite"):
        cbf.evaluate(x, preview, np.nan)


def test_numpy_scalars_are_accepted():
    cbf = LimitedPreviewCBF(
        LANE,
        np.float32(0.6),
        np.float64(0.18),
        period=np.float32(0.01),
        disturbance_bounds=(np.float32(-0.2), np.int64(0)),
        preview_error=(np.float32(0.01), np.int64(0)),
        input_delay=np.float32(0.03),
    )
    assert cbf.period == 0.01 and cbf.input_delay == 0.03
    assert cbf.inputs_in_flight is None
    cbf.inputs_in_flight = np.zeros(3)
    assert cbf.inputs_in_flight.shape == (3,)
