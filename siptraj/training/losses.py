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

__all__ = ["LossTerms", "gaussian_nll", "positive_mode", "siptraj_loss", "last_valid"]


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
    """All terms and their weighted sum. Needs ``batch.fut`` / ``fut_mask`` (and ``agent_fut``
    for the dense term)."""
    if batch.fut is None or batch.fut_mask is None:
        raise ValueError("batch.fut: the loss needs the ground-truth future (fut, fut_mask)")
    fut, fmask = batch.fut, batch.fut_mask
    k = positive_mode(out.intention, fut, fmask)
    n_layers = len(out.gmm)
    nll = sum(_masked_mean(gaussian_nll(_select(g, k), fut), fmask) for g in out.gmm) / n_layers
    cls = sum(F.cross_entropy(lg, k) for lg in out.logits) / n_layers
    pcar = sum(_masked_mean((_select(y, k) - fut).abs().sum(-1), fmask) for y in out.refined) / n_layers
    end = last_valid(fut, fmask)
    intention = F.smooth_l1_loss(_select(out.intention, k), end)
    terms = {"nll": nll, "cls": cls, "pcar": pcar, "intention": intention}
    total = config.w_nll * nll + config.w_cls * cls + config.w_pcar * pcar + config.w_intention * intention

    if out.dense_future is not None and batch.agent_fut is not None and config.w_dense > 0:
        rel = batch.agent_fut - batch.agent_pos[:, :, None, :]
        m = batch.agent_fut_mask & batch.agent_valid[:, :, None]
        mu, log_b = out.dense_future[..., :2], out.dense_future[..., 2:].clamp(-4.0, 5.0)
        lap = ((rel - mu).abs() / log_b.exp() + log_b + math.log(2.0)).sum(-1)
        terms["dense"] = _masked_mean(lap, m)
        total = total + config.w_dense * terms["dense"]

    if config.physics_losses:
        sel = _select(out.trajectories, k)
        H = config.physics_history_steps
        hist = batch.agent_hist[:, 0, -H:, 0:2]
        hist_ok = batch.agent_mask[:, 0, -H:].all(-1)
        classes = batch.target_class
        parts = {"accel": 0.0, "jerk": 0.0, "curvature": 0.0}
        B = len(classes)
        groups = list(_groups(classes, hist_ok))
        for cls_name, ok, rows in groups:
            pl = physics_losses(
                sel[rows], fut[rows], config.dt_s, cls_name, mask=fmask[rows], history=hist[rows] if ok else None
            )
            w = rows.numel() / B
            fw = config.physics_feasibility_weight
            parts["accel"] = parts["accel"] + w * (
                pl.acceleration_consistency + fw * pl.acceleration_feasibility + fw * pl.velocity_feasibility
            )
            parts["jerk"] = parts["jerk"] + w * (pl.jerk_consistency + fw * pl.jerk_feasibility)
            parts["curvature"] = parts["curvature"] + w * (pl.curvature_consistency + fw * pl.curvature_feasibility)
        for name, lam in (("accel", config.lambda_a), ("jerk", config.lambda_j), ("curvature", config.lambda_c)):
            terms[name] = torch.as_tensor(parts[name], dtype=total.dtype)
            total = total + lam * terms[name]
        if config.w_feasibility_all > 0:  # the limits' hinges on every mode (no ground truth needed)
            K = out.trajectories.shape[1]
            feas = 0.0
            for cls_name, ok, rows in groups:
                h = hist[rows][:, None].expand(-1, K, -1, -1) if ok else None
                pl = physics_losses(out.trajectories[rows], None, config.dt_s, cls_name, history=h)
                feas = feas + rows.numel() / B * (
                    config.lambda_a * (pl.acceleration_feasibility + pl.velocity_feasibility)
                    + config.lambda_j * pl.jerk_feasibility
                    + config.lambda_c * pl.curvature_feasibility
                )
            terms["feasibility_all"] = torch.as_tensor(feas, dtype=total.dtype)
            total = total + config.w_feasibility_all * terms["feasibility_all"]
    return LossTerms(total, terms)
