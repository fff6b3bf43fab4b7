"""The Prev-CBF core imports neither gymnasium, highway-env nor pygame (docs/architecture.md).

Each check runs in a fresh interpreter (``python -c``) so that modules imported by other tests
cannot mask or fake the result.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
FORBIDDEN = ("gymnasium", "highway_env", "pygame")

CORE_MODULES = [
    "prevlane",
    "prevlane.errors",
    "prevlane.system",
    "prevlane.preview",
    "prevlane.classk",
    "prevlane.prediction",
    "prevlane.barrier",
    "prevlane.prevcbf",
    "prevlane.standard",
    "prevlane.qp",
    "prevlane.filter",
]


def _imported_after(modules: list[str]) -> dict[str, list[str]]:
    code = (
        "import importlib, json, sys\n"
        f"for name in {modules!r}:\n"
        "    importlib.import_module(name)\n"
        "tops = sorted({m.split('.')[0] for m in sys.modules})\n"
        "print(json.dumps({'tops': tops, 'prevlane': sorted(m for m in sys.modules "
        "if m.startswith('prevlane'))}))\n"
    )
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=REPO,
        timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_core_does_not_import_gui_or_gym_packages() -> None:
    result = _imported_after(CORE_MODULES)
    leaked = [name for name in FORBIDDEN if name in result["tops"]]
    assert leaked == [], f"the core imported {leaked}"
    assert "prevlane.envs" not in result["prevlane"]
    assert "numpy" in result["tops"] and "osqp" in result["tops"]  # the check itself works


@pytest.mark.parametrize("module", ["prevlane.plants.bicycle", "prevlane.plants.exoskeleton"])
def test_plants_do_not_import_gui_or_gym_packages(module: str) -> None:
    result = _imported_after(["prevlane", module])
    assert [name for name in FORBIDDEN if name in result["tops"]] == []
