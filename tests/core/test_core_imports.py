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

def _core_modules() -> list[str]:
    """Every module of the ``prevlane`` package outside ``prevlane.envs`` (found, not listed,
    so that a new core module is checked too)."""
    import pkgutil

    import prevlane

    names = ["prevlane"] + [
        info.name for info in pkgutil.walk_packages(prevlane.__path__, "prevlane.")
    ]
    return sorted(n for n in names if n != "prevlane.envs" and not n.startswith("prevlane.envs."))


CORE_MODULES = _core_modules()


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


#: The layers (docs/architecture.md), lowest first; a module may import only from its own layer
#: and the layers before it.
LAYERS = ("prevlane core", "roads", "controllers", "prevlane.envs", "experiments")


def _layer_modules(layer: str) -> list[str]:
    import importlib
    import pkgutil

    if layer == "prevlane core":
        return CORE_MODULES
    package = importlib.import_module(layer)
    return [layer] + [info.name for info in pkgutil.walk_packages(package.__path__, layer + ".")]


@pytest.mark.parametrize("index", range(len(LAYERS) - 1))
def test_layers_import_only_downwards(index: int) -> None:
    """Importing a layer loads none of the layers above it."""
    layer = LAYERS[index]
    result = _imported_after(_layer_modules(layer))
    above = set(LAYERS[index + 1 :])
    loaded = [m for m in result["prevlane"] if m.split(".")[:2] == ["prevlane", "envs"]]
    leaked = sorted(
        ({"prevlane.envs"} & above if loaded else set())
        | {top for top in ("roads", "controllers", "experiments") if top in above}
        & set(result["tops"])
    )
    assert leaked == [], f"{layer} imports the layer(s) above it: {leaked}"
