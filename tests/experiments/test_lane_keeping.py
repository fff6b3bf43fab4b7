"""Paper Section IV-B (lane keeping with curvature preview) as regressions, on our default road.

Tolerances: safety is asserted as ``max |y| <= y_max + 1e-4`` m (the sampled-data margin the
brief allows; measured margins are about 1e-14 m at 10 ms and 2e-9 m at 1 ms).
"""

from __future__ import annotations

import json
import math
import re
import warnings

import matplotlib.image as mpimg
import numpy as np
import pytest
from prevlane.controllers.lqr import LqrWeights
from prevlane.experiments.cli import main
from prevlane.experiments.lane_keeping import (
    DEFAULT_ROAD,
    FILTERS,
    PAPER_U_MAX,
    ROAD_DEFAULTS,
    V0_MIN,
    BeyondInputBoundWarning,
    LaneKeepingExperiment,
    steady_state_on_curve,
)
from prevlane.experiments.metrics import METRIC_NAMES
from prevlane.experiments.tables import LANE_KEEPING_COLUMNS, lane_keeping_table
from prevlane.roads import RoadError, RoadFileError, arc, save_road
from scipy.integrate import solve_ivp

from prevlane.errors import ConfigurationError
from prevlane.plants.bicycle import BicycleParams, LateralState, lateral_system
from prevlane.sim import SimulationConfig, simulate

Y_MAX = 0.6
TOL = 1e-4


def by_key(records):
    return {(r["filter"], r["u_max"]): r for r in records}


@pytest.fixture(scope="module")
def default_runs():
    """Every composition at the paper's bounds with the defaults (dt = 10 ms, state-bounds)."""
    experiment = LaneKeepingExperiment(filters=FILTERS)
    records, trajectories = experiment.run()
    return experiment, by_key(records), trajectories


@pytest.fixture(scope="module")
def trajectory_bound_runs():
    experiment = LaneKeepingExperiment(filters=("standard",), f0_bound="trajectory")
    records, trajectories = experiment.run()
    return experiment, by_key(records), trajectories


def holding_phases(y: np.ndarray, y_max: float = Y_MAX, band: float = 5e-3) -> int:
    """Number of separate intervals with ``|y| > y_max - band`` (the car at a lane edge)."""
    near = np.abs(y) > y_max - band
    return int(np.count_nonzero(near[1:] & ~near[:-1]) + near[0])


# -- the scenario --------------------------------------------------------------------------------


def test_defaults_are_documented_values():
    e = LaneKeepingExperiment()
    assert e.road == DEFAULT_ROAD == "s-curve" and e.road_kwargs == dict(ROAD_DEFAULTS["s-curve"])
    assert (e.v0, e.dt, e.preview_horizon, e.preview_step) == (20.0, 0.01, 3.0, 0.01)
    assert e.lqr.q == (1.0, 0.0, 0.1, 0.0) and e.lqr.r == 200.0
    assert e.f0_bound == "state-bounds" and e.u_max_values == PAPER_U_MAX
    assert e.road_geometry.length == pytest.approx(380.0)
    assert e.derived_duration == pytest.approx(380.0 / 20.0)  # time to drive the road
    assert e.r_d_max == pytest.approx(20.0 / 80.0)


def test_lqr_alone_matches_zoh_ode_oracle(default_runs):
    """The LQR-alone run against solve_ivp over each 10 ms hold (independent of the stepper),
    with the disturbance d(t) = v0 kappa(v0 t) evaluated directly from the road."""
    experiment, _, _ = default_runs
    p, road, K = experiment.params, experiment.road_geometry, experiment.gain[0]
    traj = experiment.reference
    dt, n = experiment.dt, 600  # 6 s: through the first departure (about 4 s)
    x = np.zeros(4)
    for k in range(n):
        np.testing.assert_allclose(traj.x[k], x, atol=1e-7, rtol=0)
        r_d = p.v0 * road.curvature(p.v0 * k * dt)
        u = -K @ (x - np.array([0.0, 0.0, 0.0, r_d]))
        assert traj.u[k, 0] == pytest.approx(u, abs=1e-9)

        def rhs(t, z, u=u):
            return p.A @ z + p.B[:, 0] * u + p.Bd[:, 0] * p.v0 * road.curvature(p.v0 * t)

        sol = solve_ivp(
            rhs,
            (k * dt, (k + 1) * dt),
            x,
            rtol=1e-11,
            atol=1e-13,
        )
        x = sol.y[:, -1]


