"""What both projection solvers share about their bounds: the tightening :data:`BOUND_MARGIN` and
the curvature gate decided from the input (:func:`curvature_gate`)."""

from __future__ import annotations

import numpy as np

from kinprior import kinematics as K
from kinprior.constraints import gate_speed_mps
from kinprior.core.limits import AgentLimits

__all__ = ["BOUND_MARGIN", "curvature_gate"]

#: Relative tightening of every bound inside the solver.
BOUND_MARGIN = 1e-4


def curvature_gate(y: np.ndarray, h: np.ndarray | None, dt_s: float, lim: AgentLimits) -> np.ndarray:
    """(..., n_a) bool: curvature and yaw rate are constrained where the *input* moves at >= v_min
    (acceleration entries of the kinematics module with this history)."""
    return K.speed(K.trajectory_kinematics(y, dt_s, history_m=h).central_velocity_mps) >= gate_speed_mps(lim)
