"""The README stays true: its Python examples run, and CI runs exactly its test command."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
BLOCKS = re.findall(r"```python\n(.*?)```", README, flags=re.S)


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_python_examples_run(index, capsys):
    exec(compile(BLOCKS[index], f"README.md[python block {index}]", "exec"), {})
    assert capsys.readouterr().out.strip()  # every example prints its result


def test_ci_runs_the_readme_test_command():
    commands = re.findall(r"```sh\n(.*?)```", README, flags=re.S)
    test_command = next(c.strip() for c in commands if "pytest" in c)
    ci = (ROOT / ".ci" / "run").read_text()
    assert test_command in ci.splitlines()


def test_readme_commands_exist():
    from prevlane.experiments.cli import build_parser

    choices = build_parser()._subparsers._group_actions[0].choices
    code = re.findall(r"```sh\n(.*?)```", README, flags=re.S) + re.findall(r"`([^`\n]+)`", README)
    names = {n for snippet in code for n in re.findall(r"prevlane ([a-z][a-z-]+)", snippet)}
    assert {"lane-keeping", "render", "exoskeleton", "sweep", "report", "bench"} <= names
    for name in names:
        assert name in choices, name
