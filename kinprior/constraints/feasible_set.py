"""The feasible set, declared once: which quantity, which limit, which sides, which gate.

Every consumer reads :data:`FEASIBLE_SET`: the audit's report and its strict check
(:mod:`kinprior.feasibility.audit`), both projection solvers' constraint rows
(:mod:`kinprior.projection.project`, :mod:`kinprior.projection.ipm`) and the torch
feasibility hinges (:mod:`kinprior.losses`). A limit added here (or removed) is judged, projected
onto and penalised everywhere; nothing else lists the limits.

Notation:
    ``...``: batch shape; n: entries of the quantity's difference order (``n_v``, ``n_a``, ``n_j``
    of :class:`kinprior.kinematics.TrajectoryKinematics`).

Each :class:`Constraint` is a value computed from the trajectory's :class:`kinprior.kinematics.Differences`
with :mod:`kinprior.kinematics` (numpy, torch or CasADi alike) and one of four forms:

| kind | judged | value | solver row(s) |
| --- | --- | --- | --- |
| ``"norm"`` | ``|e| <= u`` | ``|e|`` of a difference vector ``e`` | ``|e|^2 / s <= (u m)^2 / s`` |
| ``"abs"`` | ``|x| <= u`` | a signed scalar | ``-u m / s <= x / s <= u m / s`` |
| ``"interval"`` | ``-l <= x <= u`` | a signed scalar | ``-l m / s <= x / s <= u m / s`` |
| ``"turning"`` | ``|x| <= u`` gated | ``cross(c, a) |c|^p / D^(3/2)`` | ``+-cross <= u m D_f^((3 - p)/2)``, 2 rows |

with ``u``, ``l`` fields of :class:`kinprior.core.limits.AgentLimits`, ``m = 1 - margin`` the solvers'
tightening, ``s`` the row's scale (see :func:`solver_rows`) and ``D = |c|^2 + eps^2`` with the
audit's regulariser :data:`AUDIT_CURVATURE_EPS_MPS`. A gated constraint is judged only where the
central speed ``|c_k|`` is at least ``min_speed_for_curvature_mps``; the solvers' ``turning`` rows are
division-free (``kappa = cross / D^(3/2)`` has derivatives growing like ``|c|^-4`` as the speed
drops; the product form is smooth) and gate-free, on ``D_f``, a smooth floor of ``D`` at the gate
speed (:func:`gate_floor`: a subset of the audit's set), each side divided by its bound times the
*input's* ``D^(3/2)`` (or ``D``), so it reads about ``|kappa| / kappa_max - 1`` at the input.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

from kinprior import kinematics as K
from kinprior.core.errors import KinpriorInputError
from kinprior.core.limits import AgentLimits
from kinprior.kinematics import Differences

__all__ = [
    "AUDIT_CURVATURE_EPS_MPS",
    "Constraint",
    "FEASIBLE_SET",
    "FeasibleSet",
    "SolverRow",
    "GUARANTEED",
    "gate_floor",
    "gate_of",
    "gate_speed_mps",
    "guaranteed_limits",
    "solver_rows",
]

#: Curvature regulariser of the feasible set. Curvature is judged only above ``v_min`` (>= 0.5
#: m/s by default), where 1e-3 m/s changes it by < 1e-5 relative; it only keeps 0/0 out at standstill.
AUDIT_CURVATURE_EPS_MPS = 1e-3

KINDS = ("norm", "abs", "interval", "turning")
#: Difference order -> the name of its entries.
ORDER_NAMES = {1: "velocity", 2: "acceleration", 3: "jerk"}


def velocity_vector(d: Differences) -> tuple[Any, Any]:
    """``v_k`` components (n_v)."""
    return d.vx, d.vy


def acceleration_vector(d: Differences) -> tuple[Any, Any]:
    """``a_k`` components (n_a)."""
    return d.ax, d.ay


def jerk_vector(d: Differences) -> tuple[Any, Any]:
    """``j_k`` components (n_j)."""
    return d.jx, d.jy


def _direction_norm(d: Differences) -> Any:
    """``sqrt(|c_k|^2 + eps^2)``, the lon / lat split's denominator (``DIRECTION_EPS_MPS``)."""
    return d.xp.sqrt(d.central_speed_sq + K.DIRECTION_EPS_MPS**2)


def longitudinal_acceleration(d: Differences) -> tuple[Any, Any]:
    """``a_k . c_k / |c_k|`` (n_a), m/s^2, as (numerator, denominator) (the definition of
    :func:`kinprior.kinematics.longitudinal_lateral_components`)."""
    return d.dot, _direction_norm(d)


