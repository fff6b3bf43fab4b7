"""Legacy drivers of controllers/drivers.py against their definitions, eqs. (1)-(3)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from prevlane.controllers import drivers
from prevlane.controllers.drivers import (
    DelayedDriver,
    InattentiveDriver,
    PurePursuitDriver,
    make_driver,
    path_offset,
)
from prevlane.controllers.lqr import LaneKeepingLQR, lane_keeping_lqr
from scipy.integrate import quad

from prevlane.errors import ConfigurationError, PreviewTooShortError
from prevlane.plants.bicycle import BicycleParams
from prevlane.preview import Preview, PreviewGrid

DT = 0.01
PARAMS = BicycleParams()
GRID = PreviewGrid.uniform(3.0, 0.01)


def _preview(values) -> Preview:
    return Preview(GRID, np.broadcast_to(np.asarray(values, dtype=float), (GRID.n_samples,)))


def _clock(t, x, preview):
    """A base driver whose input is the time it was asked at."""
    return np.array([t])


def test_pure_pursuit_on_a_straight() -> None:
    driver = PurePursuitDriver(PARAMS, 8.0)
    ell = PARAMS.a + PARAMS.b
    for y, psi in [(0.3, 0.0), (-0.2, 0.01), (0.0, -0.02)]:
        x = np.array([y, 0.4, psi, 0.1])
        expected = 2.0 * ell * (-y - 8.0 * psi) / 64.0
        assert driver(0.0, x, _preview(0.0))[0] == pytest.approx(expected, rel=1e-14)


def test_pure_pursuit_on_an_arc_steers_the_kinematic_angle() -> None:
    kappa = 1.0 / 80.0
    driver = PurePursuitDriver(PARAMS, 8.0)
    ell = PARAMS.a + PARAMS.b
    u = driver(0.0, np.zeros(4), _preview(PARAMS.v0 * kappa))[0]
    assert u == pytest.approx(ell * kappa, rel=1e-12)
    # off the centre line: p(L) = kappa L^2 / 2, then the straight law on top
    x = np.array([0.2, 0.0, 0.01, 0.0])
    expected = 2.0 * ell * (kappa * 64.0 / 2.0 - 0.2 - 8.0 * 0.01) / 64.0
    assert driver(0.0, x, _preview(PARAMS.v0 * kappa))[0] == pytest.approx(expected, rel=1e-12)


@settings(max_examples=30, deadline=None)
@given(
    st.lists(st.floats(-0.5, 0.5), min_size=4, max_size=4),
    st.floats(1.0, 55.0),
    st.floats(5.0, 30.0),
)
def test_path_offset_equals_quadrature(knots: list[float], lookahead: float, v0: float) -> None:
    """p(L) of eq. (2) against scipy's quad of (L - s) kappa(s) on a piecewise linear r_d."""
    grid = PreviewGrid.uniform(3.0, 1.0)  # 4 samples: 3 cells
    preview = Preview(grid, np.array(knots))
    if lookahead / v0 > 3.0:
        with pytest.raises(PreviewTooShortError):
            path_offset(preview, v0, lookahead)
        return

    def integrand(s: float) -> float:
        return (lookahead - s) * np.interp(s / v0, grid.times, knots) / v0

    expected, _ = quad(integrand, 0.0, lookahead, points=[v0, 2 * v0], epsabs=1e-13)
    assert path_offset(preview, v0, lookahead) == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_inattentive_driver_holds_the_wheel() -> None:
    driver = InattentiveDriver(_clock, onset=0.05, duration=0.03)
    times = np.arange(12) * DT
    u = [driver(t, np.zeros(4), _preview(0.0))[0] for t in times]
    held = times[4]  # the last instant before the onset
    for t, value in zip(times, u, strict=True):
        inside = 0.05 <= t < 0.08
        assert value == (held if inside else t), t
    # a new run (time back to 0) forgets the held input
    assert driver(0.0, np.zeros(4), _preview(0.0))[0] == 0.0


def test_inattentive_from_the_start_holds_the_first_input() -> None:
    driver = InattentiveDriver(_clock, onset=0.0, duration=0.05)
    u = [driver(k * DT, np.zeros(4), _preview(0.0))[0] for k in range(8)]
    assert u[:5] == [0.0] * 5 and u[5:] == pytest.approx([0.05, 0.06, 0.07])


@pytest.mark.parametrize("delay", [0.0, 0.03, 0.035, 0.2])
def test_delayed_driver(delay: float) -> None:
    driver = DelayedDriver(_clock, delay)
    times = np.arange(20) * DT
    for t in times:
        got = driver(t, np.zeros(4), _preview(0.0))[0]
        earlier = times[times <= t - delay + 1e-12]
        assert got == pytest.approx(earlier[-1] if earlier.size else 0.0, abs=1e-15), t


def test_fresh_copies_are_independent() -> None:
    lqr = LaneKeepingLQR(lane_keeping_lqr(PARAMS))
    for driver in (InattentiveDriver(lqr, 0.02, 0.05), DelayedDriver(lqr, 0.04)):
        a, b = driver.fresh(), driver.fresh()
        rng = np.random.default_rng(0)
        xs = rng.normal(size=(10, 4)) * 0.1
        alone = [driver(k * DT, xs[k], _preview(0.1))[0] for k in range(10)]
        side = []
        for k in range(10):  # two copies stepped in lockstep, as two panels of a video
            side.append(a(k * DT, xs[k], _preview(0.1))[0])
            b(k * DT, -xs[k], _preview(0.1))
        assert side == alone


