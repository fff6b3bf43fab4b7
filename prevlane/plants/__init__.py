"""The paper's two plants: the lateral bicycle model (IV-B) and the shoulder exoskeleton (IV-A).

Use the modules for the per-plant ``statespace`` functions::

    from prevlane.plants import bicycle, exoskeleton
    sys = bicycle.statespace(bicycle.BicycleParams(v0=25.0))
"""

from prevlane.plants import bicycle, exoskeleton
from prevlane.plants.bicycle import BicycleParams, LateralState, lateral_system
from prevlane.plants.exoskeleton import (
    ExoskeletonParams,
    JointState,
    interaction_torque,
    joint_system,
    standard_cbf_a_max,
)

__all__ = [
    "BicycleParams",
    "ExoskeletonParams",
    "JointState",
    "LateralState",
    "bicycle",
    "exoskeleton",
    "interaction_torque",
    "joint_system",
    "lateral_system",
    "standard_cbf_a_max",
]
