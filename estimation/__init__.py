"""Smooth derivatives of sampled console trajectories (layer 1 of dualtrain).

``KinematicKF`` filters online, one sample at a time; ``estimate_kinematics``
filters and smooths a whole recording.  Both use the constant-jerk model of
:mod:`estimation.model`, tuned by console noise and motion bandwidth.
"""

from .kalman import KinematicKF, KinematicState, filter_blocks
from .model import ConstantJerkModel, KinematicsConfig, constant_jerk_model
from .offline import METHODS, Kinematics, estimate_kinematics

__all__ = [
    "KinematicKF",
    "KinematicState",
    "filter_blocks",
    "KinematicsConfig",
    "ConstantJerkModel",
    "constant_jerk_model",
    "Kinematics",
    "estimate_kinematics",
    "METHODS",
]
