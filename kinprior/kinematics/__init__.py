"""Kinematic definitions, written once for numpy arrays, torch tensors and CasADi symbols.

* :mod:`kinprior.kinematics.definitions`: the finite differences, speed, heading, longitudinal /
  lateral components, curvature and yaw rate, and :func:`trajectory_kinematics` over a whole
  trajectory (equations in ``docs/kinematics.md``).
* :mod:`kinprior.kinematics.backend`: the small array shim that lets one body run on all three.
"""

from kinprior.kinematics.backend import Backend, backend_of, prepend_history
from kinprior.kinematics.definitions import (
    CURVATURE_EPS_MPS,
    DIRECTION_EPS_MPS,
    Differences,
    TrajectoryKinematics,
    central_average,
    cross_components,
    curvature,
    curvature_components,
    curvature_terms,
    difference,
    differences,
    dot_components,
    heading,
    kinematics_of,
    longitudinal_lateral,
    longitudinal_lateral_components,
    speed,
    speed_components,
    state_prefix,
    trajectory_differences,
    trajectory_kinematics,
    yaw_rate,
)

__all__ = [
    "Backend",
    "CURVATURE_EPS_MPS",
    "DIRECTION_EPS_MPS",
    "TrajectoryKinematics",
    "backend_of",
    "central_average",
    "curvature",
    "cross_components",
    "curvature_components",
    "dot_components",
    "curvature_terms",
    "Differences",
    "difference",
    "differences",
    "heading",
    "kinematics_of",
    "longitudinal_lateral",
    "longitudinal_lateral_components",
    "prepend_history",
    "speed",
    "speed_components",
    "state_prefix",
    "trajectory_differences",
    "trajectory_kinematics",
    "yaw_rate",
]
