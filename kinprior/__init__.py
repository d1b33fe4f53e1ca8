"""kinprior: tracked positions in, physics out.

Smoothed kinematics and the SIPTraj physics descriptor from any tracker's output, on one set of
kinematic definitions (:mod:`kinprior.kinematics`) that runs on numpy, torch and CasADi.
Importing kinprior does not import torch or CasADi.
"""

from kinprior.descriptor import PhysicsDescriptor, physics_descriptor
from kinprior.errors import KinpriorInputError
from kinprior.kinematics import TrajectoryKinematics, trajectory_kinematics
from kinprior.limits import AGENT_CLASSES, AgentLimits, canonical_class, comfort_limits, default_limits, load_limits_toml
from kinprior.smoothing import DEFAULT_NOISE, SmoothedTrack, SmootherNoise, fit_noise, smooth_tracks
from kinprior.tracks import Track

__version__ = "0.1.0"

__all__ = [
    "AGENT_CLASSES",
    "AgentLimits",
    "DEFAULT_NOISE",
    "KinpriorInputError",
    "PhysicsDescriptor",
    "SmoothedTrack",
    "SmootherNoise",
    "Track",
    "TrajectoryKinematics",
    "canonical_class",
    "comfort_limits",
    "default_limits",
    "fit_noise",
    "load_limits_toml",
    "physics_descriptor",
    "smooth_tracks",
    "trajectory_kinematics",
]
