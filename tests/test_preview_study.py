"""``prevlane preview-study`` (experiments.preview_study): the bisection on u_max against a
brute-force scan, the summary over the roads, and a small real run of the command that writes
its records, table and figure."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from prevlane.experiments import cli
from prevlane.experiments.preview_study import (
    REFERENCES,
    ZERO_HORIZON_STEPS,
    PreviewStudy,
    summarise,
)

from prevlane.errors import ConfigurationError
from prevlane.limited import LimitedPreviewCBF
from prevlane.sampled import SampledPreviewCBF


def test_the_study_runs_the_limited_filter_per_horizon_and_the_references():
    study = PreviewStudy(roads=1, road_length=120.0, horizons=(0.0, 1.0), resolution=0.05)
    assert study.curvature_bound == pytest.approx(1.0 / 78.3, rel=1e-3)  # 1/R_min(13 m/s)
    assert len(study.experiments) == 2 * (2 + len(REFERENCES))
    zero = study.experiments[(0, "prev", 0.0)]
    assert zero.preview_horizon == ZERO_HORIZON_STEPS * zero.dt
    assert zero.curvature_bound == study.curvature_bound
    limited = zero.composition("prev", 0.18).safety_filter.barrier
    assert type(limited) is LimitedPreviewCBF
    full = study.experiments[(1, "prev-full", None)].composition("prev", 0.18)
    assert type(full.safety_filter.barrier) is SampledPreviewCBF
    assert study.experiments[(1, "prev-full", None)].preview_horizon == 3.0


def _bisection_against_a_scan(horizon: float, duration: float | None) -> None:
    """On the default road: a 0.005 rad scan below the bisection's answer fails until the
    first bound that passes, which lies within the bisection's resolution below the answer;
    the bounds above it pass (monotone where scanned); the answer is feasible and safe."""
    study = PreviewStudy(roads=0, horizons=(horizon,), resolution=0.004, duration=duration)
    experiment = study.experiments[(0, "prev", horizon)]
    found = study.smallest_u_max(experiment, "prev")
    assert found is not None and study.passes(experiment, "prev", found)
    scan = np.arange(found - 0.02, found + 1e-12, 0.005)
    passing = [u for u in scan if study.passes(experiment, "prev", u)]
    assert passing, scan
    assert found - passing[0] <= study.resolution + 1e-12
    # monotone where scanned: once a bound passes, the larger ones pass too
    assert all(u in passing for u in scan if u >= passing[0])
    record, _ = experiment.run_one("prev", found)
    assert record["feasible"] is True and record["safe"] is True


def test_the_bisection_agrees_with_a_brute_force_scan_on_the_first_curve():
    _bisection_against_a_scan(1.0, duration=5.0)


@pytest.mark.slow
@pytest.mark.parametrize("horizon", [0.0, 1.0])
def test_the_bisection_agrees_with_a_brute_force_scan_on_the_whole_road(horizon):
    _bisection_against_a_scan(horizon, duration=None)


def _record(variant, horizon, road, u_min, l1, first):
    return {
        "variant": variant,
        "horizon": horizon,
        "road_index": road,
        "u_max": 0.18,
        "v0": 20.0,
        "u_max_min": u_min,
        "intervention_l1": l1,
        "first_intervention_time": first,
        "active_fraction": 0.5,
        "safe": True,
        "feasible": True,
    }


def test_the_summary_takes_the_worst_road_and_the_means():
    rows = summarise(
        [
            _record("prev", 0.0, 0, 0.07, 0.1, 3.0),
            _record("prev", 0.0, 1, 0.06, 0.3, None),
            _record("standard", None, 0, None, 0.2, 2.0),
            _record("standard", None, 1, 0.1, 0.4, 4.0),
        ]
    )
    prev, standard = rows
    assert prev["u_max_min_max"] == 0.07 and prev["u_max_min_mean"] == pytest.approx(0.065)
    assert prev["intervention_l1"] == pytest.approx(0.2)
    assert prev["first_intervention_time"] == 3.0  # over the roads where it intervened
    assert standard["u_max_min_max"] is None  # one road needs more than the bracket
    assert standard["u_max_min_mean"] == 0.1 and standard["roads"] == 2


@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        (["--roads", "-1"], "--roads"),
        (["--horizons", "-1"], "--horizons"),
        (["--resolution", "1"], "--resolution"),
        (["--u-max", "0"], "--u-max"),
        (["--design-speed", "14"], "--design-speed"),
    ],
)
def test_bad_options_give_one_line_naming_the_flag(
    argv, flag, tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    out = tmp_path / "study"
    assert cli.main(["preview-study", *argv, "--out", str(out)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("prevlane preview-study: error: "), lines
    assert flag in lines[0], lines[0]
    assert not out.exists()


def test_a_small_study_writes_its_records_table_and_figure(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    out = tmp_path / "study"
    argv = ["preview-study", "--roads", "1", "--road-length", "120", "--horizons", "0", "0.5"]
    argv += ["--resolution", "0.05", "--duration", "4", "--out", str(out)]
    assert cli.main(argv) == 0
    text = capsys.readouterr().out
    records = json.loads((out / "records.json").read_text())
    assert len(records) == 2 * (2 + len(REFERENCES))
    assert {r["variant"] for r in records} == {"prev", *REFERENCES}
    for r in records:
        assert r["u_max_min"] is None or 0.0 < r["u_max_min"] <= 0.5
        assert r["curvature_bound"] == (
            pytest.approx(1.0 / 78.3, rel=1e-3) if r["variant"] == "prev" else None
        )
    table = (out / "table.txt").read_text()
    assert "min u_max (rad)" in table and "standard CBF" in table and table.strip() in text
    png = (out / "preview_study.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_the_study_checks_its_parameters():
    with pytest.raises(ConfigurationError, match="horizons must be distinct") as info:
        PreviewStudy(roads=0, horizons=(1.0, 1.0))
    assert info.value.field == "horizons"
    with pytest.raises(ConfigurationError, match="road_length must be > 0"):
        PreviewStudy(road_length=-5.0)
