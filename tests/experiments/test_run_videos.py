"""Side-by-side videos of an experiment (experiments/run_videos.py) show the runs it measured."""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest

pytest.importorskip("highway_env")


@pytest.mark.parametrize("driver", ["hold", "delayed"])
def test_panels_replay_the_measured_runs(tmp_path, driver: str) -> None:
    """Two panels stepped in lockstep, each with its own copy of a driver with memory, from an
    initial state off the centre line: each panel's y(t) is the experiment's trajectory."""
    from prevlane.experiments.lane_keeping import LaneKeepingExperiment
    from prevlane.experiments.run_videos import render_comparison

    experiment = LaneKeepingExperiment(
        duration=6.0,
        legacy_driver=driver,
        initial_state=(0.2, 0.0, 0.01, 0.0),
        u_max_values=(0.18,),
        filters=("none", "prev"),
        rescue_time=False,
    )
    path = tmp_path / "v.mp4"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = render_comparison(
            experiment, ["none", "prev"], 0.18, path, fps=5.0, size=(320, 96), poster_time=4.0
        )
    assert path.stat().st_size > 1000 and (tmp_path / "v.png").is_file()
    for name, infos in zip(result["filters"], result["infos"], strict=True):
        traj = experiment.run_trajectory(name, 0.18)
        ys = np.array([info["y"] for info in infos])  # t_0 (the reset) ... t_K
        full = np.append(traj.y, traj.x[-1, 0])
        if name == "prev":
            assert ys.size == full.size
        else:  # the episode of a car that left the road ends there
            assert ys.size == full.size or abs(ys[-1]) > 1.0
        np.testing.assert_allclose(ys, full[: ys.size], rtol=0, atol=1e-12, err_msg=name)


def test_prevlane_render_shows_the_scenarios_runs_with_their_driver(tmp_path, capsys) -> None:
    """``prevlane render --scenario NAME --legacy DRIVER`` renders the runs that
    ``prevlane lane-keeping`` with the same options measures: the scenario's road, speed and
    bound, the driver (its own copy per panel) and the initial state; the maximum |y| it prints
    per panel is the experiment's."""
    from prevlane.experiments import cli
    from prevlane.experiments.scenarios import get_scenario

    out = tmp_path / "r.mp4"
    argv = ["render", "--side-by-side", "--scenario", "curve-entry", "--legacy", "hold"]
    argv += ["--filters", "none", "prev", "--duration", "5", "--fps", "5"]
    argv += ["--size", "320x96", "--no-progress", "--out", str(out)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert cli.main(argv) == 0
    printed = capsys.readouterr().out
    experiment = get_scenario("curve-entry").experiment(
        legacy_driver="hold", duration=5.0, filters=("none", "prev"), rescue_time=False
    )
    u_max = experiment.u_max_values[0]
    for name in ("none", "prev"):
        line = next(text for text in printed.splitlines() if text.strip().startswith(name))
        steps = int(re.search(r"of (\d+) steps", line).group(1))  # an episode ends off the road
        traj = experiment.run_trajectory(name, u_max)
        worst = np.max(np.abs(np.append(traj.y, traj.x[-1, 0])[: steps + 1]))
        assert f"max|y| = {worst:.3f} m" in line, (name, line)
    assert "of 500 steps" in printed  # the filtered run stays on the road for all 5 s
    assert out.stat().st_size > 1000
