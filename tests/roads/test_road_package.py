"""The roads package: public API and layering (numpy/scipy only)."""

from __future__ import annotations

import subprocess
import sys

import prevlane.roads as roads


def test_public_api_is_exported():
    for name in roads.__all__:
        assert hasattr(roads, name), name
    assert {"Road", "CurvatureProfile", "make_road", "load_road", "curvature_preview"} <= set(
        roads.__all__
    )


def test_roads_does_not_import_simulation_or_gui_packages():
    code = (
        "import sys, roads; "
        "print(sorted(m for m in ('gymnasium', 'highway_env', 'pygame') "
        "if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        cwd=roads.__path__[0] + "/..",
    )
    assert out.stdout.strip() == "[]"
