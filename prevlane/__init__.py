"""prevlane: preview control barrier functions (Prev-CBF) for safe lane keeping and beyond.

The core (this package without :mod:`prevlane.envs`) depends on numpy, scipy and osqp only:

- :class:`LinearSystem` — ``xdot = A x + B u + Bd d``, ``y = C x`` of relative degree 2;
- :class:`Preview`, :class:`PreviewGrid` — the disturbance ahead, piecewise linear;
- :class:`PreviewCBF` — the verified two-sided Prev-CBF (see :mod:`prevlane.prevcbf`);
- :class:`SampledPreviewCBF` — the same for a loop that holds each input for a control period:
  no chattering at the bound (see :mod:`prevlane.sampled`);
- :class:`StandardCBF` — the Ames et al. baseline (paper eq. 18-21);
- :class:`SafetyFilter` — Prop. 2's QP, exact for one input, OSQP otherwise, around any
  barrier that follows the :class:`Barrier` protocol.
"""

from prevlane.barrier import Barrier, BarrierEvaluation, BarrierStatus
from prevlane.classk import DEFAULT_GAMMA, LinearClassK
from prevlane.errors import (
    ClassKError,
    ConfigurationError,
    NonFiniteError,
    PreviewError,
    PreviewTooShortError,
    PrevlaneError,
    PrevlaneRuntimeError,
    RelativeDegreeError,
    ShapeError,
    UnknownKeyError,
)
from prevlane.filter import INTERVENTION_TOL, FilterResult, FilterStatus, SafetyFilter
from prevlane.prediction import BrakingPrediction, StopStatus, predict_braking
from prevlane.prevcbf import PreviewCBF
from prevlane.preview import Preview, PreviewGrid
from prevlane.sampled import SampledPreviewCBF
from prevlane.standard import StandardCBF
from prevlane.system import LinearSystem

__version__ = "0.1.0"

__all__ = [
    "DEFAULT_GAMMA",
    "INTERVENTION_TOL",
    "Barrier",
    "BarrierEvaluation",
    "BarrierStatus",
    "BrakingPrediction",
    "ClassKError",
    "ConfigurationError",
    "FilterResult",
    "FilterStatus",
    "LinearClassK",
    "LinearSystem",
    "NonFiniteError",
    "PrevlaneError",
    "PrevlaneRuntimeError",
    "Preview",
    "PreviewCBF",
    "PreviewError",
    "PreviewGrid",
    "PreviewTooShortError",
    "RelativeDegreeError",
    "SafetyFilter",
    "SampledPreviewCBF",
    "ShapeError",
    "StandardCBF",
    "StopStatus",
    "UnknownKeyError",
    "__version__",
    "predict_braking",
]
