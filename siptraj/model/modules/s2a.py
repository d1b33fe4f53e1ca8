"""HASE stage 2: scene-to-agent grounding (S2A) and relation-biased refinement."""

from __future__ import annotations

import torch
from torch import nn

from siptraj.config import AblationConfig, EncoderConfig
from siptraj.model.layers import MLP, GatedResidual, SinusoidalPositionEncoder
from siptraj.model.layers.attention import MultiHeadAttention, gather_neighbours, nearest

N_PAIR_FEATURES = 8


def pair_relation(pos: torch.Tensor, vel: torch.Tensor, heading: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``r_ij`` for agent i and its neighbours j = index[i].

    Features (scaled by 10 m, 10 m/s): relative displacement ``p_j - p_i``, distance, relative
    velocity ``v_j - v_i``, approaching speed ``-(d . dv) / |d|`` (> 0 when closing), and the
    longitudinal / lateral offsets of j in i's heading frame.

    Shapes: pos, vel (B, N, 2), heading (B, N), index (B, N, k) -> (B, N, k, 8).
    """
    pj = gather_neighbours(pos, index)
    vj = gather_neighbours(vel, index)
    d = pj - pos[:, :, None]
    dv = vj - vel[:, :, None]
    dist = d.norm(dim=-1, keepdim=True)
    approach = -(d * dv).sum(-1, keepdim=True) / dist.clamp_min(1e-3)
    c, s = heading.cos()[..., None, None], heading.sin()[..., None, None]
    lon = c * d[..., :1] + s * d[..., 1:]
    lat = -s * d[..., :1] + c * d[..., 1:]
    return torch.cat([d, dist, dv, approach, lon, lat], -1) / 10.0


class SceneToAgent(nn.Module):
    """S2A grounding then relation refinement.

    Grounding: agent i attends to its ``K_s`` nearest scene tokens,
    ``s_i = Attn(f_i + psi_a(p_i), Z_N + psi_s(P_N), Z_N)``, ``f^_i = LN(f_i + sigmoid(W_g[f_i; s_i]) s_i)``.
    Relations: over its ``K_n`` nearest valid agents, per-head logits get
    ``phi_aa(r_ij) - d_ij / sigma_d``; ``F~ = f^ + alpha * update`` with learnable alpha.

    With ``s2a_rel`` off (ablation A1) the scene memory is average-pooled onto every agent
    token instead: ``F~ = LN(f + W mean_m z_m)``.

    Shapes: F (B, N, D), agent_valid (B, N), agent_pos/vel (B, N, 2), agent_heading (B, N),
    Z (B, M, D), ref (B, M, 2) -> F~ (B, N, D).
    """

    def __init__(self, encoder: EncoderConfig, ablations: AblationConfig) -> None:
        super().__init__()
        D, h = encoder.hidden_dim, encoder.n_heads
        self.enabled = ablations.s2a_rel
        self.k_scene, self.k_neighbours, self.sigma_m = encoder.k_scene, encoder.k_neighbours, encoder.relation_sigma_m
        self.n_heads = h
        if not self.enabled:  # ablation A1: only the pooling exists
            self.norm = nn.LayerNorm(D)
            self.pool = nn.Linear(D, D)
            return
        self.psi_a = SinusoidalPositionEncoder(2, D)
        self.psi_s = SinusoidalPositionEncoder(2, D)
        self.ground = MultiHeadAttention(D, h, encoder.dropout)
        self.gate = GatedResidual(D)
        self.phi_aa = MLP(N_PAIR_FEATURES, D // 2, h, n_layers=2, norm=False)
        self.relation = MultiHeadAttention(D, h, encoder.dropout)
        self.alpha = nn.Parameter(torch.tensor(float(encoder.relation_alpha)))

    def forward(
        self,
        F: torch.Tensor,
        agent_valid: torch.Tensor,
        agent_pos: torch.Tensor,
        agent_vel: torch.Tensor,
        agent_heading: torch.Tensor,
        Z: torch.Tensor,
        ref: torch.Tensor,
    ) -> torch.Tensor:
        """Forward pass; shapes in the class docstring."""
        if not self.enabled:
            return self.norm(F + self.pool(Z.mean(dim=1))[:, None]) * agent_valid[..., None]
        idx, _, _ = nearest(agent_pos, ref, self.k_scene)
        Zn = gather_neighbours(Z, idx)
        keys = Zn + self.psi_s(gather_neighbours(ref, idx))
        s = self.ground(F + self.psi_a(agent_pos), keys, Zn)
        Fh = self.gate(F, s)

        nidx, ndist, nvalid = nearest(agent_pos, agent_pos, self.k_neighbours, agent_valid)
        r = pair_relation(agent_pos, agent_vel, agent_heading, nidx)
        bias = self.phi_aa(r) - (ndist / self.sigma_m)[..., None]
        Fn = gather_neighbours(Fh, nidx)
        upd = self.relation(Fh, Fn, Fn, valid=nvalid, bias=bias)
        return (Fh + self.alpha * upd) * agent_valid[..., None]
