"""``prevlane report DIR``: figures, tables and report.md from a small sweep."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from prevlane.experiments import cli
from prevlane.experiments.sweep import load_spec, read_results, run_sweep

from .conftest import SMALL_SPEC, load_with_missing_road, write_spec

FIGURES = ("safe_fraction", "intervention_l1", "first_intervention", "stopping_time", "filter_time")


@pytest.fixture(scope="module")
def swept(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("report")
    spec, _ = load_with_missing_road(folder)
    run_sweep(spec, folder / "out", progress=False)
    return folder / "out"


def test_report_files(swept: Path, capsys) -> None:
    videos = swept / "videos"
    videos.mkdir()
    run_id = read_results(swept)["run_id"].iloc[1]
    (videos / f"{run_id}.mp4").write_bytes(b"not really a video")
    assert cli.main(["report", str(swept)]) == 0
    assert "report.md" in capsys.readouterr().out

    import matplotlib.image as mpimg

    for name in FIGURES:
        path = swept / "figures" / f"{name}.png"
        assert path.is_file(), name
        image = mpimg.imread(path)[..., :3]
        assert image.std() > 0.01, f"{name} is blank"
        assert (image < 0.5).any(), f"{name} has no dark pixels (no axes or lines)"

    report = (swept / "report.md").read_text()
    for name in FIGURES:
        assert f"](figures/{name}.png)" in report
    assert "[summary.csv](summary.csv)" in report
    assert f"[{run_id}.mp4](videos/{run_id}.mp4)" in report
    assert "## Failed runs" in report and "FileNotFoundError" in report
    assert "12 of 12" in report and "8 ok, 4 failed" in report

    summary = pd.read_csv(swept / "summary.csv")
    assert set(summary["filter"]) == {"standard", "prev"}
    assert len(summary) == 4 and summary["runs"].sum() == 12
    prev = summary[summary["filter"] == "prev"]
    assert np.allclose(prev["safe_fraction"], 1.0)
    weak = summary[(summary["filter"] == "standard") & (summary["u_max"] == 0.08)].iloc[0]
    assert weak["not_run"] == 2 and weak["failed"] == 1
    md = (swept / "summary.md").read_text()
    assert md.startswith("| filter | u_max |") and md.count("\n") == 2 + len(summary)


def test_report_of_a_missing_directory(tmp_path: Path, capsys) -> None:
    assert cli.main(["report", str(tmp_path / "nothing")]) == 2
    assert "holds no sweep results" in capsys.readouterr().err


def test_report_with_conditions_makes_panels(tmp_path: Path) -> None:
    text = SMALL_SPEC.replace(
        'filters = ["standard", "prev"]', 'filters = ["standard"]\nalpha = [5.0, 20.0]'
    )
    spec = load_spec(write_spec(tmp_path, text))
    run_sweep(spec, tmp_path / "out", progress=False)
    assert cli.main(["report", str(tmp_path / "out")]) == 0
    summary = pd.read_csv(tmp_path / "out" / "summary.csv")
    assert set(summary["alpha"]) == {5.0, 20.0} and len(summary) == 4
    report = (tmp_path / "out" / "report.md").read_text()
    assert "alpha (1/s): 5, 20" in report


@pytest.mark.slow
def test_report_renders_a_video_of_a_run(swept: Path) -> None:
    pytest.importorskip("highway_env")
    frame = read_results(swept)
    run_id = frame[(frame["status"] == "ok") & (frame["filter"] == "prev")]["run_id"].iloc[0]
    assert cli.main(["report", str(swept), "--video", run_id, "--fps", "10"]) == 0
    video = swept / "videos" / f"{run_id}.mp4"
    assert video.is_file() and video.stat().st_size > 1000
    assert f"(videos/{run_id}.mp4): prev" in (swept / "report.md").read_text()
