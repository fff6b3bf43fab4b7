"""Errors on the ``prevlane`` command line: one line on stderr, exit status 2, no traceback.

``experiments.cli.main`` turns the project's errors (:class:`prevlane.errors.PrevlaneError`, which
the ``roads`` errors derive from) and ``OSError`` into ``prevlane COMMAND: error: MESSAGE``;
any other exception is a bug and keeps its traceback. Bad parameters are reported before any run
starts, so nothing is written.
"""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import pytest
from prevlane.experiments import cli


def _one_error_line(err: str, prog: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"{prog}: error: "), err
    return lines[0]


def test_lane_keeping_bad_dt_fails_before_any_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "lk"
    status = cli.main(["lane-keeping", "--dt", "5", "--no-figures", "--out", str(out)])
    assert status == 2
    line = _one_error_line(capsys.readouterr().err, "prevlane lane-keeping")
    assert "5" in line and ("dt" in line or "period" in line), line
    assert not out.exists()  # nothing ran, nothing was written


def test_seed_on_a_fixed_road_is_an_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--seed`` on a road that takes none is refused, not echoed in the header and ignored."""
    out = tmp_path / "lk"
    status = cli.main(
        [
            "lane-keeping",
            "--road",
            "s-curve",
            "--seed",
            "3",
            "--no-figures",
            "--u-max",
            "0.5",
            "--filters",
            "none",
            "--out",
            str(out),
        ]
    )
    captured = capsys.readouterr()
    assert "seed 3" not in captured.out  # the header never claims a seed that was not used
    assert status == 2
    line = _one_error_line(captured.err, "prevlane lane-keeping")
    assert "seed" in line and "3" in line, line
    assert not out.exists()


@pytest.mark.parametrize("command", ["lane-keeping", "exoskeleton"])
def test_out_that_is_a_file(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = tmp_path / "a-file"
    target.write_text("not a directory\n")
    assert cli.main([command, "--out", str(target)]) == 2
    line = _one_error_line(capsys.readouterr().err, f"prevlane {command}")
    assert "--out" in line and str(target) in line, line
    assert target.read_text() == "not a directory\n"


@pytest.mark.parametrize("command", ["lane-keeping", "exoskeleton"])
def test_out_under_a_file(command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    parent = tmp_path / "a-file"
    parent.write_text("")
    assert cli.main([command, "--out", str(parent / "results")]) == 2
    line = _one_error_line(capsys.readouterr().err, f"prevlane {command}")
    assert "--out" in line and str(parent / "results") in line, line


def test_report_csv_into_a_missing_place_fails_before_the_report(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "runs").mkdir()
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    csv = blocker / "rows.csv"
    assert cli.main(["report", str(tmp_path), "--csv", str(csv)]) == 2
    line = _one_error_line(capsys.readouterr().err, "prevlane report")
    assert "--csv" in line and str(csv) in line, line
    assert not (tmp_path / "report.md").exists()


@pytest.mark.parametrize(
    ("argv", "prog", "name"),
    [
        (["bench", "core", "--steps", "0"], "prevlane bench core", "steps"),
        (["bench", "env", "--frames", "0"], "prevlane bench env", "frames"),
        (["bench", "sweep", "--repeats", "0"], "prevlane bench sweep", "repeats"),
        (["bench", "sweep", "--dask-workers", "0"], "prevlane bench sweep", "dask_workers"),
        (["bench", "sweep", "--duration", "-1"], "prevlane bench sweep", "duration"),
    ],
)
def test_bench_counts_are_checked_first(
    argv: list[str], prog: str, name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(argv) == 2
    line = _one_error_line(capsys.readouterr().err, prog)
    assert name in line, line


# -- the central handler, on subcommands registered the documented way ---------------------------

PLUGIN = """
import argparse

from prevlane.errors import ConfigurationError
from prevlane.roads.errors import RoadParameterError


def add_parser(subparsers):
    parser = subparsers.add_parser("probe")
    parser.add_argument("what", choices=["config", "road", "oserror", "bug", "multiline"])
    parser.set_defaults(func=run)
    return parser


def run(args):
    if args.what == "config":
        raise ConfigurationError("width must be > 0, got -1")
    if args.what == "road":
        raise RoadParameterError("radius must be > 0, got 0", field="radius")
    if args.what == "oserror":
        open("/nonexistent-dir-of-prevlane-tests/file")
    if args.what == "multiline":
        raise ConfigurationError("first line\\n  second line")
    return 1 // 0
"""


@pytest.fixture
def probe(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A subcommand ``prevlane probe WHAT`` that raises, registered via COMMAND_MODULES."""
    (tmp_path / "prevlane_cli_probe.py").write_text(textwrap.dedent(PLUGIN))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(cli, "COMMAND_MODULES", [*cli.COMMAND_MODULES, "prevlane_cli_probe"])
    yield
    sys.modules.pop("prevlane_cli_probe", None)


@pytest.mark.parametrize(
    ("what", "message"),
    [
        ("config", "width must be > 0, got -1"),
        ("road", "radius must be > 0, got 0"),
        ("multiline", "first line second line"),
    ],
)
def test_project_errors_are_one_line(
    probe: None, what: str, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["probe", what]) == 2
    assert _one_error_line(capsys.readouterr().err, "prevlane probe") == (
        f"prevlane probe: error: {message}"
    )


def test_os_error_is_one_line(probe: None, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["probe", "oserror"]) == 2
    line = _one_error_line(capsys.readouterr().err, "prevlane probe")
    assert "/nonexistent-dir-of-prevlane-tests/file" in line and "No such file" in line, line


def test_a_bug_keeps_its_traceback(probe: None) -> None:
    with pytest.raises(ZeroDivisionError):
        cli.main(["probe", "bug"])
