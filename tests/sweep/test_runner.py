"""Running sweeps: in process, on a process pool and on Dask give the same rows; resuming skips
finished runs; failing runs are recorded, not fatal."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
from prevlane.experiments import cli
from prevlane.experiments.sweep import load_spec, make_batches, read_results, run_sweep
from prevlane.experiments.sweep.worker import clear_cache

from prevlane.errors import ConfigurationError

from .conftest import SMALL_SPEC, comparable, load_with_missing_road, write_spec


@pytest.fixture(scope="module")
def inline_result(tmp_path_factory) -> Path:
    """The small sweep run in process (shared by the comparisons)."""
    folder = tmp_path_factory.mktemp("inline")
    spec = load_spec(write_spec(folder, SMALL_SPEC))
    clear_cache()
    result = run_sweep(spec, folder / "out", progress=False)
    assert (result.executed, result.ok, result.failed) == (8, 8, 0)
    return folder / "out"


def test_in_process_rows(inline_result: Path, small_spec: Path) -> None:
    frame = read_results(inline_result)
    spec = load_spec(small_spec)
    assert sorted(frame["run_id"]) == sorted(r.run_id for r in spec.runs())
    assert (frame["status"] == "ok").all()
    for column in (
        "plant",
        "road",
        "road_seed",
        "v0",
        "u_max",
        "filter",
        "alpha",
        "dt",
        "duration",
        "preview_horizon",
        "safe",
        "max_abs_y",
        "first_intervention_time",
        "intervention_l1",
        "stopping_time_median",
        "filter_us_median",
        "feasible",
        "wall_time_s",
        "worker",
        "error",
    ):
        assert column in frame, column
    prev = frame[frame["filter"] == "prev"]
    assert prev["safe"].astype(bool).all()
    assert prev["first_intervention_time"].notna().any()  # the filters did intervene
    # the standard CBF has no authority at u_max = 0.08 on these roads: recorded, no metrics
    weak = frame[(frame["filter"] == "standard") & (frame["u_max"] == 0.08)]
    assert not weak["feasible"].astype(bool).any() and weak["max_abs_y"].isna().all()


def test_rerun_skips_finished_runs(inline_result: Path, small_spec: Path) -> None:
    before = read_results(inline_result)
    result = run_sweep(load_spec(small_spec), inline_result, progress=False)
    assert (result.skipped, result.executed) == (8, 0)
    assert read_results(inline_result).equals(before)


@pytest.mark.slow
def test_dask_equals_in_process_row_for_row(inline_result, small_spec, tmp_path, dask_cluster):
    result = run_sweep(
        load_spec(small_spec),
        tmp_path / "dask",
        scheduler=dask_cluster.scheduler_address,
        progress=False,
    )
    assert result.mode.startswith("Dask cluster") and result.ok == 8
    workers = set(read_results(tmp_path / "dask")["worker"])
    assert len(workers) == 2  # both workers took part
    pd.testing.assert_frame_equal(
        comparable(tmp_path / "dask"), comparable(inline_result), check_exact=True
    )


def test_cli_with_scheduler_address(inline_result, small_spec, tmp_path, dask_cluster) -> None:
    out = tmp_path / "cli"
    status = cli.main(
        [
            "sweep",
            str(small_spec),
            "--out",
            str(out),
            "--scheduler",
            dask_cluster.scheduler_address,
            "--no-progress",
            "--batch-size",
            "1",
        ]
    )
    assert status == 0
    pd.testing.assert_frame_equal(comparable(out), comparable(inline_result), check_exact=True)


def test_process_pool_equals_in_process(inline_result, small_spec, tmp_path) -> None:
    result = run_sweep(load_spec(small_spec), tmp_path / "pool", workers=2, progress=False)
    assert result.ok == 8
    pd.testing.assert_frame_equal(
        comparable(tmp_path / "pool"), comparable(inline_result), check_exact=True
    )


def test_failing_runs_are_recorded_and_can_be_retried(tmp_path: Path, capsys) -> None:
    spec, road = load_with_missing_road(tmp_path)
    out = tmp_path / "out"
    result = run_sweep(spec, out, progress=False)
    assert (result.ok, result.failed, result.lost) == (8, 4, 0)
    assert {f["error_type"] for f in result.failures} == {"FileNotFoundError"}
    frame = read_results(out)
    assert len(frame) == 12 and frame["run_id"].is_unique
    failed = frame[frame["status"] == "error"]
    assert len(failed) == 4 and set(failed["road_file"]) == {"missing.json"}
    assert failed["error_type"].eq("FileNotFoundError").all()
    assert failed["error"].str.contains("missing.json").all()
    assert failed["u_max"].notna().all() and failed["filter"].notna().all()  # parameters kept
    ok = frame[frame["status"] == "ok"]
    assert ok["error"].isna().all()
    # the road file back (same content: the same run ids): failed runs count as done, and
    # --retry-failed runs them again
    from prevlane.roads import make_road, save_road

    save_road(make_road("arc", radius=100.0, angle=0.5), road)
    command = ["sweep", str(tmp_path / "spec.toml"), "--out", str(out), "--no-progress"]
    assert cli.main(command) == 0
    assert "0 to run" in capsys.readouterr().err
    assert cli.main([*command, "--retry-failed"]) == 0
    err = capsys.readouterr().err
    assert "4 to run" in err and "(4 ok, 0 failed, 0 lost)" in err
    frame = read_results(out)
    assert len(frame) == 12 and (frame["status"] == "ok").all()


def test_broken_spec_exits_with_the_key_named(tmp_path: Path, capsys) -> None:
    spec_path = write_spec(tmp_path, SMALL_SPEC.replace("u_max =", "umax ="))
    assert cli.main(["sweep", str(spec_path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "'grid.umax'" in err and "did you mean 'u_max'" in err
    assert not (tmp_path / "o").exists()


def test_dry_run(small_spec: Path, tmp_path: Path, capsys) -> None:
    assert cli.main(["sweep", str(small_spec), "--out", str(tmp_path / "o"), "--dry-run"]) == 0
    assert "8 runs, 0 stored" in capsys.readouterr().err


def test_batches_share_an_experiment_and_balance(small_spec: Path) -> None:
    runs = load_spec(small_spec).runs()
    # the two roads share a batch key (speed, timing, options): one batch of 8, or one per road
    assert [len({r.group_key for r in b}) for b in make_batches(runs, batch_size=8)] == [2]
    batches = make_batches(runs, batch_size=4)
    assert [len(b) for b in batches] == [4, 4]
    assert all(len({r.group_key for r in b}) == 1 for b in batches)
    assert [len(b) for b in make_batches(runs, batch_size=3)] == [3, 3, 2]
    assert sorted(len(b) for b in make_batches(runs, 8, min_batches=8)) == [1] * 8
    assert sum(len(b) for b in make_batches(runs, 8, min_batches=5)) == 8


@pytest.mark.slow
def test_cli_dask_local(inline_result: Path, small_spec: Path, tmp_path: Path) -> None:
    out = tmp_path / "local"
    assert (
        cli.main(
            ["sweep", str(small_spec), "--out", str(out), "--dask-local", "2", "--no-progress"]
        )
        == 0
    )
    pd.testing.assert_frame_equal(comparable(out), comparable(inline_result), check_exact=True)


def test_exoskeleton_sweep(tmp_path: Path) -> None:
    spec_path = write_spec(
        tmp_path,
        """
        plant = "exoskeleton"
        duration = 1.0
        [grid]
        u_max = [1.0, 2.0]
        filters = ["standard", "prev"]
        dt = 0.002
    """,
    )
    result = run_sweep(load_spec(spec_path), tmp_path / "out", progress=False)
    assert result.ok == 4
    frame = read_results(tmp_path / "out")
    assert set(frame["plant"]) == {"exoskeleton"} and "road" not in frame
    weak = frame[(frame["filter"] == "standard") & (frame["u_max"] == 1.0)].iloc[0]
    assert not weak["feasible"]  # a_max <= 0 at u_max = 1 (paper IV-A)
    assert frame[frame["filter"] == "prev"]["safe"].astype(bool).all()


def test_a_stored_row_rebuilds_its_experiment(inline_result: Path) -> None:
    from prevlane.experiments.sweep.worker import build_experiment, run_from_row

    row = read_results(inline_result).query("filter == 'prev'").iloc[0].to_dict()
    run = run_from_row(row)
    record, _ = build_experiment(run).run_one(run.params["filter"], run.params["u_max"])
    for key in ("max_abs_y", "intervention_l1", "first_intervention_time", "input_tv"):
        assert record[key] == row[key] or (record[key] is None and pd.isna(row[key])), key


def test_bench_sweep_is_registered(capsys) -> None:
    assert cli.main(["bench"]) == 2
    assert "sweep" in capsys.readouterr().out


@pytest.mark.slow
def test_bench_sweep_json(capsys) -> None:
    import json

    assert (
        cli.main(
            ["bench", "sweep", "--json", "--roads", "2", "--duration", "1", "--repeats", "1"]
            + ["--batch", "2", "--vector-envs", "2", "--memory-runs", "40"]
        )
        == 0
    )
    result = json.loads(capsys.readouterr().out)
    for key in (
        "episodes_per_s_in_process",
        "episodes_per_s_dask",
        "ratio",
        "episode_prev_s_median",
        "cpu_capacity",
        "identical_results",
        "episodes_per_s_batched",
        "episodes_per_s_one_by_one",
        "vector_env_steps_per_s",
        "sync_vector_env_steps_per_s",
        "sweep_10k_rss_mb",
    ):
        assert key in result
    assert result["identical_results"] and result["failed_runs"] == 0
    assert result["batch_identical_results"]


def test_the_batch_size_is_chosen_unless_given(small_spec: Path, tmp_path: Path) -> None:
    from prevlane.experiments.sweep.runner import MAX_AUTO_BATCH_SIZE, auto_batch_size

    assert auto_batch_size(10_000, 1) == MAX_AUTO_BATCH_SIZE == 64
    assert auto_batch_size(10, 1) == 10  # in process: one batch may hold them all
    assert auto_batch_size(100, 2) == 13  # at least 4 tasks per worker
    assert auto_batch_size(3, 4) == 1
    with pytest.raises(ConfigurationError, match=r"batch_size must be an int >= 1 or None.*0"):
        run_sweep(load_spec(small_spec), tmp_path / "out", batch_size=0, progress=False)
