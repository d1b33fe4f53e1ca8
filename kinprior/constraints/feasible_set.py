"""The feasible set, declared once: which quantity, which limit, which sides, which gate.

Every consumer reads :data:`FEASIBLE_SET`: the audit's report and its strict check
(:mod:`kinprior.feasibility.audit`, :mod:`kinprior.feasibility.strict`), both projection solvers'
constraint rows (:mod:`kinprior.constraints.rows`, read by :mod:`kinprior.projection.ipopt` and
:mod:`kinprior.projection.stencil`), the torch feasibility hinges (:mod:`kinprior.losses`) and
the feasible-by-construction consumers (:func:`guaranteed_limits`). A limit added here (or
removed) is judged, projected onto and penalised everywhere; nothing else lists the limits.

What a constraint is, and its four kinds: :mod:`kinprior.constraints.constraint`. The gate: a
gated constraint is judged only where the central speed ``|c_k|`` is at least the class's
``min_speed_for_curvature_mps`` (:func:`gate_speed_mps`, :func:`gate_of`).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

from kinprior.constraints.constraint import Constraint, ConstraintKind, FeasibleSet
from kinprior.constraints.quantities import (
    acceleration_vector,
    jerk_vector,
    lateral_acceleration,
    longitudinal_acceleration,
    velocity_vector,
)
from kinprior.core.errors import KinpriorInputError
from kinprior.core.limits import AgentLimits
from kinprior.kinematics import Differences

__all__ = [
    "FEASIBLE_SET",
    "GUARANTEED",
    "gate_of",
    "gate_speed_mps",
    "guaranteed_limits",
    "with_gate_speed",
]

#: The class limits of :class:`kinprior.core.limits.AgentLimits`, as the audit, the projection and the
#: losses judge them (``docs/feasibility.md``).
FEASIBLE_SET = FeasibleSet(
    (
        Constraint("speed", ConstraintKind.NORM, 1, "max_speed_mps", vector=velocity_vector, loss_group="velocity"),
        Constraint(
            "longitudinal_acceleration",
            ConstraintKind.INTERVAL,
            2,
            "max_longitudinal_acceleration_mps2",
            lower="max_longitudinal_deceleration_mps2",
            ratio=longitudinal_acceleration,
            implied_by="total_acceleration",
        ),
        Constraint(
            "lateral_acceleration",
            ConstraintKind.ABS,
            2,
            "max_lateral_acceleration_mps2",
            ratio=lateral_acceleration,
            implied_by="total_acceleration",
        ),
        Constraint(
            "total_acceleration", ConstraintKind.NORM, 2, "max_total_acceleration_mps2", vector=acceleration_vector
        ),
        Constraint("jerk", ConstraintKind.NORM, 3, "max_jerk_mps3", vector=jerk_vector, loss_group="jerk"),
        Constraint(
            "curvature",
            ConstraintKind.TURNING,
            2,
            "max_curvature_1pm",
            speed_power=0,
            gated=True,
            loss_group="curvature",
        ),
        Constraint(
            "yaw_rate",
            ConstraintKind.TURNING,
            2,
            "max_yaw_rate_radps",
            speed_power=1,
            gated=True,
            loss_group="curvature",
        ),
    )
)


#: What a feasible-by-construction consumer (:func:`kinprior.bounded_rollout`, the LQR tracker)
#: knows how to keep: constraint name -> the keys of :func:`guaranteed_limits` its limit fields
#: fill (upper side, then the lower side of an interval). A constraint of the set that is not
#: listed here, or that differs from :data:`FEASIBLE_SET`'s constraint of that name, is refused.
GUARANTEED: dict[str, tuple[str, ...]] = {
    "speed": ("speed",),
    "longitudinal_acceleration": ("longitudinal", "deceleration"),
    "lateral_acceleration": ("lateral",),
    "total_acceleration": ("total",),
    "jerk": ("jerk",),
    "curvature": ("curvature",),
    "yaw_rate": ("yaw_rate",),
}


def guaranteed_limits(lim: AgentLimits, feasible_set: FeasibleSet, consumer: str) -> dict[str, float]:
    """The limits a feasible-by-construction consumer must keep, read from the feasible set.

    Returns every key of :data:`GUARANTEED`'s values -> the class's limit from the constraint's
    ``upper`` / ``lower`` field, ``inf`` where the set has no such constraint (removing a
    constraint relaxes the consumer). Raises :class:`KinpriorInputError` naming ``consumer`` and
    the constraint when the set holds one it cannot guarantee.
    """
    out = {key: math.inf for keys in GUARANTEED.values() for key in keys}
    for c in feasible_set:
        if c.name not in GUARANTEED or c != FEASIBLE_SET[c.name]:
            raise KinpriorInputError(
                f"{consumer} cannot guarantee the constraint {c.name!r} of this feasible set (it keeps "
                f"{sorted(GUARANTEED)} as kinprior defines them); judge or project onto such a set instead",
                "feasible_set",
            )
        fields_ = (c.upper,) if c.lower is None else (c.upper, c.lower)
        for key, name in zip(GUARANTEED[c.name], fields_):
            out[key] = float(getattr(lim, name))
    return out


def gate_speed_mps(lim: AgentLimits) -> float:
    """The class's gate speed v_min: gated constraints (curvature, yaw rate) are judged only where
    the central speed ``|c_k| >= v_min``."""
    return float(lim.min_speed_for_curvature_mps)


def with_gate_speed(lim: AgentLimits, speed_mps: float) -> AgentLimits:
    """``lim`` with the gate speed v_min (:func:`gate_speed_mps`) replaced by ``speed_mps``."""
    return replace(lim, min_speed_for_curvature_mps=speed_mps)


def gate_of(d: Differences, lim: AgentLimits) -> Any:
    """(..., n_a) bool: where gated constraints are judged, ``|c_k| >= v_min`` (:func:`gate_speed_mps`)."""
    return d.central_speed >= lim.min_speed_for_curvature_mps
