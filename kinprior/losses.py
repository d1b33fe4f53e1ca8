"""Differentiable physics losses (torch) on the one set of kinematic definitions.

Notation:
    ``...``: batch shape (e.g. B x K modes), T: predicted steps, H: history points.

For each of acceleration, jerk and curvature there are two terms:

* **consistency**: the predicted trajectory's quantity against the ground truth's, Huber
  (``delta = 1`` in the quantity's unit) per entry;
* **feasibility**: the excess over the class limits, exactly the audit's excess
  (:mod:`kinprior.feasibility.audit`): acceleration ``relu(|a| - a_max)`` plus the longitudinal
  (``relu(a_lon - accel_max) + relu(-a_lon - decel_max)``) and lateral ``relu(|a_lat| - a_lat_max)``
  hinges; jerk ``relu(|j| - j_max)``; curvature ``relu(|kappa| - kappa_max)`` where the speed is
  at least ``v_min``.

Curvature uses ``kinematics.CURVATURE_EPS_MPS`` (0.5 m/s) in its denominator so gradients stay
bounded at low speed, and its terms are gated by speed: consistency where the ground truth's
central speed is >= ``v_min``, feasibility where the prediction's (detached) is.

Masks: ``mask`` (..., T) marks valid predicted steps (history points are valid). An entry of a
derived quantity is valid when every point it differences is valid.

Reductions: ``"mean"`` averages over valid entries (and the batch), ``"sum"`` adds them,
``"none"`` returns the per-entry tensor (0 where invalid), shape (..., n_q).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from kinprior import kinematics as K
from kinprior.feasibility.audit import resolve_limits
from kinprior.limits import AgentLimits

__all__ = [
    "HUBER_DELTA",
    "PhysicsLosses",
    "acceleration_loss",
    "curvature_loss",
    "jerk_loss",
    "physics_losses",
]

#: Huber transition of the consistency terms (m/s^2, m/s^3, 1/m respectively).
HUBER_DELTA = 1.0

_ORDER = {"velocity": 1, "acceleration": 2, "jerk": 3}


def _check(pred: torch.Tensor, dt_s: float, history: torch.Tensor | None, mask: torch.Tensor | None, order: int) -> None:
    if not torch.is_tensor(pred) or pred.ndim < 2 or pred.shape[-1] != 2:
        raise ValueError(f"pred must be a tensor of shape (..., T, 2), got {getattr(pred, 'shape', type(pred))}")
    if not (isinstance(dt_s, (int, float)) and dt_s > 0):
        raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
    n = pred.shape[-2] + (0 if history is None else history.shape[-2])
    if n < order + 1:
        raise ValueError(f"need at least {order + 1} points (history included) for this loss, got {n}")
    if mask is not None and mask.shape != pred.shape[:-1]:
        raise ValueError(f"mask must have shape {tuple(pred.shape[:-1])}, got {tuple(mask.shape)}")
    if not torch.isfinite(pred).all():
        raise ValueError("pred contains NaN or inf")


def _derived_mask(mask: torch.Tensor | None, pred: torch.Tensor, history: torch.Tensor | None, order: int) -> torch.Tensor:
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


@dataclass
class PhysicsLosses:
    """The six terms (scalars, or per-entry tensors with ``reduction="none"``)."""

    acceleration_consistency: torch.Tensor
    acceleration_feasibility: torch.Tensor
    jerk_consistency: torch.Tensor
    jerk_feasibility: torch.Tensor
    curvature_consistency: torch.Tensor
    curvature_feasibility: torch.Tensor

    def total(self, lambda_a: float = 1.0, lambda_j: float = 1.0, lambda_c: float = 1.0,
              consistency_weight: float = 1.0, feasibility_weight: float = 1.0) -> torch.Tensor:
        """``lambda_a L_a + lambda_j L_j + lambda_c L_c`` with ``L_x = w_c consistency + w_f feasibility``."""
        la = consistency_weight * self.acceleration_consistency + feasibility_weight * self.acceleration_feasibility
        lj = consistency_weight * self.jerk_consistency + feasibility_weight * self.jerk_feasibility
        lc = consistency_weight * self.curvature_consistency + feasibility_weight * self.curvature_feasibility
        return lambda_a * la + lambda_j * lj + lambda_c * lc


def _kin(traj: torch.Tensor, dt_s: float, history: torch.Tensor | None) -> K.TrajectoryKinematics:
    return K.trajectory_kinematics(traj, dt_s, history_m=history)


def acceleration_loss(pred: torch.Tensor, target: torch.Tensor | None, dt_s: float, limits: AgentLimits | str = "vehicle",
                      mask: torch.Tensor | None = None, history: torch.Tensor | None = None,
                      reduction: str = "mean") -> tuple[torch.Tensor, torch.Tensor]:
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
    lim = resolve_limits(limits)
    kp = _kin(pred, dt_s, history)
    valid = _derived_mask(mask, pred, history, 2)
    total = K.speed(kp.acceleration_mps2)
    lon, lat = kp.longitudinal_acceleration_mps2, kp.lateral_acceleration_mps2
    feas = (F.relu(total - lim.max_total_acceleration_mps2)
            + F.relu(lon - lim.max_longitudinal_acceleration_mps2)
            + F.relu(-lon - lim.max_longitudinal_deceleration_mps2)
            + F.relu(lat.abs() - lim.max_lateral_acceleration_mps2))
    if target is None:
        cons = torch.zeros_like(total)
    else:
        kt = _kin(target, dt_s, history)
        cons = _huber(kp.acceleration_mps2, kt.acceleration_mps2).sum(-1)
    return _reduce(cons, valid, reduction), _reduce(feas, valid, reduction)


def jerk_loss(pred: torch.Tensor, target: torch.Tensor | None, dt_s: float, limits: AgentLimits | str = "vehicle",
              mask: torch.Tensor | None = None, history: torch.Tensor | None = None,
              reduction: str = "mean") -> tuple[torch.Tensor, torch.Tensor]:
    """(consistency, feasibility) of the jerk, arguments as :func:`acceleration_loss`."""
    _check(pred, dt_s, history, mask, 3)
    lim = resolve_limits(limits)
    kp = _kin(pred, dt_s, history)
    valid = _derived_mask(mask, pred, history, 3)
    feas = F.relu(K.speed(kp.jerk_mps3) - lim.max_jerk_mps3)
    if target is None:
        cons = torch.zeros_like(feas)
    else:
        cons = _huber(kp.jerk_mps3, _kin(target, dt_s, history).jerk_mps3).sum(-1)
    return _reduce(cons, valid, reduction), _reduce(feas, valid, reduction)


def curvature_loss(pred: torch.Tensor, target: torch.Tensor | None, dt_s: float, limits: AgentLimits | str = "vehicle",
                   mask: torch.Tensor | None = None, history: torch.Tensor | None = None,
                   reduction: str = "mean") -> tuple[torch.Tensor, torch.Tensor]:
    """(consistency, feasibility) of the curvature, gated by speed (see the module docstring)."""
    _check(pred, dt_s, history, mask, 2)
    lim = resolve_limits(limits)
    kp = _kin(pred, dt_s, history)
    valid = _derived_mask(mask, pred, history, 2)
    v_min = lim.min_speed_for_curvature_mps
    moving = K.speed(kp.central_velocity_mps).detach() >= v_min
    feas = F.relu(kp.curvature_1pm.abs() - lim.max_curvature_1pm)  # 0 where the limit is inf
    feas_valid = valid & moving
    if target is None:
        cons, cons_valid = torch.zeros_like(feas), valid
    else:
        kt = _kin(target, dt_s, history)
        cons = _huber(kp.curvature_1pm, kt.curvature_1pm)
        cons_valid = valid & (K.speed(kt.central_velocity_mps) >= v_min)
    return _reduce(cons, cons_valid, reduction), _reduce(feas, feas_valid, reduction)


def physics_losses(pred: torch.Tensor, target: torch.Tensor | None, dt_s: float, limits: AgentLimits | str = "vehicle",
                   mask: torch.Tensor | None = None, history: torch.Tensor | None = None,
                   reduction: str = "mean") -> PhysicsLosses:
    """All six terms at once."""
    a = acceleration_loss(pred, target, dt_s, limits, mask, history, reduction)
    j = jerk_loss(pred, target, dt_s, limits, mask, history, reduction)
    c = curvature_loss(pred, target, dt_s, limits, mask, history, reduction)
    return PhysicsLosses(a[0], a[1], j[0], j[1], c[0], c[1])
