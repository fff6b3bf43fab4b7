"""Fixtures of the core tests: the two plants, defined here from docs/plants.md so that the
core tests do not depend on ``prevlane.plants``."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

# The shared oracles live next to this file (tests/core is not a package); make them importable
# whatever pytest's import mode is.
sys.path.insert(0, str(Path(__file__).resolve().parent))

from core_oracles import EXO_A, EXO_B, EXO_BD, EXO_C, lane_matrices  # noqa: E402

from prevlane import LinearSystem  # noqa: E402


@pytest.fixture(scope="session")
def exo_system() -> LinearSystem:
    """Shoulder exoskeleton joint: ``A = [[0, 1], [-2, -2]]``, ``B = Bd = [[0], [1]]``."""
    return LinearSystem(EXO_A, EXO_B, EXO_BD, EXO_C)


@pytest.fixture(scope="session")
def lane_system() -> LinearSystem:
    """Lateral bicycle model (paper IV-B, v0 = 20 m/s), ``d = v0 kappa``."""
    return LinearSystem(*lane_matrices())