def test_lqr_alone_leaves_the_lane(default_runs):
    _, records, _ = default_runs
    for u_max in PAPER_U_MAX:
        r = records[("none", u_max)]
        assert r["max_abs_y"] > Y_MAX + 0.1 and not r["safe"], u_max
        assert r["first_violation_time"] == pytest.approx(4.0, abs=0.05)
        assert r["departure_time"] == r["first_violation_time"]
        assert r["first_intervention_time"] is None  # no filter, nothing counted


@pytest.mark.parametrize("u_max", PAPER_U_MAX)
def test_prev_cbf_is_feasible_and_safe(default_runs, u_max):
    _, records, trajectories = default_runs
    r = records[("prev", u_max)]
    assert r["feasible"] and r["infeasible_steps"] == 0
    assert r["max_abs_y"] <= Y_MAX + TOL
    assert r["first_intervention_time"] is not None  # it had to act
    assert r["departure_time"] is None
    assert np.all(np.isfinite(trajectories[("prev", u_max)].stopping_time))


def test_standard_cbf_feasibility_under_both_f0_bounds(default_runs, trajectory_bound_runs):
    """state-bounds (default): infeasible at 0.1 (as in the paper), feasible at 0.18 and 0.5;
    trajectory (tight): feasible at all three. state-bounds is the more conservative bound."""
    experiment, records, trajectories = default_runs
    tight_experiment, tight_records, _ = trajectory_bound_runs
    f0_state, f0_traj = experiment.f0_max, tight_experiment.f0_max
    assert f0_state >= f0_traj > 0
    assert experiment.f0_max_for("trajectory") == pytest.approx(f0_traj)
    feasible = {}
    for bound, recs, f0 in (
        ("state-bounds", records, f0_state),
        ("trajectory", tight_records, f0_traj),
    ):
        for u_max in PAPER_U_MAX:
            r = recs[("standard", u_max)]
            for key in ("f0_bound", "f0_max", "a_max", "lqr_q", "lqr_r", "road", "v0"):
                assert key in r, key
            assert r["f0_bound"] == bound and r["f0_max"] == pytest.approx(f0)
            assert r["a_max"] == pytest.approx((98800.0 * u_max - f0) / 1650.0)
            feasible[(bound, u_max)] = r["feasible"]
            if r["a_max"] <= 0:  # no authority: reported, not simulated
                assert r["feasible"] is False and r["max_abs_y"] is None
                assert r["reason"] == "a_max <= 0"
            else:
                assert r["feasible"] and r["max_abs_y"] <= Y_MAX + TOL
    assert feasible == {
        ("state-bounds", 0.1): False,
        ("state-bounds", 0.18): True,
        ("state-bounds", 0.5): True,
        ("trajectory", 0.1): True,
        ("trajectory", 0.18): True,
        ("trajectory", 0.5): True,
    }
    assert ("standard", 0.1) not in trajectories and ("standard", 0.18) in trajectories
    # the tight bound by hand from the LQR-alone states: F0 = Cf (nu + a r)/v0 + Cr (nu - b r)/v0
    # + M v0 r_d
    x, r_d = experiment.reference.x[:-1], experiment.reference.d[:, 0]
    nu, r = x[:, 1], x[:, 3]
    f0 = 98800 * (nu + 1.11 * r) / 20 + 133000 * (nu - 1.59 * r) / 20 + 1650 * 20 * r_d
    assert f0_traj == pytest.approx(np.max(np.abs(f0)), rel=1e-12)


