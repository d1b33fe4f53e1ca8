"""The training objective of SIPTraj.

Per decoder layer j (averaged over layers), with the positive mode ``k*`` of each sample
(the dynamic intention point nearest to the ground-truth endpoint, as MTR picks its positive
query, here among the *dynamic* points ``I``):

* ``nll``: bivariate-Gaussian negative log-likelihood of the ground truth under mode k*'s
  per-step Gaussians, mean over valid steps::

      -log N = log(2 pi) + log s_x + log s_y + 0.5 log(1 - rho^2)
               + (dx^2 / s_x^2 + dy^2 / s_y^2 - 2 rho dx dy / (s_x s_y)) / (2 (1 - rho^2))

* ``cls``: cross-entropy of the mode logits with target k*;
* ``pcar``: L1 between PCAR's refined trajectory ``Y^j_p`` of mode k* and the ground truth;

and once:

* ``intention``: smooth-L1 between ``I_{k*}`` and the ground-truth endpoint;
* ``dense``: Laplace NLL of every valid agent's coarse future (offsets from its current position);
* ``physics``: kinprior's acceleration, jerk and curvature losses (consistency with the ground
  truth's kinematics + feasibility hinge against the target class's limits) on the final
  trajectory of mode k*, with the target's last ``physics_history_steps`` observed points as
  the history prefix. Written nowhere here: :func:`kinprior.losses.physics_losses`.

* ``feasibility_all``: the same losses' feasibility hinges (weighted by the lambdas) on *every*
  mode, so the modes that are never the positive one are also kept inside the limits
  (``w_feasibility_all``; an addition to the paper, which applies its losses to the selected
  trajectory only).

Every term has a weight in the config; ``physics_losses=False`` (ablation B2) drops the last two.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

from kinprior.losses import physics_losses
from siptraj.config import SIPTrajConfig
from siptraj.data.batch import Batch
from siptraj.model.network import SIPTrajOutput

__all__ = [
    "LossTerms",
    "dense_future_nll",
    "every_mode_feasibility",
    "gaussian_nll",
    "last_valid",
    "positive_mode",
    "selected_mode_physics",
    "siptraj_loss",
]


@dataclass
class LossTerms:
    """The training loss: ``total`` (scalar, differentiable) and its named terms."""

    total: torch.Tensor
    terms: dict[str, torch.Tensor] = field(default_factory=dict)

    def as_floats(self) -> dict[str, float]:
        """Every term as a Python float (for logs)."""
        return {"total": float(self.total.detach()), **{k: float(v.detach()) for k, v in self.terms.items()}}


def last_valid(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Value at the last valid step. (B, T, C), (B, T) -> (B, C) (zeros where nothing is valid)."""
    T = mask.shape[-1]
    idx = torch.where(mask, torch.arange(T, device=mask.device), torch.full_like(mask, -1, dtype=torch.long)).amax(-1)
    out = torch.gather(values, 1, idx.clamp_min(0)[:, None, None].expand(-1, 1, values.shape[-1]))[:, 0]
    return out * (idx >= 0)[:, None]


def positive_mode(intention: torch.Tensor, fut: torch.Tensor, fut_mask: torch.Tensor) -> torch.Tensor:
    """(B, K, 2), (B, T, 2), (B, T) -> (B,) index of the intention point nearest the GT endpoint."""
    end = last_valid(fut, fut_mask)
    return (intention.detach() - end[:, None]).norm(dim=-1).argmin(-1)


