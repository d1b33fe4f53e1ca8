"""Differentiable physics losses (torch) on the one set of kinematic definitions.

Notation:
    ``...``: batch shape (e.g. B x K modes), T: predicted steps, H: history points.

For each of acceleration, jerk and curvature there are two terms:

* **consistency**: the predicted trajectory's quantity against the ground truth's, Huber
  (``delta = 1`` in the quantity's unit) per entry;
* **feasibility**: the excess over the class limits, exactly the audit's excess: every
  constraint of the feasible set (:data:`kinprior.constraints.FEASIBLE_SET`) feeds
  the term of its ``loss_group`` with :meth:`Constraint.excess`, so the hinge is > 0 exactly where
  the audit reports an excess. By default: velocity ``relu(|v| - v_max)``; acceleration
  ``relu(|a| - a_max)`` plus the longitudinal (``relu(a_lon - accel_max) + relu(-a_lon -
  decel_max)``) and lateral ``relu(|a_lat| - a_lat_max)`` hinges; jerk ``relu(|j| - j_max)``;
  curvature ``relu(|kappa| - kappa_max) + relu(|omega| - omega_max)`` where the prediction's
  (detached) central speed is at least ``v_min``, the audit's gate. The gated values use the
  audit's regulariser (1e-3 m/s) with the denominator floored at ``v_min^2``: identical to the
  audit's where judged, derivatives bounded by ``v_min^-3`` below the gate (standstill included).

The curvature *consistency* term uses ``kinematics.CURVATURE_EPS_MPS`` (0.5 m/s) in its
denominator so gradients stay bounded at low speed, where the ground truth's central speed is
>= ``v_min``.

Masks: ``mask`` (..., T) marks valid predicted steps (history points are valid). An entry of a
derived quantity is valid when every point it differences is valid.

Reductions: ``"mean"`` averages over valid entries (and the batch), ``"sum"`` adds them,
``"none"`` returns the per-entry tensor (0 where invalid), shape (..., n_q).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
import torch.nn.functional as F

from kinprior import kinematics as K
from kinprior.constraints import FEASIBLE_SET, FeasibleSet, gate_of, gate_speed_mps
from kinprior.core.limits import AgentLimits, resolve_limits

__all__ = [
    "HUBER_DELTA",
    "PhysicsLosses",
    "acceleration_loss",
    "curvature_loss",
    "feasibility_hinge",
    "jerk_loss",
    "physics_losses",
]

#: Huber transition of the consistency terms (m/s^2, m/s^3, 1/m respectively).
HUBER_DELTA = 1.0

_ORDER = {"velocity": 1, "acceleration": 2, "jerk": 3}


def _check(
    pred: torch.Tensor, dt_s: float, history: torch.Tensor | None, mask: torch.Tensor | None, order: int
) -> None:
    if not torch.is_tensor(pred) or pred.ndim < 2 or pred.shape[-1] != 2:
        raise ValueError(f"pred must be a tensor of shape (..., T, 2), got {getattr(pred, 'shape', type(pred))}")
    if not (isinstance(dt_s, (int, float)) and dt_s > 0):
        raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
    _check_points(pred, history, order)
    if mask is not None and mask.shape != pred.shape[:-1]:
        raise ValueError(f"mask must have shape {tuple(pred.shape[:-1])}, got {tuple(mask.shape)}")
    if not torch.isfinite(pred).all():
        raise ValueError("pred contains NaN or inf")
    if history is not None and not torch.isfinite(history).all():
        raise ValueError("history contains NaN or inf")


def _check_points(pred: torch.Tensor, history: torch.Tensor | None, order: int) -> None:
    n = pred.shape[-2] + (0 if history is None else history.shape[-2])
    if n < order + 1:
        raise ValueError(f"need at least {order + 1} points (history included) for this loss, got {n}")


def _check_target(target: torch.Tensor | None, pred: torch.Tensor, mask: torch.Tensor | None) -> None:
    """``target`` (..., T, 2) like ``pred``, finite at every valid step (masked-out steps may be NaN)."""
    if target is None:
        return
    if not torch.is_tensor(target) or target.shape != pred.shape:
        raise ValueError(
            f"target must be a tensor of shape {tuple(pred.shape)}, got {getattr(target, 'shape', type(target))}"
        )
    ok = torch.isfinite(target).all(-1)
    if mask is not None:
        ok = ok | ~mask.bool()
    if not ok.all():
        raise ValueError("target contains NaN or inf at a valid step (mask those steps out)")


def _derived_mask(
    mask: torch.Tensor | None, pred: torch.Tensor, history: torch.Tensor | None, order: int
) -> torch.Tensor:
    """(..., T) point mask -> (..., n) mask of entries of a derivative of the given order,
    aligned with :func:`kinprior.kinematics.trajectory_kinematics`'s entries."""
    T = pred.shape[-2]
    m = torch.ones(pred.shape[:-1], dtype=torch.bool, device=pred.device) if mask is None else mask.bool()
    if history is not None:
        hist = torch.ones(*m.shape[:-1], history.shape[-2], dtype=torch.bool, device=m.device)
        m = torch.cat([hist, m], dim=-1)
    for _ in range(order):
        m = m[..., 1:] & m[..., :-1]
    return m[..., -T:] if m.shape[-1] > T else m