def test_prev_cbf_intervenes_later_than_standard_at_0_18(default_runs):
    """With the default (state-bounds) F0 bound the standard CBF is feasible at 0.18."""
    _, records, _ = default_runs
    std, prev = records[("standard", 0.18)], records[("prev", 0.18)]
    assert std["feasible"] and std["f0_bound"] == "state-bounds"
    assert prev["first_intervention_time"] > std["first_intervention_time"]
    # and both only act shortly before the LQR alone would leave the lane (4.0 s)
    assert 3.5 < std["first_intervention_time"] < prev["first_intervention_time"] < 4.0


# -- chattering: before (prev-ct) and after (prev) -----------------------------------------------


@pytest.fixture(scope="module")
def one_ms_runs():
    experiment = LaneKeepingExperiment(
        dt=1e-3, u_max_values=(0.18,), filters=("none", "prev", "prev-ct")
    )
    records, trajectories = experiment.run()
    return by_key(records), trajectories


@pytest.mark.parametrize("dt", [1e-2, 1e-3])
def test_sampled_prev_cbf_does_not_chatter_continuous_time_one_does(default_runs, one_ms_runs, dt):
    """Before: the continuous-time Prev-CBF switches on and off hundreds (10 ms) to thousands
    (1 ms) of times while holding the car at the edge. After: the sampled-data Prev-CBF switches
    on once and off once per holding phase, and stays within 1e-4 m of y_max."""
    if dt == 1e-2:
        _, records, trajectories = default_runs
    else:
        records, trajectories = one_ms_runs
    u_max = 0.18
    prev, ct = records[("prev", u_max)], records[("prev-ct", u_max)]
    phases = holding_phases(trajectories[("prev", u_max)].y)
    assert phases == 2  # the S-curve: once at each edge
    assert prev["intervention_toggles"] <= 2 * phases + 2
    assert prev["max_abs_y"] - Y_MAX <= TOL
    assert ct["intervention_toggles"] >= 50 * phases
    assert ct["input_tv"] > 10 * prev["input_tv"]
    # the filtered input varies about as much as the LQR's own (0.27 rad), less than 2.5 times
    assert prev["input_tv"] < 2.5 * records[("none", u_max)]["input_tv"]


# -- random roads --------------------------------------------------------------------------------


def _random_road_runs(seeds, length, straight_length):
    """``make_road('random', seed, length=..., design_speed=10, straight_length=...)`` with the
    Prev-CBF at u_max cycling through the paper's bounds."""
    results = []
    for seed in seeds:
        u_max = PAPER_U_MAX[seed % 3]
        params = {"length": length, "design_speed": 10.0, "straight_length": straight_length}
        experiment = LaneKeepingExperiment(
            road="random",
            road_seed=seed,
            road_params=params,
            u_max_values=(u_max,),
            filters=("prev",),
        )
        (record,), trajectories = experiment.run()
        results.append((seed, record, trajectories[("prev", u_max)]))
    return results


def _check_random_roads(results):
    feasible = intervened = 0
    for seed, record, traj in results:
        assert traj.feasible[0], seed  # feasible from the start (on the centre line)
        if record["infeasible_steps"] == 0:
            feasible += 1
            assert record["max_abs_y"] <= Y_MAX + TOL, (seed, record["max_abs_y"])
        intervened += record["first_intervention_time"] is not None
    return feasible, intervened


def test_prev_cbf_safe_on_random_roads():
    """Random roads designed for 10 m/s (radius >= 46 m) driven at 20 m/s: the LQR alone leaves
    the lane on most; the Prev-CBF never does where it stayed feasible."""
    results = _random_road_runs(range(20), 250.0, (20.0, 60.0))
    feasible, intervened = _check_random_roads(results)
    assert feasible >= 18
    assert intervened >= 10  # the test is not vacuous


@pytest.mark.slow
def test_prev_cbf_safe_on_200_random_roads():
    results = _random_road_runs(range(200), 600.0, (20.0, 100.0))
    feasible, intervened = _check_random_roads(results)
    assert feasible >= 180
    assert intervened >= 100


