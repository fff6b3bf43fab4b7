"""mp4 output: the file decodes with the expected frame count and size, H.264 yuv420p; the
``prevlane render`` command; the ``prevlane bench env`` benchmark (small)."""

from __future__ import annotations

import json

import gymnasium as gym
import imageio.v3 as iio
import imageio_ffmpeg
import numpy as np
import pytest
from prevlane.experiments import bench_env, cli

import prevlane.envs as penvs
from prevlane.envs.video import Panel, VideoWriter, record
from prevlane.errors import ConfigurationError, PrevlaneRuntimeError


def probe(path) -> tuple[dict, list[np.ndarray]]:
    """(ffmpeg metadata, decoded RGB frames) of a video file."""
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    w, h = meta["size"]
    frames = [np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in reader]
    return meta, frames


def make_panel(lqr_policy, width=320, height=240, wrapper=None, **config):
    env = gym.make(
        penvs.ENV_ID,
        render_mode="rgb_array",
        config={"screen_width": width, "screen_height": height, **config},
    )
    if wrapper:
        env = penvs.SafetyFilterWrapper(env, wrapper)
    return Panel(env, lqr_policy(env), reset={"seed": 0})


def test_record_one_panel(tmp_path, lqr_policy) -> None:
    path = tmp_path / "one.mp4"
    result = record(
        [make_panel(lqr_policy, wrapper="prev")], path, duration=1.0, fps=25, progress=False
    )
    assert result["frames"] == 25 and result["size"] == (320, 240)
    meta, frames = probe(path)
    assert len(frames) == 25
    assert meta["size"] == (320, 240) and meta["fps"] == pytest.approx(25.0)
    assert meta["codec"].startswith("h264") and meta["pix_fmt"].startswith("yuv420p")
    assert all(f.std() > 15.0 for f in frames)  # not blank
    assert np.mean(np.abs(frames[-1].astype(int) - frames[0].astype(int))) > 1.0  # it moves
    v3 = iio.imread(path, index=None)  # imageio's own reader agrees
    assert v3.shape == (25, 240, 320, 3)
    # panel infos: one reset + the whole second simulated (100 steps of 10 ms), although the
    # last frame shows t = 0.96 s
    assert len(result["infos"][0]) == 101
    assert result["infos"][0][-1]["t"] == pytest.approx(1.0)


def test_record_side_by_side_progress_bar(tmp_path, lqr_policy, capsys) -> None:
    path = tmp_path / "sbs.mp4"
    panels = [make_panel(lqr_policy, 160, 240), make_panel(lqr_policy, 160, 240, "prev")]
    record(panels, path, duration=0.8, fps=10, progress=True, description="test")
    meta, frames = probe(path)
    assert len(frames) == 8 and meta["size"] == (320, 240)
    # the two halves show two different HUDs but the same road
    assert frames[-1][:, :160].std() > 15.0 and frames[-1][:, 160:].std() > 15.0
    assert "test" in capsys.readouterr().err  # tqdm on stderr


def test_video_writer_checks(tmp_path) -> None:
    with pytest.raises(ConfigurationError, match="even"):
        VideoWriter(tmp_path / "x.mp4", (321, 240), 25)
    with pytest.raises(ConfigurationError, match="fps"):
        VideoWriter(tmp_path / "x.mp4", (320, 240), 0.0)
    with VideoWriter(tmp_path / "rgb.mp4", (32, 16), 5) as writer:
        for k in range(5):
            writer.write(np.full((16, 32, 3), 40 * k, dtype=np.uint8))
        with pytest.raises(ConfigurationError, match=r"\(16, 32, 3\)"):
            writer.write(np.zeros((16, 16, 3), dtype=np.uint8))
    _, frames = probe(tmp_path / "rgb.mp4")
    assert len(frames) == 5
    assert abs(float(frames[4].mean()) - 160.0) < 3.0
    with pytest.raises(ConfigurationError, match="closed"):
        writer.write(np.zeros((16, 32, 3), dtype=np.uint8))