def lateral_acceleration(d: Differences) -> tuple[Any, Any]:
    """``cross(c_k, a_k) / |c_k|`` (n_a), m/s^2, positive to the left, as (numerator, denominator)."""
    return d.cross, _direction_norm(d)


@dataclass(frozen=True)
class Constraint:
    """One limit of the feasible set.

    Attributes:
        name: the quantity's name in the audit report (``"speed"``, ``"jerk"``, ...).
        kind: ``"norm"``, ``"abs"``, ``"interval"`` or ``"turning"`` (module table).
        order: difference order of its entries: 1 velocity, 2 acceleration, 3 jerk.
        upper: the :class:`AgentLimits` field bounding ``|value|`` (or the value from above).
        lower: for ``"interval"``, the field bounding ``-value`` (a deceleration).
        vector: for ``"norm"``, the difference vector's components from the differences.
        scalar: for ``"abs"`` / ``"interval"``, the signed value from the differences; or
        ratio: instead of ``scalar``, the value as ``(numerator, denominator > 0)``.
        implied_by: the name of a ``norm`` constraint with ``|value| <= |e|`` everywhere (the
            longitudinal and lateral parts of the acceleration, by ``total_acceleration``): the
            interior point drops a side whose bound is at least that norm's bound (it cannot bind).
        speed_power: for ``"turning"``, ``p`` in ``cross |c|^p / D^(3/2)``: 0 curvature (1/m),
            1 yaw rate (rad/s).
        gated: judged only where ``|c_k| >= min_speed_for_curvature_mps`` (order 2 only).
        loss_group: the :class:`kinprior.losses.PhysicsLosses` feasibility term it feeds
            (``"velocity"``, ``"acceleration"``, ``"jerk"``, ``"curvature"``).
    """

    name: str
    kind: str
    order: int
    upper: str
    lower: str | None = None
    vector: Callable[[Differences], tuple[Any, Any]] | None = None
    scalar: Callable[[Differences], Any] | None = None
    ratio: Callable[[Differences], tuple[Any, Any]] | None = None
    implied_by: str | None = None
    speed_power: int = 0
    gated: bool = False
    loss_group: str = "acceleration"

    def __post_init__(self) -> None:
        limit_fields = set(AgentLimits.__dataclass_fields__)
        if self.kind not in KINDS:
            raise KinpriorInputError(
                f"constraint {self.name!r}: kind must be one of {KINDS}, got {self.kind!r}", "kind"
            )
        if self.order not in ORDER_NAMES:
            raise KinpriorInputError(f"constraint {self.name!r}: order must be 1, 2 or 3, got {self.order!r}", "order")
        for side in (self.upper, self.lower):
            if side is not None and side not in limit_fields:
                raise KinpriorInputError(f"constraint {self.name!r}: {side!r} is not a field of AgentLimits", "upper")
        if (self.kind == "interval") != (self.lower is not None):
            raise KinpriorInputError(
                f"constraint {self.name!r}: a lower limit field goes with kind 'interval' only", "lower"
            )
        if (self.kind == "norm") != (self.vector is not None):
            raise KinpriorInputError(f"constraint {self.name!r}: kind 'norm' needs `vector` (and only it)", "vector")
        if (self.kind in ("abs", "interval")) != ((self.scalar is not None) ^ (self.ratio is not None)):
            raise KinpriorInputError(
                f"constraint {self.name!r}: kinds 'abs' / 'interval' need one of `scalar`, `ratio`", "scalar"
            )
        if (self.kind == "turning" or self.gated) and self.order != 2:
            raise KinpriorInputError(f"constraint {self.name!r}: turning and gated constraints are of order 2", "order")

    # -- values ---------------------------------------------------------------------------------
    def value(self, d: Differences, speed_floor_mps: float = 0.0) -> Any:
        """(..., n) the signed value the audit reports (``|e|`` for a norm).

        ``speed_floor_mps``: for ``turning``, ``D = max(|c|^2 + eps^2, floor^2)``. With the gate
        speed as the floor the value is unchanged wherever the constraint is judged (``|c| >=
        v_min`` there) and its derivatives stay bounded by ``v_min^-3`` elsewhere (the losses)."""
        xp = d.xp
        if self.kind == "norm":
            return K.speed_components(*self.vector(d), xp)
        if self.kind == "turning":
            den = d.central_speed_sq + AUDIT_CURVATURE_EPS_MPS**2  # D = |c|^2 + eps^2
            if speed_floor_mps > 0:
                f = speed_floor_mps * speed_floor_mps
                den = (den + f + abs(den - f)) * 0.5  # max(D, floor^2) on any backend
            kappa = d.cross / (den * xp.sqrt(den))  # kappa = cross(c, a) / D^(3/2)
            return kappa * d.central_speed**self.speed_power if self.speed_power else kappa
        if self.ratio is not None:
            num, den = self.ratio(d)
            return num / den
        return self.scalar(d)

    def upper_limit(self, lim: AgentLimits) -> float:
        """The bound of ``|value|`` (or of ``value`` from above)."""
        return float(getattr(lim, self.upper))

    def lower_limit(self, lim: AgentLimits) -> float:
        """The bound of ``-value`` (``interval``), else the same as :meth:`upper_limit`."""
        return float(getattr(lim, self.lower)) if self.lower else self.upper_limit(lim)

    def excess(self, value: Any, lim: AgentLimits, relu: Callable[[Any], Any]) -> Any:
        """``max(|value| - u, 0)``, or ``max(value - u, -value - l, 0)`` for ``interval``; any
        backend, with ``relu`` its ``max(., 0)``. An infinite bound gives 0."""
        u = self.upper_limit(lim)
        if self.kind == "interval":
            lo = self.lower_limit(lim)
            out = 0.0 * value
            if math.isfinite(u):
                out = out + relu(value - u)
            if math.isfinite(lo):
                out = out + relu(-value - lo)
            return out
        if not math.isfinite(u):
            return 0.0 * value
        magnitude = value if self.kind == "norm" else abs(value)
        return relu(magnitude - u)

    def limit_of(self, value: Any, lim: AgentLimits) -> Any:
        """(..., n) numpy: the bound that applies to each value (its side, for ``interval``)."""
        import numpy as np

        if self.kind == "interval":
            return np.where(value >= 0, self.upper_limit(lim), self.lower_limit(lim))
        return np.full(np.shape(value), self.upper_limit(lim))

    def holds(self, value: Any, lim: AgentLimits) -> Any:
        """(..., n) bool: the value is within its bound(s) (gating not applied)."""
        u = self.upper_limit(lim)
        if self.kind == "interval":
            return (value <= u) & (-value <= self.lower_limit(lim))
        return (value if self.kind == "norm" else abs(value)) <= u

    @property
    def time_power(self) -> int:
        """``q`` with the value scaling as ``dt^-q`` when the positions are kept and the sampling
        interval changes: the order for a difference vector or a ratio of them (``a . c / |c|``
        is an acceleration), ``p`` for ``turning`` (curvature 0, yaw rate 1)."""
        return self.speed_power if self.kind == "turning" else self.order

    def strict_holds(
        self, d: Differences, lim: AgentLimits, dt_s: float, feasible_set: "FeasibleSet | None" = None
    ) -> Any:
        """(..., n) bool, or None where the constraint cannot bind: :meth:`holds` of :meth:`value`
        in per-step units and without divisions (nor square roots for norms), for the strict
        check's speed. ``d`` are differences taken with ``dt = 1`` (per step: ``v dt``, ``a dt^2``,
        ``j dt^3``); each bound is multiplied by ``dt^q`` (:attr:`time_power`) and the curvature
        regulariser by ``dt``. Equal in exact arithmetic; in floating point the two can differ
        within a few ulps of a bound. Gating not applied.

        * ``norm``: ``e_x^2 + e_y^2 <= (u dt^q)^2``;
        * ratio ``num / den`` (``den > 0``): ``num <= u dt^q den`` and ``-num <= l dt^q den``; None
          when ``implied_by`` names a norm of ``feasible_set`` whose bound is at most both
          (``|num / den| <= |e|`` then). The ratios' own regulariser (1e-6 m/s) stays unscaled:
          below 1e-5 m/s, where it matters, the acceleration is far from any bound;
        * ``turning``: ``|cross| |c|^p <= u dt^q D^(3/2)``, ``D = |c|^2 + (eps dt)^2``;
        * a ``scalar``: ``|x| <= u dt^q`` (or both sides), taken to scale as ``dt^-order``.

        An infinite bound gives None.
        """
        u, lo = self.upper_limit(lim), self.lower_limit(lim)
        if not (math.isfinite(u) or math.isfinite(lo)):
            return None
        if feasible_set is not None and self.implied_by in feasible_set.names:
            cap = feasible_set[self.implied_by].upper_limit(lim)
            if u >= cap and lo >= cap:
                return None
        scale = dt_s**self.time_power
        u, lo = u * scale, lo * scale
        if self.kind == "norm":
            ex, ey = self.vector(d)
            return ex * ex + ey * ey <= u * u
        if self.kind == "turning":
            eps2 = (AUDIT_CURVATURE_EPS_MPS * dt_s) ** 2

            def den32() -> Any:  # D^(3/2), shared by curvature and yaw rate
                den = d.central_speed_sq + eps2
                return den * d.xp.sqrt(den)

            lhs = d.shared("|cross|", lambda: abs(d.cross))
            if self.speed_power:
                lhs = lhs * d.central_speed
            return lhs <= u * d.shared(("D^3/2", eps2), den32)
        if self.ratio is None:  # a scalar, taken to scale like its difference order
            x = self.scalar(d)
            return abs(x) <= u if self.kind == "abs" else (x <= u) & (-x <= lo)
        num, den = self.ratio(d)
        if self.kind == "abs":
            return abs(num) <= u * den
        return (num <= u * den) & (-num <= lo * den)

    def displacement_scale(self, dt_s: float) -> float | None:
        """For a norm of an order-r difference, moving every point by at most ``d`` changes it by
        at most ``2^r d / dt^r``: the excess times ``dt^r / 2^r`` is a lower bound on the
        displacement any fix needs. None for the other kinds (not linear in the positions)."""
        return dt_s**self.order / 2**self.order if self.kind == "norm" else None