def gaussian_nll(gmm: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(..., 5) ``[mu_x, mu_y, log_sx, log_sy, rho]``, (..., 2) -> (...) the bivariate NLL above."""
    dx, dy = target[..., 0] - gmm[..., 0], target[..., 1] - gmm[..., 1]
    lsx, lsy, rho = gmm[..., 2], gmm[..., 3], gmm[..., 4]
    sx, sy = lsx.exp(), lsy.exp()
    one = (1 - rho**2).clamp_min(1e-6)
    z = (dx / sx) ** 2 + (dy / sy) ** 2 - 2 * rho * dx * dy / (sx * sy)
    return math.log(2 * math.pi) + lsx + lsy + 0.5 * one.log() + z / (2 * one)


def _masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    m = mask.to(x.dtype)
    return (x * m).sum() / m.sum().clamp_min(1.0)


def _select(x: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """(B, K, ...) at (B,) -> (B, ...)."""
    return x[torch.arange(x.shape[0], device=x.device), k]


def _groups(classes: list[str], hist_ok: torch.Tensor):
    """(class, history complete?, rows) for every non-empty group: kinprior's losses take one
    class's limits and one history length at a time."""
    for cls_name in sorted(set(classes)):
        for ok in (True, False):
            rows = [i for i, c in enumerate(classes) if c == cls_name and bool(hist_ok[i]) == ok]
            if rows:
                yield cls_name, ok, torch.tensor(rows, dtype=torch.long)


def siptraj_loss(out: SIPTrajOutput, batch: Batch, config: SIPTrajConfig) -> LossTerms:
    """All terms and their weighted sum (weights ``config.losses``, the physics terms unless
    ``config.ablations.physics_losses`` is off). Needs ``batch.fut`` / ``fut_mask`` (and
    ``agent_fut`` for the dense term)."""
    if batch.fut is None or batch.fut_mask is None:
        raise ValueError("batch.fut: the loss needs the ground-truth future (fut, fut_mask)")
    w = config.losses
    fut, fmask = batch.fut, batch.fut_mask
    k = positive_mode(out.intention, fut, fmask)
    n_layers = len(out.gmm)
    nll = sum(_masked_mean(gaussian_nll(_select(g, k), fut), fmask) for g in out.gmm) / n_layers
    cls = sum(F.cross_entropy(lg, k) for lg in out.logits) / n_layers
    pcar = sum(_masked_mean((_select(y, k) - fut).abs().sum(-1), fmask) for y in out.refined) / n_layers
    end = last_valid(fut, fmask)
    intention = F.smooth_l1_loss(_select(out.intention, k), end)
    terms = {"nll": nll, "cls": cls, "pcar": pcar, "intention": intention}
    total = w.w_nll * nll + w.w_cls * cls + w.w_pcar * pcar + w.w_intention * intention

    if out.dense_future is not None and batch.agent_fut is not None and w.w_dense > 0:
        terms["dense"] = dense_future_nll(out.dense_future, batch)
        total = total + w.w_dense * terms["dense"]

    if config.ablations.physics_losses:
        groups = list(_groups(batch.target_class, batch.agent_mask[:, 0, -w.physics_history_steps :].all(-1)))
        hist = batch.agent_hist[:, 0, -w.physics_history_steps :, 0:2]
        parts = selected_mode_physics(_select(out.trajectories, k), batch, groups, hist, config)
        for name, lam in (("accel", w.lambda_a), ("jerk", w.lambda_j), ("curvature", w.lambda_c)):
            terms[name] = torch.as_tensor(parts[name], dtype=total.dtype)
            total = total + lam * terms[name]
        if w.w_feasibility_all > 0:  # the limits' hinges on every mode (no ground truth needed)
            feas = every_mode_feasibility(out.trajectories, groups, hist, config)
            terms["feasibility_all"] = torch.as_tensor(feas, dtype=total.dtype)
            total = total + w.w_feasibility_all * terms["feasibility_all"]
    return LossTerms(total, terms)


def dense_future_nll(dense_future: torch.Tensor, batch: Batch) -> torch.Tensor:
    """The ``dense`` term: Laplace NLL of every valid agent's future offsets from its current
    position under (B, N, T_f, 4) ``[mu_x, mu_y, log_b_x, log_b_y]``, mean over valid steps."""
    rel = batch.agent_fut - batch.agent_pos[:, :, None, :]
    m = batch.agent_fut_mask & batch.agent_valid[:, :, None]
    mu, log_b = dense_future[..., :2], dense_future[..., 2:].clamp(-4.0, 5.0)
    lap = ((rel - mu).abs() / log_b.exp() + log_b + math.log(2.0)).sum(-1)
    return _masked_mean(lap, m)


def selected_mode_physics(
    sel: torch.Tensor, batch: Batch, groups: list, hist: torch.Tensor, config: SIPTrajConfig
) -> dict[str, torch.Tensor | float]:
    """kinprior's losses of the positive mode ``sel`` (B, T_f, 2) against the ground truth, per
    (class, history complete?) group of :func:`_groups`, weighted by the group's share of the
    batch: ``{"accel", "jerk", "curvature"}``, each consistency plus
    ``physics_feasibility_weight`` times the hinges. ``hist`` (B, H, 2): the target's last observed points."""
    fut, fmask = batch.fut, batch.fut_mask
    B = batch.batch_size
    fw = config.losses.physics_feasibility_weight
    parts = {"accel": 0.0, "jerk": 0.0, "curvature": 0.0}
    for cls_name, ok, rows in groups:
        pl = physics_losses(
            sel[rows], fut[rows], config.data.dt_s, cls_name, mask=fmask[rows], history=hist[rows] if ok else None
        )
        w = rows.numel() / B
        parts["accel"] = parts["accel"] + w * (
            pl.acceleration_consistency + fw * pl.acceleration_feasibility + fw * pl.velocity_feasibility
        )
        parts["jerk"] = parts["jerk"] + w * (pl.jerk_consistency + fw * pl.jerk_feasibility)
        parts["curvature"] = parts["curvature"] + w * (pl.curvature_consistency + fw * pl.curvature_feasibility)
    return parts


def every_mode_feasibility(
    trajectories: torch.Tensor, groups: list, hist: torch.Tensor, config: SIPTrajConfig
) -> torch.Tensor | float:
    """The ``feasibility_all`` term: kinprior's feasibility hinges, weighted by the lambdas, on
    every mode (B, K, T_f, 2), per group of :func:`_groups` weighted by its share of the batch."""
    lam = config.losses
    B, K = trajectories.shape[:2]
    feas = 0.0
    for cls_name, ok, rows in groups:
        h = hist[rows][:, None].expand(-1, K, -1, -1) if ok else None
        pl = physics_losses(trajectories[rows], None, config.data.dt_s, cls_name, history=h)
        feas = feas + rows.numel() / B * (
            lam.lambda_a * (pl.acceleration_feasibility + pl.velocity_feasibility)
            + lam.lambda_j * pl.jerk_feasibility
            + lam.lambda_c * pl.curvature_feasibility
        )
    return feas
