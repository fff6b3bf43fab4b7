"""The HTML report in a real browser: headless Debian chromium driven by Playwright.

Needs ``pip install playwright`` and the system browser (``apt-get install chromium``); no
browser is downloaded (Playwright launches ``shutil.which("chromium")``). Skipped, saying so,
when either is missing; the rest of the suite does not need them.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from prevlane.experiments.html_report import HtmlTable, write_index

INSTALL = (
    "install the browser test's tools: pip install playwright && apt-get install -y chromium "
    "(no browser download: the test uses the system chromium)"
)


#: 2 random roads x LQR alone / standard CBF / Prev-CBF, 5 s each.
SWEEP_SPEC = """
name = "html"
plant = "lane-keeping"
duration = 5.0

[[road]]
generator = "random"
seeds = [0, 5]
params = {length = 320.0, design_speed = 12.0, straight_length = [10.0, 40.0]}

[grid]
u_max = [0.18]
filters = ["none", "standard", "prev"]
"""


def _browser():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip(f"playwright is not installed; {INSTALL}")
    executable = shutil.which("chromium")
    if executable is None:
        pytest.skip(f"no chromium on PATH; {INSTALL}")
    return sync_playwright, executable


def _check_page(page_path: Path, *, min_videos: int, min_images: int) -> None:
    """Open the page from disk and check images, videos, sorting and the console."""
    sync_playwright, executable = _browser()
    with sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path=executable,
            headless=True,
            args=["--autoplay-policy=no-user-gesture-required"],
        )
        try:
            page = browser.new_page()
            errors: list[str] = []
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            failed: list[tuple[str, str, str]] = []
            page.on("requestfailed", lambda r: failed.append((r.url, r.resource_type, r.failure)))
            page.goto(page_path.resolve().as_uri())
            page.wait_for_load_state("load")

            images = page.eval_on_selector_all(
                "img", "els => els.map(e => [e.getAttribute('src'), e.complete, e.naturalWidth])"
            )
            assert len(images) >= min_images
            for src, complete, width in images:
                assert complete and width > 0, f"image {src} did not load"

            videos = page.query_selector_all("video")
            assert len(videos) >= min_videos
            for i, video in enumerate(videos):
                page.wait_for_function(
                    "v => v.readyState >= 1 && v.duration > 0", arg=video, timeout=20_000
                )
                poster = video.get_attribute("poster")
                if poster:
                    width = page.evaluate(
                        "src => new Promise(ok => { const i = new Image(); "
                        "i.onload = () => ok(i.naturalWidth); i.onerror = () => ok(0); "
                        "i.src = src; })",
                        poster,
                    )
                    assert width > 0, f"poster {poster} did not load"
                start = video.evaluate("v => v.currentTime")
                video.evaluate("v => v.play()")
                page.wait_for_function(
                    f"v => v.currentTime > {start} + 0.2", arg=video, timeout=20_000
                )
                video.evaluate("v => v.pause()")
                assert video.evaluate("v => v.error") is None, f"video {i} has an error"

            for table in page.query_selector_all("table.sortable"):
                _check_sorting(page, table)

            # A media element cancels its first request once it has the metadata and asks for
            # ranges instead (net::ERR_ABORTED); every video above played, so only those pass.
            real = [f for f in failed if not (f[1] == "media" and f[2] == "net::ERR_ABORTED")]
            assert not real, f"requests failed: {real}"
            assert not errors, f"console errors: {errors}"
        finally:
            browser.close()


def _column_values(table, col: int) -> list[str]:
    return table.eval_on_selector_all(
        "tbody tr", f"rows => rows.map(r => r.cells[{col}].getAttribute('data-value'))"
    )


def _check_sorting(page, table) -> None:
    """Click the first numeric column with several values: ascending, then descending."""
    heads = table.query_selector_all("thead th")
    for col, head in enumerate(heads):
        values = _column_values(table, col)
        numbers = [v for v in values if v != ""]
        try:
            parsed = [float(v) for v in numbers]
        except ValueError:
            continue
        if len(set(parsed)) < 2:
            continue
        head.click()
        got = [float(v) for v in _column_values(table, col) if v != ""]
        assert got == sorted(parsed)
        assert _column_values(table, col)[len(got) :] == [""] * (len(values) - len(got))
        head.click()
        got = [float(v) for v in _column_values(table, col) if v != ""]
        assert got == sorted(parsed, reverse=True)
        assert head.get_attribute("aria-sort") == "descending"
        return
    raise AssertionError("no sortable numeric column")


def _tiny_video(folder: Path) -> tuple[Path, Path]:
    """A 1 s H.264 mp4 and a PNG poster written with the project's video writer."""
    import numpy as np
    import pygame

    from prevlane.envs.video import VideoWriter

    path = folder / "videos" / "clip.mp4"
    with VideoWriter(path, (64, 48), 25.0) as writer:
        for j in range(25):
            frame = np.zeros((48, 64, 3), dtype=np.uint8)
            frame[:, : 2 * j + 2] = (200, 40, 40)
            writer.write(frame)
    poster = folder / "videos" / "clip.png"
    surface = pygame.Surface((64, 48))
    surface.fill((40, 40, 200))
    pygame.image.save(surface, str(poster))
    return path, poster


