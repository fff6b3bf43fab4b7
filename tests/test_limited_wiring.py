"""The limited-preview Prev-CBF where users meet it (issue 12): the filter factory, the
lane-keeping experiment and its records, the command line, the environment and the sweep spec;
the delayed plant of the closed loop against the delay-aware and the delay-unaware filter; the
observed previews inside their error band."""

from __future__ import annotations

import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from prevlane.controllers.knowledge import KNOWLEDGE_KEYS, LaneKnowledge
from prevlane.experiments import cli
from prevlane.experiments.lane_keeping import LaneKeepingExperiment
from prevlane.experiments.sweep.spec import parse_spec
from prevlane.experiments.sweep.worker import build_experiment
from prevlane.roads.preview import RoadCurvatureSignal

import prevlane.envs as penvs
from prevlane.errors import ConfigurationError
from prevlane.factory import filter_name_of, make_filter
from prevlane.filter import FilterStatus, SafetyFilter
from prevlane.limited import LimitedPreviewCBF
from prevlane.plants import bicycle
from prevlane.preview import PreviewGrid
from prevlane.preview_error import PreviewErrorSchedule
from prevlane.sampled import SampledPreviewCBF
from prevlane.schedule import PreviewSchedule
from prevlane.signals import as_signal
from prevlane.sim import SimulationConfig, simulate

DT = 0.01
#: The default S-curve's curvature (1/m), radius 80 m.
KAPPA = 1.0 / 80.0
SYSTEM = bicycle.lateral_system(bicycle.BicycleParams())


# -- the factory -----------------------------------------------------------------------------


def test_prev_is_the_limited_filter_when_more_is_declared_and_the_sampled_one_otherwise():
    plain = make_filter("prev", SYSTEM, 0.6, 0.18, period=DT)
    assert type(plain.barrier) is SampledPreviewCBF
    for options in (
        dict(disturbance_bounds=(-0.25, 0.25)),
        dict(disturbance_bounds=(-0.25, 0.25), preview_error=(0.01, 0.02)),
        dict(disturbance_bounds=(-0.25, 0.25), input_delay=0.05),
    ):
        limited = make_filter("prev", SYSTEM, 0.6, 0.18, period=DT, **options)
        assert type(limited.barrier) is LimitedPreviewCBF
        assert filter_name_of(limited.barrier) == "prev"
    assert limited.barrier.input_delay == 0.05


@pytest.mark.parametrize(
    ("name", "options", "pattern"),
    [
        ("standard", dict(disturbance_bounds=(-1, 1), a_max=1.0), "apply to 'prev' only"),
        ("mpc", dict(input_delay=0.1), "apply to 'prev' only"),
        ("prev", dict(preview_error=0.01), "need disturbance_bounds"),
        ("prev", dict(input_delay=0.1), "need disturbance_bounds"),
        ("prev", dict(disturbance_bounds=(-1, 1), input_delay=0.015), "whole multiple"),
    ],
)
def test_the_factory_rejects_knowledge_it_cannot_use(name, options, pattern):
    with pytest.raises(ConfigurationError, match=pattern):
        make_filter(name, SYSTEM, 0.6, 0.18, period=DT, **options)


# -- the observed previews ---------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    e0=st.floats(0.0, 0.5),
    e1=st.floats(0.0, 0.5),
    seed=st.integers(0, 2**31),
    horizon_steps=st.integers(2, 60),
)
def test_observed_previews_stay_inside_their_band(e0, e1, seed, horizon_steps):
    """Every observed sample is within e0 + e1 sigma of the truth, at every step; the same seed
    gives the same realisation."""
    grid = PreviewGrid.uniform(horizon_steps * DT, DT)
    schedule = PreviewSchedule(as_signal(lambda t: np.sin(np.asarray(t))), grid, 0.0, DT, 30)
    observed = PreviewErrorSchedule(schedule, (e0, e1), seed)
    band = e0 + e1 * grid.times
    for k in range(schedule.n_steps + 1):
        error = observed.values(k)[:, 0] - schedule.values(k)[:, 0]
        assert np.all(np.abs(error) <= band * (1 + 1e-12) + 1e-15)
    again = PreviewErrorSchedule(schedule, [e0, e1], seed)
    np.testing.assert_array_equal(again.values(7), observed.values(7))