# -- errors ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"u_max_values": (0.1, 0.0)}, "u_max"),
        ({"u_max_values": ()}, "u_max"),
        ({"filters": ("none", "prv")}, r"did you mean 'prev'"),
        ({"filters": "prev"}, "filters"),
        ({"f0_bound": "tight"}, "f0_bound"),
        ({"v0": -20.0}, "v0"),
        ({"alpha": 0.0}, "alpha"),
        ({"dt": 0.0}, "dt"),
        ({"duration": -1.0}, "duration"),
        ({"preview_horizon": 0.005}, "preview_step"),
        ({"nu_max": -1.0}, "nu_max"),
        ({"lqr": (1, 0, 0, 0)}, "lqr"),
        ({"road_params": [1, 2]}, "road_params"),
        ({"preview_step": 0.07}, r"^preview_step \(0\.07 s\) must divide preview_horizon"),
        ({"dt": 5.0}, r"^preview_horizon \(3\.0 s\) must exceed the control period dt \(5\.0"),
        ({"dt": 3.0}, r"must exceed the control period dt \(3\.0 s\)"),
        ({"dt": 0.5, "preview_horizon": 3.0, "duration": 0.2}, r"^duration \(0\.2 s\).*dt"),
        ({"dt": math.nan}, r"^dt must be finite"),
        ({"dt": math.inf}, r"^dt must be finite"),
        ({"dt": "0.01"}, r"^dt must be a number"),
        ({"v0": 1e-6}, r"^v0 must be >= 1 m/s.*got 1e-06 m/s"),
        ({"v0": 0.5}, r"^v0 must be >= 1 m/s"),
        ({"road_seed": 3}, r"^road_seed \(3\) does not apply to road 's-curve'"),
        ({"road": "arc", "road_seed": 0}, r"^road_seed \(0\) does not apply to road 'arc'"),
    ],
)
def test_bad_parameters_name_the_field(kwargs, pattern):
    """Every bad parameter is reported at construction, before the first run."""
    with pytest.raises(ConfigurationError, match=pattern):
        LaneKeepingExperiment(**kwargs)


@pytest.mark.parametrize(
    ("q", "r", "pattern"),
    [
        (
            (0.0, 1.0, 0.0, 0.0),
            200.0,
            r"LqrWeights\(q=\[0\.0, 1\.0, 0\.0, 0\.0\], r=200\.0\).*"
            r"LqrWeights\.q\[0\] \(the weight on y\) must be > 0",
        ),
        ((1.0, 0.0, 0.0, 0.0), 1e-300, r"LqrWeights\(q=\[1\.0, 0\.0, 0\.0, 0\.0\], r=1e-300\)"),
    ],
)
def test_lqr_weights_without_a_stabilising_gain_fail_at_construction(q, r, pattern):
    """The gain is computed when the experiment is built: no run starts with weights that
    python-control cannot turn into a stabilising LQR. The message tells q[0] = 0 (no weight on
    y) from weights the solver fails on."""
    with pytest.raises(ConfigurationError, match=pattern) as info:
        LaneKeepingExperiment(lqr=LqrWeights(q=q, r=r), filters=("none",))
    message = str(info.value)
    assert "\n" not in message
    assert ("must be > 0" in message) == (q[0] == 0.0)
    with pytest.raises(ConfigurationError, match=pattern):
        LaneKeepingExperiment.from_dict({"lqr": {"q": list(q), "r": r}})


def test_a_road_name_in_the_road_params_names_the_road():
    """``name`` is a road option of every generator, not make_road's generator argument."""
    experiment = LaneKeepingExperiment(
        road="arc",
        road_params={"radius": 90.0, "name": "bend"},
        u_max_values=(0.5,),
        filters=("none",),
    )
    assert experiment.road_geometry.name == "bend"
    assert experiment.road_geometry == arc(radius=90.0, name="bend")
    assert experiment.base_record("none", 0.5)["road_name"] == "bend"


