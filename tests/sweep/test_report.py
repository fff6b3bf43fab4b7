"""``prevlane report DIR``: figures, tables and report.md from a small sweep."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from prevlane.experiments import cli
from prevlane.experiments.sweep import frame, load_spec, read_results, report_figures, run_sweep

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

    # paired comparisons: prev against standard on the same roads
    for metric in ("first_intervention_time", "intervention_l1", "feasible"):
        path = swept / "figures" / f"paired_{metric}.png"
        assert path.is_file() and f"](figures/paired_{metric}.png)" in report
    assert "## Paired comparisons" in report and "[paired.csv](paired.csv)" in report
    table = pd.read_csv(swept / "paired.csv")
    assert set(zip(table["first"], table["second"], strict=True)) == {("prev", "standard")}
    # 2 roads per bound; at 0.08 the standard CBF has no authority: only feasibility pairs
    feasible = table[table["metric"] == "feasible"].set_index("u_max")
    assert feasible.loc[0.08, "n_pairs"] == 2 and feasible.loc[0.08, "n_better"] == 2
    first = table[table["metric"] == "first_intervention_time"]
    assert list(first["u_max"]) == [0.18]
    rows = read_results(swept)
    rows = rows[(rows["u_max"] == 0.18) & (rows["status"] == "ok")]
    seeds_intervened = set(rows[rows["first_intervention_time"].notna()]["road_seed"])
    assert first["n_pairs"].iloc[0] == len(seeds_intervened) >= 1
    assert first["n_neither"].iloc[0] == 2 - len(seeds_intervened)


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


def _wilson_by_hand(k: int, n: int) -> tuple[float, float]:
    """The Wilson score interval written out (the report's former implementation), at the
    exact normal quantile."""
    from scipy.stats import norm

    z = norm.ppf(0.975)
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def test_wilson_interval_equals_the_formula() -> None:
    for n in range(1, 41):
        for k in range(n + 1):
            got = frame.wilson_interval(k, n)
            assert got == pytest.approx(_wilson_by_hand(k, n), rel=1e-12, abs=1e-15), (k, n)
    assert all(math.isnan(v) for v in frame.wilson_interval(0, 0))


def test_ecdf_equals_counting() -> None:
    rng = np.random.default_rng(4)
    values = np.round(rng.normal(size=30), 1)  # ties included
    values[[3, 8]] = np.nan  # runs without a value
    total = 35
    x, y = report_figures.ecdf_steps(values, total)
    finite = values[~np.isnan(values)]
    assert x[0] == finite.min() and y[0] == 0.0
    for xi, yi in zip(x[1:], y[1:], strict=True):
        assert yi == pytest.approx(np.count_nonzero(finite <= xi) / total, rel=1e-14)
    assert np.all(np.diff(x[1:]) > 0) and y[-1] == pytest.approx(finite.size / total)
    assert report_figures.ecdf_steps(np.array([np.nan]), 3)[0].size == 0


def test_report_html_without_videos(swept: Path, capsys) -> None:
    assert cli.main(["report", str(swept), "--html", "--no-videos"]) == 0
    assert "html:" in capsys.readouterr().out
    page = (swept / "index.html").read_text()
    assert '<table class="sortable" id="summary">' in page
    assert '<table class="sortable" id="paired">' in page
    assert "<video" not in page and "http" not in page
    for name in (*FIGURES, "paired_first_intervention_time"):
        assert f'src="figures/{name}.png"' in page
    assert cli.main(["report", str(swept), "--no-videos"]) == 2
    assert "--no-videos applies to --html only" in capsys.readouterr().err