@dataclass(frozen=True)
class FeasibleSet:
    """An ordered, named collection of constraints (hashable: solvers are cached per set).

    Refuses two constraints of one name. ``with_constraint`` / ``without`` give modified sets.
    """

    constraints: tuple[Constraint, ...]
    names: tuple[str, ...] = field(init=False)

    def __post_init__(self) -> None:
        names = tuple(c.name for c in self.constraints)
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise KinpriorInputError(f"feasible set: duplicate constraint names {dup}", "constraints")
        object.__setattr__(self, "names", names)

    def __iter__(self) -> Iterator[Constraint]:
        return iter(self.constraints)

    def __len__(self) -> int:
        return len(self.constraints)

    def __getitem__(self, name: str) -> Constraint:
        for c in self.constraints:
            if c.name == name:
                return c
        raise KeyError(name)

    def with_constraint(self, constraint: Constraint) -> "FeasibleSet":
        """This set plus ``constraint`` (appended)."""
        return FeasibleSet(self.constraints + (constraint,))

    def without(self, *names: str) -> "FeasibleSet":
        """This set less the named constraints."""
        missing = [n for n in names if n not in self.names]
        if missing:
            raise KinpriorInputError(f"feasible set: no constraint named {missing}", "constraints")
        return FeasibleSet(tuple(c for c in self.constraints if c.name not in names))

    @property
    def has_gate(self) -> bool:
        """Some constraint is gated by the central speed."""
        return any(c.gated for c in self.constraints)