def test_a_run_too_long_to_record_is_refused_at_construction(tmp_path, capsys):
    with pytest.raises(ConfigurationError, match=r"^duration .*1e\+09 s.*dt.*0\.01 s.*steps"):
        LaneKeepingExperiment(duration=1e9)
    assert main(["lane-keeping", "--duration", "1e9", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "duration" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_lowest_allowed_speed_runs():
    experiment = LaneKeepingExperiment(
        v0=V0_MIN, duration=1.0, filters=("none", "prev"), u_max_values=(0.18,)
    )
    records, _ = experiment.run()
    assert all(r["max_abs_y"] < Y_MAX for r in records)


def test_bad_road_parameters_name_the_field():
    with pytest.raises(RoadError) as exc:
        LaneKeepingExperiment(road="arc", road_params={"radius": -5.0})
    assert exc.value.field == "radius" and "radius" in str(exc.value)
    with pytest.raises(RoadError) as exc:
        LaneKeepingExperiment(road="s-curve", road_params={"raduis": 80.0})
    assert exc.value.field == "raduis" and "did you mean 'radius'" in str(exc.value)
    with pytest.raises(RoadError) as exc:
        LaneKeepingExperiment(road="random")  # no seed
    assert exc.value.field == "seed"
    with pytest.raises(RoadError, match="did you mean 's-curve'"):
        LaneKeepingExperiment(road="scurve")


def test_road_files(tmp_path):
    good = tmp_path / "arc.json"
    save_road(
        arc(radius=80.0, angle=1.5, transition_length=40.0, lead_in=40.0, name="my arc"), good
    )
    e = LaneKeepingExperiment(road_file=str(good), u_max_values=(0.18,), filters=("none",))
    assert e.road_geometry.name == "my arc" and "my arc" in e.road_label
    (record,), _ = e.run()
    assert record["road"] == "file" and record["road_file"] == str(good)
    assert record["max_abs_y"] > Y_MAX  # the LQR alone leaves this lane too

    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"s": [0.0, 10.0, 20.0], "kappa": [0.0, 0.01]}))
    with pytest.raises(RoadFileError) as exc:
        LaneKeepingExperiment(road_file=str(bad))
    assert exc.value.field == "kappa" and "kappa" in str(exc.value) and "bad.json" in str(exc.value)
    typo = tmp_path / "typo.json"
    typo.write_text(json.dumps({"s": [0.0, 10.0], "kappa": [0.0, 0.0], "lane_widht": 3.5}))
    with pytest.raises(RoadFileError) as exc:
        LaneKeepingExperiment(road_file=str(typo))
    assert exc.value.field == "lane_widht" and "did you mean 'lane_width'" in str(exc.value)
    with pytest.raises(ConfigurationError, match="either road_file or road"):
        LaneKeepingExperiment(road_file=str(good), road="arc")
    with pytest.raises(ConfigurationError, match=r"^road_seed \(4\) does not apply to a road file"):
        LaneKeepingExperiment(road_file=str(good), road_seed=4)


def test_from_dict_rejects_unknown_keys():
    e = LaneKeepingExperiment.from_dict(
        {"v0": 25.0, "lqr": {"q": [1, 0, 1, 0], "r": 50}, "u_max_values": [0.2]}
    )
    assert e.v0 == 25.0 and e.lqr.r == 50.0 and e.u_max_values == (0.2,)
    with pytest.raises(ConfigurationError, match=r"did you mean 'f0_bound'.*valid fields"):
        LaneKeepingExperiment.from_dict({"f0bound": "trajectory"})


