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

#: The layers (docs/architecture.md), lowest first; a module may import only from its own layer
#: and the layers before it. All but the core are subpackages of prevlane.
LAYERS = (
    "prevlane core",
    "prevlane.roads",
    "prevlane.controllers",
    "prevlane.envs",
    "prevlane.experiments",
)


def _layer_of(module: str) -> str:
    parts = module.split(".")
    return ".".join(parts[:2]) if len(parts) > 1 and ".".join(parts[:2]) in LAYERS else LAYERS[0]


def _core_modules() -> list[str]:
    """Every module of the ``prevlane`` core (found, not listed, so that a new core module is
    checked too)."""
    import pkgutil

    import prevlane

    names = ["prevlane"] + [
        info.name for info in pkgutil.walk_packages(prevlane.__path__, "prevlane.")
    ]
    return sorted(n for n in names if _layer_of(n) == LAYERS[0])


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
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=env,
        cwd=REPO,
        timeout=120,
    )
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


def _layer_modules(layer: str) -> list[str]:
    import importlib
    import pkgutil

    if layer == LAYERS[0]:
        return CORE_MODULES
    package = importlib.import_module(layer)
    return [layer] + [info.name for info in pkgutil.walk_packages(package.__path__, layer + ".")]


@pytest.mark.parametrize("index", range(len(LAYERS) - 1))
def test_layers_import_only_downwards(index: int) -> None:
    """Importing a layer loads none of the layers above it."""
    layer = LAYERS[index]
    result = _imported_after(_layer_modules(layer))
    leaked = sorted({_layer_of(m) for m in result["prevlane"]} & set(LAYERS[index + 1 :]))
    assert leaked == [], f"{layer} imports the layer(s) above it: {leaked}"