def _reduce(per_entry: torch.Tensor, valid: torch.Tensor, reduction: str) -> torch.Tensor:
    per_entry = torch.where(valid, per_entry, torch.zeros_like(per_entry))
    if reduction == "none":
        return per_entry
    if reduction == "sum":
        return per_entry.sum()
    if reduction == "mean":
        return per_entry.sum() / valid.sum().clamp(min=1)
    raise ValueError(f"reduction must be 'mean', 'sum' or 'none', got {reduction!r}")


def _huber(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return F.huber_loss(a, b, reduction="none", delta=HUBER_DELTA)


def feasibility_hinge(
    group: str,
    pred: torch.Tensor,
    dt_s: float,
    lim: AgentLimits,
    valid: torch.Tensor,
    history: torch.Tensor | None = None,
    feasible_set: FeasibleSet = FEASIBLE_SET,
    differences: K.Differences | None = None,
) -> torch.Tensor:
    """(..., n) summed excess of the constraints of ``group`` (one difference order), 0 where
    ``valid`` is False or a gated constraint is not judged.

    Args:
        group: a ``loss_group`` of the set (``"velocity"``, ``"acceleration"``, ``"jerk"``,
            ``"curvature"``); a group with no constraint gives zeros of the entries of ``order``
            inferred from ``valid``.
        pred: (..., T, 2); valid: (..., n) entries of the group's order.
        differences: ``kinprior.kinematics.trajectory_differences(pred, dt_s, history)`` when
            the caller has it already (the same values; taken here otherwise).
    """
    members = [c for c in feasible_set if c.loss_group == group]
    if len({c.order for c in members}) > 1:
        raise ValueError(f"loss group {group!r} mixes difference orders {sorted({c.order for c in members})}")
    out = torch.zeros(valid.shape, dtype=pred.dtype, device=pred.device)
    if not members:
        return out
    d = K.trajectory_differences(pred, dt_s, history) if differences is None else differences
    floor = gate_speed_mps(lim)
    floor = floor if 0 < floor < float("inf") else 0.0
    gate = gate_of(d, lim).detach() if any(c.gated for c in members) else None
    for c in members:
        ex = c.excess(c.value(d, speed_floor_mps=floor if c.gated else 0.0), lim, torch.relu)
        out = out + (torch.where(gate, ex, torch.zeros_like(ex)) if c.gated else ex)
    return torch.where(valid, out, torch.zeros_like(out))


@dataclass
class PhysicsLosses:
    """The terms (scalars, or per-entry tensors with ``reduction="none"``)."""

    acceleration_consistency: torch.Tensor
    acceleration_feasibility: torch.Tensor
    jerk_consistency: torch.Tensor
    jerk_feasibility: torch.Tensor
    curvature_consistency: torch.Tensor
    curvature_feasibility: torch.Tensor
    velocity_feasibility: torch.Tensor

    def terms(self) -> list[torch.Tensor]:
        """The seven terms in field order (acceleration consistency and feasibility, jerk's,
        curvature's, then the velocity feasibility)."""
        return [getattr(self, f.name) for f in fields(self)]

    def total(
        self,
        lambda_a: float = 1.0,
        lambda_j: float = 1.0,
        lambda_c: float = 1.0,
        consistency_weight: float = 1.0,
        feasibility_weight: float = 1.0,
        lambda_v: float = 1.0,
    ) -> torch.Tensor:
        """``lambda_a L_a + lambda_j L_j + lambda_c L_c + lambda_v w_f F_v`` with
        ``L_x = w_c consistency + w_f feasibility`` (speed has a feasibility term only)."""
        la = consistency_weight * self.acceleration_consistency + feasibility_weight * self.acceleration_feasibility
        lj = consistency_weight * self.jerk_consistency + feasibility_weight * self.jerk_feasibility
        lc = consistency_weight * self.curvature_consistency + feasibility_weight * self.curvature_feasibility
        return lambda_a * la + lambda_j * lj + lambda_c * lc + lambda_v * feasibility_weight * self.velocity_feasibility


@dataclass
class _Shared:
    """A prediction's differences and kinematics, and its target's, taken once for every term of
    :func:`physics_losses` (each standalone loss takes its own)."""

    d: K.Differences
    kp: K.TrajectoryKinematics
    kt: K.TrajectoryKinematics | None

    @classmethod
    def of(cls, pred: torch.Tensor, target: torch.Tensor | None, dt_s: float, history) -> _Shared:
        d = K.trajectory_differences(pred, dt_s, history)
        kt = None if target is None else K.trajectory_kinematics(target, dt_s, history_m=history)
        return cls(d, K.kinematics_of(d), kt)


def _acceleration_terms(sh: _Shared, pred, dt_s, lim, mask, history, reduction, feasible_set):
    valid = _derived_mask(mask, pred, history, 2)
    feas = feasibility_hinge("acceleration", pred, dt_s, lim, valid, history, feasible_set, sh.d)
    if sh.kt is None:
        cons = torch.zeros_like(feas)
    else:
        cons = _huber(sh.kp.acceleration_mps2, sh.kt.acceleration_mps2).sum(-1)
    return _reduce(cons, valid, reduction), _reduce(feas, valid, reduction)


def _jerk_terms(sh: _Shared, pred, dt_s, lim, mask, history, reduction, feasible_set):
    valid = _derived_mask(mask, pred, history, 3)
    feas = feasibility_hinge("jerk", pred, dt_s, lim, valid, history, feasible_set, sh.d)
    cons = torch.zeros_like(feas) if sh.kt is None else _huber(sh.kp.jerk_mps3, sh.kt.jerk_mps3).sum(-1)
    return _reduce(cons, valid, reduction), _reduce(feas, valid, reduction)


def _curvature_terms(sh: _Shared, pred, dt_s, lim, mask, history, reduction, feasible_set):
    valid = _derived_mask(mask, pred, history, 2)
    v_min = gate_speed_mps(lim)
    feas = feasibility_hinge("curvature", pred, dt_s, lim, valid, history, feasible_set, sh.d)  # gated inside
    if sh.kt is None:
        cons, cons_valid = torch.zeros_like(feas), valid
    else:
        cons = _huber(sh.kp.curvature_1pm, sh.kt.curvature_1pm)
        cons_valid = valid & (K.speed(sh.kt.central_velocity_mps) >= v_min)
    return _reduce(cons, cons_valid, reduction), _reduce(feas, valid, reduction)


def acceleration_loss(
    pred: torch.Tensor,
    target: torch.Tensor | None,
    dt_s: float,
    limits: AgentLimits | str = "vehicle",
    mask: torch.Tensor | None = None,
    history: torch.Tensor | None = None,
    reduction: str = "mean",
    feasible_set: FeasibleSet = FEASIBLE_SET,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(consistency, feasibility) of the acceleration; ``target`` None gives a zero consistency.

    Args:
        pred: (..., T, 2) predicted positions.
        target: (..., T, 2) ground truth or None.
        dt_s: step, > 0.
        limits: class limits (or a class name).
        mask: (..., T) valid predicted steps (applies to both pred and target).
        history: (..., H, 2) observed points before the prediction (broadcast over the batch).
    """
    _check(pred, dt_s, history, mask, 2)
    _check_target(target, pred, mask)
    sh = _Shared.of(pred, target, dt_s, history)
    return _acceleration_terms(sh, pred, dt_s, resolve_limits(limits), mask, history, reduction, feasible_set)


def jerk_loss(
    pred: torch.Tensor,
    target: torch.Tensor | None,
    dt_s: float,
    limits: AgentLimits | str = "vehicle",
    mask: torch.Tensor | None = None,
    history: torch.Tensor | None = None,
    reduction: str = "mean",
    feasible_set: FeasibleSet = FEASIBLE_SET,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(consistency, feasibility) of the jerk, arguments as :func:`acceleration_loss`."""
    _check(pred, dt_s, history, mask, 3)
    _check_target(target, pred, mask)
    sh = _Shared.of(pred, target, dt_s, history)
    return _jerk_terms(sh, pred, dt_s, resolve_limits(limits), mask, history, reduction, feasible_set)


def curvature_loss(
    pred: torch.Tensor,
    target: torch.Tensor | None,
    dt_s: float,
    limits: AgentLimits | str = "vehicle",
    mask: torch.Tensor | None = None,
    history: torch.Tensor | None = None,
    reduction: str = "mean",
    feasible_set: FeasibleSet = FEASIBLE_SET,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(consistency, feasibility) of the curvature, gated by speed (see the module docstring)."""
    _check(pred, dt_s, history, mask, 2)
    _check_target(target, pred, mask)
    sh = _Shared.of(pred, target, dt_s, history)
    return _curvature_terms(sh, pred, dt_s, resolve_limits(limits), mask, history, reduction, feasible_set)


def physics_losses(
    pred: torch.Tensor,
    target: torch.Tensor | None,
    dt_s: float,
    limits: AgentLimits | str = "vehicle",
    mask: torch.Tensor | None = None,
    history: torch.Tensor | None = None,
    reduction: str = "mean",
    feasible_set: FeasibleSet = FEASIBLE_SET,
) -> PhysicsLosses:
    """All terms at once (``feasible_set``: the constraints the feasibility hinges read): the
    values of :func:`acceleration_loss`, :func:`jerk_loss`, :func:`curvature_loss` and the
    velocity hinge, with the differences and kinematics of ``pred`` and ``target`` taken once."""
    _check(pred, dt_s, history, mask, 2)
    _check_target(target, pred, mask)
    _check_points(pred, history, 3)
    lim = resolve_limits(limits)
    sh = _Shared.of(pred, target, dt_s, history)
    args = (sh, pred, dt_s, lim, mask, history, reduction, feasible_set)
    a, j, c = _acceleration_terms(*args), _jerk_terms(*args), _curvature_terms(*args)
    valid_v = _derived_mask(mask, pred, history, 1)
    hinge = feasibility_hinge("velocity", pred, dt_s, lim, valid_v, history, feasible_set, sh.d)
    return PhysicsLosses(a[0], a[1], j[0], j[1], c[0], c[1], _reduce(hinge, valid_v, reduction))