def test_records_carry_metrics_and_parameters(default_runs):
    _, records, _ = default_runs
    r = records[("prev", 0.18)]
    for key in METRIC_NAMES:
        assert key in r, key
    assert r["plant"] == "lane-keeping" and r["road"] == "s-curve" and r["road_seed"] is None
    assert r["v0"] == 20.0 and r["y_max"] == Y_MAX and r["alpha"] == 10.0 and r["dt"] == 0.01
    assert r["preview_horizon"] == 3.0 and r["f0_bound"] == "state-bounds"
    assert r["lqr_q"] == [1.0, 0.0, 0.1, 0.0] and r["lqr_r"] == 200.0
    json.dumps(list(records.values()))  # JSON-ready


def test_every_record_has_the_same_keys(default_runs):
    """Simulated or not (the standard CBF at 0.1 has no authority), with or without a filter:
    one key set, None where a value does not apply."""
    _, records, _ = default_runs
    assert ("standard", 0.1) in records and {f for f, _ in records} == set(FILTERS)
    keys = {frozenset(r) for r in records.values()}
    assert len(keys) == 1
    assert {
        "steering_demand",
        "beyond_input_bound",
        "departure_time",
        "latest_rescue_time",
        "rescue_margin",
    } <= set(next(iter(keys)))
    assert set(METRIC_NAMES) <= set(next(iter(keys)))
    for (name, _), r in records.items():
        assert (r["feasible"] is None) == (name == "none")
        assert (r["a_max"] is None) == (name != "standard")


@pytest.mark.parametrize("u_max", [0.18, 0.5])
def test_filters_act_no_later_than_the_latest_rescue_time(default_runs, u_max):
    """t* of the LQR alone lies between the Prev-CBF's first intervention and the LQR's
    departure; the Prev-CBF and the MPC filter act no later than t* (margin >= 0), and every
    record of the bound carries the same t*."""
    _, records, _ = default_runs
    legacy, prev, mpc = (records[(name, u_max)] for name in ("none", "prev", "mpc"))
    t_star = legacy["latest_rescue_time"]
    assert t_star is not None and legacy["departure_time"] is not None
    assert prev["first_intervention_time"] <= t_star <= legacy["departure_time"]
    for r in (prev, mpc):
        assert r["rescue_margin"] == t_star - r["first_intervention_time"]
        assert r["rescue_margin"] >= 0.0
    assert {records[(name, u_max)]["latest_rescue_time"] for name in FILTERS} == {t_star}
    assert legacy["rescue_margin"] is None  # no filter, no intervention


def test_no_rescue_time_where_the_legacy_stays_in_the_band():
    """A road the LQR alone keeps inside the band has no t*, so no margin either."""
    experiment = LaneKeepingExperiment(
        road="straight", filters=("none", "prev"), u_max_values=(0.18,), duration=2.0
    )
    records, _ = experiment.run()
    assert [r["latest_rescue_time"] for r in records] == [None, None]
    assert [r["rescue_margin"] for r in records] == [None, None]


