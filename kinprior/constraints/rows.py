"""The projection solvers' rows: each constraint of the feasible set as scalar CasADi rows
``lower <= expr <= upper``, tightened by the margin and scaled (:func:`solver_rows`).

The solvers' ``TURNING`` rows are division-free (``kappa = cross / D^(3/2)`` has derivatives
growing like ``|c|^-4`` as the speed drops; the product form is smooth) and gate-free, on
``D_f``, a smooth floor of ``D`` at the gate speed (:func:`gate_floor`: a subset of the audit's
set), each side divided by its bound times the *input's* ``D^(3/2)`` (or ``D``), so it reads
about ``|kappa| / kappa_max - 1`` at the input. The table of every kind's rows:
:mod:`kinprior.constraints.constraint`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

from kinprior import kinematics as K
from kinprior.constraints.constraint import (
    AUDIT_CURVATURE_EPS_MPS,
    SIGNED,
    Constraint,
    ConstraintKind,
    FeasibleSet,
)
from kinprior.constraints.feasible_set import FEASIBLE_SET
from kinprior.core.limits import AgentLimits
from kinprior.kinematics import Differences

__all__ = [
    "GATE_FLOOR_SMOOTHING",
    "SolverRow",
    "gate_floor",
    "norm_row",
    "signed_row",
    "solver_rows",
    "turning_rows",
]


@dataclass(frozen=True)
class SolverRow:
    """One scalar constraint row ``lower <= expr <= upper`` of a projection solver.

    Attributes:
        constraint: the name of the constraint it comes from.
        expr: the CasADi expression (column, one entry per difference of the constraint's order).
        order: difference order of its entries.
        lower, upper: bounds (``-inf`` / ``inf``: none), already tightened by the margin.
        scale: the row's scale: ``expr * scale`` is the quantity in its own unit (``|e|^2`` for
            norms, the value of a scalar); a ratio row's ``s``; a turning row's bound ``u``
            (:func:`kinprior.projection.stencil.stencil_quantities` reads the values back).
        gated: switched off where the input's central speed is below the gate.
        side: ``+1`` left / upper side, ``-1`` right (``TURNING`` rows come in pairs).
    """

    constraint: str
    expr: Any
    order: int
    lower: float
    upper: float
    scale: float
    gated: bool
    side: int = 1


#: ``delta / v_min^2`` of :func:`gate_floor`: the width of the floor's bend.
GATE_FLOOR_SMOOTHING = 0.01


def gate_floor(den: Any, floor: float, sqrt: Callable[[Any], Any]) -> Any:
    """A smooth maximum from below, ``D_f = (D + f + sqrt((D - f)^2 + delta^2) - delta) / 2`` with
    ``f = v_min^2`` and ``delta = GATE_FLOOR_SMOOTHING f``: ``max(D, f) - delta / 2 <= D_f <= max(D, f)``.

    The turning rows use ``D_f`` for ``D`` on every step, with no gate decided from the input:

    * where the output moves at ``|c| >= v_min`` (the audit judges curvature there), ``D_f <= D``, so
      ``cross <= kappa_max D_f^(3/2)`` implies the audit's ``|kappa| <= kappa_max``: the solvers' set
      is inside the audit's, tighter by at most ``delta / (2 D)`` relative in ``D`` (0.5 % at the
      gate speed);
    * below ``v_min`` (not judged) it still bounds ``cross`` by about ``kappa_max v_min^3``, a slab
      around standstill instead of the cusp ``cross <= kappa_max |c|^3``, where both solvers
      stalled (a parked car's jitter, braking to a stop).

    The yaw-rate rows also replace ``|c|`` by ``sqrt(D_f)`` (``cross <= omega_max D_f``): the same
    argument, and no ``|c|`` whose derivative is 0/0 at standstill.
    """
    if floor <= 0:
        return den
    delta = GATE_FLOOR_SMOOTHING * floor
    return (den + floor + sqrt((den - floor) * (den - floor) + delta * delta) - delta) * 0.5


def _finite_or_one(x: float) -> float:
    """The scale of a disabled (infinite or zero) bound."""
    return x if math.isfinite(x) and x > 0 else 1.0


def solver_rows(
    d: Differences, R: Any, lim: AgentLimits, margin: float, style: str, feasible_set: FeasibleSet = FEASIBLE_SET
) -> list[SolverRow]:
    """The constraint rows of a projection solver, on CasADi differences.

    Args:
        d: differences of CasADi symbols (``d.xp`` the CasADi backend).
        R: CasADi symbol(s) of the input's ``D^(3/2)`` at the acceleration entries (the scale of
            the division-free turning rows, see :func:`kinprior.projection.stencil.curvature_reference`).
        lim: the class limits.
        margin: relative tightening of every bound (``m = 1 - margin``).
        style: ``"ipm"`` scales every row to O(1) (``|e|^2 / u^2 <= m^2``, ``x / max(l, u)``);
            ``"ipopt"`` keeps the earlier IPOPT scaling (``|e|^2 / (2u) <= (u m)^2 / (2u)``,
            accelerations in m/s^2). The sets are the same.
        feasible_set: the set to build.

    Returns:
        Rows in the set's order; a ``TURNING`` constraint gives two (left, right).
    """
    if style not in ("ipm", "ipopt"):
        raise ValueError(f"style must be 'ipm' or 'ipopt', got {style!r}")
    m = 1.0 - margin
    rows: list[SolverRow] = []
    for c in feasible_set:
        if c.kind == ConstraintKind.NORM:
            rows.append(norm_row(c, d, lim, m, style))
        elif c.kind in SIGNED:
            row = signed_row(c, d, lim, m, style, feasible_set)
            if row is not None:
                rows.append(row)
        else:
            rows.extend(turning_rows(c, d, R, lim, m))
    return rows


def norm_row(c: Constraint, d: Differences, lim: AgentLimits, m: float, style: str) -> SolverRow:
    """A ``NORM`` constraint's row ``|e|^2 / s <= (u m)^2 / s``, ``s = u^2`` (``"ipm"``) or ``2u``."""
    u = c.upper_limit(lim)
    ex, ey = c.vector(d)
    sq = ex * ex + ey * ey
    s = _finite_or_one(u) ** 2 if style == "ipm" else 2.0 * _finite_or_one(u)
    hi = (u * m) ** 2 / s if math.isfinite(u) else math.inf
    return SolverRow(c.name, sq / s, c.order, -math.inf, hi, s, c.gated)


