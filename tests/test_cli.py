"""The ``prevlane`` command line (``experiments.cli.main``)."""

from __future__ import annotations

import argparse
import importlib.metadata
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from prevlane.experiments import cli, cli_args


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
    "mpc_us_median",
    "mpc_us_p99",
    "mpc_vs_prevcbf_median_ratio",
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
    from prevlane import prediction

    assert cli.main(["bench", "core", "--steps", "50", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert not BENCH_KEYS - set(result), BENCH_KEYS - set(result)
    assert result["steps"] == 50 and result["N"] == 300 and result["mpc_steps"] == 50
    assert result["mpc_vs_prevcbf_median_ratio"] > 0.0
    for key in BENCH_KEYS:
        if key.endswith(("_median", "_p99")):
            assert result[key] > 0.0, key
    # The core and the straightforward oracle compute the same filter.
    assert result["max_abs_du_vs_straightforward"] < 1e-6
    assert result["kernel"] == prediction.KERNEL_DESCRIPTION


@needs_core
def test_bench_core_table(capsys: pytest.CaptureFixture[str]) -> None:
    from prevlane import prediction

    assert cli.main(["bench", "core", "--steps", "20"]) == 0
    out = capsys.readouterr().out
    assert "median us" in out and "MPC safety filter step (OSQP)" in out
    assert "on the first 20 cases: median" in out
    assert out.count("target: ") == 5
    assert "PASS" in out or "FAIL" in out
    assert f"kernel: {prediction.KERNEL_DESCRIPTION}" in out


def _parsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    """``parser`` and every subparser below it."""
    found = [parser]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in dict.fromkeys(action.choices.values()):
                found += _parsers(sub)
    return found


def test_every_option_says_its_default() -> None:
    """Every option that takes a value has help that gives its default: the value itself, added
    by the help formatter, or (default None) what is used when it is not given."""
    for parser in _parsers(cli.build_parser()):
        formatter = parser._get_formatter()
        for action in parser._actions:
            if not action.option_strings or action.nargs == 0:
                continue  # positionals, flags
            where = f"{parser.prog} {'/'.join(action.option_strings)}"
            assert action.help and action.help.strip(), f"{where}: no help"
            text = formatter._expand_help(action)
            assert "default" in text, f"{where}: help does not give the default: {text!r}"
            if action.default is not None and "default" not in action.help:
                assert text.endswith(f"(default: {cli_args.default_text(action.default)})"), (
                    where,
                    text,
                )


def test_help_has_no_rest_markup() -> None:
    for parser in _parsers(cli.build_parser()):
        text = parser.format_help()
        assert "``" not in text, f"{parser.prog} --help shows reST literals:\n{text}"


def test_defaults_are_shown_as_typed() -> None:
    """Defaults read as they would be typed on the command line."""
    assert cli_args.default_text(20.0) == "20"
    assert cli_args.default_text(0.001) == "0.001"
    assert cli_args.default_text([0.1, 0.18, 0.5]) == "0.1 0.18 0.5"
    assert cli_args.default_text(Path("results/lane-keeping")) == "results/lane-keeping"
    assert cli_args.default_text("state-bounds") == "state-bounds"


def _cli(argv: list[str], pure_python: str | None) -> subprocess.CompletedProcess[str]:
    """``prevlane ARGV`` in a fresh interpreter with ``PREVLANE_PURE_PYTHON`` (None: unset)."""
    env = {k: v for k, v in os.environ.items() if k != "PREVLANE_PURE_PYTHON"}
    if pure_python is not None:
        env["PREVLANE_PURE_PYTHON"] = pure_python
    return subprocess.run(
        [sys.executable, "-m", "prevlane.experiments.cli", *argv],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )


def test_version_names_the_kernel() -> None:
    proc = _cli(["--version"], None)
    assert proc.returncode == 0, proc.stderr
    built = importlib.util.find_spec("prevlane._kernel") is not None
    kernel = "compiled" if built else "pure-Python (prevlane._kernel is not built"
    lines = proc.stdout.splitlines()
    assert lines[0] == f"prevlane {importlib.metadata.version('prevlane')}", lines
    assert lines[1].startswith(f"kernel: {kernel}"), lines
    assert proc.stderr == ""


def test_version_says_when_pure_python_is_forced() -> None:
    proc = _cli(["--version"], "yes")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[1] == "kernel: pure-Python (PREVLANE_PURE_PYTHON=yes)"
    assert proc.stderr == ""  # forced on purpose: no warning


def test_bad_pure_python_value_is_a_one_line_error() -> None:
    proc = _cli(["--version"], "maybe")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("prevlane: error: PREVLANE_PURE_PYTHON"), lines
    assert "'maybe'" in lines[0]