#: The class limits of :class:`kinprior.core.limits.AgentLimits`, as the audit, the projection and the
#: losses judge them (``docs/feasibility.md``).
FEASIBLE_SET = FeasibleSet(
    (
        Constraint("speed", "norm", 1, "max_speed_mps", vector=velocity_vector, loss_group="velocity"),
        Constraint(
            "longitudinal_acceleration",
            "interval",
            2,
            "max_longitudinal_acceleration_mps2",
            lower="max_longitudinal_deceleration_mps2",
            ratio=longitudinal_acceleration,
            implied_by="total_acceleration",
        ),
        Constraint(
            "lateral_acceleration",
            "abs",
            2,
            "max_lateral_acceleration_mps2",
            ratio=lateral_acceleration,
            implied_by="total_acceleration",
        ),
        Constraint("total_acceleration", "norm", 2, "max_total_acceleration_mps2", vector=acceleration_vector),
        Constraint("jerk", "norm", 3, "max_jerk_mps3", vector=jerk_vector, loss_group="jerk"),
        Constraint("curvature", "turning", 2, "max_curvature_1pm", speed_power=0, gated=True, loss_group="curvature"),
        Constraint("yaw_rate", "turning", 2, "max_yaw_rate_radps", speed_power=1, gated=True, loss_group="curvature"),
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


def guaranteed_limits(lim: AgentLimits, feasible_set: "FeasibleSet", consumer: str) -> dict[str, float]:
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


def gate_of(d: Differences, lim: AgentLimits) -> Any:
    """(..., n_a) bool: where gated constraints are judged, ``|c_k| >= v_min`` (:func:`gate_speed_mps`)."""
    return d.central_speed >= lim.min_speed_for_curvature_mps


# -- the solvers' rows ------------------------------------------------------------------------------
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
            (:func:`kinprior.projection.ipm.stencil_quantities` reads the values back).
        gated: switched off where the input's central speed is below the gate.
        side: ``+1`` left / upper side, ``-1`` right (``turning`` rows come in pairs).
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
            the division-free turning rows, see :func:`kinprior.projection.ipm.curvature_reference`).
        lim: the class limits.
        margin: relative tightening of every bound (``m = 1 - margin``).
        style: ``"ipm"`` scales every row to O(1) (``|e|^2 / u^2 <= m^2``, ``x / max(l, u)``);
            ``"ipopt"`` keeps the earlier IPOPT scaling (``|e|^2 / (2u) <= (u m)^2 / (2u)``,
            accelerations in m/s^2). The sets are the same.
        feasible_set: the set to build.

    Returns:
        Rows in the set's order; a ``turning`` constraint gives two (left, right).
    """
    import casadi as ca

    if style not in ("ipm", "ipopt"):
        raise ValueError(f"style must be 'ipm' or 'ipopt', got {style!r}")
    m = 1.0 - margin
    inf = math.inf
    rows: list[SolverRow] = []
    for c in feasible_set:
        u, lo = c.upper_limit(lim), c.lower_limit(lim)
        if c.kind == "norm":
            ex, ey = c.vector(d)
            sq = ex * ex + ey * ey
            s = _finite_or_one(u) ** 2 if style == "ipm" else 2.0 * _finite_or_one(u)
            hi = (u * m) ** 2 / s if math.isfinite(u) else inf
            rows.append(SolverRow(c.name, sq / s, c.order, -inf, hi, s, c.gated))
        elif c.kind in ("abs", "interval"):
            if style == "ipm" and c.implied_by and c.implied_by in feasible_set.names:
                # |x| <= |e| for the norm it is implied by: a side whose bound is at least the
                # norm's bound can never bind. The interior point drops it (near standstill its
                # derivatives grow like 1/|c| and a parked car's jitter stalled the solver);
                # IPOPT keeps it (on the bench's hard hand-offs it converged more often with it)
                cap = feasible_set[c.implied_by].upper_limit(lim)
                u, lo = (inf if u >= cap else u), (inf if lo >= cap else lo)
                if not (math.isfinite(u) or math.isfinite(lo)):
                    continue
            x = c.value(d)
            s = (
                _finite_or_one(max(u if math.isfinite(u) else 0.0, lo if math.isfinite(lo) else 0.0))
                if style == "ipm"
                else 1.0
            )
            rows.append(
                SolverRow(
                    c.name,
                    x / s,
                    c.order,
                    -lo * m / s if math.isfinite(lo) else -inf,
                    u * m / s if math.isfinite(u) else inf,
                    s,
                    c.gated,
                )
            )
        else:  # turning, division-free and gate-free (see gate_floor): two sides
            v = lim.min_speed_for_curvature_mps
            if not math.isfinite(v) or not math.isfinite(u):
                continue  # never judged, or unbounded
            cross, den = K.curvature_terms(d.cx, d.cy, d.ax, d.ay, AUDIT_CURVATURE_EPS_MPS)
            den = gate_floor(den, v * v, ca.sqrt)
            unit = u if u > 0 else 1.0  # a zero bound: no turning at all
            if c.speed_power == 0:  # +-cross <= u m D_f^(3/2), scaled by u R
                rhs, ref = u * m * den * ca.sqrt(den), unit * R
            elif c.speed_power == 1:  # +-cross <= u m D_f (|c| replaced by sqrt(D_f)), scaled by u R^(2/3)
                rhs, ref = u * m * den, unit * R ** (2.0 / 3.0)
            else:
                raise ValueError(f"constraint {c.name!r}: speed_power must be 0 or 1 for the solvers")
            rows.append(SolverRow(c.name, (cross - rhs) / ref, c.order, -inf, 0.0, u, False, +1))
            rows.append(SolverRow(c.name, (-cross - rhs) / ref, c.order, -inf, 0.0, u, False, -1))
    return rows
