"""HASE stage 1: agent-to-scene aggregation (A2S) and the scene-update layers."""

from __future__ import annotations

import torch
from torch import nn

from siptraj.config import AblationConfig, EncoderConfig
from siptraj.model.layers import (
    AttentionBlock,
    DeformableBEVAttention,
    FeedForward,
    FiLM,
    GatedFusion,
    SinusoidalPositionEncoder,
)
from siptraj.model.layers.attention import RelationCrossAttention

N_REF_AGENT_FEATURES = 7


def scene_reference_grid(encoder: EncoderConfig) -> torch.Tensor:
    """(M, 2) fixed scene reference positions: a g x g grid of cell centres over +-extent (m), target frame."""
    g, e = encoder.scene_grid, encoder.scene_extent_m
    c = (torch.arange(g, dtype=torch.float32) + 0.5) / g * 2 * e - e
    yy, xx = torch.meshgrid(c, c, indexing="ij")
    return torch.stack([xx.flatten(), yy.flatten()], -1)


def reference_agent_relation(
    ref_m: torch.Tensor, agent_pos: torch.Tensor, agent_vel: torch.Tensor, agent_heading: torch.Tensor
) -> torch.Tensor:
    """``r_mi``: agent i seen from reference m. (M, 2), (B, N, 2), (B, N, 2), (B, N) -> (B, M, N, 7).

    ``[dx, dy, |d|] / 10 m`` (agent minus reference), the agent's velocity / 10 m/s and its
    ``sin, cos`` heading (the reference grid is axis-aligned with the target frame, so these
    are the agent's motion expressed at m).
    """
    d = agent_pos[:, None, :, :] - ref_m[None, :, None, :]
    dist = d.norm(dim=-1, keepdim=True)
    B, M, N = d.shape[:3]
    v = agent_vel[:, None].expand(B, M, N, 2)
    hd = agent_heading[:, None].expand(B, M, N)
    return torch.cat([d / 10.0, dist / 10.0, v / 10.0, hd.sin()[..., None], hd.cos()[..., None]], -1)


class SceneUpdateLayer(nn.Module):
    """Self-attention over scene tokens, deformable attention into the BEV at ``p_m``, FFN.

    Shapes: Q (B, M, D), ref (B, M, 2), pos (B, M, D), bev_value (B, C_v, H, W) or None -> (B, M, D).
    With ``bev_value`` None (``use_bev`` off) the BEV step is skipped.
    """

    def __init__(self, encoder: EncoderConfig, ablations: AblationConfig, value_channels: int) -> None:
        super().__init__()
        D = encoder.hidden_dim
        self.self_attn = AttentionBlock(D, encoder.n_heads, encoder.dropout)
        if ablations.use_bev:  # the BEV parts exist only where they are used
            self.deform = DeformableBEVAttention(
                D, encoder.n_heads, encoder.deform_points, encoder.deform_offset_m, value_channels
            )
            self.norm = nn.LayerNorm(D)
        self.ffn = FeedForward(D)

    def forward(
        self,
        Q: torch.Tensor,
        ref: torch.Tensor,
        pos: torch.Tensor,
        bev_value: torch.Tensor | None,
        bev_from_target: torch.Tensor,
    ) -> torch.Tensor:
        """Forward pass; shapes in the class docstring."""
        Q = self.self_attn(Q, Q, pos_q=pos, pos_k=pos)
        if bev_value is not None:
            Q = self.norm(Q + self.deform(Q + pos, ref, bev_value, bev_from_target))
        return self.ffn(Q)


class AgentToScene(nn.Module):
    """A2S: agent-conditioned scene queries, then the scene-update layers -> scene memory Z.

    ``e_m = phi_p(PE(p_m))``; ``c_m = CrossAttn(e_m, h_i + phi_ra(r_mi))`` over valid agents
    (:class:`~siptraj.model.layers.attention.RelationCrossAttention`: ``phi_ra``'s output layer folded
    into the key and value projections, never materialised at width D);
    ``q_m = GateFuse(FiLM(q0_m, c_m), c_m, e_m)``. With ``a2s`` off the queries are not
    conditioned on agents: ``q_m = LN(q0_m + e_m)``.

    Shapes: H (B, N, D), agent_valid (B, N), agent_pos/vel (B, N, 2), agent_heading (B, N),
    bev_value (B, C_v, H, W) or None, bev_from_target (B, 3, 3) -> Z (B, M, D), P^s (B, M, 2).
    """

    def __init__(self, encoder: EncoderConfig, ablations: AblationConfig, value_channels: int) -> None:
        super().__init__()
        D = encoder.hidden_dim
        self.enabled = ablations.a2s
        self.register_buffer("ref", scene_reference_grid(encoder), persistent=False)
        self.ref_pe = SinusoidalPositionEncoder(2, D)
        self.base = nn.Parameter(torch.randn(encoder.n_scene_queries, D) * 0.02)
        if self.enabled:
            self.cross = RelationCrossAttention(D, encoder.n_heads, N_REF_AGENT_FEATURES, max(D // 8, 16))
            self.film = FiLM(D, D)
            self.fuse = GatedFusion(D)
        else:
            self.norm = nn.LayerNorm(D)
        self.layers = nn.ModuleList(
            [SceneUpdateLayer(encoder, ablations, value_channels) for _ in range(encoder.scene_layers)]
        )

    def forward(
        self,
        H: torch.Tensor,
        agent_valid: torch.Tensor,
        agent_pos: torch.Tensor,
        agent_vel: torch.Tensor,
        agent_heading: torch.Tensor,
        bev_value: torch.Tensor | None,
        bev_from_target: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Forward pass; shapes in the class docstring."""
        B = bev_from_target.shape[0]
        ref = self.ref[None].expand(B, -1, -1)
        e = self.ref_pe(ref)
        q0 = self.base[None].expand(B, -1, -1)
        if self.enabled:
            r = reference_agent_relation(self.ref, agent_pos, agent_vel, agent_heading)
            c = self.cross(e, H, r, valid=agent_valid)
            Q = self.fuse(self.film(q0, c), c, e)
        else:
            Q = self.norm(q0 + e)
        for layer in self.layers:
            Q = layer(Q, ref, e, bev_value, bev_from_target)
        return Q, ref
