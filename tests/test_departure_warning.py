"""The early departure warning where it is used: the filter result
(:class:`prevlane.warning.DepartureWarningFilter`), the running signal with its refresh
(:class:`prevlane.warning.DepartureWarning`), the environment's info and the lane-keeping
records (``warning_lead_time``), on the over-capacity roads of issue 13 and the default roads.

The oracle of every warning is :func:`prevlane.rescue.departure_warning_time` at the recorded
state and preview (itself checked against a brute-force LP in tests/test_rescue.py).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from prevlane.experiments.lane_keeping import LaneKeepingExperiment

import prevlane.envs as penvs
from prevlane import ConfigurationError
from prevlane.factory import make_filter
from prevlane.loop import ClosedLoop
from prevlane.plants.bicycle import DEFAULT_U_MAX, DEFAULT_Y_MAX
from prevlane.rescue import departure_warning_time
from prevlane.schedule import PreviewSchedule
from prevlane.sim import ExactStepper, simulate
from prevlane.warning import DepartureWarning, DepartureWarningFilter

DT = 0.01
#: kappa = 0.05 1/m at 25 m/s, far beyond what u_max = 0.1 rad holds (tests/test_rescue.py).
SHARP_ROAD = {
    "radius": 20.0,
    "angle": 1.5,
    "transition_length": 20.0,
    "lead_in": 50.0,
    "lead_out": 30.0,
}
#: The over-capacity episodes of issue 13: u_max = 0.1 rad, radius 50-62 m at 24-30 m/s.
OVER_CAPACITY_U_MAX = 0.1
RADIUS_RANGE = (50.0, 62.0)
SPEED_RANGE = (24.0, 30.0)


def _quiet(make):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # beyond the input bound: the point of these roads
        return make()


def _sharp(duration: float = 2.0, filters=("none", "prev")) -> LaneKeepingExperiment:
    return _quiet(
        lambda: LaneKeepingExperiment(
            road="arc",
            road_params=SHARP_ROAD,
            v0=25.0,
            u_max_values=(0.1,),
            duration=duration,
            filters=filters,
        )
    )


def _schedule(exp: LaneKeepingExperiment) -> PreviewSchedule:
    cfg = exp.config()
    return PreviewSchedule(exp.disturbance, cfg.grid, 0.0, exp.dt, cfg.n_steps)


def _exact(exp, x, preview, u_max):
    return departure_warning_time(exp.system, x, preview, u_max, exp.params.y_max, exp.dt)


# -- the filter result ----------------------------------------------------------------------------


def test_the_wrapped_filter_applies_the_same_inputs_and_adds_the_exact_warning():
    exp = _sharp(duration=0.3)
    schedule = _schedule(exp)
    plain = make_filter("prev", exp.system, DEFAULT_Y_MAX, 0.1, period=DT)
    warned = DepartureWarningFilter(
        make_filter("prev", exp.system, DEFAULT_Y_MAX, 0.1, period=DT), refresh=10
    )
    stepper = ExactStepper(exp.system, DT)
    loops = [
        ClosedLoop(stepper, schedule, np.zeros(4), legacy=exp.legacy, safety_filter=f)
        for f in (plain, warned)
    ]
    fired = 0
    while not loops[0].done:
        a, b = (loop.step() for loop in loops)
        np.testing.assert_array_equal(a.u, b.u)
        np.testing.assert_array_equal(a.x_next, b.x_next)
        assert a.result.departure_warning_time is None  # not computed without the wrapper
        w = b.result.departure_warning_time
        if b.k % 10 == 0:  # a refresh: the exact warning of this state and preview
            exact = _exact(exp, b.x, schedule.preview(b.k), 0.1)
            assert w == exact
            fired += exact is not None
    assert fired >= 2  # the road is too sharp from the start


def test_the_wrapped_filter_runs_in_simulate_and_checks_its_period():
    exp = _sharp(duration=0.05)
    inner = make_filter("prev", exp.system, DEFAULT_Y_MAX, 0.1, period=DT)
    traj = simulate(
        exp.system,
        np.zeros(4),
        exp.disturbance,
        exp.legacy,
        exp.config(),
        DepartureWarningFilter(inner),
    )
    reference = simulate(exp.system, np.zeros(4), exp.disturbance, exp.legacy, exp.config(), inner)
    np.testing.assert_array_equal(traj.u, reference.u)
    with pytest.raises(ConfigurationError, match="^dt"):
        DepartureWarningFilter(inner, dt=0.02)
    continuous = make_filter("prev-ct", exp.system, DEFAULT_Y_MAX, 0.1)
    with pytest.raises(ConfigurationError, match="^dt"):
        DepartureWarningFilter(continuous)
    assert DepartureWarningFilter(continuous, dt=DT).period == DT
    with pytest.raises(ConfigurationError, match="^safety_filter"):
        DepartureWarningFilter(object())


def test_the_warning_of_the_mpc_filter():
    exp = _sharp(duration=0.3, filters=("none", "mpc"))
    x = _quiet(lambda: exp.run_trajectory("none", 0.1)).x[20]  # past t*: a departure ahead
    preview = _schedule(exp).preview(20)
    mpc = make_filter("mpc", exp.system, DEFAULT_Y_MAX, 0.1, period=DT)
    result = DepartureWarningFilter(mpc).step(x, preview, 0.0)
    reference = mpc.step(x, preview, 0.0)
    np.testing.assert_array_equal(result.u, reference.u)
    assert result.departure_warning_time == _exact(exp, x, preview, 0.1)
    assert result.departure_warning_time is not None


# -- the refresh ----------------------------------------------------------------------------------


def test_a_refreshed_warning_is_the_last_exact_one_carried_forward_and_at_most_r_minus_1_late():
    exp = _sharp(duration=1.0)
    legacy = _quiet(lambda: exp.run_trajectory("none", 0.1))
    schedule = _schedule(exp)
    refresh = 3
    signal = DepartureWarning(exp.system, 0.1, DEFAULT_Y_MAX, DT, refresh=refresh)
    signal.reset()
    first_exact = first_refreshed = None
    last = None
    for k in range(0, 7):
        preview = schedule.preview(k)
        got = signal(legacy.x[k], preview)
        exact = _exact(exp, legacy.x[k], preview, 0.1)
        if k % refresh == 0:
            assert got == exact
            last = (exact, k)
        elif last[0] is None:
            assert got is None
        else:
            assert got == pytest.approx(max(last[0] - (k - last[1]) * DT, 0.0), abs=1e-12)
        if first_exact is None and exact is not None:
            first_exact = k
        if first_refreshed is None and got is not None:
            first_refreshed = k
    assert first_exact is not None and first_refreshed is not None
    assert 0 <= first_refreshed - first_exact <= refresh - 1


def test_outside_the_band_the_warning_is_zero_between_refreshes_too():
    exp = _sharp(duration=0.1)
    preview = _schedule(exp).preview(0)
    signal = DepartureWarning(exp.system, 0.1, DEFAULT_Y_MAX, DT, refresh=10)
    assert signal(np.zeros(4), preview) is None  # a refresh: no departure foreseen at rest
    assert signal(np.array([0.7, 0.0, 0.0, 0.0]), preview) == 0.0  # not carried forward


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"refresh": 0}, "refresh"),
        ({"refresh": 1.0}, "refresh"),
        ({"refresh": True}, "refresh"),
        ({"u_max": -0.1}, "u_max"),
        ({"y_max": 0.0}, "y_max"),
        ({"dt": math.nan}, "dt"),
    ],
)
def test_bad_warning_parameters_name_themselves(kwargs, name):
    exp = _sharp(duration=0.05)
    args = {"u_max": 0.1, "y_max": DEFAULT_Y_MAX, "dt": DT, **kwargs}
    with pytest.raises(ConfigurationError) as info:
        DepartureWarning(exp.system, **args)
    assert str(info.value).startswith(name) and "\n" not in str(info.value)


# -- the records: warning_lead_time ---------------------------------------------------------------


def _over_capacity_roads(count: int) -> list[tuple[float, float]]:
    """(radius, v0) pairs drawn from the ranges of issue 13 with a fixed seed, kept when the
    arc needs more steady-state steering than u_max = 0.1 rad."""
    rng = np.random.default_rng(13)
    kept = []
    while len(kept) < count:
        radius = float(rng.uniform(*RADIUS_RANGE))
        v0 = float(rng.uniform(*SPEED_RANGE))
        exp = _arc(radius, v0)
        if exp.steering_demand > OVER_CAPACITY_U_MAX:
            kept.append((radius, v0))
    return kept


def _arc(radius: float, v0: float, filters=("prev",)) -> LaneKeepingExperiment:
    params = {
        "radius": radius,
        "angle": 1.2,
        "transition_length": 20.0,
        "lead_in": 30.0,
        "lead_out": 10.0,
    }
    return _quiet(
        lambda: LaneKeepingExperiment(
            road="arc",
            road_params=params,
            v0=v0,
            u_max_values=(OVER_CAPACITY_U_MAX,),
            filters=filters,
        )
    )


@pytest.mark.parametrize("road", _over_capacity_roads(3))
def test_on_over_capacity_roads_the_prev_cbf_run_is_warned_a_second_before_it_leaves(road):
    exp = _arc(*road)
    assert exp.steering_demand > OVER_CAPACITY_U_MAX
    record, traj = _quiet(lambda: exp.run_one("prev", OVER_CAPACITY_U_MAX))
    assert record["departure_time"] is not None  # no controller can follow this arc
    assert record["warning_lead_time"] >= 1.0
    # the first warning, checked at the instant it fires and one period before
    warned = record["departure_time"] - record["warning_lead_time"]
    k = round(warned / DT)
    schedule = _schedule(exp)
    assert _exact(exp, traj.x[k], schedule.preview(k), OVER_CAPACITY_U_MAX) is not None
    if k > 0:
        assert _exact(exp, traj.x[k - 1], schedule.preview(k - 1), OVER_CAPACITY_U_MAX) is None


def test_the_first_warning_of_a_record_against_a_scan_of_every_earlier_instant():
    exp = _arc(56.0, 27.0)
    record, traj = _quiet(lambda: exp.run_one("prev", OVER_CAPACITY_U_MAX))
    warned = round((record["departure_time"] - record["warning_lead_time"]) / DT)
    schedule = _schedule(exp)
    every = 1 if warned <= 40 else 8  # the slow variant below scans every instant
    for k in range(0, warned, every):
        assert _exact(exp, traj.x[k], schedule.preview(k), OVER_CAPACITY_U_MAX) is None, k
    assert _exact(exp, traj.x[warned], schedule.preview(warned), OVER_CAPACITY_U_MAX) is not None


@pytest.mark.slow
def test_the_first_warning_of_a_record_against_a_scan_of_every_earlier_instant_slow():
    exp = _arc(56.0, 27.0)
    record, traj = _quiet(lambda: exp.run_one("prev", OVER_CAPACITY_U_MAX))
    warned = round((record["departure_time"] - record["warning_lead_time"]) / DT)
    schedule = _schedule(exp)
    fired = [
        k
        for k in range(warned + 1)
        if _exact(exp, traj.x[k], schedule.preview(k), OVER_CAPACITY_U_MAX) is not None
    ]
    assert fired == [warned]


def test_the_legacy_alone_lead_is_its_departure_after_the_latest_rescue_time():
    exp = _sharp(duration=3.0, filters=("none",))
    (record,), _ = _quiet(exp.run)
    t_star = exp.latest_rescue_time(0.1)
    assert record["departure_time"] is not None
    if t_star is None:  # not even the start can be rescued: warned at once
        assert record["warning_lead_time"] == pytest.approx(record["departure_time"])
    else:
        assert record["warning_lead_time"] == pytest.approx(
            record["departure_time"] - t_star - DT, abs=1e-9
        )


def test_records_without_a_departure_have_no_lead_and_rescue_time_false_skips_the_lps():
    exp = LaneKeepingExperiment(u_max_values=(DEFAULT_U_MAX,), filters=("none", "prev"))
    records, _ = exp.run()
    by_name = {r["filter"]: r for r in records}
    assert by_name["prev"]["departure_time"] is None
    assert by_name["prev"]["warning_lead_time"] is None
    assert by_name["none"]["departure_time"] is not None  # the soft LQR leaves the band
    assert by_name["none"]["warning_lead_time"] > 0.0
    off = LaneKeepingExperiment(
        u_max_values=(DEFAULT_U_MAX,), filters=("none", "prev"), rescue_time=False
    )
    for record in off.run()[0]:
        assert record["latest_rescue_time"] is None
        assert record["rescue_margin"] is None
        assert record["warning_lead_time"] is None
    assert off._rescue_times == {}  # no LP was solved
    with pytest.raises(ConfigurationError, match="^rescue_time must be true or false"):
        LaneKeepingExperiment(rescue_time=1)


def test_a_standard_cbf_without_authority_has_the_key_too():
    exp = LaneKeepingExperiment(u_max_values=(0.1,), filters=("standard",))
    record, traj = exp.run_one("standard", 0.1)
    assert traj is None and record["reason"] == "a_max <= 0"
    assert "warning_lead_time" in record and record["warning_lead_time"] is None


# -- never on the default roads at their default u_max --------------------------------------------


def _warnings_on(road: str, refresh: int) -> list[float]:
    exp = LaneKeepingExperiment(road=road, u_max_values=(DEFAULT_U_MAX,), filters=("prev",))
    assert exp.steering_demand <= DEFAULT_U_MAX
    inner = make_filter("prev", exp.system, DEFAULT_Y_MAX, DEFAULT_U_MAX, period=DT)
    loop = ClosedLoop(
        ExactStepper(exp.system, DT),
        _schedule(exp),
        np.zeros(4),
        legacy=exp.legacy,
        safety_filter=DepartureWarningFilter(inner, refresh=refresh),
    )
    fired = []
    while not loop.done:
        record = loop.step()
        if record.result.departure_warning_time is not None:
            fired.append(record.t)
    return fired


@pytest.mark.parametrize("road", ["s-curve", "arc", "straight"])
def test_the_warning_never_fires_on_the_default_roads(road):
    assert _warnings_on(road, refresh=50) == []


@pytest.mark.slow
@pytest.mark.parametrize("road", ["s-curve", "arc", "straight"])
def test_the_warning_never_fires_on_the_default_roads_at_any_step(road):
    assert _warnings_on(road, refresh=1) == []


# -- the environment's info -----------------------------------------------------------------------


def test_the_env_reports_the_warning_when_asked_and_none_otherwise():
    config = {
        "road": "arc",
        "road_params": SHARP_ROAD,
        "v0": 25.0,
        "u_max": 0.1,
        "duration": 0.2,
        "departure_warning": True,
    }
    env = penvs.LaneKeepingEnv(config)
    _, info = env.reset(seed=0)
    assert info["departure_warning_time"] == departure_warning_time(
        env.system, env.state, env.preview, 0.1, env.y_max, env.dt
    )
    for _ in range(3):
        _, _, _, _, info = env.step(np.array([0.05]))
        exact = departure_warning_time(env.system, env.state, env.preview, 0.1, env.y_max, env.dt)
        assert info["departure_warning_time"] == exact and exact is not None
        assert env.scene().departure_warning_time == exact
    plain = penvs.LaneKeepingEnv({**config, "departure_warning": False})
    _, info = plain.reset(seed=0)
    assert info["departure_warning_time"] is None
    _, _, _, _, info = plain.step(np.array([0.05]))
    assert info["departure_warning_time"] is None


def test_the_env_warning_on_a_delayed_plant_applies_the_actions_in_flight():
    """With ``input_delay`` the warning of the env is the one of the state, preview and
    actions in flight; hard steering away from the curve, still in flight, moves it earlier
    than the warning that ignores them."""
    config = {
        "road": "arc",
        "road_params": SHARP_ROAD,
        "v0": 25.0,
        "u_max": 0.1,
        "duration": 2.0,
        "departure_warning": True,
        "input_delay": 0.1,
        "initial_state": [0.3, 0.0, 0.0, 0.0],
        "preview_horizon": 1.0,
    }
    env = penvs.LaneKeepingEnv(config)
    env.reset(seed=0)
    earlier = 0
    for _ in range(150):
        _, _, terminated, _, info = env.step(np.array([-0.1]))
        flight = env.inputs_in_flight
        assert flight.shape == (10,)
        args = (env.system, env.state, env.preview, 0.1, env.y_max, env.dt)
        assert info["departure_warning_time"] == departure_warning_time(*args, flight)
        ignored = departure_warning_time(*args)
        if info["departure_warning_time"] is not None and (
            ignored is None or info["departure_warning_time"] < ignored
        ):
            earlier += 1
        if terminated or earlier >= 3:
            break
    assert earlier >= 3


def test_the_env_warning_with_a_preview_error_holds_against_every_error_in_the_bound():
    """With ``preview_error`` (curvature, 1/m) the env's warning is the robust one on the
    observed preview with the bound in yaw-rate units (``v0 E``), never later than the warning
    that takes the preview as exact; a limited-preview filter's wrapper passes its own bound."""
    config = {
        "road": "arc",
        "road_params": SHARP_ROAD,
        "v0": 25.0,
        "u_max": 0.1,
        "duration": 3.5,
        "departure_warning": True,
        "curvature_bound": 0.06,
        "preview_error": (0.004, 0.002),
        "preview_horizon": 0.5,
    }
    env = penvs.LaneKeepingEnv(config)
    env.reset(seed=0)
    bound = (25.0 * 0.004, 25.0 * 0.002)
    earlier = 0
    for _ in range(350):
        _, _, terminated, _, info = env.step(np.array([0.0]))
        args = (env.system, env.state, env.preview, 0.1, env.y_max, env.dt)
        warned = info["departure_warning_time"]
        assert warned == departure_warning_time(*args, preview_error=bound)
        exact = departure_warning_time(*args)
        assert exact is None or (warned is not None and warned <= exact + 1e-12)
        earlier += warned is not None and (exact is None or warned < exact)
        if terminated or earlier >= 2:
            break
    assert earlier >= 2
    limited = make_filter(
        "prev",
        env.system,
        env.y_max,
        0.1,
        period=env.dt,
        disturbance_bounds=(-25.0 * 0.06, 25.0 * 0.06),
        preview_error=bound,
    )
    wrapped = DepartureWarningFilter(limited)
    assert [e.tolist() for e in wrapped.warning.preview_error] == [[bound[0]], [bound[1]]]


def test_the_wrapper_passes_the_warning_on():
    env = penvs.SafetyFilterWrapper(
        penvs.LaneKeepingEnv(duration=0.05, departure_warning=True, departure_warning_refresh=2),
        "prev",
    )
    _, info = env.reset(seed=0)
    assert "departure_warning_time" in info and info["departure_warning_time"] is None
    _, _, _, _, info = env.step(np.zeros(1))
    assert info["departure_warning_time"] is None  # the default road at its default u_max


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("departure_warning", 1),
        ("departure_warning", "yes"),
        ("departure_warning_refresh", 0),
        ("departure_warning_refresh", 2.0),
        ("departure_warning_refresh", True),
    ],
)
def test_bad_env_warning_keys_name_the_key(key, value):
    with pytest.raises(ConfigurationError) as info:
        penvs.LaneKeepingEnv({key: value})
    message = str(info.value)
    assert message.startswith(f"config[{key!r}]") and "\n" not in message
