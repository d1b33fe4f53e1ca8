"""kinprior: tracked positions in, physics out.

Smoothed kinematics and the SIPTraj physics descriptor from any tracker's output, on one set of
kinematic definitions (:mod:`kinprior.kinematics`) that runs on numpy, torch and CasADi; the
feasibility audit and the projection onto the feasible set (:mod:`kinprior.feasibility`); motion
models and an LQR tracker (:mod:`kinprior.dynamics`); torch losses (:mod:`kinprior.losses`).

Rooms:

| subpackage | what |
| --- | --- |
| :mod:`kinprior.kinematics` | the definitions and their array backends |
| :mod:`kinprior.smoothing` | Kalman / RTS smoothing, noise fitting, the physics descriptor |
| :mod:`kinprior.dynamics` | bicycle / unicycle / CV / CA / CTRV / CTRA rollouts, LQR tracker |
| :mod:`kinprior.feasibility` | the feasible set, audit, tolerance, projection (interior point, IPOPT) |
| :mod:`kinprior.io` | tracker tables, AV2, Argoverse 1, KITTI readers; prediction files |

Importing kinprior does not import torch or CasADi: :func:`project` (CasADi) and
:func:`physics_losses` and :func:`bounded_rollout` (torch) are loaded on first use.
"""

from kinprior.core.errors import KinpriorInputError
from kinprior.core.limits import (
    AGENT_CLASSES,
    AgentLimits,
    canonical_class,
    comfort_limits,
    default_limits,
    load_limits_toml,
)
from kinprior.core.tracks import Track
from kinprior.feasibility.audit import AuditReport, audit, is_feasible
from kinprior.kinematics import TrajectoryKinematics, trajectory_kinematics
from kinprior.smoothing import DEFAULT_NOISE, SmoothedTrack, SmootherNoise, fit_noise, smooth_tracks
from kinprior.smoothing.descriptor import PhysicsDescriptor, physics_descriptor

__version__ = "0.1.0"

#: Public names loaded on first use (their modules import CasADi or torch): name -> module.
_LAZY = {
    "project": "kinprior.projection.project",
    "ProjectionResult": "kinprior.projection.result",
    "physics_losses": "kinprior.losses",
    "PhysicsLosses": "kinprior.losses",
    "bounded_rollout": "kinprior.dynamics.rollout",
    "track_rollout": "kinprior.dynamics.rollout",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'kinprior' has no attribute {name!r}")


__all__ = [
    "AGENT_CLASSES",
    "AgentLimits",
    "AuditReport",
    "DEFAULT_NOISE",
    "KinpriorInputError",
    "PhysicsDescriptor",
    "PhysicsLosses",
    "ProjectionResult",
    "SmoothedTrack",
    "SmootherNoise",
    "Track",
    "TrajectoryKinematics",
    "audit",
    "bounded_rollout",
    "track_rollout",
    "canonical_class",
    "comfort_limits",
    "default_limits",
    "fit_noise",
    "is_feasible",
    "load_limits_toml",
    "physics_descriptor",
    "physics_losses",
    "project",
    "smooth_tracks",
    "trajectory_kinematics",
]
