"""Kinematic feasibility audit of trajectories (predictions, or smoothed tracks).

Notation:
    ``...``: any batch shape (e.g. agents x modes), T: steps, H: history points.

Each quantity is a constraint of the feasible set (:data:`kinprior.constraints.FEASIBLE_SET`, the
one list the torch losses and both projection solvers read too), computed with
:mod:`kinprior.kinematics` and compared with the class's :class:`kinprior.core.limits.AgentLimits`
field named by the constraint (:attr:`Constraint.upper`, and :attr:`Constraint.lower` for the
braking side; the fields and their values per class: ``docs/limits.md``):

| quantity | value | limit | indices |
| --- | --- | --- | --- |
| ``speed`` | ``|v_k|`` | ``v_max`` | velocity |
| ``longitudinal_acceleration`` | ``a_k . c_k / |c_k|`` | ``+accel_max``, ``-decel_max`` | acceleration |
| ``lateral_acceleration`` | ``|cross(c_k, a_k)| / |c_k|`` | ``a_lat_max`` | acceleration |
| ``total_acceleration`` | ``|a_k|`` | ``a_max`` | acceleration |
| ``jerk`` | ``|j_k|`` | ``j_max`` | jerk |
| ``curvature`` | ``|kappa_k|`` where ``|c_k| >= v_min`` | ``kappa_max`` | acceleration |
| ``yaw_rate`` | ``|omega_k|`` where ``|c_k| >= v_min`` | ``omega_max`` | acceleration |

The excess is ``max(|value| - limit, 0)`` (for the longitudinal acceleration, on whichever side
is exceeded). Step indices follow the kinematics module: with a history prefix of >= 3 points,
entry k of every quantity is the difference ending at predicted point k.

Tolerance (:mod:`kinprior.feasibility.tolerance`): a trajectory that fails the strict check but
whose nearest feasible trajectory (the projection) is within the policy's ``position_tolerance_m``
of it at every step is *feasible within tolerance*. The inputs are validated once, here; the
strict verdict under the policy's gate and the projection are run on the validated arrays
(:func:`kinprior.constraints.verdict.strict_verdict`, :func:`kinprior.projection.project.project_validated`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kinprior import kinematics as K
from kinprior.constraints import (
    AUDIT_CURVATURE_EPS_MPS,
    FEASIBLE_SET,
    FeasibleSet,
    gate_speed_mps,
    strict_verdict,
    with_gate_speed,
)
from kinprior.core.inputs import check_trajectory_inputs
from kinprior.core.limits import AgentLimits, resolve_limits
from kinprior.feasibility.strict import is_feasible
from kinprior.feasibility.tolerance import STRICT, ToleranceName, TolerancePolicy

__all__ = [
    "AUDIT_CURVATURE_EPS_MPS",
    "QUANTITIES",
    "AuditReport",
    "audit",
    "audit_quantities",
    "is_feasible",
    "quantity_excess",
    "resolve_limits",
]

#: Quantities judged by default, in report order: the names of :data:`FEASIBLE_SET`.
QUANTITIES: tuple[str, ...] = FEASIBLE_SET.names


def audit_quantities(
    p: np.ndarray, dt_s: float, history_m: np.ndarray | None = None, feasible_set: FeasibleSet = FEASIBLE_SET
) -> dict[str, np.ndarray]:
    """Signed per-step values of every judged quantity (:meth:`Constraint.value`), plus the speed
    aligned with the acceleration (``central_speed``, for the gates). Shapes (..., n_q)."""
    d = K.trajectory_differences(p, dt_s, history_m)
    out = {c.name: c.value(d) for c in feasible_set}
    out["central_speed"] = K.speed_components(d.cx, d.cy, d.xp)
    return out


def _relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, 0.0)


def quantity_excess(
    q: dict[str, np.ndarray], lim: AgentLimits, feasible_set: FeasibleSet = FEASIBLE_SET
) -> dict[str, np.ndarray]:
    """Per-step excess over the limit of each constraint, >= 0 (0 where not judged: gated
    constraints below the gate speed)."""
    gate = q["central_speed"] >= gate_speed_mps(lim)
    out = {}
    for c in feasible_set:
        ex = c.excess(q[c.name], lim, _relu)
        out[c.name] = np.where(gate, ex, 0.0) if c.gated else ex
    return out


@dataclass
class AuditReport:
    """Result of :func:`audit` for a batch of shape ``...``.

    Attributes:
        values: quantity -> (..., n_q) signed values (see the module table).
        limit: quantity -> (..., n_q) the limit that applies at each step.
        excess: quantity -> (..., n_q) excess over the limit (0 where within or not judged).
        strictly_feasible: (...) bool, no excess anywhere.
        feasible: (...) bool, after the tolerance policy.
        worst_quantity: (...) index into :attr:`quantities` of the largest ``|value| / limit``.
        worst_step: (...) its step index (in that quantity's indices).
        worst_value, worst_limit: (...) its value and limit.
        tolerance: the policy applied.
        projection_change_m: (...) max displacement of the projection where it was run (NaN
            elsewhere), with the ``"position"`` policy.
        quantities: the names judged, in order (the feasible set's; :data:`QUANTITIES` by default).
        n_points: T, the predicted points per trajectory (0 where unknown).
        limit_fields: quantity -> the :class:`AgentLimits` fields of its upper and lower bound
            (:attr:`Constraint.upper`, :attr:`Constraint.lower`: None but for an ``INTERVAL``).
    """

    values: dict[str, np.ndarray]
    limit: dict[str, np.ndarray]
    excess: dict[str, np.ndarray]
    strictly_feasible: np.ndarray
    feasible: np.ndarray
    worst_quantity: np.ndarray
    worst_step: np.ndarray
    worst_value: np.ndarray
    worst_limit: np.ndarray
    tolerance: TolerancePolicy = STRICT
    projection_change_m: np.ndarray | None = None
    extra: dict = field(default_factory=dict)
    quantities: tuple[str, ...] = QUANTITIES
    n_points: int = 0
    limit_fields: dict[str, tuple[str, str | None]] = field(default_factory=dict)

    def violations(self) -> list[dict]:
        """Every violation: one row per trajectory, quantity and side of its limit that is exceeded.

        Row: ``index`` (the trajectory's flat index in the batch), ``quantity``, ``limit`` (the
        :class:`AgentLimits` field exceeded: the constraint's :attr:`Constraint.upper`, or its
        :attr:`Constraint.lower` for an excess below an interval, e.g. a braking excess),
        ``first_step`` and ``last_step`` (the predicted points where the first and last exceeding
        entries end: entry k of a quantity with n entries ends at point ``k + T - n``), ``steps``
        (how many entries exceed), ``worst_value`` (signed, at the largest excess), ``limit_value``
        and ``excess`` there. Sorted by index, then quantity order.
        """
        rows = []
        for qi, q in enumerate(self.quantities):
            ex = self.excess[q].reshape(-1, self.excess[q].shape[-1]) if self.excess[q].size else None
            if ex is None:
                continue
            val = np.broadcast_to(self.values[q], self.excess[q].shape).reshape(ex.shape)
            lim = np.broadcast_to(self.limit[q], self.excess[q].shape).reshape(ex.shape)
            upper, lower = self.limit_fields.get(q, (q, None))
            offset = self.n_points - ex.shape[-1] if self.n_points else 0
            for i in np.flatnonzero((ex > 0).any(axis=-1)):
                over = ex[i] > 0
                if lower is None:
                    sides = [(upper, over)]
                else:  # an interval: a non-negative value exceeds its upper bound, a negative one its lower
                    up = val[i] >= 0
                    sides = [(upper, over & up), (lower, over & ~up)]
                for name, hit in sides:
                    k = np.flatnonzero(hit)
                    if not k.size:
                        continue
                    w = k[np.argmax(ex[i, k])]
                    rows.append(
                        {
                            "index": int(i),
                            "quantity": q,
                            "limit": name,
                            "first_step": int(k[0] + offset),
                            "last_step": int(k[-1] + offset),
                            "steps": int(k.size),
                            "worst_value": float(val[i, w]),
                            "limit_value": float(lim[i, w]),
                            "excess": float(ex[i, w]),
                            "_order": qi,
                        }
                    )
        rows.sort(key=lambda r: (r["index"], r.pop("_order")))
        return rows

    def violated(self, quantity: str) -> np.ndarray:
        """(...) bool: the quantity is exceeded at some step."""
        return (self.excess[quantity] > 0).any(axis=-1)

    def summary(self) -> dict[str, dict[str, float]]:
        """Per quantity: share of trajectories exceeding it, violating steps, mean and max excess."""
        out = {}
        n = max(int(np.prod(self.feasible.shape)), 1)
        for q in self.quantities:
            ex = self.excess[q]
            viol = ex > 0
            out[q] = {
                "trajectories_violating": float(viol.any(axis=-1).sum()) / n,
                "violating_steps": int(viol.sum()),
                "mean_excess": float(ex[viol].mean()) if viol.any() else 0.0,
                "max_excess": float(ex.max()) if ex.size else 0.0,
            }
        out["all"] = {
            "trajectories": n,
            "strictly_infeasible_rate": 1.0 - float(self.strictly_feasible.mean()),
            "infeasible_rate": 1.0 - float(self.feasible.mean()),
        }
        return out

    def summary_table(self) -> str:
        """:meth:`summary` as fixed-width text."""
        s = self.summary()
        lines = [f"{'quantity':<26} {'traj. violating':>15} {'steps':>8} {'mean excess':>12} {'max excess':>11}"]
        for q in self.quantities:
            r = s[q]
            lines.append(
                f"{q:<26} {100 * r['trajectories_violating']:>14.2f}% {r['violating_steps']:>8d} "
                f"{r['mean_excess']:>12.3f} {r['max_excess']:>11.3f}"
            )
        a = s["all"]
        lines.append(
            f"{a['trajectories']} trajectories, infeasible {100 * a['infeasible_rate']:.2f}% "
            f"(strict {100 * a['strictly_infeasible_rate']:.2f}%, tolerance {self.tolerance.name})"
        )
        return "\n".join(lines)


def audit(
    trajectories_m: Any,
    dt_s: float,
    limits: AgentLimits | str = "vehicle",
    history_m: Any = None,
    tolerance: TolerancePolicy = STRICT,
    feasible_set: FeasibleSet = FEASIBLE_SET,
) -> AuditReport:
    """Judge every step of every trajectory against the limits.

    Args:
        trajectories_m: (..., T, 2) positions.
        dt_s: sampling interval, > 0.
        limits: :class:`AgentLimits` or a class name.
        history_m: optional (..., H, 2) observed points before the trajectories (broadcast).
        tolerance: :data:`kinprior.feasibility.tolerance.STRICT` (predictions) or a position
            policy such as :data:`kinprior.feasibility.tolerance.MEASURED`.
        feasible_set: the constraints judged (:data:`kinprior.constraints.FEASIBLE_SET`).

    Returns:
        An :class:`AuditReport`.

    Raises:
        KinpriorInputError: NaN, wrong shapes, ``dt_s <= 0``, fewer than 4 points in all.
    """
    lim = resolve_limits(limits)
    p, h = check_trajectory_inputs(trajectories_m, dt_s, history_m)
    p = p.astype(np.float64)
    q = audit_quantities(p, dt_s, h, feasible_set)
    ex = quantity_excess(q, lim, feasible_set)
    values = {c.name: q[c.name] for c in feasible_set}
    limit = {c.name: c.limit_of(values[c.name], lim) for c in feasible_set}
    strict = np.ones(p.shape[:-2], dtype=bool)
    for name in feasible_set.names:
        strict &= ~(ex[name] > 0).any(axis=-1)
    worst_q, worst_k, worst_v, worst_l = _worst(values, limit, q["central_speed"], lim, feasible_set, p.shape[:-2])

    feasible = strict.copy()
    change = None
    if tolerance.name == ToleranceName.POSITION and not strict.all():
        feasible, change = _within_tolerance(p, h, dt_s, lim, tolerance, feasible_set, ex, strict)
    return AuditReport(
        values,
        limit,
        ex,
        strict,
        feasible,
        worst_q,
        worst_k,
        worst_v,
        worst_l,
        tolerance,
        change,
        quantities=feasible_set.names,
        n_points=p.shape[-2],
        limit_fields={c.name: (c.upper, c.lower) for c in feasible_set},
    )


def _worst(
    values: dict[str, np.ndarray],
    limit: dict[str, np.ndarray],
    central_speed: np.ndarray,
    lim: AgentLimits,
    feasible_set: FeasibleSet,
    batch: tuple[int, ...],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(...) index of the quantity and step of the largest ``|value| / limit`` over quantities and
    steps (gated quantities excluded below v_min), and its value and limit."""
    best_ratio = np.full(batch, -np.inf)
    worst_q = np.zeros(batch, dtype=np.int64)
    worst_k = np.zeros(batch, dtype=np.int64)
    worst_v = np.zeros(batch)
    worst_l = np.zeros(batch)
    gate = central_speed >= gate_speed_mps(lim)
    for i, c in enumerate(feasible_set):
        v, lv = values[c.name], limit[c.name]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(np.isfinite(lv), np.abs(v) / lv, 0.0)
        if c.gated:
            ratio = np.where(gate, ratio, 0.0)
        k = np.argmax(ratio, axis=-1)
        r = np.take_along_axis(ratio, k[..., None], -1)[..., 0]
        better = r > best_ratio
        best_ratio = np.where(better, r, best_ratio)
        worst_q = np.where(better, i, worst_q)
        worst_k = np.where(better, k, worst_k)
        worst_v = np.where(better, np.take_along_axis(v, k[..., None], -1)[..., 0], worst_v)
        worst_l = np.where(better, np.take_along_axis(lv, k[..., None], -1)[..., 0], worst_l)
    return worst_q, worst_k, worst_v, worst_l


def _within_tolerance(
    p: np.ndarray,
    h: np.ndarray | None,
    dt_s: float,
    lim: AgentLimits,
    tolerance: TolerancePolicy,
    feasible_set: FeasibleSet,
    ex: dict[str, np.ndarray],
    strict: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The position policy on validated (..., T, 2) float64 positions and their history: (...)
    feasible within tolerance, and (...) the projection's max displacement (NaN where not run, 0
    where the policy's gate alone makes a trajectory strictly feasible)."""
    from kinprior.projection.project import project_validated

    batch = p.shape[:-2]
    flat = p.reshape(-1, p.shape[-2], 2)
    hist_flat = None if h is None else np.broadcast_to(h, batch + h.shape[-2:]).reshape(-1, h.shape[-2], 2)
    # The excess of a norm of a linear difference bounds the displacement any fix needs: moving
    # points by at most d changes |v| by <= 2d/dt, |a| by <= 4d/dt^2 and |j| by <= 8d/dt^3.
    # Where that bound already exceeds the tolerance the trajectory is infeasible, no solve.
    need = np.zeros(batch)
    for c in feasible_set:
        scale = c.displacement_scale(dt_s)
        if scale is not None and ex[c.name].shape[-1]:
            need = np.maximum(need, ex[c.name].max(axis=-1) * scale)
    hopeless = need > tolerance.position_tolerance_m
    lim_t = lim
    if tolerance.gate_speed_mps > gate_speed_mps(lim):
        lim_t = with_gate_speed(lim, tolerance.gate_speed_mps)
    change = np.full(flat.shape[0], np.nan)
    feasible_flat = strict.ravel().copy()
    if lim_t is not lim:  # strictly feasible once the policy's gate applies: feasible, no solve
        cand = np.flatnonzero(~strict & ~hopeless)
        if cand.size:
            h_c = None if hist_flat is None else hist_flat[cand]
            gated_ok = strict_verdict(flat[cand], h_c, dt_s, lim_t, np.float64, feasible_set=feasible_set)
            feasible_flat[cand[gated_ok]] = True
            change[cand[gated_ok]] = 0.0
    idx = np.flatnonzero(~feasible_flat.reshape(batch) & ~hopeless)
    if idx.size:
        h_i = None if hist_flat is None else hist_flat[idx]
        result = project_validated(flat[idx], h_i, dt_s, lim_t, np.ones(p.shape[-2]), feasible_set=feasible_set)
        change[idx] = result.max_change_m
        feasible_flat[idx] = result.success & (result.max_change_m <= tolerance.position_tolerance_m)
    return feasible_flat.reshape(batch), change.reshape(batch)