def test_make_driver_draws_reproducibly_from_a_seed() -> None:
    lqr = LaneKeepingLQR(lane_keeping_lqr(PARAMS))
    a = make_driver("hold", lqr, PARAMS, seed=3)
    b = make_driver("hold", lqr, PARAMS, seed=3)
    assert (a.onset, a.duration) == (b.onset, b.duration)
    lo, hi = drivers.DEFAULT_INATTENTION_ONSET_RANGE
    assert lo <= a.onset <= hi
    lo, hi = drivers.DEFAULT_INATTENTION_DURATION_RANGE
    assert lo <= a.duration <= hi
    assert make_driver("hold", lqr, PARAMS, seed=4).onset != a.onset
    d = make_driver("delayed", lqr, PARAMS, seed=np.int64(1))
    assert drivers.DEFAULT_DELAY_RANGE[0] <= d.delay <= drivers.DEFAULT_DELAY_RANGE[1]
    assert make_driver("delayed", lqr, PARAMS).delay == drivers.DEFAULT_DELAY
    assert make_driver("lqr", lqr, PARAMS) is lqr


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"name": "pure_pursuit"}, r"legacy must be one of .*got 'pure_pursuit' \(did you mean"),
        ({"name": "lqr", "seed": 1}, "legacy_seed .1. applies to the drivers hold and delayed"),
        ({"name": "hold", "seed": True}, "legacy_seed must be an integer >= 0, got True"),
        ({"name": "hold", "seed": -1}, "legacy_seed must be an integer >= 0"),
        ({"name": "hold", "duration": 0.0}, "duration must be > 0"),
        ({"name": "delayed", "delay": float("nan")}, "delay must be finite"),
        ({"name": "pure-pursuit", "lookahead": -1.0}, "lookahead must be > 0"),
        (
            {"name": "pure-pursuit", "lookahead": 70.0, "preview_horizon": 3.0},
            "looks 70 m ahead, 3.5 s at 20 m/s, more than the preview horizon 3 s",
        ),
    ],
)
def test_make_driver_rejects(kwargs: dict, match: str) -> None:
    lqr = LaneKeepingLQR(lane_keeping_lqr(PARAMS))
    name = kwargs.pop("name")
    with pytest.raises(ConfigurationError, match=match):
        make_driver(name, lqr, PARAMS, **kwargs)


def test_experiment_records_the_driver() -> None:
    from prevlane.experiments.lane_keeping import LaneKeepingExperiment

    default = LaneKeepingExperiment(duration=1.0, filters=("none",), u_max_values=(0.5,))
    record, _ = default.run_one("none", 0.5)
    assert record["legacy"] == "lqr" and record["legacy_seed"] is None
    assert record["initial_state"] == [0.0, 0.0, 0.0, 0.0]
    held = LaneKeepingExperiment(
        duration=1.0,
        filters=("none",),
        u_max_values=(0.5,),
        legacy_driver="hold",
        legacy_seed=2,
        initial_state=(0.1, 0, np.float32(0.01), 0),
    )
    record, traj = held.run_one("none", 0.5)
    assert record["legacy"] == "hold" and record["legacy_seed"] == 2
    assert record["initial_state"] == [0.1, 0.0, 0.01, 0.0] and traj.x[0, 0] == 0.1
    # the F0 state bounds come from the LQR alone whatever the driver
    assert (
        held.state_bounds
        == LaneKeepingExperiment(duration=1.0, initial_state=(0.1, 0, 0.01, 0)).state_bounds
    )
    with pytest.raises(ConfigurationError, match="legacy_driver must be one of"):
        LaneKeepingExperiment(legacy_driver="pp")
    with pytest.raises(ConfigurationError, match=r"initial_state\[1\] must be a finite number"):
        LaneKeepingExperiment(initial_state=(0.0, True, 0.0, 0.0))
    with pytest.raises(
        ConfigurationError, match=r"initial_state must be 4 numbers .*got \(0.0, 1.0\)"
    ):
        LaneKeepingExperiment(initial_state=(0.0, 1.0))


def _delayed_lqr_spectral_radius(params: BicycleParams, delay: float, dt: float = DT) -> float:
    """Spectral radius of x_{k+1} = Ad x_k - Bd K x_{k-n} (zero-order hold, n = delay / dt), the
    linear closed loop of eq. (3) on a straight, with the state history as the state."""
    from scipy.linalg import expm

    gain = lane_keeping_lqr(params)
    n = round(delay / dt)
    block = np.zeros((5, 5))
    block[:4, :4], block[:4, 4:] = params.A, params.B
    step = expm(block * dt)
    ad, bd = step[:4, :4], step[:4, 4:]
    size = 4 * (n + 1)
    a = np.zeros((size, size))
    a[:4, :4] = ad
    a[:4, 4 * n :] -= bd @ gain
    for i in range(1, n + 1):
        a[4 * i : 4 * i + 4, 4 * (i - 1) : 4 * i] = np.eye(4)
    return float(np.max(np.abs(np.linalg.eigvals(a))))


def test_drawn_delays_keep_the_default_lqr_stable() -> None:
    """Every delay a seed can draw leaves the default LQR stable at the default speed (a late
    driver, not a diverging one), while a somewhat longer one does not."""
    assert _delayed_lqr_spectral_radius(PARAMS, drivers.DEFAULT_DELAY_RANGE[1]) < 1.0
    assert _delayed_lqr_spectral_radius(PARAMS, drivers.DEFAULT_DELAY) < 1.0
    assert _delayed_lqr_spectral_radius(PARAMS, 0.4) > 1.0
