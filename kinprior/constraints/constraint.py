"""A constraint of the feasible set and an ordered set of them: what each limit bounds, and how.

Notation:
    ``...``: batch shape; n: entries of the quantity's difference order (``n_v``, ``n_a``, ``n_j``
    of :class:`kinprior.kinematics.TrajectoryKinematics`).

Each :class:`Constraint` is a value computed from the trajectory's :class:`kinprior.kinematics.Differences`
with :mod:`kinprior.kinematics` (numpy, torch or CasADi alike) and one of four forms, its
:class:`ConstraintKind`:

| kind | judged | value | solver row(s) |
| --- | --- | --- | --- |
| ``NORM`` | ``|e| <= u`` | ``|e|`` of a difference vector ``e`` | ``|e|^2 / s <= (u m)^2 / s`` |
| ``ABS`` | ``|x| <= u`` | a signed scalar | ``-u m / s <= x / s <= u m / s`` |
| ``INTERVAL`` | ``-l <= x <= u`` | a signed scalar | ``-l m / s <= x / s <= u m / s`` |
| ``TURNING`` | ``|x| <= u`` gated | ``cross(c, a) |c|^p / D^(3/2)`` | ``+-cross <= u m D_f^((3 - p)/2)``, 2 rows |

with ``u``, ``l`` fields of :class:`kinprior.core.limits.AgentLimits`, ``m = 1 - margin`` the solvers'
tightening, ``s`` the row's scale (see :func:`kinprior.constraints.rows.solver_rows`) and
``D = |c|^2 + eps^2`` with the audit's regulariser :data:`AUDIT_CURVATURE_EPS_MPS`. A gated
constraint is judged only where the central speed ``|c_k|`` is at least
``min_speed_for_curvature_mps`` (:func:`kinprior.constraints.feasible_set.gate_speed_mps`); the
solvers' ``TURNING`` rows are division-free and gate-free (:mod:`kinprior.constraints.rows`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Callable, Iterator

from kinprior import kinematics as K
from kinprior.core.errors import KinpriorInputError
from kinprior.core.limits import AgentLimits
from kinprior.kinematics import Differences

__all__ = [
    "AUDIT_CURVATURE_EPS_MPS",
    "KINDS",
    "ORDER_NAMES",
    "SIGNED",
    "Constraint",
    "ConstraintKind",
    "FeasibleSet",
]

#: Curvature regulariser of the feasible set. Curvature is judged only above ``v_min`` (>= 0.5
#: m/s by default), where 1e-3 m/s changes it by < 1e-5 relative; it only keeps 0/0 out at standstill.
AUDIT_CURVATURE_EPS_MPS = 1e-3


class ConstraintKind(StrEnum):
    """The form of a constraint (module table); a ``str``, equal to its value.

    * ``NORM``: ``|e| <= u`` for a difference vector ``e``;
    * ``ABS``: ``|x| <= u`` for a signed scalar ``x``;
    * ``INTERVAL``: ``-l <= x <= u``, two fields;
    * ``TURNING``: ``|cross(c, a)| |c|^p / D^(3/2) <= u``, curvature (``p = 0``) or yaw rate (``p = 1``).
    """

    NORM = "norm"
    ABS = "abs"
    INTERVAL = "interval"
    TURNING = "turning"


#: The kinds' values, in declaration order (for messages).
KINDS: tuple[str, ...] = tuple(k.value for k in ConstraintKind)
#: The kinds of a signed scalar value: one side or two.
SIGNED = (ConstraintKind.ABS, ConstraintKind.INTERVAL)
#: Difference order -> the name of its entries.
ORDER_NAMES = {1: "velocity", 2: "acceleration", 3: "jerk"}


@dataclass(frozen=True)
class Constraint:
    """One limit of the feasible set.

    Attributes:
        name: the quantity's name in the audit report (``"speed"``, ``"jerk"``, ...).
        kind: a :class:`ConstraintKind` (module table), or its value (a string, converted).
        order: difference order of its entries: 1 velocity, 2 acceleration, 3 jerk.
        upper: the :class:`AgentLimits` field bounding ``|value|`` (or the value from above).
        lower: for ``INTERVAL``, the field bounding ``-value`` (a deceleration).
        vector: for ``NORM``, the difference vector's components from the differences.
        scalar: for ``ABS`` / ``INTERVAL``, the signed value from the differences; or
        ratio: instead of ``scalar``, the value as ``(numerator, denominator > 0)``.
        implied_by: the name of a ``NORM`` constraint with ``|value| <= |e|`` everywhere (the
            longitudinal and lateral parts of the acceleration, by ``total_acceleration``): the
            interior point drops a side whose bound is at least that norm's bound (it cannot bind).
        speed_power: for ``TURNING``, ``p`` in ``cross |c|^p / D^(3/2)``: 0 curvature (1/m),
            1 yaw rate (rad/s).
        gated: judged only where ``|c_k| >= min_speed_for_curvature_mps`` (order 2 only).
        loss_group: the :class:`kinprior.losses.PhysicsLosses` feasibility term it feeds
            (``"velocity"``, ``"acceleration"``, ``"jerk"``, ``"curvature"``).
    """

    name: str
    kind: ConstraintKind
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
        try:
            kind = ConstraintKind(self.kind)
        except (ValueError, TypeError):
            raise KinpriorInputError(
                f"constraint {self.name!r}: kind must be one of {KINDS}, got {self.kind!r}", "kind"
            ) from None
        object.__setattr__(self, "kind", kind)
        if self.order not in ORDER_NAMES:
            raise KinpriorInputError(f"constraint {self.name!r}: order must be 1, 2 or 3, got {self.order!r}", "order")
        for side in (self.upper, self.lower):
            if side is not None and side not in limit_fields:
                raise KinpriorInputError(f"constraint {self.name!r}: {side!r} is not a field of AgentLimits", "upper")
        if (kind == ConstraintKind.INTERVAL) != (self.lower is not None):
            raise KinpriorInputError(
                f"constraint {self.name!r}: a lower limit field goes with kind '{ConstraintKind.INTERVAL}' only",
                "lower",
            )
        if (kind == ConstraintKind.NORM) != (self.vector is not None):
            raise KinpriorInputError(
                f"constraint {self.name!r}: kind '{ConstraintKind.NORM}' needs `vector` (and only it)", "vector"
            )
        if (kind in SIGNED) != ((self.scalar is not None) ^ (self.ratio is not None)):
            raise KinpriorInputError(
                f"constraint {self.name!r}: kinds '{ConstraintKind.ABS}' / '{ConstraintKind.INTERVAL}' need one of "
                "`scalar`, `ratio`",
                "scalar",
            )
        if (kind == ConstraintKind.TURNING or self.gated) and self.order != 2:
            raise KinpriorInputError(f"constraint {self.name!r}: turning and gated constraints are of order 2", "order")

    # -- values ---------------------------------------------------------------------------------
    def value(self, d: Differences, speed_floor_mps: float = 0.0) -> Any:
        """(..., n) the signed value the audit reports (``|e|`` for a norm).

        ``speed_floor_mps``: for ``TURNING``, ``D = max(|c|^2 + eps^2, floor^2)``. With the gate
        speed as the floor the value is unchanged wherever the constraint is judged (``|c| >=
        v_min`` there) and its derivatives stay bounded by ``v_min^-3`` elsewhere (the losses)."""
        xp = d.xp
        if self.kind == ConstraintKind.NORM:
            return K.speed_components(*self.vector(d), xp)
        if self.kind == ConstraintKind.TURNING:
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
        """The bound of ``-value`` (``INTERVAL``), else the same as :meth:`upper_limit`."""
        return float(getattr(lim, self.lower)) if self.lower else self.upper_limit(lim)

    def excess(self, value: Any, lim: AgentLimits, relu: Callable[[Any], Any]) -> Any:
        """``max(|value| - u, 0)``, or ``max(value - u, -value - l, 0)`` for ``INTERVAL``; any
        backend, with ``relu`` its ``max(., 0)``. An infinite bound gives 0."""
        u = self.upper_limit(lim)
        if self.kind == ConstraintKind.INTERVAL:
            lo = self.lower_limit(lim)
            out = 0.0 * value
            if math.isfinite(u):
                out = out + relu(value - u)
            if math.isfinite(lo):
                out = out + relu(-value - lo)
            return out
        if not math.isfinite(u):
            return 0.0 * value
        magnitude = value if self.kind == ConstraintKind.NORM else abs(value)
        return relu(magnitude - u)

    def limit_of(self, value: Any, lim: AgentLimits) -> Any:
        """(..., n) numpy: the bound that applies to each value (its side, for ``INTERVAL``)."""
        import numpy as np

        if self.kind == ConstraintKind.INTERVAL:
            return np.where(value >= 0, self.upper_limit(lim), self.lower_limit(lim))
        return np.full(np.shape(value), self.upper_limit(lim))

    def holds(self, value: Any, lim: AgentLimits) -> Any:
        """(..., n) bool: the value is within its bound(s) (gating not applied)."""
        u = self.upper_limit(lim)
        if self.kind == ConstraintKind.INTERVAL:
            return (value <= u) & (-value <= self.lower_limit(lim))
        return (value if self.kind == ConstraintKind.NORM else abs(value)) <= u

    @property
    def time_power(self) -> int:
        """``q`` with the value scaling as ``dt^-q`` when the positions are kept and the sampling
        interval changes: the order for a difference vector or a ratio of them (``a . c / |c|``
        is an acceleration), ``p`` for ``TURNING`` (curvature 0, yaw rate 1)."""
        return self.speed_power if self.kind == ConstraintKind.TURNING else self.order

    def strict_holds(
        self, d: Differences, lim: AgentLimits, dt_s: float, feasible_set: FeasibleSet | None = None
    ) -> Any:
        """(..., n) bool, or None where the constraint cannot bind: :meth:`holds` of :meth:`value`
        in per-step units and without divisions (nor square roots for norms), for the strict
        check's speed. ``d`` are differences taken with ``dt = 1`` (per step: ``v dt``, ``a dt^2``,
        ``j dt^3``); each bound is multiplied by ``dt^q`` (:attr:`time_power`) and the curvature
        regulariser by ``dt``. Equal in exact arithmetic; in floating point the two can differ
        within a few ulps of a bound. Gating not applied.

        * ``NORM``: ``e_x^2 + e_y^2 <= (u dt^q)^2``;
        * ratio ``num / den`` (``den > 0``): ``num <= u dt^q den`` and ``-num <= l dt^q den``; None
          when ``implied_by`` names a norm of ``feasible_set`` whose bound is at most both
          (``|num / den| <= |e|`` then). The ratios' own regulariser (1e-6 m/s) stays unscaled:
          below 1e-5 m/s, where it matters, the acceleration is far from any bound;
        * ``TURNING``: ``|cross| |c|^p <= u dt^q D^(3/2)``, ``D = |c|^2 + (eps dt)^2``;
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
        if self.kind == ConstraintKind.NORM:
            ex, ey = self.vector(d)
            return ex * ex + ey * ey <= u * u
        if self.kind == ConstraintKind.TURNING:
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
            return abs(x) <= u if self.kind == ConstraintKind.ABS else (x <= u) & (-x <= lo)
        num, den = self.ratio(d)
        if self.kind == ConstraintKind.ABS:
            return abs(num) <= u * den
        return (num <= u * den) & (-num <= lo * den)

    def displacement_scale(self, dt_s: float) -> float | None:
        """For a norm of an order-r difference, moving every point by at most ``d`` changes it by
        at most ``2^r d / dt^r``: the excess times ``dt^r / 2^r`` is a lower bound on the
        displacement any fix needs. None for the other kinds (not linear in the positions)."""
        return dt_s**self.order / 2**self.order if self.kind == ConstraintKind.NORM else None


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

    def with_constraint(self, constraint: Constraint) -> FeasibleSet:
        """This set plus ``constraint`` (appended)."""
        return FeasibleSet(self.constraints + (constraint,))

    def without(self, *names: str) -> FeasibleSet:
        """This set less the named constraints."""
        missing = [n for n in names if n not in self.names]
        if missing:
            raise KinpriorInputError(f"feasible set: no constraint named {missing}", "constraints")
        return FeasibleSet(tuple(c for c in self.constraints if c.name not in names))

    @property
    def has_gate(self) -> bool:
        """Some constraint is gated by the central speed."""
        return any(c.gated for c in self.constraints)
