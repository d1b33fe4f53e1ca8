"""Pre-encoder: agent histories -> social-temporal context H and agent tokens F."""

from __future__ import annotations

import torch
from torch import nn

from siptraj.config import N_AGENT_FEATURES, AblationConfig, EncoderConfig
from siptraj.model.layers import MLP, AttentionBlock, FeedForward, SinusoidalPositionEncoder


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

    def __init__(self, encoder: EncoderConfig, ablations: AblationConfig) -> None:
        super().__init__()
        D, h = encoder.hidden_dim, encoder.n_heads
        self.poly_in = MLP(N_AGENT_FEATURES, D, D)
        self.poly_mid = MLP(2 * D, D, D)
        self.packed = True  # compute the valid agent slots only (see forward)
        #: poly_mid's first layer by parts, its pooled half once per agent (the same values up to
        #: float rounding); off: on the concatenation of every step with the pooled feature
        self.factored = True
        self.with_context = ablations.a2s  # H feeds only A2S; without it only F is built
        if not self.with_context:
            return
        self.step_in = MLP(N_AGENT_FEATURES, D, D)
        self.time_pe = SinusoidalPositionEncoder(1, D, n_freqs=8, max_period=20.0)
        self.temporal = nn.ModuleList([AttentionBlock(D, h, encoder.dropout) for _ in range(encoder.temporal_layers)])
        self.temporal_ffn = nn.ModuleList([FeedForward(D) for _ in range(encoder.temporal_layers)])
        self.pos_pe = SinusoidalPositionEncoder(2, D)
        self.social = nn.ModuleList([AttentionBlock(D, h, encoder.dropout) for _ in range(encoder.social_layers)])
        self.social_ffn = nn.ModuleList([FeedForward(D) for _ in range(encoder.social_layers)])

    @staticmethod
    def _maxpool(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        x = x.masked_fill(~mask[..., None], float("-inf")).amax(dim=-2)
        return torch.where(torch.isfinite(x), x, torch.zeros_like(x))

    def _per_agent(self, hist: torch.Tensor, m: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The row-wise part, on M agent histories: hist (M, T_h, 18), m (M, T_h) -> the pooled
        polyline token (M, D) and the pooled temporal feature (M, D) (None without context)."""
        f = self.poly_in(hist)
        pooled = self._maxpool(f, m)
        if self.factored:  # W [f; pooled] + b = W_f f + (W_p pooled + b), the second once per agent
            first = self.poly_mid.net[0]
            D = f.shape[-1]
            pre = nn.functional.linear(f, first.weight[:, :D])
            pre = pre + nn.functional.linear(pooled, first.weight[:, D:], first.bias)[:, None]
            f = self.poly_mid.net[1:](pre)
        else:
            f = self.poly_mid(torch.cat([f, pooled[:, None].expand_as(f)], -1))
        F = self._maxpool(f, m)
        if not self.with_context:
            return F, None
        x = self.step_in(hist) + self.time_pe(hist[..., -1:])  # (M, T_h, D)
        for attn, ffn in zip(self.temporal, self.temporal_ffn):
            x = ffn(attn(x, x, valid=m))
        return F, self._maxpool(x, m)

    def forward(
        self, agent_hist: torch.Tensor, agent_mask: torch.Tensor, agent_pos: torch.Tensor
    ) -> tuple[torch.Tensor | None, torch.Tensor]:
        """Forward pass; shapes in the class docstring.

        With ``packed`` (the default) the row-wise work (both polyline MLPs, the temporal
        attention) runs on the V valid agent slots only, gathered to (V, T_h, .), and is scattered
        back to (B, N, .) with zero rows at the padding: on Argoverse 1 about 9 of the 16 slots
        hold an agent. A padded slot never reaches a valid one (the row-wise work is per row, the
        social attention masks the padding), so both layouts give the same outputs and gradients
        up to float rounding (tested); ``packed = False`` computes every slot, the former layout.
        """
        B, N, T, C = agent_hist.shape
        valid = agent_mask.any(-1)  # (B, N)
        if self.packed:
            rows = valid.reshape(-1).nonzero().squeeze(1)  # (V,) flat indices of the valid slots
            F, H = self._per_agent(
                agent_hist.reshape(B * N, T, C).index_select(0, rows),
                agent_mask.reshape(B * N, T).index_select(0, rows),
            )
            F = agent_hist.new_zeros(B * N, F.shape[-1]).index_copy(0, rows, F).view(B, N, -1)
            if H is not None:
                H = agent_hist.new_zeros(B * N, H.shape[-1]).index_copy(0, rows, H).view(B, N, -1)
        else:
            F, H = self._per_agent(agent_hist.reshape(B * N, T, C), agent_mask.reshape(B * N, T))
            F = F.view(B, N, -1) * valid[..., None]
            H = None if H is None else H.view(B, N, -1)
        if H is None:
            return None, F
        pe = self.pos_pe(agent_pos)
        for attn, ffn in zip(self.social, self.social_ffn):
            H = ffn(attn(H, H, valid=valid, pos_q=pe, pos_k=pe))
        return H * valid[..., None], F