@pytest.mark.parametrize(
    ("value", "pattern"),
    [
        (-0.1, "preview_error must be >= 0"),
        ((0.1, -0.2), r"preview_error\[1\] must be >= 0"),
        ((0.1, 0.2, 0.3), "must be E0 or"),
        ("0.1", "must be E0 or"),
        (True, "must be E0 or"),
    ],
)
def test_bad_preview_errors_name_the_parameter(value, pattern):
    schedule = PreviewSchedule(
        as_signal(lambda t: 0.0 * np.asarray(t)), PreviewGrid.uniform(0.5, DT), 0.0, DT, 5
    )
    with pytest.raises(ConfigurationError, match=pattern):
        PreviewErrorSchedule(schedule, value)


# -- the experiment and its records ---------------------------------------------------------------


def _experiment(**options):
    options.setdefault("rescue_time", False)
    return LaneKeepingExperiment(u_max_values=(0.18,), filters=("prev",), **options)


def test_records_carry_the_knowledge_and_keep_their_values_without_it():
    """Records gain the four keys, None when not given; with none given the run is today's
    (the same record, the same sampled-data filter); given, they carry the values."""
    default, _ = _experiment().run_one("prev", 0.18)
    for key in KNOWLEDGE_KEYS:
        assert key in default and default[key] is None
    explicit, _ = _experiment(
        curvature_bound=None, preview_error=None, preview_error_seed=None, input_delay=None
    ).run_one("prev", 0.18)
    same = {k: v for k, v in default.items() if k not in ("filter_us_median", "filter_us_p99")}
    assert same == {k: explicit[k] for k in same}
    given_, _ = _experiment(
        curvature_bound=0.013, preview_horizon=1.0, preview_error=[0.001], input_delay=np.int64(0)
    ).run_one("prev", 0.18)
    assert given_["curvature_bound"] == 0.013
    assert given_["preview_error"] == [0.001, 0.0]
    assert given_["preview_error_seed"] == 0
    assert given_["input_delay"] == 0.0
    json.dumps(given_)  # JSON-able


def test_the_limited_prev_without_error_or_delay_is_safe_on_the_default_road():
    """A 1 s preview and the bound beyond it: feasible at every step and |y| <= y_max."""
    record, _ = _experiment(curvature_bound=KAPPA, preview_horizon=1.0).run_one("prev", 0.18)
    assert record["feasible"] is True and record["infeasible_steps"] == 0
    assert record["max_abs_y"] <= 0.6 + 1e-9


@pytest.mark.parametrize(
    ("options", "field", "pattern"),
    [
        (dict(curvature_bound=-0.01), "curvature_bound", "must be > 0"),
        (dict(curvature_bound=0.01), "curvature_bound", "road's max"),
        (dict(preview_error=0.001), "preview_error", "needs curvature_bound"),
        (
            dict(curvature_bound=KAPPA, preview_error=(0.005, 0.005)),
            "preview_error",
            "E0 \\+ E1 preview_horizon <= curvature_bound",
        ),
        (dict(curvature_bound=KAPPA, input_delay=0.015), "input_delay", "whole multiple"),
        (dict(curvature_bound=KAPPA, input_delay=-0.01), "input_delay", "must be >= 0"),
        (dict(input_delay=0.1), "input_delay", "needs curvature_bound"),
        (dict(preview_error_seed=1), "preview_error_seed", "only with"),
        (
            dict(curvature_bound=KAPPA, preview_error=0.001, preview_error_seed=-1),
            "preview_error_seed",
            ">= 0",
        ),
    ],
)
def test_bad_knowledge_is_rejected_naming_it(options, field, pattern):
    with pytest.raises(ConfigurationError, match=pattern) as info:
        _experiment(**options)
    assert info.value.field == field


# -- the 100 ms delay --------------------------------------------------------------------------


def test_a_100_ms_delay_is_safe_for_the_delay_aware_prev_and_violated_by_todays():
    """The lane-keeping run with a 100 ms steering delay in the loop: today's prev
    (SampledPreviewCBF, unaware of the delay) leaves the band by centimetres; the experiment's
    prev with the curvature bound and the delay predicts from t + 100 ms under the inputs in
    flight and stays inside, feasible at every step."""
    experiment = _experiment(curvature_bound=KAPPA, preview_horizon=2.0, input_delay=0.1)
    record, traj = experiment.run_one("prev", 0.18)
    assert record["feasible"] is True and record["infeasible_steps"] == 0
    assert record["max_abs_y"] <= 0.6 + 1e-9
    assert traj.u_applied is not traj.u
    np.testing.assert_array_equal(traj.u_applied[10:], traj.u[:-10])
    unaware = simulate(
        experiment.system,
        np.zeros(4),
        experiment.disturbance,
        experiment.legacy,
        experiment.config(),
        SafetyFilter(SampledPreviewCBF(experiment.system, 0.6, 0.18, period=DT)),
        input_delay=0.1,
    )
    violation = float(np.max(np.abs(unaware.y))) - 0.6
    assert violation > 0.02, violation  # what the delay-aware filter prevents


