"""The latest rescue time and the early departure warning (:mod:`prevlane.rescue`) against
brute-force scans, the filters' first interventions and the roads they are meant for.

The brute force builds its own LP in this file (the output as free response plus a Toeplitz
matrix of impulse responses, both simulated with :class:`prevlane.sim.ExactStepper`, and the
least band excess over the inputs) and scans every start, without assuming monotonicity.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from prevlane.experiments.lane_keeping import LaneKeepingExperiment
from scipy.optimize import linprog

from prevlane import ConfigurationError, Preview, PreviewGrid
from prevlane.errors import NonFiniteError, ShapeError
from prevlane.mpc import MpcSafetyFilter
from prevlane.rescue import (
    FEASIBILITY_TOL,
    FeasibilityLP,
    _admissible_steps,
    departure_warning_time,
    first_warning_time,
    latest_rescue_time,
)
from prevlane.schedule import PreviewSchedule
from prevlane.sim import ExactStepper

Y_MAX = 0.6
DT = 0.01
#: The sampled Prev-CBF keeps |y| <= y_max at the instants to the tolerance of its condition
#: (the one tests/experiments/test_reliability.py uses).
PREV_AT_INSTANTS_TOL = 1e-9
#: A curve of radius 80 m reached after 10 m: the soft LQR leaves the band at about 2.2 s.
SHORT_ROAD = {
    "radius": 80.0,
    "angle": 1.0,
    "transition_length": 30.0,
    "lead_in": 10.0,
    "lead_out": 20.0,
}
#: kappa = 0.05 1/m at 25 m/s: 31 m/s^2, far beyond what u_max = 0.1 rad can hold.
SHARP_ROAD = {
    "radius": 20.0,
    "angle": 1.5,
    "transition_length": 20.0,
    "lead_in": 50.0,
    "lead_out": 30.0,
}


def _short_experiment() -> LaneKeepingExperiment:
    return LaneKeepingExperiment(road="arc", road_params=SHORT_ROAD, duration=4.0)


def _sharp_experiment() -> LaneKeepingExperiment:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # beyond the input bound: the point of this road
        return LaneKeepingExperiment(
            road="arc", road_params=SHARP_ROAD, v0=25.0, u_max_values=(0.1,), duration=4.0
        )


def _legacy_alone(exp: LaneKeepingExperiment, u_max: float):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return exp.run_trajectory("none", u_max)


class BruteForce:
    """The least excess ``max_i |y_i| - y_max`` over admissible inputs held for one period
    each, ``i = 1 .. steps``: an LP over the inputs with the outputs simulated here."""

    def __init__(self, system, u_max: float, steps: int) -> None:
        self.stepper = ExactStepper(system, DT)
        self.u_max, self.steps = u_max, steps
        zero = np.zeros((steps + 1, system.n_disturbances))
        pulse = self._outputs(np.zeros(system.n_states), np.r_[1.0, np.zeros(steps - 1)], zero)
        self.toeplitz = np.zeros((steps, steps))
        for i in range(steps):
            self.toeplitz[i:, i] = pulse[1 : steps + 1 - i]

    def _outputs(self, x, inputs, d):
        ys = []
        for i, u in enumerate(inputs):
            x = self.stepper.step(x, np.array([u]), d[i], d[i + 1])
            ys.append(float(x[0]))
        return np.r_[0.0, ys]

    def excess(self, x0, d, steps: int | None = None) -> float:
        steps = self.steps if steps is None else steps
        free = self._outputs(np.asarray(x0, float), np.zeros(steps), d)[1:]
        G = self.toeplitz[:steps, :steps]
        ones = np.ones((steps, 1))
        A = np.vstack([np.hstack([G, -ones]), np.hstack([-G, -ones])])
        b = np.r_[Y_MAX - free, Y_MAX + free]
        cost = np.r_[np.zeros(steps), 1.0]
        bounds = [(-self.u_max, self.u_max)] * steps + [(None, None)]
        res = linprog(cost, A_ub=A, b_ub=b, bounds=bounds, method="highs")
        assert res.status == 0, res.message
        return float(res.x[-1])


def _brute_force_rescue_time(exp, traj, u_max: float, horizon: float) -> float:
    """Scan every start from the first: t* is the instant before the first start from which
    the best admissible sequence leaves the band within ``horizon``."""
    steps = round(horizon / DT)
    brute = BruteForce(exp.system, u_max, steps)
    d = exp.disturbance.sample(traj.t[0] + DT * np.arange(traj.n_steps + steps + 1))
    for k in range(traj.n_steps):
        outside = abs(traj.y[k]) > Y_MAX + FEASIBILITY_TOL
        if outside or brute.excess(traj.x[k], d[k : k + steps + 1]) > FEASIBILITY_TOL:
            return math.nan if k == 0 else float(traj.t[k - 1])
    raise AssertionError("the run never leaves the band")


def _first(t, mask):
    hits = np.flatnonzero(mask)
    return float(t[hits[0]]) if hits.size else None


# -- latest rescue time ---------------------------------------------------------------------------


def test_latest_rescue_time_against_a_brute_force_scan_of_the_switching_instant():
    exp = _short_experiment()
    traj = _legacy_alone(exp, 0.1)  # the LQR saturated at u_max: admissible steps, bisection
    assert _admissible_steps(
        FeasibilityLP(exp.system, 0.1, Y_MAX, DT),
        traj.x,
        exp.disturbance.sample(DT * np.arange(traj.n_steps + 1)),
        traj.n_steps,
    )
    t_star = latest_rescue_time(exp.system, traj.x, traj.t, exp.disturbance, 0.1, Y_MAX, DT, 1.0)
    departure = _first(traj.t, np.abs(traj.y) > Y_MAX)
    assert t_star == _brute_force_rescue_time(exp, traj, 0.1, 1.0)
    assert 0.0 < t_star < departure


def _brute_force_warnings(exp, traj, u_max: float, horizon: float, starts) -> list[float]:
    """The starts (of ``starts``) outside the band or from which the best admissible sequence
    leaves it within ``horizon``, as times."""
    steps = round(horizon / DT)
    brute = BruteForce(exp.system, u_max, steps)
    d = exp.disturbance.sample(traj.t[0] + DT * np.arange(traj.n_steps + steps + 1))
    return [
        float(traj.t[k])
        for k in starts
        if abs(traj.y[k]) > Y_MAX + FEASIBILITY_TOL
        or brute.excess(traj.x[k], d[k : k + steps + 1]) > FEASIBILITY_TOL
    ]


def _check_first_warning_on_a_filtered_run(every: int) -> None:
    """The Prev-CBF's run on a curve too sharp to follow: its inputs are the filter's, not the
    legacy's, and the first warning is the first start no input can rescue (the brute force
    at every ``every``-th start before it, and at the instant itself and the one before)."""
    exp = _sharp_experiment()
    traj = exp.run_trajectory("prev", 0.1)
    args = (exp.disturbance, 0.1, Y_MAX, DT, 1.0)
    warned = first_warning_time(exp.system, traj.x, traj.t, *args)
    k = int(np.flatnonzero(traj.t == warned)[0])
    starts = sorted({*range(0, k, every), k - 1, k})
    assert _brute_force_warnings(exp, traj, 0.1, 1.0, starts) == [warned]
    assert warned < _first(traj.t, np.abs(traj.y) > Y_MAX)


def test_first_warning_time_against_a_brute_force_scan_on_a_filtered_run():
    _check_first_warning_on_a_filtered_run(every=25)


@pytest.mark.slow
def test_first_warning_time_against_a_brute_force_scan_of_every_start():
    _check_first_warning_on_a_filtered_run(every=1)


def test_first_warning_time_is_the_instant_after_the_latest_rescue_time():
    exp = _short_experiment()
    traj = _legacy_alone(exp, 0.1)
    args = (exp.disturbance, 0.1, Y_MAX, DT, 1.0)
    t_star = latest_rescue_time(exp.system, traj.x, traj.t, *args)
    warned = first_warning_time(exp.system, traj.x, traj.t, *args)
    k = int(np.flatnonzero(traj.t == t_star)[0])
    assert warned == traj.t[k + 1]
    inside = LaneKeepingExperiment(road="straight", duration=1.0)
    calm = inside.run_trajectory("none", 0.1)
    assert first_warning_time(inside.system, calm.x, calm.t, *args) is None


def test_the_scan_where_the_recorded_inputs_exceed_the_bound():
    """The unsaturated LQR steers beyond u_max = 0.05 before it leaves the band, so the
    rescue from a later state need not extend to an earlier one: no bisection."""
    exp = _short_experiment()
    traj = exp.reference
    assert np.abs(traj.u_legacy[: np.flatnonzero(np.abs(traj.y) > Y_MAX)[0]]).max() > 0.05
    d = exp.disturbance.sample(DT * np.arange(traj.n_steps + 1))
    assert not _admissible_steps(
        FeasibilityLP(exp.system, 0.05, Y_MAX, DT), traj.x, d, traj.n_steps
    )
    t_star = latest_rescue_time(exp.system, traj.x, traj.t, exp.disturbance, 0.05, Y_MAX, DT, 1.0)
    assert t_star == _brute_force_rescue_time(exp, traj, 0.05, 1.0)


def test_the_filters_first_intervene_no_later_than_the_latest_rescue_time():
    """Before its first intervention a filter's run is the legacy run; intervening after t*
    would leave it where no input keeps the car inside."""
    exp = _short_experiment()
    u_max = 0.18
    legacy = _legacy_alone(exp, u_max)
    t_star = latest_rescue_time(
        exp.system, legacy.x, legacy.t, exp.disturbance, u_max, Y_MAX, DT, exp.preview_horizon
    )
    prev = exp.run_trajectory("prev", u_max)
    assert np.abs(prev.y).max() <= Y_MAX + PREV_AT_INSTANTS_TOL
    assert _first(prev.t, prev.intervened) <= t_star
    cfg = exp.config()
    stepper = ExactStepper(exp.system, DT)
    schedule = PreviewSchedule(exp.disturbance, cfg.grid, 0.0, DT, cfg.n_steps)
    mpc = MpcSafetyFilter(exp.system, Y_MAX, u_max, DT)
    x = np.zeros(4)
    for k in range(cfg.n_steps):
        preview = schedule.preview(k)
        res = mpc.step(x, preview, exp.legacy(schedule.step_times[k], x, preview))
        assert res.feasible
        if res.intervened:
            assert schedule.step_times[k] <= t_star
            break
        x = stepper.step(x, res.u, schedule.at_steps[k], schedule.at_steps[k + 1])
    else:
        raise AssertionError("the MPC filter never intervened")


def test_a_run_that_stays_inside_has_no_rescue_time_and_one_lost_at_once_has_nan():
    exp = LaneKeepingExperiment(road="straight", duration=2.0)
    traj = exp.run_trajectory("none", 0.1)
    args = (exp.disturbance, 0.1, Y_MAX, DT, 1.0)
    assert latest_rescue_time(exp.system, traj.x, traj.t, *args) is None
    lost = np.tile([0.7, 3.0, 0.2, 0.0], (traj.n_steps, 1))  # outside and flying out
    assert math.isnan(latest_rescue_time(exp.system, lost, traj.t, *args))


# -- early departure warning ----------------------------------------------------------------------


def test_warning_fires_a_second_before_the_legacy_run_leaves_a_curve_too_sharp_to_follow():
    exp = _sharp_experiment()
    assert exp.steering_demand > 0.1  # the road needs more than the actuator has
    legacy = _legacy_alone(exp, 0.1)
    departure = _first(legacy.t, np.abs(legacy.y) > Y_MAX)
    prev = exp.run_trajectory("prev", 0.1)  # the Prev-CBF cannot keep it inside either
    prev_departure = _first(prev.t, np.abs(prev.y) > Y_MAX)
    assert departure is not None and prev_departure is not None
    cfg = exp.config()
    schedule = PreviewSchedule(exp.disturbance, cfg.grid, 0.0, DT, cfg.n_steps)
    first_legacy = first_prev = None
    for k in range(0, round(departure / DT), 5):  # every 50 ms: a later first warning at worst
        preview = schedule.preview(k)
        if first_legacy is None:
            w = departure_warning_time(exp.system, legacy.x[k], preview, 0.1, Y_MAX, DT)
            first_legacy = None if w is None else legacy.t[k]
        if first_prev is None:
            w = departure_warning_time(exp.system, prev.x[k], preview, 0.1, Y_MAX, DT)
            if w is not None:
                first_prev = prev.t[k]
                assert prev_departure <= prev.t[k] + w + 1e-9  # "by then, whatever the input"
        if first_legacy is not None and first_prev is not None:
            break
    assert first_legacy is not None and departure - first_legacy >= 1.0
    assert first_prev is not None and prev_departure - first_prev >= 1.0


def _warnings_along_prev(u_max: float, every: int) -> list[float]:
    exp = LaneKeepingExperiment()
    traj = exp.run_trajectory("prev", u_max)
    assert np.abs(traj.y).max() <= Y_MAX + PREV_AT_INSTANTS_TOL
    cfg = exp.config()
    schedule = PreviewSchedule(exp.disturbance, cfg.grid, 0.0, DT, cfg.n_steps)
    fired = []
    for k in range(0, traj.n_steps, every):
        w = departure_warning_time(exp.system, traj.x[k], schedule.preview(k), u_max, Y_MAX, DT)
        if w is not None:
            fired.append(float(traj.t[k]))
    return fired


@pytest.mark.parametrize("u_max", [0.18, 0.5])
def test_warning_never_fires_on_the_default_road(u_max):
    assert _warnings_along_prev(u_max, every=25) == []


@pytest.mark.slow
@pytest.mark.parametrize("u_max", [0.18, 0.5])
def test_warning_never_fires_on_the_default_road_at_any_step(u_max):
    assert _warnings_along_prev(u_max, every=1) == []


def test_warning_time_is_the_first_horizon_no_input_can_hold():
    """Bisection on the horizon against the brute-force LP at the answer and one period
    before it, at states along the legacy run on the sharp road."""
    exp = _sharp_experiment()
    legacy = _legacy_alone(exp, 0.1)
    cfg = exp.config()
    schedule = PreviewSchedule(exp.disturbance, cfg.grid, 0.0, DT, cfg.n_steps)
    steps = round(cfg.preview_horizon / DT)
    brute = BruteForce(exp.system, 0.1, steps)
    checked = 0
    for k in (0, 20, 80, 150):
        preview = schedule.preview(k)
        w = departure_warning_time(exp.system, legacy.x[k], preview, 0.1, Y_MAX, DT)
        d = exp.disturbance.sample(DT * (k + np.arange(steps + 1)))
        if w is None:
            assert brute.excess(legacy.x[k], d) <= FEASIBILITY_TOL
            continue
        j = round(w / DT)
        assert w == pytest.approx(j * DT, abs=1e-12) and 1 <= j <= steps
        assert brute.excess(legacy.x[k], d, j) > FEASIBILITY_TOL
        if j > 1:
            assert brute.excess(legacy.x[k], d, j - 1) <= FEASIBILITY_TOL
        checked += 1
    assert checked >= 3


def test_warning_is_zero_outside_the_band():
    exp = _short_experiment()
    grid = PreviewGrid.uniform(1.0, DT)
    preview = Preview(grid, np.zeros(grid.n_samples))
    x = np.array([0.61, 0.0, 0.0, 0.0])
    assert departure_warning_time(exp.system, x, preview, 0.1, Y_MAX, DT) == 0.0


# -- bad input ------------------------------------------------------------------------------------


def _one_line(info, name):
    message = str(info.value)
    assert message.startswith(name) and "\n" not in message, message


def test_rescue_time_bad_inputs_name_the_parameter():
    exp = _short_experiment()
    traj = _legacy_alone(exp, 0.1)
    good = {
        "system": exp.system,
        "x": traj.x,
        "t": traj.t,
        "disturbance": exp.disturbance,
        "u_max": 0.1,
        "y_max": Y_MAX,
        "dt": DT,
        "horizon": 1.0,
    }
    cases = [
        ("system", "lane", ShapeError),
        ("x", traj.x[:, :3], ShapeError),
        ("x", np.full_like(traj.x, np.nan), NonFiniteError),
        ("t", traj.t * 2.0, ConfigurationError),
        ("t", [0.0], ShapeError),
        ("u_max", -0.1, ConfigurationError),
        ("y_max", "0.6", ConfigurationError),
        ("dt", 0.0, ConfigurationError),
        ("horizon", float("inf"), NonFiniteError),
        ("horizon", False, ConfigurationError),
        ("disturbance", 3.0, ConfigurationError),
    ]
    for name, value, error in cases:
        with pytest.raises(error) as info:
            latest_rescue_time(**{**good, name: value})
        _one_line(info, name)


def test_warning_bad_inputs_name_the_parameter():
    exp = _short_experiment()
    grid = PreviewGrid.uniform(1.0, DT)
    preview = Preview(grid, np.zeros(grid.n_samples))
    good = {
        "system": exp.system,
        "x": np.zeros(4),
        "preview": preview,
        "u_max": 0.1,
        "y_max": Y_MAX,
        "dt": DT,
    }
    cases = [
        ("x", np.zeros(3), ShapeError),
        ("x", [np.nan] * 4, NonFiniteError),
        ("preview", np.zeros(101), ConfigurationError),
        ("u_max", np.int64(0), ConfigurationError),
        ("dt", np.float32(-0.01), ConfigurationError),
    ]
    for name, value, error in cases:
        with pytest.raises(error) as info:
            departure_warning_time(**{**good, name: value})
        _one_line(info, name)
    assert departure_warning_time(**{**good, "u_max": np.float32(0.1), "dt": np.int64(1)}) is None


# -- the t* marker on the lane-keeping figures ----------------------------------------------------


def test_the_lateral_and_intervention_figures_mark_the_latest_rescue_time():
    import matplotlib.pyplot as plt
    from prevlane.experiments.lane_figures import (
        ORDER,
        ORDER_INTERVENTIONS,
        RESCUE_LABEL,
        STYLE,
        interventions_figure,
        lateral_figure,
    )

    exp = LaneKeepingExperiment(
        road="arc",
        road_params=SHORT_ROAD,
        duration=3.0,
        u_max_values=(0.1, 0.5),
        filters=("none", "prev"),
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        records, trajectories = exp.run()
    t_stars = [exp.latest_rescue_time(u) for u in (0.1, 0.5)]
    assert None not in t_stars and t_stars[0] != t_stars[1]
    for fig in (
        lateral_figure(trajectories, records, Y_MAX),
        interventions_figure(trajectories, records),
    ):
        try:
            panels = fig.axes[:2]
            for ax, t_star in zip(panels, t_stars, strict=True):
                marks = [line for line in ax.lines if line.get_label().startswith(RESCUE_LABEL)]
                (mark,) = marks
                assert list(mark.get_xdata()) == [t_star, t_star]
            legends = [*fig.legends, *(ax.get_legend() for ax in panels if ax.get_legend())]
            texts = [t.get_text() for legend in legends for t in legend.get_texts()]
            assert sum(text.startswith(RESCUE_LABEL) for text in texts) >= 2
        finally:
            plt.close(fig)
    # without t* (a run that stays inside) there is no marker
    calm = [{**r, "latest_rescue_time": None} for r in records]
    fig = lateral_figure(trajectories, calm, Y_MAX)
    try:
        assert not any(
            line.get_label().startswith(RESCUE_LABEL) for ax in fig.axes for line in ax.lines
        )
    finally:
        plt.close(fig)
    assert "mpc" in ORDER and "mpc" in ORDER_INTERVENTIONS and "mpc" in STYLE


# -- the sweep option rescue_time ------------------------------------------------------------------


def _spec(**options):
    from prevlane.experiments.sweep import parse_spec

    data = {
        "name": "rescue",
        "plant": "lane-keeping",
        "road": {"generator": "s-curve"},
        "grid": {"u_max": [0.18], "filters": ["none", "prev"]},
    }
    if options:
        data["options"] = options
    return parse_spec(data)


def test_rescue_time_false_in_a_sweep_spec_skips_the_lps_and_keeps_default_run_ids():
    from prevlane.experiments.sweep.worker import build_experiment, execute_run

    default, written, off = _spec(), _spec(rescue_time=True), _spec(rescue_time=False)
    ids = [[run.run_id for run in spec.runs()] for spec in (default, written, off)]
    assert ids[0] == ids[1] and not set(ids[0]) & set(ids[2])
    assert all("rescue_time" not in run.params["options"] for run in default.runs())
    runs = list(off.runs())
    assert all(run.params["options"]["rescue_time"] is False for run in runs)
    assert build_experiment(runs).rescue_time is False
    assert build_experiment(list(default.runs())).rescue_time is True
    row = execute_run(next(run for run in runs if run.params["filter"] == "none"))
    assert row["status"] == "ok" and row["departure_time"] is not None
    assert row["latest_rescue_time"] is None and row["warning_lead_time"] is None


def test_a_bad_rescue_time_in_a_sweep_spec_names_the_key():
    from prevlane.experiments.sweep import SpecError

    with pytest.raises(SpecError) as info:
        _spec(rescue_time="no")
    message = str(info.value)
    assert message.startswith("options") and "\n" not in message
    assert ".rescue_time must be true or false, got " in message


# -- the witness that spares the LP ---------------------------------------------------------------


def _law_run(stepper, K, G, x0, d):
    """Outputs y_1 .. y_j and inputs u_0 .. u_{j-1} of u = -K x + G d, simulated step by step."""
    x, ys, us = np.asarray(x0, dtype=float), [], []
    for i in range(d.shape[0] - 1):
        u = -K @ x + G @ d[i]
        us.append(u)
        x = stepper.step(x, u, d[i], d[i + 1])
        ys.append(float(stepper.system.C[0] @ x))
    return np.array(ys), np.array(us)


@pytest.mark.parametrize("plant", ["lane-keeping", "two inputs"])
def test_the_witness_matrices_are_the_simulated_closed_loop(plant):
    from prevlane import LinearSystem
    from prevlane._rescue_witness import LinearWitness, _Law

    if plant == "lane-keeping":
        system = _short_experiment().system
        u_max = np.array([0.18])
    else:  # a double integrator driven by two inputs, two disturbances
        system = LinearSystem(
            [[0.0, 1.0], [0.0, -0.5]], [[0.0, 0.0], [1.0, 0.5]], [[0.0, 0.0], [1.0, -0.3]], [[1, 0]]
        )
        u_max = np.array([1.0, 2.0])
    stepper = ExactStepper(system, DT)
    witness = LinearWitness(stepper, u_max, Y_MAX)
    assert len(witness._gains) == 2
    rng = np.random.default_rng(4)
    for K, G in witness._gains:
        law = _Law(stepper, K, G, 80)
        for j in (1, 7, 80):
            x0 = rng.normal(size=system.n_states) * 0.1
            d = rng.normal(size=(j + 1, system.n_disturbances)) * 0.2
            ys, us = _law_run(stepper, K, G, x0, d)
            width = (j + 1) * system.n_disturbances
            y = law.Fy[:j] @ x0 + law.Dy[:j, :width] @ d.reshape(-1)
            u = law.Fu[: j * system.n_inputs] @ x0 + law.Du[: j * system.n_inputs, :width] @ (
                d.reshape(-1)
            )
            np.testing.assert_allclose(y, ys, rtol=0, atol=1e-12)
            np.testing.assert_allclose(u.reshape(j, -1), us, rtol=0, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(
    y=st.floats(-0.6, 0.6),
    nu=st.floats(-1.0, 1.0),
    psi=st.floats(-0.1, 0.1),
    r=st.floats(-0.3, 0.3),
    start=st.integers(0, 150),
    u_max=st.sampled_from([0.05, 0.1, 0.18]),
)
def test_when_the_witness_answers_yes_the_lp_agrees(y, nu, psi, r, start, u_max):
    """The witness is a sufficient test: each yes is a sequence in the box that keeps the band,
    so the least band excess of the LP is within the tolerance too."""
    exp = _WITNESS_EXPERIMENT
    lp = FeasibilityLP(exp.system, u_max, Y_MAX, DT)
    d = exp.disturbance.sample(DT * (start + np.arange(101)))
    x0 = np.array([y, nu, psi, r])
    if lp._witness.keeps(x0, d, FEASIBILITY_TOL):
        assert lp.excess(x0, d) <= FEASIBILITY_TOL
        K, G = lp._witness._gains[0]
        ys, us = _law_run(lp.stepper, K, G, x0, d)
        if np.abs(us).max() <= u_max and np.abs(ys).max() <= Y_MAX + FEASIBILITY_TOL:
            return  # the first law was the witness, checked by simulation
        K, G = lp._witness._gains[1]
        ys, us = _law_run(lp.stepper, K, G, x0, d)
        assert np.abs(us).max() <= u_max and np.abs(ys).max() <= Y_MAX + FEASIBILITY_TOL


_WITNESS_EXPERIMENT = LaneKeepingExperiment(road="arc", road_params=SHORT_ROAD, duration=4.0)


def test_the_witness_spares_the_lp_along_the_prev_cbf_run_on_the_default_road(monkeypatch):
    """Every instant of the Prev-CBF's run on the default road at 0.18 rad is feasible over the
    preview, and the witness shows it without an LP at the instants checked."""
    exp = LaneKeepingExperiment(u_max_values=(0.18,), filters=("prev",))
    traj = exp.run_trajectory("prev", 0.18)
    cfg = exp.config()
    schedule = PreviewSchedule(exp.disturbance, cfg.grid, 0.0, DT, cfg.n_steps)
    solved = []
    real = FeasibilityLP.excess
    monkeypatch.setattr(
        FeasibilityLP, "excess", lambda self, x0, d: solved.append(1) or real(self, x0, d)
    )
    for k in range(0, traj.n_steps, 20):
        assert (
            departure_warning_time(exp.system, traj.x[k], schedule.preview(k), 0.18, Y_MAX, DT)
            is None
        )
    assert solved == []


def _brute_force_delayed_rescue_time(exp, traj, u_max: float, horizon: float, q: int) -> float:
    """Scan every decision instant of a run whose inputs act ``q`` periods late: the run's
    own inputs in flight carry ``x_k`` to ``x_{k+q}`` (simulated here, the band checked at
    each instant), then the best admissible sequence must keep the band for ``horizon``."""
    steps = round(horizon / DT)
    brute = BruteForce(exp.system, u_max, steps)
    d = exp.disturbance.sample(traj.t[0] + DT * np.arange(traj.n_steps + steps + 1))
    for k in range(traj.n_steps - q):
        x = traj.x[k]
        inside = abs(traj.y[k]) <= Y_MAX + FEASIBILITY_TOL
        for i in range(k, k + q):
            x = brute.stepper.step(x, traj.u_applied[i], d[i], d[i + 1])
            inside = inside and abs(x[0]) <= Y_MAX + FEASIBILITY_TOL
        if not inside or brute.excess(x, d[k + q : k + q + steps + 1]) > FEASIBILITY_TOL:
            return math.nan if k == 0 else float(traj.t[k - 1])
    raise AssertionError("the run never leaves the band")


@pytest.mark.parametrize("delay", [0.05, 0.12])
def test_latest_rescue_time_with_an_input_delay_against_a_brute_force_scan(delay):
    """With the steering acting ``tau_d`` late, ``t*`` is the latest instant at which a rescue
    can still be decided (the inputs in flight are the run's own): the brute force that
    simulates them finds the same instant, ``tau_d`` before the undelayed ``t*`` of the same
    run, and the first warning is the instant after it."""
    exp = LaneKeepingExperiment(
        road="arc", road_params=SHORT_ROAD, duration=4.0, input_delay=delay, filters=("standard",)
    )
    traj = _legacy_alone(exp, 0.1)
    q = round(delay / DT)
    args = (exp.system, traj.x, traj.t, exp.disturbance, 0.1, Y_MAX, DT, 1.0)
    t_star = latest_rescue_time(*args, input_delay=delay)
    assert t_star == _brute_force_delayed_rescue_time(exp, traj, 0.1, 1.0, q)
    undelayed = latest_rescue_time(*args)
    k = int(np.flatnonzero(traj.t == undelayed)[0])
    assert t_star == traj.t[k - q]
    assert first_warning_time(*args, input_delay=delay) == traj.t[k - q + 1]
    assert exp.latest_rescue_time(0.1) == t_star  # the experiment's records use it


def test_a_rescue_time_input_delay_that_is_not_whole_periods_is_named():
    exp = _short_experiment()
    traj = _legacy_alone(exp, 0.1)
    args = (exp.system, traj.x, traj.t, exp.disturbance, 0.1, Y_MAX, DT, 1.0)
    with pytest.raises(ConfigurationError, match="input_delay") as info:
        latest_rescue_time(*args, input_delay=0.015)
    assert "\n" not in str(info.value)


def _brute_force_warning_in_flight(exp, x, d, flight, steps: int) -> float | None:
    """The warning with ``flight`` inputs applied first (simulated here): the instant the
    output leaves the band on the way, else ``(q + j) dt`` with ``j`` the first horizon no
    admissible sequence after them holds (a scan of every ``j``), else None."""
    brute = BruteForce(exp.system, 0.1, steps)
    q = len(flight)
    for i, u in enumerate(flight):
        x = brute.stepper.step(x, np.array([u]), d[i], d[i + 1])
        if abs(x[0]) > Y_MAX + FEASIBILITY_TOL:
            return (i + 1) * DT
    for j in range(1, steps - q + 1):
        if brute.excess(x, d[q : q + j + 1], j) > FEASIBILITY_TOL:
            return (q + j) * DT
    return None


def test_warning_with_inputs_in_flight_against_a_brute_force_scan():
    """On a delayed plant the inputs in flight act first: the warning is the instant the
    output leaves on the way or the first horizon no sequence chosen after them can hold,
    scanned horizon by horizon (inputs in flight that steer one way, the other and
    alternately), at states of the legacy run before it leaves the band."""
    exp = _sharp_experiment()
    legacy = _legacy_alone(exp, 0.1)
    departure = int(np.flatnonzero(np.abs(legacy.y) > Y_MAX)[0])
    grid = PreviewGrid.uniform(0.5, DT)
    steps = round(0.5 / DT)
    seen = set()
    for k in (departure - 90, departure - 45, departure - 15):
        d = exp.disturbance.sample(DT * (k + np.arange(steps + 1)))
        preview = Preview(grid, exp.disturbance.sample(DT * k + grid.times))
        x = legacy.x[k]
        for flight in (np.full(8, 0.1), np.full(8, -0.1), 0.1 * (-1.0) ** np.arange(15)):
            got = departure_warning_time(exp.system, x, preview, 0.1, Y_MAX, DT, flight)
            want = _brute_force_warning_in_flight(exp, x, d, flight, steps)
            assert (got is None and want is None) or got == pytest.approx(want, abs=1e-12)
            seen.add("none" if got is None else "in flight" if got <= len(flight) * DT else "after")
        no_flight = departure_warning_time(exp.system, x, preview, 0.1, Y_MAX, DT)
        assert no_flight == departure_warning_time(exp.system, x, preview, 0.1, Y_MAX, DT, [])
    assert {"none", "after"} <= seen, seen


def test_inputs_in_flight_of_the_wrong_shape_are_named():
    exp = _short_experiment()
    grid = PreviewGrid.uniform(1.0, DT)
    preview = Preview(grid, np.zeros(grid.n_samples))
    x = np.zeros(4)
    for bad in ([[0.1, 0.2]], [np.nan], "a"):
        with pytest.raises(ShapeError, match="inputs_in_flight") as info:
            departure_warning_time(exp.system, x, preview, 0.1, Y_MAX, DT, bad)
        assert "\n" not in str(info.value)


# -- preview error --------------------------------------------------------------------------------


def _simulated_disturbance_response(system, steps: int) -> np.ndarray:
    """``y_1 .. y_j`` per unit disturbance sample ``d_q`` with the inputs held at 0, each
    column one simulation of :class:`ExactStepper` (an impulse in one sample)."""
    stepper = ExactStepper(system, DT)
    columns = []
    for q in range(steps + 1):
        d = np.zeros((steps + 1, 1))
        d[q, 0] = 1.0
        x, ys = np.zeros(system.n_states), []
        for i in range(steps):
            x = stepper.step(x, np.zeros(1), d[i], d[i + 1])
            ys.append(float(system.output(x)))
        columns.append(ys)
    return np.array(columns).T  # (steps, steps + 1)


def test_the_open_loop_response_is_the_simulated_one():
    exp = _short_experiment()
    lp = FeasibilityLP(exp.system, 0.1, Y_MAX, DT)
    simulated = _simulated_disturbance_response(exp.system, 40)
    margin = lp.margin(40, np.array([1.0]), np.array([0.0]))
    np.testing.assert_allclose(margin, np.abs(simulated).sum(axis=1), rtol=1e-12, atol=1e-15)
    e1 = lp.margin(40, np.array([0.0]), np.array([2.0]))
    np.testing.assert_allclose(e1, np.abs(simulated) @ (2.0 * DT * np.arange(41)), rtol=1e-12)


def _brute_force_robust_warning(exp, x, d, e0: float, e1: float, steps: int) -> float | None:
    """The first horizon ``j`` no input sequence keeps ``|y_i| <= y_max - delta_i`` for, with
    ``delta_i`` the most errors ``|e_q| <= e0 + e1 q dt`` move ``y_i`` (from simulated impulse
    responses), scanned horizon by horizon."""
    brute = BruteForce(exp.system, 0.1, steps)
    response = _simulated_disturbance_response(exp.system, steps)
    delta = np.abs(response) @ (e0 + e1 * DT * np.arange(steps + 1))
    for j in range(1, steps + 1):
        free = brute._outputs(np.asarray(x, float), np.zeros(j), d[: j + 1])[1:]
        G = brute.toeplitz[:j, :j]
        ones = np.ones((j, 1))
        A = np.vstack([np.hstack([G, -ones]), np.hstack([-G, -ones])])
        b = np.r_[Y_MAX - delta[:j] - free, Y_MAX - delta[:j] + free]
        res = linprog(
            np.r_[np.zeros(j), 1.0],
            A_ub=A,
            b_ub=b,
            bounds=[(-0.1, 0.1)] * j + [(None, None)],
            method="highs",
        )
        assert res.status == 0, res.message
        if res.x[-1] > FEASIBILITY_TOL:
            return j * DT
    return None


@pytest.mark.parametrize("error", [(0.1, 0.0), (0.0, 0.25), (0.05, 0.1)])
def test_the_warning_with_a_preview_error_against_a_brute_force_scan(error):
    """With an error bound the warning holds against every error within it: the first horizon
    of the robust LP (band narrowed by the simulated worst case), no later than the exact
    warning, equal to it for a zero bound."""
    exp = _sharp_experiment()
    legacy = _legacy_alone(exp, 0.1)
    departure = int(np.flatnonzero(np.abs(legacy.y) > Y_MAX)[0])
    grid = PreviewGrid.uniform(0.4, DT)
    steps = round(0.4 / DT)
    fired = 0
    for k in (departure - 40, departure - 30, departure - 20):
        d = exp.disturbance.sample(DT * (k + np.arange(steps + 1)))
        preview = Preview(grid, exp.disturbance.sample(DT * k + grid.times))
        args = (exp.system, legacy.x[k], preview, 0.1, Y_MAX, DT)
        robust = departure_warning_time(*args, preview_error=error)
        want = _brute_force_robust_warning(exp, legacy.x[k], d, *error, steps)
        assert (robust is None and want is None) or robust == pytest.approx(want, abs=1e-12)
        exact = departure_warning_time(*args)
        assert exact is None or (robust is not None and robust <= exact + 1e-12)
        assert departure_warning_time(*args, preview_error=0.0) == exact
        fired += robust is not None and (exact is None or robust < exact)
    assert fired >= 1  # the error makes a warning earlier somewhere


def test_no_robust_warning_means_every_admissible_error_can_be_rescued():
    """Where the warning with an error bound is None, the road as it really is (the preview
    plus an adversarial error: each sample off by the bound, with the sign that pushes y the
    way the road bends, or alternating) can be kept in the band: the exact warning of that
    road is None too."""
    exp = _sharp_experiment()
    legacy = _legacy_alone(exp, 0.1)
    departure = int(np.flatnonzero(np.abs(legacy.y) > Y_MAX)[0])
    grid = PreviewGrid.uniform(0.4, DT)
    e0 = 0.1  # rad/s: 0.004 1/m of curvature at 25 m/s
    checked = 0
    for k in range(departure - 120, departure, 10):
        values = exp.disturbance.sample(DT * k + grid.times)
        args = (exp.system, legacy.x[k], Preview(grid, values), 0.1, Y_MAX, DT)
        if departure_warning_time(*args, preview_error=e0) is not None:
            continue
        for sign in (
            np.ones(grid.n_samples),
            -np.ones(grid.n_samples),
            (-1.0) ** np.arange(grid.n_samples),
        ):
            true = Preview(grid, values + e0 * sign[:, None])
            assert departure_warning_time(exp.system, legacy.x[k], true, 0.1, Y_MAX, DT) is None
        checked += 1
    assert checked >= 3
