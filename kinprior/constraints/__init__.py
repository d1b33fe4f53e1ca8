"""The feasible set, declared once: every kinematic limit as a :class:`Constraint` (quantity, limit
field of :class:`kinprior.core.limits.AgentLimits`, sides, difference order, speed gate).

The audit, the strict check, the losses, both projection solvers, the bounded rollout and the LQR
tracker read it (:data:`FEASIBLE_SET`); no other room spells a limit.

* :mod:`kinprior.constraints.constraint`: :class:`Constraint`, its :class:`ConstraintKind`, and
  :class:`FeasibleSet`, an ordered set of them;
* :mod:`kinprior.constraints.quantities`: the values the constraints bound, from the differences;
* :mod:`kinprior.constraints.feasible_set`: :data:`FEASIBLE_SET`, the gate, the limits a
  feasible-by-construction consumer keeps;
* :mod:`kinprior.constraints.rows`: the projection solvers' rows;
* :mod:`kinprior.constraints.verdict`: the strict verdict on validated arrays (the fast path of
  :func:`kinprior.feasibility.strict.is_feasible`).
"""

from kinprior.constraints.constraint import (
    AUDIT_CURVATURE_EPS_MPS,
    KINDS,
    ORDER_NAMES,
    SIGNED,
    Constraint,
    ConstraintKind,
    FeasibleSet,
)
from kinprior.constraints.feasible_set import (
    FEASIBLE_SET,
    GUARANTEED,
    gate_of,
    gate_speed_mps,
    guaranteed_limits,
    with_gate_speed,
)
from kinprior.constraints.quantities import (
    acceleration_vector,
    jerk_vector,
    lateral_acceleration,
    longitudinal_acceleration,
    velocity_vector,
)
from kinprior.constraints.rows import GATE_FLOOR_SMOOTHING, SolverRow, gate_floor, solver_rows
from kinprior.constraints.verdict import PAD, strict_check, strict_verdict

__all__ = [
    "AUDIT_CURVATURE_EPS_MPS",
    "Constraint",
    "ConstraintKind",
    "FEASIBLE_SET",
    "FeasibleSet",
    "GATE_FLOOR_SMOOTHING",
    "GUARANTEED",
    "KINDS",
    "ORDER_NAMES",
    "PAD",
    "SIGNED",
    "SolverRow",
    "acceleration_vector",
    "gate_floor",
    "gate_of",
    "gate_speed_mps",
    "guaranteed_limits",
    "jerk_vector",
    "lateral_acceleration",
    "longitudinal_acceleration",
    "solver_rows",
    "strict_check",
    "strict_verdict",
    "velocity_vector",
    "with_gate_speed",
]
