"""Parts (c) and (d) of ``prevlane bench sweep``: batched and one-by-one episodes, the native
vector environment and SyncVectorEnv."""

from __future__ import annotations

from prevlane.experiments import cli
from prevlane.experiments.bench_sweep import batch_benchmark, vector_env_benchmark


def test_batch_benchmark_reports_rates_and_identical_trajectories() -> None:
    result = batch_benchmark(episodes=2, rounds=1)
    assert result["batch_episodes"] == 2 and result["batch_identical_results"] is True
    for key in ("episodes_per_s_one_by_one", "episodes_per_s_batched", "batch_speedup"):
        assert result[key] > 0.0


def test_bad_batch_names_the_flag(capsys) -> None:
    """Checked before any work starts: one line naming the flag and the value."""
    assert cli.main(["bench", "sweep", "--batch", "0"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines == ["prevlane bench sweep: error: batch must be an integer >= 1, got 0"]


def test_vector_env_benchmark_reports_both_rates() -> None:
    result = vector_env_benchmark(num_envs=2, steps=5)
    assert result["vector_envs"] == 2
    for key in ("vector_env_steps_per_s", "sync_vector_env_steps_per_s", "vector_env_speedup"):
        assert result[key] > 0.0
