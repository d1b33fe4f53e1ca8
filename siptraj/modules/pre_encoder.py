"""Pre-encoder: agent histories -> social-temporal context H and agent tokens F."""

from __future__ import annotations

import torch
from torch import nn

from siptraj.config import N_AGENT_FEATURES, SIPTrajConfig
from siptraj.layers import MLP, AttentionBlock, FeedForward, SinusoidalPositionEncoder


class PreEncoder(nn.Module):
    """Two representations of the histories, kept apart as in the paper.

    * ``H`` (social-temporal): per-step MLP, time encoding, ``temporal_layers`` of masked
      self-attention over each agent's steps, masked max-pool over steps, then
      ``social_layers`` of masked self-attention over agents (positions encoded).
    * ``F`` (agent tokens): a PointNet-style polyline encoder over the steps (per-step MLP,
      max-pool, concatenate the pooled feature to each step, MLP, max-pool).

    Shapes: agent_hist (B, N, T_h, 18), agent_mask (B, N, T_h), agent_pos (B, N, 2) ->
    H (B, N, D) (None with ``a2s`` off, where nothing reads it), F (B, N, D); rows of padded
    agents are zero.
    """

    def __init__(self, config: SIPTrajConfig) -> None:
        super().__init__()
        D, h = config.hidden_dim, config.n_heads
        self.poly_in = MLP(N_AGENT_FEATURES, D, D)
        self.poly_mid = MLP(2 * D, D, D)
        self.with_context = config.a2s  # H feeds only A2S; without it only F is built
        if not self.with_context:
            return
        self.step_in = MLP(N_AGENT_FEATURES, D, D)
        self.time_pe = SinusoidalPositionEncoder(1, D, n_freqs=8, max_period=20.0)
        self.temporal = nn.ModuleList([AttentionBlock(D, h, config.dropout) for _ in range(config.temporal_layers)])
        self.temporal_ffn = nn.ModuleList([FeedForward(D) for _ in range(config.temporal_layers)])
        self.pos_pe = SinusoidalPositionEncoder(2, D)
        self.social = nn.ModuleList([AttentionBlock(D, h, config.dropout) for _ in range(config.social_layers)])
        self.social_ffn = nn.ModuleList([FeedForward(D) for _ in range(config.social_layers)])

    @staticmethod
    def _maxpool(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        x = x.masked_fill(~mask[..., None], float("-inf")).amax(dim=-2)
        return torch.where(torch.isfinite(x), x, torch.zeros_like(x))

    def forward(
        self, agent_hist: torch.Tensor, agent_mask: torch.Tensor, agent_pos: torch.Tensor
    ) -> tuple[torch.Tensor | None, torch.Tensor]:
        """Forward pass; shapes in the class docstring.

        The per-agent work (both polyline MLPs, the temporal attention) runs on the V valid agent
        slots only, packed to (V, T_h, .), and is scattered back to (B, N, .) with zero rows for the
        padding: on Argoverse 1 about 9 of the 16 slots are agents, so this is what a padded slot
        would otherwise cost. A padded slot's features never reach a valid one (every per-agent
        operation is row-wise, and the social attention masks the padding), so the outputs equal
        the unpacked computation's up to float rounding (tested).
        """
        B, N, T, C = agent_hist.shape
        valid = agent_mask.any(-1)  # (B, N)
        rows = valid.reshape(-1).nonzero().squeeze(1)  # (V,) flat indices of the valid slots
        hist = agent_hist.reshape(B * N, T, C).index_select(0, rows)  # (V, T, C)
        m = agent_mask.reshape(B * N, T).index_select(0, rows)  # (V, T)
        f = self.poly_in(hist)
        pooled = self._maxpool(f, m)
        f = self.poly_mid(torch.cat([f, pooled[:, None].expand_as(f)], -1))
        F = self._unpack(self._maxpool(f, m), rows, B, N)
        if not self.with_context:
            return None, F
        x = self.step_in(hist) + self.time_pe(hist[..., -1:])  # (V, T, D)
        for attn, ffn in zip(self.temporal, self.temporal_ffn):
            x = ffn(attn(x, x, valid=m))
        H = self._unpack(self._maxpool(x, m), rows, B, N)
        pe = self.pos_pe(agent_pos)
        for attn, ffn in zip(self.social, self.social_ffn):
            H = ffn(attn(H, H, valid=valid, pos_q=pe, pos_k=pe))
        return H * valid[..., None], F

    @staticmethod
    def _unpack(x: torch.Tensor, rows: torch.Tensor, B: int, N: int) -> torch.Tensor:
        """(V, D) rows of the valid slots -> (B, N, D), zero at the padded slots."""
        out = x.new_zeros(B * N, x.shape[-1])
        return out.index_copy(0, rows, x).view(B, N, -1)
