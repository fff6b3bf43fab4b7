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

Errors: every error prevlane raises is a :class:`PrevlaneError`; bad arguments raise a
:class:`ConfigurationError` (a ``ValueError``) or one of its refinements in
:mod:`prevlane.errors` (shapes, non-finite values, unknown keys, too short a preview, ...),
trouble while running a :class:`PrevlaneRuntimeError`.
"""

from prevlane.barrier import Barrier, BarrierEvaluation, BarrierStatus
from prevlane.classk import DEFAULT_GAMMA, LinearClassK
from prevlane.errors import ConfigurationError, PrevlaneError, PrevlaneRuntimeError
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
    "ConfigurationError",
    "FilterResult",
    "FilterStatus",
    "LinearClassK",
    "LinearSystem",
    "PrevlaneError",
    "PrevlaneRuntimeError",
    "Preview",
    "PreviewCBF",
    "PreviewGrid",
    "SafetyFilter",
    "SampledPreviewCBF",
    "StandardCBF",
    "StopStatus",
    "__version__",
    "predict_braking",
]