def test_a_preview_error_run_sees_the_corrupted_preview_and_the_plant_the_true_road():
    """With a preview error the legacy controller sees the realisation (so its run differs),
    the filter's record carries the error; the per-step guarantee holds: every step the filter
    reported ok keeps |y| <= y_max at the next instant."""
    experiment = _experiment(
        curvature_bound=0.013, preview_horizon=1.0, preview_error=(0.0003, 0.0003)
    )
    record, traj = experiment.run_one("prev", 0.18)
    plain, plain_traj = _experiment(curvature_bound=0.013, preview_horizon=1.0).run_one(
        "prev", 0.18
    )
    assert not np.array_equal(traj.u_legacy, plain_traj.u_legacy)
    np.testing.assert_array_equal(traj.d, plain_traj.d)  # the same road under the plant
    ok = traj.status == FilterStatus.OK.value
    next_y = np.abs(traj.x[1:, 0])
    assert np.all(next_y[ok] <= 0.6 + 1e-9)
    assert record["preview_error"] == [0.0003, 0.0003]


# -- the command line ------------------------------------------------------------------------------


def _one_error_line(err: str, prog: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"{prog}: error: "), err
    return lines[0]


@pytest.mark.parametrize(
    ("argv", "flag", "value"),
    [
        (["--curvature-bound", "-0.01"], "--curvature-bound", "-0.01"),
        (["--curvature-bound", "0.01"], "--curvature-bound", "0.01"),
        (
            ["--curvature-bound", "0.0125", "--preview-error", "0.01", "0.01"],
            "--preview-error",
            "0.01",
        ),
        (["--preview-error", "0.001"], "--preview-error", "curvature_bound"),
        (["--curvature-bound", "0.0125", "--preview-error", "1", "2", "3"], "--preview-error", "3"),
        (["--curvature-bound", "0.0125", "--input-delay", "0.015"], "--input-delay", "0.015"),
        (["--curvature-bound", "0.0125", "--input-delay", "-0.1"], "--input-delay", "-0.1"),
        (["--preview-error-seed", "3"], "--preview-error-seed", "3"),
    ],
)
@pytest.mark.parametrize("command", ["lane-keeping", "render"])
def test_bad_knowledge_flags_give_one_line_naming_the_flag(
    command, argv, flag, value, tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    out = tmp_path / ("lk" if command == "lane-keeping" else "video.mp4")
    status = cli.main([command, *argv, "--out", str(out)])
    assert status == 2
    line = _one_error_line(capsys.readouterr().err, f"prevlane {command}")
    assert flag in line and value in line, line
    assert not out.exists()


def test_lane_keeping_with_the_knowledge_flags_writes_their_records(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    out = tmp_path / "lk"
    argv = [
        "lane-keeping",
        "--filters",
        "none",
        "prev",
        "--u-max",
        "0.18",
        "--duration",
        "3",
        "--preview-horizon",
        "1",
        "--curvature-bound",
        "0.0125",
        "--preview-error",
        "0.0002",
        "0.0001",
        "--preview-error-seed",
        "4",
        "--input-delay",
        "0.05",
        "--no-figures",
        "--out",
        str(out),
    ]
    assert cli.main(argv) == 0
    text = capsys.readouterr().out
    assert "|kappa| <= 0.0125 1/m" in text and "input delay 0.05 s" in text
    records = json.loads((out / "records.json").read_text())
    assert [r["filter"] for r in records] == ["none", "prev"]
    for r in records:
        assert r["curvature_bound"] == 0.0125 and r["input_delay"] == 0.05
        assert r["preview_error"] == [0.0002, 0.0001] and r["preview_error_seed"] == 4


# -- the environment ---------------------------------------------------------------------------


def _env(**config):
    return gym.make(penvs.ENV_ID, config={"duration": 2.0, "preview_horizon": 1.0, **config})


def test_the_env_with_a_delay_is_the_runners_delayed_loop():
    """A delayed environment driven by the LQR gives the runner's delayed trajectory (the same
    closed loop) to rounding, and reports the applied (delayed) steering."""
    experiment = LaneKeepingExperiment(
        duration=2.0, preview_horizon=1.0, input_delay=0.05, filters=("none",)
    )
    config = SimulationConfig(DT, 2.0, 1.0, DT)
    traj = simulate(
        experiment.system,
        np.zeros(4),
        experiment.disturbance,
        experiment.legacy,
        config,
        u_max=0.18,
        input_delay=0.05,
    )
    env = _env(input_delay=0.05)
    base = env.unwrapped
    obs, _ = env.reset(seed=0)
    assert base.input_delay == 0.05
    ys, us = [], []
    for _ in range(traj.n_steps):
        x, preview = base.decode(obs)
        obs, _, _, _, info = env.step(experiment.legacy(base.t, x, preview))
        ys.append(info["y"])
        us.append(info["u"])
    np.testing.assert_allclose(ys, traj.x[1:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(us, traj.u_applied[:, 0], rtol=0, atol=1e-12)
    assert base.inputs_in_flight.shape == (5,)
    env.close()


def test_the_env_observes_the_corrupted_preview_and_gives_the_filter_its_knowledge():
    env = _env(curvature_bound=0.0125, preview_error=[0.001, 0.002], preview_error_seed=2)
    base = env.unwrapped
    obs, _ = env.reset(seed=0)
    signal = RoadCurvatureSignal(base.road_geometry, base.v0, 0.0, yaw_rate=False)
    truth = PreviewSchedule(signal, base.grid, 0.0, DT, base.n_steps)
    for k in range(3):
        kappa = obs[4:]
        error = kappa - truth.values(k)[:, 0]
        band = 0.001 + 0.002 * base.grid.times
        assert np.all(np.abs(error) <= band + 1e-12) and np.any(np.abs(error) > 0)
        np.testing.assert_allclose(base.preview.values[:, 0], base.v0 * kappa, atol=1e-12)
        obs, *_ = env.step([0.0])
    options = base.filter_options()
    np.testing.assert_allclose(options["disturbance_bounds"], (-0.25, 0.25))
    np.testing.assert_allclose(options["preview_error"], (0.02, 0.04))
    env.close()


@pytest.mark.parametrize(
    ("config", "pattern"),
    [
        ({"curvature_bound": -1.0}, r"config\['curvature_bound'\] must be > 0"),
        ({"curvature_bound": 0.01}, r"config\['curvature_bound'\] must be >= the road's max"),
        ({"preview_error": 0.001}, r"config\['preview_error'\] needs"),
        ({"input_delay": 0.015}, r"config\['input_delay'\] must be 0 or a whole multiple"),
        ({"preview_error_seed": 1}, r"config\['preview_error_seed'\] \(1\) applies only"),
    ],
)
def test_bad_env_knowledge_names_the_key(config, pattern):
    with pytest.raises(ConfigurationError, match=pattern):
        _env(**config)


# -- the sweep spec ---------------------------------------------------------------------------


def _spec(**options):
    return {
        "plant": "lane-keeping",
        "duration": 1.0,
        "road": [{"generator": "s-curve"}],
        "grid": {"u_max": 0.18, "filters": ["prev"], "preview_horizon": 1.0},
        "options": options,
    }


def test_a_sweep_spec_takes_the_knowledge_options_and_keeps_the_ids_without_them():
    plain = parse_spec(_spec())
    assert not set(KNOWLEDGE_KEYS) & set(plain.runs()[0].params["options"])
    spec = parse_spec(
        _spec(
            curvature_bound=0.0125,
            preview_error=[0.001, 0.0005],
            preview_error_seed=3,
            input_delay=np.float32(0.05),
        )
    )
    (run,) = spec.runs()
    assert run.run_id != plain.runs()[0].run_id
    experiment = build_experiment(run)
    assert experiment.curvature_bound == 0.0125 and experiment.input_delay == 0.05
    assert experiment.preview_error == (0.001, 0.0005) and experiment.preview_error_seed == 3


@pytest.mark.parametrize(
    ("options", "pattern"),
    [
        (dict(curvature_bound=0.01), r"options\[0\]\.curvature_bound = 0\.01: curvature_bound"),
        (
            dict(curvature_bound=0.0125, input_delay=0.015),
            r"options\[0\]\.input_delay = 0\.015: input_delay must be 0 or a whole",
        ),
        (dict(preview_error="big"), r"options(\[0\])?\.preview_error"),
        (dict(preview_error=[1, 2, 3]), r"options(\[0\])?\.preview_error must be E0"),
        (dict(preview_error_seed=True), r"options(\[0\])?\.preview_error_seed"),
    ],
)
def test_a_bad_knowledge_option_names_its_toml_key(options, pattern):
    with pytest.raises(ConfigurationError, match=pattern):
        parse_spec(_spec(**options))


def test_knowledge_units_convert_to_the_disturbance():
    """The filter's bound and error are v0 times the curvature's (rad/s from 1/m)."""
    knowledge = LaneKnowledge.checked(0.01, (0.001, 0.002), None, 0.03, dt=DT, preview_horizon=2.0)
    options = knowledge.filter_options(15.0)
    assert options["disturbance_bounds"] == (-0.15, 0.15)
    assert options["preview_error"] == (0.015, 0.03)
    assert math.isclose(options["input_delay"], 0.03)
    assert knowledge.preview_error_seed == 0


def test_render_shows_the_delay_aware_prev_in_the_delayed_scene(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    """``prevlane render`` with the knowledge flags: a real mp4 of the highway-env scene whose
    actions act 100 ms late, filtered by the delay-aware Prev-CBF, which keeps |y| <= y_max
    through the first curve."""
    out = tmp_path / "delayed.mp4"
    argv = ["render", "--filters", "prev", "--curvature-bound", "0.0125", "--input-delay", "0.1"]
    argv += ["--preview-horizon", "1", "--duration", "6", "--fps", "5", "--size", "128x96"]
    assert cli.main([*argv, "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    line = next(line for line in text.splitlines() if "max|y| =" in line)
    assert float(line.split("max|y| = ")[1].split()[0]) <= 0.6, line
    active = int(line.split("filter active in ")[1].split()[0])
    assert active > 0, line
    assert out.stat().st_size > 1000


def test_the_env_rejects_a_filter_built_for_another_delay():
    env = _env(curvature_bound=0.0125, input_delay=0.05)
    base = env.unwrapped
    wrong = make_filter(
        "prev", base.system, 0.6, 0.18, period=DT, disturbance_bounds=(-0.25, 0.25), input_delay=0.1
    )
    with pytest.raises(ConfigurationError, match="must equal the loop's input_delay"):
        penvs.SafetyFilterWrapper(env, wrong)
    right = make_filter("prev", base.system, 0.6, 0.18, period=DT, **base.filter_options())
    assert penvs.SafetyFilterWrapper(env, right).filter_name == "prev"
    env.close()


def test_the_wrapper_builds_the_delay_aware_prev_for_a_delayed_env_and_hands_it_the_inputs():
    """``SafetyFilterWrapper(env, "prev")`` on an environment with a curvature bound and a 100 ms
    delay builds the limited-preview Prev-CBF for that delay, gives it the inputs in flight
    before every action, and so keeps the car in the band under a policy that steers out; the
    same policy through today's ``prev`` fed the delayed plant leaves it."""

    def worst_y(wrapped_filter) -> float:
        env = penvs.SafetyFilterWrapper(
            _env(curvature_bound=KAPPA, input_delay=0.1, duration=3.0), wrapped_filter
        )
        base = env.unwrapped
        env.reset(seed=0)
        worst = 0.0
        for _ in range(base.n_steps):
            _, _, terminated, _, info = env.step([0.18])  # hard left, out of the band
            worst = max(worst, abs(info["y"]))
            if terminated:
                break
        env.close()
        return worst

    env = penvs.SafetyFilterWrapper(_env(curvature_bound=KAPPA, input_delay=0.1), "prev")
    barrier = env.safety_filter.barrier
    assert isinstance(barrier, LimitedPreviewCBF)
    env.reset(seed=0)
    env.step([0.1])
    in_flight = env.unwrapped.inputs_in_flight.copy()  # ends in the action just given
    assert in_flight[-1] != 0.0
    env.step([0.1])
    np.testing.assert_array_equal(barrier.inputs_in_flight, in_flight)
    env.close()
    assert worst_y("prev") <= 0.6 + 1e-9
    unaware = SafetyFilter(
        SampledPreviewCBF(bicycle.lateral_system(), 0.6, 0.18, period=DT), solver="exact"
    )
    assert worst_y(unaware) > 0.6 + 1e-3
