"""Paper Section IV-A claims as regressions (tolerances stated per test)."""

from __future__ import annotations

import json
import math

import matplotlib.image as mpimg
import numpy as np
import pytest
from prevlane.experiments.cli import main
from prevlane.experiments.exoskeleton import PAPER_U_MAX, ExoskeletonExperiment
from prevlane.experiments.metrics import METRIC_NAMES
from scipy.integrate import solve_ivp

from prevlane.errors import ConfigurationError
from prevlane.plants import exoskeleton as exo

#: 5 s covers the first approach to +0.2 rad (about 3.2 s); the slow test runs 20 s.
DURATION = 5.0


@pytest.fixture(scope="module")
def paper_runs():
    experiment = ExoskeletonExperiment(u_max_values=PAPER_U_MAX, duration=DURATION)
    records, trajectories = experiment.run()
    return experiment, {(r["filter"], r["u_max"]): r for r in records}, trajectories


def test_uncontrolled_first_violation_matches_ode_oracle(paper_runs):
    _, records, _ = paper_runs
    p = exo.ExoskeletonParams()

    def rhs(t, x):
        return p.A @ x + p.Bd[:, 0] * exo.interaction_torque(t)

    def leaves(t, x):
        return x[0] - 0.2

    leaves.terminal = True
    sol = solve_ivp(rhs, (0.0, 10.0), [0.0, 0.0], events=leaves, rtol=1e-11, atol=1e-13)
    t_oracle = float(sol.t_events[0][0])
    assert t_oracle == pytest.approx(3.1916, abs=5e-4)  # docs/plants.md: "about 3.19 s"
    t_sim = records[("none", PAPER_U_MAX[0])]["first_violation_time"]
    # first 1 ms sample past the bound
    assert t_oracle <= t_sim + 1e-12 <= t_oracle + 1e-3 + 1e-12


def test_standard_a_max_range_and_infeasibility(paper_runs):
    experiment, records, trajectories = paper_runs
    assert experiment.a_max(1.1) == pytest.approx(0.0046, abs=1e-9)
    assert experiment.a_max(3.0) == pytest.approx(1.9046, abs=1e-9)
    infeasible = records[("standard", 1.0)]
    assert infeasible["feasible"] is False and infeasible["a_max"] < 0
    assert ("standard", 1.0) not in trajectories
    assert infeasible["max_abs_y"] is None  # no trajectory, no metrics (the keys stay)


@pytest.mark.parametrize("u_max", PAPER_U_MAX)
def test_prev_cbf_feasible_and_safe(paper_runs, u_max):
    _, records, trajectories = paper_runs
    r = records[("prev", u_max)]
    assert r["feasible"] and r["infeasible_steps"] == 0
    # sampled-data tolerance: the continuous-time guarantee holds up to 1e-4 rad at dt = 1 ms
    assert r["max_abs_y"] <= 0.2 + 1e-4
    assert np.all(np.isfinite(trajectories[("prev", u_max)].stopping_time))


def test_prev_cbf_intervenes_later_with_shorter_stops(paper_runs):
    _, records, _ = paper_runs
    compared = 0
    for u_max in PAPER_U_MAX:
        std = records[("standard", u_max)]
        if not std["feasible"]:
            continue
        prev = records[("prev", u_max)]
        assert prev["first_intervention_time"] > std["first_intervention_time"], u_max
        assert prev["stopping_time_median"] < std["stopping_time_median"], u_max
        assert std["max_abs_y"] <= 0.2 + 1e-4
        compared += 1
    assert compared == 7  # feasible from u_max = 1.1 on, as in the paper


def test_cli_writes_table_json_and_figures(tmp_path, capsys):
    status = main(
        [
            "exoskeleton",
            "--u-max",
            "1.0",
            "1.115",
            "1.8",
            "--duration",
            "4",
            "--dt",
            "0.002",
            "--out",
            str(tmp_path),
        ]
    )
    assert status == 0
    out = capsys.readouterr().out
    for key in ("standard", "prev", "none", "max|e|"):
        assert key in out
    records = json.loads((tmp_path / "records.json").read_text())
    assert len(records) == 9
    assert len((tmp_path / "records.jsonl").read_text().splitlines()) == 9
    for r in records:
        assert {"plant", "filter", "u_max", "feasible", "a_max"} <= set(r)
        if not (r["filter"] == "standard" and r["feasible"] is False):
            assert set(METRIC_NAMES) <= set(r), sorted(set(METRIC_NAMES) - set(r))
    for name in ("exo_trajectories.png", "exo_interventions.png"):
        image = mpimg.imread(tmp_path / name)
        assert image.shape[0] > 300 and image.shape[1] > 600
        assert float(np.std(image[..., :3])) > 0.05  # not a blank canvas