def signed_row(
    c: Constraint, d: Differences, lim: AgentLimits, m: float, style: str, feasible_set: FeasibleSet
) -> SolverRow | None:
    """An ``ABS`` / ``INTERVAL`` constraint's row ``-l m / s <= x / s <= u m / s``, ``s = max(l, u)``
    (``"ipm"``) or 1; None where the interior point drops both sides (implied by a norm)."""
    inf = math.inf
    u, lo = c.upper_limit(lim), c.lower_limit(lim)
    if style == "ipm" and c.implied_by and c.implied_by in feasible_set.names:
        # |x| <= |e| for the norm it is implied by: a side whose bound is at least the
        # norm's bound can never bind. The interior point drops it (near standstill its
        # derivatives grow like 1/|c| and a parked car's jitter stalled the solver);
        # IPOPT keeps it (on the bench's hard hand-offs it converged more often with it)
        cap = feasible_set[c.implied_by].upper_limit(lim)
        u, lo = (inf if u >= cap else u), (inf if lo >= cap else lo)
        if not (math.isfinite(u) or math.isfinite(lo)):
            return None
    x = c.value(d)
    s = _finite_or_one(max(u if math.isfinite(u) else 0.0, lo if math.isfinite(lo) else 0.0)) if style == "ipm" else 1.0
    return SolverRow(
        c.name,
        x / s,
        c.order,
        -lo * m / s if math.isfinite(lo) else -inf,
        u * m / s if math.isfinite(u) else inf,
        s,
        c.gated,
    )


def turning_rows(c: Constraint, d: Differences, R: Any, lim: AgentLimits, m: float) -> list[SolverRow]:
    """A ``TURNING`` constraint's two rows, division-free and gate-free (:func:`gate_floor`):
    ``(+-cross - u m D_f^((3 - p)/2)) / (u R^((3 - p)/3)) <= 0``; none where it is never judged or
    unbounded."""
    import casadi as ca

    u = c.upper_limit(lim)
    v = lim.min_speed_for_curvature_mps
    if not math.isfinite(v) or not math.isfinite(u):
        return []  # never judged, or unbounded
    cross, den = K.curvature_terms(d.cx, d.cy, d.ax, d.ay, AUDIT_CURVATURE_EPS_MPS)
    den = gate_floor(den, v * v, ca.sqrt)
    unit = u if u > 0 else 1.0  # a zero bound: no turning at all
    if c.speed_power == 0:  # +-cross <= u m D_f^(3/2), scaled by u R
        rhs, ref = u * m * den * ca.sqrt(den), unit * R
    elif c.speed_power == 1:  # +-cross <= u m D_f (|c| replaced by sqrt(D_f)), scaled by u R^(2/3)
        rhs, ref = u * m * den, unit * R ** (2.0 / 3.0)
    else:
        raise ValueError(f"constraint {c.name!r}: speed_power must be 0 or 1 for the solvers")
    return [
        SolverRow(c.name, (cross - rhs) / ref, c.order, -math.inf, 0.0, u, False, +1),
        SolverRow(c.name, (-cross - rhs) / ref, c.order, -math.inf, 0.0, u, False, -1),
    ]