def _table_rows(text: str) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the table part of ``text`` (cells are separated by 2+ spaces)."""
    lines = text.split("\n\n")[0].splitlines()
    split = [re.split(r"\s{2,}", line.strip()) for line in lines]
    return split[0], split[2:]


def test_table_has_units_a_legend_and_the_reasons(default_runs):
    _, records, _ = default_runs
    text = lane_keeping_table(list(records.values()))
    header, rows = _table_rows(text)
    for label in (
        "u_max (rad)",
        "a_max (m/s^2)",
        "|u-k| L1 (rad s)",
        "filter (us)",
        "toggles (count)",
        "infeasible (steps)",
        "max|y| (m)",
        "t* (s)",
        "margin (s)",
    ):
        assert label in header, label
    legend = text.split("legend:")[1]
    for column in LANE_KEEPING_COLUMNS:
        if len(column) > 2:
            assert f"{column[1]}: {column[2]}" in legend
    feasible = {(row[0], float(row[1])): row[header.index("feasible")] for row in rows}
    assert len(feasible) == len(records)
    assert {feasible[("none", u)] for u in PAPER_U_MAX} == {"-"}
    assert feasible[("standard", 0.1)] == "no (a_max <= 0)"
    assert feasible[("prev", 0.18)] == "yes"


# -- the input bound against the road's curvature -----------------------------------------------


@pytest.mark.parametrize("v0", [V0_MIN, 20.0, 35.0])
def test_steady_state_on_a_curve_is_an_equilibrium_of_the_model(v0):
    """The steady state holds the car on the centre line of a constant curve (the loop from it
    stays there), and the steering angle is the textbook ``L kappa + K_us v0^2 kappa``."""
    p = BicycleParams(v0=v0)
    kappa = 1.0 / 80.0
    x_ss, u_ss = steady_state_on_curve(p, kappa)
    traj = simulate(
        lateral_system(p),
        x_ss,
        lambda t: v0 * kappa + 0.0 * np.asarray(t),
        lambda t, x, preview: [u_ss],
        SimulationConfig(duration=5.0),
    )
    np.testing.assert_allclose(traj.x, np.tile(x_ss, (traj.x.shape[0], 1)), atol=1e-12)
    assert x_ss[LateralState.Y] == 0.0 and x_ss[LateralState.R] == pytest.approx(v0 * kappa)
    wheelbase = p.a + p.b
    understeer = p.M / wheelbase * (p.b / p.Cf - p.a / p.Cr)  # rad s^2/m
    assert u_ss == pytest.approx(wheelbase * kappa + understeer * v0**2 * kappa, rel=1e-12)


def test_a_road_beyond_the_input_bound_warns_when_it_runs_and_is_marked():
    """kappa = 0.5 1/m at 20 m/s needs about 2.3 rad of steering: beyond every u_max. Building
    the experiment does not warn (a sweep builds one per road when its spec loads); running does,
    once per call, at the caller."""
    road = {"radius": 2.0, "angle": 1.0, "transition_length": 1.0, "lead_in": 5.0}
    with warnings.catch_warnings():
        warnings.simplefilter("error", BeyondInputBoundWarning)
        experiment = LaneKeepingExperiment(
            road="arc", road_params=road, duration=1.0, u_max_values=(0.5, 3.0), filters=("none",)
        )
    with pytest.warns(BeyondInputBoundWarning) as caught:
        records, _ = experiment.run()
    (warning,) = caught
    message = str(warning.message)
    assert "\n" not in message and "more than u_max = 0.5 rad:" in message  # not 3
    assert "2.3 rad" in message and "arc" in message and "0.5 1/m" in message
    assert warning.filename == __file__
    demand = experiment.steering_demand
    assert demand == pytest.approx(abs(steady_state_on_curve(experiment.params, 0.5)[1]))
    marked = {r["u_max"]: r["beyond_input_bound"] for r in records}
    assert marked == {0.5: True, 3.0: False}
    assert all(r["steering_demand"] == demand for r in records)
    with pytest.warns(BeyondInputBoundWarning, match="more than u_max = 0.5 rad:") as caught:
        experiment.run_one("none", 0.5)
    assert len(caught) == 1 and caught[0].filename == __file__
    with warnings.catch_warnings():
        warnings.simplefilter("error", BeyondInputBoundWarning)
        record, _ = experiment.run_one("none", 3.0)
    assert record["beyond_input_bound"] is False


def test_the_default_road_is_within_the_paper_bounds(default_runs):
    experiment, records, _ = default_runs
    with warnings.catch_warnings():
        warnings.simplefilter("error", BeyondInputBoundWarning)
        experiment.run_one("none", min(PAPER_U_MAX))
    assert 0.0 < experiment.steering_demand < min(PAPER_U_MAX)
    assert not any(r["beyond_input_bound"] for r in records.values())


def test_state_bounds_come_from_the_lqr_run_unless_given(default_runs):
    experiment, _, _ = default_runs
    x = experiment.reference.x
    nu, r = experiment.state_bounds
    assert nu == np.max(np.abs(x[:, LateralState.NU])) and r == np.max(np.abs(x[:, LateralState.R]))
    given = LaneKeepingExperiment(nu_max=0.5, r_max=0.3, filters=("standard",))
    assert given.state_bounds == (0.5, 0.3)
    assert given.f0_max == pytest.approx(
        231800 / 20 * 0.5 + abs(1.11 * 98800 - 1.59 * 133000) / 20 * 0.3 + 1650 * 20 * 0.25
    )
    assert LaneKeepingExperiment(f0_bound=15000).f0_max == 15000.0


# -- command line --------------------------------------------------------------------------------


def _non_blank_png(path) -> bool:
    image = mpimg.imread(path)
    return image.ndim == 3 and image.shape[0] > 100 and float(np.std(image[..., :3])) > 0.05


def test_cli_writes_records_and_figures(tmp_path, capsys):
    out = tmp_path / "lk"
    status = main(
        [
            "lane-keeping",
            "--u-max",
            "0.1",
            "0.18",
            "--filters",
            "none",
            "standard",
            "prev",
            "--duration",
            "8",
            "--out",
            str(out),
            "--json",
        ]
    )
    assert status == 0
    printed = json.loads(capsys.readouterr().out)
    saved = json.loads((out / "records.json").read_text())
    lines = [json.loads(line) for line in (out / "records.jsonl").read_text().splitlines()]
    assert printed == saved == lines and len(saved) == 6
    assert {(r["filter"], r["u_max"]) for r in saved} == {
        (f, u) for f in ("none", "standard", "prev") for u in (0.1, 0.18)
    }
    pngs = sorted(out.glob("*.png"))
    assert len(pngs) == 4
    assert all(_non_blank_png(p) for p in pngs)


def test_cli_runs_the_mpc_filter(tmp_path, capsys):
    """``--filters none standard prev mpc``: an ``mpc`` row in the table and a record with the
    keys of the others."""
    args = ["lane-keeping", "--u-max", "0.18", "--filters", "none", "standard", "prev", "mpc"]
    args += ["--duration", "4.5", "--no-figures", "--out", str(tmp_path)]
    assert main(args) == 0
    header, rows = _table_rows(capsys.readouterr().out.split("F0_max =")[-1].split("\n", 1)[1])
    assert [row[0] for row in rows] == ["none", "standard", "prev", "mpc"]
    saved = json.loads((tmp_path / "records.json").read_text())
    assert [r["filter"] for r in saved] == ["none", "standard", "prev", "mpc"]
    assert len({frozenset(r) for r in saved}) == 1
    mpc = saved[3]
    assert mpc["feasible"] is True and mpc["safe"] is True and mpc["departure_time"] is None
    assert mpc["first_intervention_time"] is not None and mpc["rescue_margin"] >= 0.0
    row = rows[3]
    assert row[header.index("feasible")] == "yes" and row[header.index("safe")] == "yes"


def test_cli_table_and_header(tmp_path, capsys):
    status = main(
        [
            "lane-keeping",
            "--u-max",
            "0.18",
            "--filters",
            "none",
            "prev",
            "--duration",
            "3",
            "--f0-bound",
            "trajectory",
            "--lqr-q",
            "1",
            "0",
            "0.1",
            "0",
            "--lqr-r",
            "200",
            "--out",
            str(tmp_path),
            "--no-figures",
        ]
    )
    assert status == 0
    out = capsys.readouterr().out
    assert "F0 bound trajectory" in out and "F0_max =" in out and "v0 = 20 m/s" in out
    assert "Q = diag(1, 0, 0.1, 0), R = 200" in out and "s-curve" in out
    assert "toggles" in out and "input_tv" in out


def test_cli_reports_bad_parameters(tmp_path, capsys):
    assert main(["lane-keeping", "--f0-bound", "loose", "--out", str(tmp_path)]) == 2
    assert "f0_bound" in capsys.readouterr().err
    assert (
        main(["lane-keeping", "--road", "arc", "--road-param", "radius=-1", "--out", str(tmp_path)])
        == 2
    )
    assert "radius" in capsys.readouterr().err


def test_cli_lists_lane_keeping(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "lane-keeping" in capsys.readouterr().out
