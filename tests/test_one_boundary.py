"""One validation module, each value checked once where it enters, one source for each default
(docs/architecture.md, "Where values are checked")."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from prevlane.controllers.lqr import LqrWeights
from prevlane.experiments import cli
from prevlane.experiments.exoskeleton import ExoskeletonExperiment
from prevlane.experiments.lane_keeping import LaneKeepingExperiment
from prevlane.experiments.sweep.spec import parse_spec
from prevlane.roads import CurvatureProfile, Road, RoadParameterError, RoadSource, make_road

from prevlane import _validation
from prevlane.classk import DEFAULT_GAMMA
from prevlane.errors import ConfigurationError
from prevlane.plants import exoskeleton as exo
from prevlane.plants.bicycle import DEFAULT_V0, DEFAULT_Y_MAX, BicycleParams
from prevlane.prevcbf import PreviewCBF
from prevlane.preview import DEFAULT_PREVIEW_HORIZON, DEFAULT_PREVIEW_STEP
from prevlane.sim import DEFAULT_DT, SimulationConfig
from prevlane.standard import StandardCBF

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("prevlane", "roads", "controllers", "experiments")


def test_one_did_you_mean() -> None:
    """Every "did you mean" comes from prevlane._validation.did_you_mean."""
    users = sorted(
        str(path.relative_to(REPO))
        for package in PACKAGES
        for path in (REPO / package).rglob("*.py")
        if "get_close_matches" in path.read_text(encoding="utf-8")
    )
    assert users == ["prevlane/_validation.py"]


@pytest.mark.parametrize(
    ("build", "expected"),
    [
        (lambda v: float(PreviewCBF(exo.joint_system(), 0.2, v).u_max[0]), 0.18),
        (lambda v: PreviewCBF(exo.joint_system(), v, 1.0).y_max, 0.18),
        (lambda v: SimulationConfig(dt=v, preview_horizon=3.0, preview_step=v).preview_step, 0.01),
        (lambda v: LqrWeights(r=v).r, 0.18),
        (lambda v: make_road("straight", lane_width=v).lane_width, 3.3),
        (lambda v: LaneKeepingExperiment(u_max_values=(v,)).u_max_values[0], 0.18),
        (lambda v: ExoskeletonExperiment(alpha=v).alpha, 0.18),
    ],
    ids=[
        "barrier u_max",
        "barrier y_max",
        "SimulationConfig step",
        "LqrWeights.r",
        "road lane_width",
        "experiment u_max",
        "exoskeleton alpha",
    ],
)
def test_narrow_numpy_floats_are_read_at_their_decimal_everywhere(build, expected) -> None:
    """``np.float32(0.18)`` is 0.18 in every layer (not 0.18000000715 in some), so that a bound
    given as a float32 fits a bound of 0.18 and a float32 step divides the horizon."""
    assert build(np.float32(expected)) == expected
    assert build(np.float16(expected)) == float(str(np.float16(expected)))


def test_a_sweep_reads_numpy_floats_as_the_experiment_does() -> None:
    spec = parse_spec(
        {
            "plant": "exoskeleton",
            "duration": 1.0,
            "grid": {"u_max": [np.float32(1.1)], "filters": ["none"]},
        }
    )
    assert (
        spec.runs()[0].params["u_max"]
        == 1.1
        == ExoskeletonExperiment(u_max_values=(np.float32(1.1),)).u_max_values[0]
    )


def test_errors_name_their_field() -> None:
    with pytest.raises(ConfigurationError) as info:
        _validation.positive_float("u_max", -0.1)
    assert info.value.field == "u_max" and str(info.value) == "u_max must be > 0, got -0.1"
    with pytest.raises(ConfigurationError) as info:
        LaneKeepingExperiment(alpha="fast")
    assert info.value.field == "alpha"
    with pytest.raises(RoadParameterError) as info:
        make_road("arc", radius=-5.0)
    assert info.value.field == "radius"


@pytest.mark.parametrize("bad", [True, "0.1", [0.1]], ids=repr)
def test_standard_cbf_checks_its_a_max(bad) -> None:
    """The barrier is where ``a_max`` enters the core: it rejects a flag or a string itself."""
    with pytest.raises(ConfigurationError, match=r"^a_max must be a finite number, got"):
        StandardCBF(exo.joint_system(), 0.2, 1.0, bad)


def test_one_integer_rule() -> None:
    """A count is an integer (python or numpy), never a float, in a road as in a road file."""
    profile = CurvatureProfile([0.0, 10.0], [0.0, 0.0])
    assert Road(profile, n_lanes=np.int64(2)).n_lanes == 2
    with pytest.raises(RoadParameterError, match=r"^n_lanes must be an integer >= 1, got 2\.0"):
        Road(profile, n_lanes=2.0)


def _outer_checks(names: set[str], call) -> list[str]:
    """The files that called a check of prevlane._validation on a parameter of ``names`` while
    ``call()`` ran (checks called by other checks are not counted)."""
    module = Path(_validation.__file__).resolve()
    callers: list[str] = []

    def profile(frame, event, arg):  # noqa: ARG001 - sys.setprofile's signature
        code = frame.f_code
        if event != "call" or Path(code.co_filename).resolve() != module:
            return
        caller = frame.f_back
        if caller is None or Path(caller.f_code.co_filename).resolve() == module:
            return
        if code.co_argcount and frame.f_locals.get(code.co_varnames[0]) in names:
            callers.append(str(Path(caller.f_code.co_filename).resolve().relative_to(REPO)))

    sys.setprofile(profile)
    try:
        call()
    finally:
        sys.setprofile(None)
    return callers


def test_u_max_is_checked_once_by_the_experiment_and_once_by_the_core() -> None:
    """``prevlane lane-keeping --u-max``: the experiment checks each bound when it is built; the
    compositions, the F0 formula and the filter factory pass it on; the barrier (the core's own
    boundary) checks it once more, and the closed loop takes the barrier's bound. The latest
    rescue time of the records is another consumer of the bound in the core
    (:func:`prevlane.rescue.latest_rescue_time`), which checks it once at its own boundary."""

    def run() -> None:
        experiment = LaneKeepingExperiment(
            u_max_values=(0.18,), filters=("prev", "standard"), duration=0.05, f0_bound=1000.0
        )
        experiment.run()

    assert sorted(_outer_checks({"u_max", "u_max_values"}, run)) == [
        "experiments/lane_keeping.py",
        "prevlane/barrier.py",
        "prevlane/barrier.py",
        "prevlane/rescue.py",
    ]


def test_road_keys_are_checked_by_one_road_source() -> None:
    experiment = LaneKeepingExperiment(road="ARC", road_params={"radius": 90.0})
    assert experiment.road_source == RoadSource("arc", road_params={"radius": 90.0})
    assert experiment.road == "arc" and experiment.road_geometry == make_road("arc", radius=90.0)
    for kwargs in (
        {"road": "scurve"},
        {"road_params": [1, 2]},
        {"road_file": "x.json", "road_seed": 3},
        {"road_seed": -1},
    ):
        with pytest.raises(ConfigurationError) as direct:
            RoadSource(**kwargs)
        with pytest.raises(ConfigurationError) as via_experiment:
            LaneKeepingExperiment(**kwargs)
        assert str(via_experiment.value) == str(direct.value)


def test_every_default_has_one_source() -> None:
    experiment, params = LaneKeepingExperiment(), BicycleParams()
    assert experiment.v0 == params.v0 == DEFAULT_V0 and params.y_max == DEFAULT_Y_MAX
    assert experiment.dt == DEFAULT_DT and experiment.alpha == DEFAULT_GAMMA
    for exp in (experiment, ExoskeletonExperiment()):
        assert exp.preview_horizon == DEFAULT_PREVIEW_HORIZON
        assert exp.preview_step == DEFAULT_PREVIEW_STEP
    (run, *_) = parse_spec({"plant": "lane-keeping", "grid": {"filters": ["none"]}}).runs()
    assert {k: run.params[k] for k in ("v0", "dt", "alpha", "preview_horizon", "preview_step")} == {
        "v0": DEFAULT_V0,
        "dt": DEFAULT_DT,
        "alpha": DEFAULT_GAMMA,
        "preview_horizon": DEFAULT_PREVIEW_HORIZON,
        "preview_step": DEFAULT_PREVIEW_STEP,
    }


@pytest.mark.parametrize(
    ("argv", "options"),
    [
        (
            ["lane-keeping"],
            (
                "v0",
                "u_max",
                "filters",
                "alpha",
                "f0_bound",
                "dt",
                "preview_horizon",
                "preview_step",
                "lqr_q",
                "lqr_r",
            ),
        ),
        (["exoskeleton"], ("u_max", "filters", "alpha", "dt", "duration", "preview_horizon")),
        (["render"], ("v0", "u_max", "alpha", "f0_bound", "dt", "traffic")),
    ],
)
def test_command_line_options_default_to_not_given(argv, options) -> None:
    """The command line restates no library default: what is not given stays None and the
    experiment (or the environment) fills it in."""
    args = cli.build_parser().parse_args(argv)
    assert {name: getattr(args, name) for name in options} == dict.fromkeys(options)