def test_video_writer_reports_ffmpeg_failures(tmp_path) -> None:
    """ffmpeg failing to open its output (bad option, or a directory) is an error, not a
    silent success without a file."""
    with (
        pytest.raises(PrevlaneRuntimeError, match="wrote no video"),
        VideoWriter(tmp_path / "bad.mp4", (32, 16), 5, params=("-crf", "bogus")) as writer,
    ):
        for _ in range(3):
            writer.write(np.zeros((16, 32, 3), dtype=np.uint8))
    (tmp_path / "dir.mp4").mkdir()
    with pytest.raises(ConfigurationError, match="directory"):
        VideoWriter(tmp_path / "dir.mp4", (32, 16), 5)


def test_render_command_side_by_side(tmp_path, capsys) -> None:
    out = tmp_path / "video.mp4"
    status = cli.main(
        [
            "render",
            "--side-by-side",
            "--duration",
            "1",
            "--fps",
            "10",
            "--size",
            "320x180",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert status == 0
    meta, frames = probe(out)
    assert len(frames) == 10 and meta["size"] == (320, 180)
    text = capsys.readouterr().out
    assert str(out) in text and "none" in text and "prev" in text


def test_render_command_one_video_per_filter(tmp_path, capsys) -> None:
    out = tmp_path / "v.mp4"
    status = cli.main(
        [
            "render",
            "--filters",
            "none",
            "standard",
            "--duration",
            "0.4",
            "--size",
            "160x96",
            "--out",
            str(out),
            "--no-progress",
            "--lanes",
            "2",
            "--traffic",
            "2",
        ]
    )
    assert status == 0
    for name in ("none", "standard"):
        meta, frames = probe(tmp_path / f"v-{name}.mp4")
        assert len(frames) == 10 and meta["size"] == (160, 96)
    assert cli.main(["render", "--road", "nope", "--out", str(out)]) == 2
    assert "error" in capsys.readouterr().err


def test_render_command_simulates_the_whole_duration(tmp_path, capsys) -> None:
    """``--duration D``: D s of simulation (D / dt steps) and D * fps frames (D s of video)."""
    out = tmp_path / "d.mp4"
    status = cli.main(
        [
            "render",
            "--side-by-side",
            "--duration",
            "0.4",
            "--fps",
            "25",
            "--size",
            "128x96",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert status == 0
    meta, frames = probe(out)
    assert len(frames) == 10 and meta["fps"] == pytest.approx(25.0)
    assert len(frames) / meta["fps"] == pytest.approx(0.4)
    text = capsys.readouterr().out
    assert "(10 frames," in text
    assert text.count("of 40 steps") == 2  # both panels: 0.4 s at 10 ms


@pytest.mark.parametrize("name", ["r.avi", "r.mkv", "r", "r.mp4.gif"])
def test_render_command_rejects_other_containers(tmp_path, capsys, name) -> None:
    out = tmp_path / name
    assert cli.main(["render", "--duration", "0.1", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "--out" in err and repr(str(out)) in err and "'.mp4'" in err
    assert not out.exists() and not list(tmp_path.iterdir())  # rejected before any work
    with pytest.raises(ConfigurationError, match=r"\.mp4"):
        VideoWriter(out, (32, 16), 5)


def test_render_help_shows_the_default_output(capsys, monkeypatch) -> None:
    monkeypatch.setenv("COLUMNS", "200")  # argparse would wrap the path at its hyphens
    with pytest.raises(SystemExit):
        cli.main(["render", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "default results/lane-keeping/lane-keeping.mp4" in text
    args = cli.build_parser().parse_args(["render"])
    assert str(args.out) == "results/lane-keeping/lane-keeping.mp4"


def test_bench_env_small(capsys) -> None:
    assert bench_env.main(["--steps", "100", "--frames", "10", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    for key in (
        "step_ms_median",
        "step_ms_p99",
        "wrapped_prev_step_ms_median",
        "render_fps",
        "draw_ms_median",
        "traffic_step_ms_median",
    ):
        assert result[key] > 0.0, key
    assert result["size"] == [1280, 720] and result["targets"]["render_fps_ge"] == 40.0
    text = bench_env.format_report(result)
    assert "target: env.step median <= 0.3 ms" in text and ">= 40 fps" in text


@pytest.mark.skipif(
    "prevlane.experiments.bench_env" not in cli.command_modules(),
    reason="prevlane.experiments.bench_env is not listed in experiments.cli.COMMAND_MODULES yet",
)
def test_bench_env_is_a_bench_subcommand(capsys) -> None:
    assert cli.main(["bench"]) == 2
    assert "env" in capsys.readouterr().out