def test_page_in_a_browser(tmp_path: Path) -> None:
    """A page of hand-made parts: a table, an image, a video (fast)."""
    _browser()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from prevlane.experiments.html_report import HtmlVideo

    fig, ax = plt.subplots(figsize=(2, 2))
    ax.plot([0, 1], [1, 0])
    figure = tmp_path / "figures" / "line.png"
    figure.parent.mkdir()
    fig.savefig(figure)
    plt.close(fig)
    video, poster = _tiny_video(tmp_path)
    rows = [{"name": n, "value": v} for n, v in [("b", 2.5), ("a", -1.0), ("c", None), ("d", 10)]]
    page = write_index(
        tmp_path,
        "test <page>",
        tables=[HtmlTable("T", rows, [("name", "name"), ("value", "value")])],
        figures=[(figure, "a line")],
        videos=[HtmlVideo(video, poster, "clip", "a red bar")],
    )
    assert "test &lt;page&gt;" in page.read_text()
    _check_page(page, min_videos=1, min_images=1)


def test_paths_outside_the_folder_are_refused(tmp_path: Path) -> None:
    outside = tmp_path / "elsewhere.png"
    outside.write_bytes(b"")
    with pytest.raises(ValueError):
        write_index(tmp_path / "page", "t", figures=[(outside, "")])


@pytest.mark.slow
def test_lane_keeping_html_in_a_browser(tmp_path: Path) -> None:
    """``prevlane lane-keeping --html`` on a short run: real figures and rendered videos."""
    _browser()
    pytest.importorskip("highway_env")
    from prevlane.experiments import cli

    out = tmp_path / "lk"
    argv = ["lane-keeping", "--scenario", "curve-entry", "--filters", "none", "standard", "prev"]
    argv += ["--duration", "5", "--out", str(out), "--html"]
    assert cli.main(argv) == 0
    page = out / "index.html"
    text = page.read_text()
    assert "http://" not in text and "https://" not in text
    assert (out / "videos" / "none_vs_prev.mp4").is_file()
    assert (out / "videos" / "prev_vs_standard.png").is_file()
    _check_page(page, min_videos=2, min_images=4)


@pytest.mark.slow
def test_sweep_report_html_in_a_browser(tmp_path: Path) -> None:
    """``prevlane report DIR --html`` of a small sweep with the paired figures and videos."""
    _browser()
    pytest.importorskip("highway_env")
    from prevlane.experiments import cli
    from prevlane.experiments.sweep import load_spec, run_sweep

    spec_path = tmp_path / "spec.toml"
    spec_path.write_text(SWEEP_SPEC)
    spec = load_spec(spec_path)
    run_sweep(spec, tmp_path / "out", progress=False)
    assert cli.main(["report", str(tmp_path / "out"), "--html", "--fps", "10"]) == 0
    page = tmp_path / "out" / "index.html"
    assert (tmp_path / "out" / "videos" / "worst_departure.mp4").is_file()
    _check_page(page, min_videos=2, min_images=6)


def test_lane_keeping_page_without_videos(tmp_path: Path) -> None:
    """The page of a lane-keeping run lists every record and figure (no browser needed)."""
    from prevlane.experiments.html_report import lane_keeping_html
    from prevlane.experiments.lane_keeping import LaneKeepingExperiment

    experiment = LaneKeepingExperiment(duration=1.0, u_max_values=(0.5,))
    records, _ = experiment.run()
    figure = tmp_path / "lane_lateral.png"
    figure.write_bytes(b"")
    page = lane_keeping_html(experiment, records, [figure], tmp_path, header="a\nb", videos=False)
    text = page.read_text()
    assert text.count("<tr>") == 1 + len(records) and "<video" not in text
    assert 'src="lane_lateral.png"' in text and "<p>a</p>" in text
    for record in records:
        assert f'data-value="{record["filter"]}"' in text
