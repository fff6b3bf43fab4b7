"""Every public entry point that takes a float takes every real number type, and nothing else.

Accepted: python ``int`` and ``float`` and numpy integer and floating scalars (``np.int64(10)``,
``np.float32(10)``), giving the same result as the python float. Rejected with a
:class:`~prevlane.errors.ConfigurationError` naming the parameter: ``bool`` (and ``np.bool_``),
complex numbers and strings.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from prevlane.controllers.compositions import make_composition
from prevlane.controllers.f0_bound import f0_state_bound, parse_f0_bound
from prevlane.controllers.lqr import LqrWeights
from prevlane.experiments.exoskeleton import ExoskeletonExperiment
from prevlane.experiments.lane_keeping import LaneKeepingExperiment
from prevlane.roads import make_road, road_from_dict

from prevlane import PreviewCBF, PreviewGrid
from prevlane.classk import LinearClassK, as_class_k
from prevlane.errors import ConfigurationError
from prevlane.plants import exoskeleton as exo
from prevlane.plants.bicycle import BicycleParams
from prevlane.sampled import SampledPreviewCBF
from prevlane.schedule import PreviewSchedule
from prevlane.signals import as_signal
from prevlane.sim import SimulationConfig, simulate

NUMBER_TYPES = (int, float, np.int64, np.int32, np.uint16, np.float16, np.float32, np.float64)
NOT_NUMBERS = (True, np.bool_(True), 10 + 0j, np.complex128(10), "10")
PARAMS = BicycleParams()


def _exo_barrier(**kwargs):
    return PreviewCBF(exo.joint_system(), **{"y_max": 0.2, "u_max": 1.2, **kwargs})


def _road(**kwargs):
    params = {"radius": 80.0, "angle": 1.0, "transition_length": 40.0, "lead_in": 40.0, **kwargs}
    return make_road("arc", **params)


def _road_file(**kwargs):
    return road_from_dict({"s": [0.0, 10.0], "kappa": [0.0, 0.01], **kwargs})


def _schedule(t0):
    grid = PreviewGrid.uniform(1.0, 0.5)
    return PreviewSchedule(as_signal(np.sin), grid, t0, 0.5, 2)


def _simulate(t0):
    system = exo.joint_system()
    return simulate(
        system,
        np.zeros(2),
        np.sin,
        lambda t, x, p: [0.0],
        SimulationConfig(dt=0.5, duration=1.0, preview_horizon=1.0, preview_step=0.5),
        t0=t0,
    )


#: (parameter, call with the value, what a python float gives). Values are whole numbers so
#: that every integer type can hold them.
ENTRY_POINTS = [
    ("alpha", lambda v: as_class_k(v).gamma, 10),
    ("gamma", lambda v: LinearClassK(v).gamma, 10),
    ("y_max", lambda v: _exo_barrier(y_max=v).y_max, 1),
    ("u_max", lambda v: float(_exo_barrier(u_max=v).u_max[0]), 2),
    ("PreviewCBF alpha", lambda v: _exo_barrier(alpha=v).alpha.gamma, 10),
    ("period", lambda v: SampledPreviewCBF(exo.joint_system(), 0.2, 1.2, period=v).period, 1),
    ("dt", lambda v: SimulationConfig(dt=v, preview_horizon=3.0, preview_step=1.0).dt, 1),
    ("duration", lambda v: SimulationConfig(duration=v).duration, 20),
    ("preview_horizon", lambda v: SimulationConfig(preview_horizon=v).preview_horizon, 3),
    ("PreviewGrid.uniform", lambda v: PreviewGrid.uniform(v, 1.0).horizon, 3),
    ("radius", lambda v: _road(radius=v).length, 80),
    ("lead_in", lambda v: _road(lead_in=v).length, 40),
    ("lane_width", lambda v: _road_file(lane_width=v).lane_width, 4),
    ("road file kappa", lambda v: float(_road_file(kappa=[0.0, v]).profile.kappa[1]), 1),
    ("LqrWeights.r", lambda v: LqrWeights(r=v).r, 200),
    ("LqrWeights.q", lambda v: LqrWeights(q=(v, 0, 1, 0)).q[0], 2),
    ("f0_bound", lambda v: parse_f0_bound(v), 15000),
    ("nu_max", lambda v: f0_state_bound(PARAMS, v, 0.0, 0.0), 1),
    ("composition u_max", lambda v: make_composition("none", None, PARAMS, v).u_max, 1),
    (
        "composition period",
        lambda v: (
            make_composition("prev", None, PARAMS, 1.0, period=v).safety_filter.barrier.period
        ),
        1,
    ),
    (
        "composition f0_max",
        lambda v: make_composition("standard", None, PARAMS, 1.0, f0_max=v).a_max,
        15000,
    ),
    ("t0", lambda v: _schedule(v).t0, 2),
    ("simulate t0", lambda v: float(_simulate(v).t[0]), 2),
    ("v0", lambda v: LaneKeepingExperiment(v0=v).v0, 20),
    ("experiment u_max_values", lambda v: LaneKeepingExperiment(u_max_values=v).u_max_values, 1),
    ("experiment alpha", lambda v: LaneKeepingExperiment(alpha=v).alpha, 10),
    ("experiment duration", lambda v: LaneKeepingExperiment(duration=v).duration, 2),
    ("experiment nu_max", lambda v: LaneKeepingExperiment(nu_max=v).state_bounds[0], 1),
    ("experiment f0_bound", lambda v: LaneKeepingExperiment(f0_bound=v).f0_max, 15000),
    ("exoskeleton u_max", lambda v: ExoskeletonExperiment(u_max_values=(v,)).u_max_values, 2),
]


@pytest.mark.parametrize("number_type", NUMBER_TYPES, ids=lambda t: t.__name__)
@pytest.mark.parametrize(("name", "call", "value"), ENTRY_POINTS, ids=[e[0] for e in ENTRY_POINTS])
def test_every_real_number_type_is_accepted(name, call, value, number_type):
    assert call(number_type(value)) == call(float(value))


#: (parameter, call with the value): each must reject every entry of NOT_NUMBERS.
REJECTING = [
    ("alpha", lambda v: as_class_k(v)),
    ("y_max", lambda v: _exo_barrier(y_max=v)),
    ("u_max", lambda v: _exo_barrier(u_max=v)),
    ("period", lambda v: SampledPreviewCBF(exo.joint_system(), 0.2, 1.2, period=v)),
    ("dt", lambda v: SimulationConfig(dt=v)),
    ("radius", lambda v: _road(radius=v)),
    ("lane_width", lambda v: _road_file(lane_width=v)),
    ("LqrWeights.r", lambda v: LqrWeights(r=v)),
    ("u_max", lambda v: make_composition("none", None, PARAMS, v)),
    ("t0", lambda v: _schedule(v)),
    ("t0", lambda v: _simulate(v)),
    ("v0", lambda v: LaneKeepingExperiment(v0=v)),
    ("nu_max", lambda v: LaneKeepingExperiment(nu_max=v)),
    ("u_max", lambda v: ExoskeletonExperiment(u_max_values=(v,))),
]


@pytest.mark.parametrize("bad", NOT_NUMBERS, ids=repr)
@pytest.mark.parametrize(("name", "call"), REJECTING, ids=[e[0] for e in REJECTING])
def test_non_numbers_are_rejected_naming_the_parameter(name, call, bad):
    with pytest.raises(ConfigurationError, match=name.replace(".", r"\.")) as info:
        call(bad)
    assert repr(bad) in str(info.value)


@pytest.mark.parametrize("bad", [True, 1 + 0j, np.bool_(False)], ids=repr)
def test_f0_bound_rejects_flags_and_complex(bad):
    """``f0_bound`` takes a number or a name (a numeric string is read as a number)."""
    with pytest.raises(ConfigurationError, match="f0_bound"):
        parse_f0_bound(bad)


def test_road_file_lane_count_takes_numpy_integers():
    assert _road_file(n_lanes=np.int64(2)).n_lanes == 2
    with pytest.raises(ConfigurationError, match="n_lanes"):
        _road_file(n_lanes=np.float32(2))


def test_numpy_parameters_give_json_ready_records():
    experiment = LaneKeepingExperiment(
        v0=np.int64(20),
        u_max_values=(np.float32(0.5),),
        filters=("none",),
        alpha=np.float32(10),
        duration=np.int64(1),
        nu_max=np.float64(0.5),
    )
    (record,), _ = experiment.run()
    assert json.loads(json.dumps(record))["v0"] == 20.0


# -- records and tables of the exoskeleton experiment ---------------------------------------------


def test_exoskeleton_records_have_the_same_keys_and_the_table_a_legend():
    """At u_max = 1 N m the standard CBF has no authority (not simulated); every record still has
    every key, and the table says why."""
    from prevlane.experiments.tables import exoskeleton_table

    experiment = ExoskeletonExperiment(u_max_values=(1.0, 1.5), duration=2.0, dt=2e-3)
    records, _ = experiment.run()
    assert {r["filter"] for r in records} == {"none", "standard", "prev"}
    assert len({frozenset(r) for r in records}) == 1
    by_key = {(r["filter"], r["u_max"]): r for r in records}
    weak = by_key[("standard", 1.0)]
    assert weak["feasible"] is False and weak["reason"] == "a_max <= 0"
    assert weak["max_abs_y"] is None
    assert by_key[("none", 1.0)]["feasible"] is None and by_key[("prev", 1.5)]["feasible"]
    text = exoskeleton_table(records)
    assert "u_max (N m)" in text and "max|e| (rad)" in text and "no (a_max <= 0)" in text
    assert "legend:" in text