@pytest.mark.slow
def test_full_twenty_seconds_prev_cbf_safe_everywhere():
    experiment = ExoskeletonExperiment(filters=("prev",), duration=20.0)
    records, _ = experiment.run()
    for r in records:
        assert r["feasible"] and r["max_abs_y"] <= 0.2 + 1e-4, r["u_max"]


def test_custom_interaction_torque_is_previewed_and_bounds_eq18():
    """Any callable torque is accepted; eq. (18) then uses its largest magnitude."""
    experiment = ExoskeletonExperiment(
        u_max_values=(1.5,),
        filters=("none", "prev"),
        duration=6.0,
        dt=2e-3,
        interaction=lambda t: 0.5 * np.sign(np.sin(0.5 * np.asarray(t))),
    )
    assert experiment.tau_max == pytest.approx(0.5)
    records, trajectories = experiment.run()
    by_filter = {r["filter"]: r for r in records}
    np.testing.assert_allclose(
        trajectories[("none", 1.5)].d[:, 0],
        0.5 * np.sign(np.sin(0.5 * trajectories[("none", 1.5)].t)),
    )
    assert by_filter["none"]["max_abs_y"] > 0.2  # the square torque pushes past the bound
    assert by_filter["prev"]["feasible"] and by_filter["prev"]["max_abs_y"] <= 0.2 + 1e-4


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"alpha": -1.0}, r"^alpha must be > 0, got -1\.0"),
        ({"alpha": True}, r"^alpha must be a number > 0, got True"),
        ({"alpha": math.inf}, r"^alpha must be finite"),
        ({"u_max_values": ()}, r"^u_max_values must hold at least one bound"),
        ({"u_max_values": "1.5"}, r"^u_max_values must be a sequence"),
        ({"u_max_values": (1.5, -2.0)}, r"^u_max must be > 0, got -2\.0"),
        ({"filters": "prev"}, r"^filters must be a non-empty sequence of names among"),
        ({"filters": ()}, r"^filters must be a non-empty sequence"),
        ({"filters": ("none", "prv")}, r"^filters: unknown filter 'prv' \(did you mean 'prev'\?\)"),
        ({"edot_max": -0.1}, r"^edot_max must be >= 0 \(rad/s\) or None, got -0\.1"),
        ({"edot_max": "0.1"}, r"^edot_max must be a number"),
        ({"tau_amplitude": math.nan}, r"^tau_amplitude must be finite and >= 0 \(N m\), got nan"),
        ({"tau_amplitude": -0.4}, r"^tau_amplitude must be >= 0 \(N m\), got -0\.4"),
        ({"params": {"I_j": 1.0}}, r"^params must be an ExoskeletonParams, got \{"),
        ({"interaction": 3.0}, r"^interaction: disturbance must be a callable"),
        ({"duration": 1e9}, r"^duration .*1e\+09 s.*dt.*0\.001 s.*steps"),
    ],
)
def test_bad_parameters_are_reported_at_construction(kwargs, pattern):
    """Every parameter is checked when the experiment is built, before the first run."""
    with pytest.raises(ConfigurationError, match=pattern) as info:
        ExoskeletonExperiment(**kwargs)
    assert "\n" not in str(info.value)


def test_real_number_types_are_accepted():
    experiment = ExoskeletonExperiment(
        u_max_values=(np.float32(1.5), np.int64(2)),
        alpha=np.int64(10),
        duration=np.float64(1.0),
        edot_max=np.float32(0.5),
        tau_amplitude=np.int64(0),
        filters=["none"],
    )
    assert experiment.u_max_values == (1.5, 2.0) and experiment.filters == ("none",)
    assert type(experiment.alpha) is float and experiment.alpha == 10.0
    assert experiment.edot_max == 0.5 and experiment.tau_amplitude == 0.0


@pytest.mark.parametrize(("option", "value"), [("--alpha", "-1"), ("--duration", "1e9")])
def test_cli_refuses_bad_parameters_before_any_run(tmp_path, capsys, option, value):
    out = tmp_path / "out"
    assert main(["exoskeleton", option, value, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert option.lstrip("-") in err and "Traceback" not in err and "run 1/" not in err
    assert not out.exists()  # nothing written: no run started
