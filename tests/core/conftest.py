"""Fixtures of the core tests: the two plants, defined here from docs/plants.md so that the
core tests do not depend on ``prevlane.plants``."""

from __future__ import annotations

import pytest

from prevlane import LinearSystem
from tests.core.core_oracles import EXO_A, EXO_B, EXO_BD, EXO_C, lane_matrices


@pytest.fixture(scope="session")
def exo_system() -> LinearSystem:
    """Shoulder exoskeleton joint: ``A = [[0, 1], [-2, -2]]``, ``B = Bd = [[0], [1]]``."""
    return LinearSystem(EXO_A, EXO_B, EXO_BD, EXO_C)


@pytest.fixture(scope="session")
def lane_system() -> LinearSystem:
    """Lateral bicycle model (paper IV-B, v0 = 20 m/s), ``d = v0 kappa``."""
    return LinearSystem(*lane_matrices())
