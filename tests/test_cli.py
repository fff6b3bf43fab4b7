"""The ``prevlane`` command line (``experiments.cli.main``)."""

from __future__ import annotations

import importlib.util
import json

import pytest

from experiments import cli


def _core_available() -> bool:
    try:
        from prevlane import PreviewCBF, SafetyFilter, StandardCBF  # noqa: F401
    except ImportError:
        return False
    return True


needs_core = pytest.mark.skipif(
    not _core_available(), reason="needs the prevlane core (PreviewCBF, SafetyFilter, StandardCBF)"
)

BENCH_KEYS = {
    "prevcbf_us_median",
    "prevcbf_us_p99",
    "straightforward_us_median",
    "straightforward_us_p99",
    "standard_us_median",
    "standard_us_p99",
    "osqp_us_median",
    "osqp_us_p99",
    "speedup_vs_straightforward",
    "max_abs_du_vs_straightforward",
    "steps",
    "N",
    "dt",
    "u_max",
    "python",
    "numpy",
}


def test_help_lists_subcommands(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "bench" in out and "exoskeleton" in out and "lane-keeping" in out


def test_no_command_prints_help(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main([]) == 2
    assert "usage: prevlane" in capsys.readouterr().out


def test_bench_without_name_prints_help(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["bench"]) == 2
    assert "core" in capsys.readouterr().out


def test_registered_modules_exist() -> None:
    for name in cli.command_modules():
        assert importlib.util.find_spec(name) is not None, name


@needs_core
def test_bench_core_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["bench", "core", "--steps", "50", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert not BENCH_KEYS - set(result), BENCH_KEYS - set(result)
    assert result["steps"] == 50 and result["N"] == 300
    for key in BENCH_KEYS:
        if key.endswith(("_median", "_p99")):
            assert result[key] > 0.0, key
    # The core and the straightforward oracle compute the same filter.
    assert result["max_abs_du_vs_straightforward"] < 1e-6


@needs_core
def test_bench_core_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["bench", "core", "--steps", "20"]) == 0
    out = capsys.readouterr().out
    assert "median us" in out
    assert out.count("target: ") == 4
    assert "PASS" in out or "FAIL" in out
