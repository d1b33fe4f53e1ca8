"""HASE stage 3: global scene-context fusion (GSF) and the dense-future refinement."""

from __future__ import annotations

import torch
from torch import nn

from siptraj.config import AblationConfig, DataConfig, EncoderConfig
from siptraj.model.layers import MLP, AttentionBlock, FeedForward, SinusoidalPositionEncoder


class GlobalSceneFusion(nn.Module):
    """``F^c = LN(F~ + Attn(F~ + psi_a(P^a), Z + psi_s(P^s), Z))``, then agent self-attention with
    ``F^c + psi_a(P^a)`` as queries and keys, and a residual FFN -> C. With ``gsf`` off
    (ablations A1, A2) C = F~.

    Shapes: F~ (B, N, D), agent_valid (B, N), agent_pos (B, N, 2), Z (B, M, D), ref (B, M, 2) -> C (B, N, D).
    """

    def __init__(self, encoder: EncoderConfig, ablations: AblationConfig) -> None:
        super().__init__()
        D, h = encoder.hidden_dim, encoder.n_heads
        self.enabled = ablations.gsf
        if not self.enabled:  # ablations A1, A2: nothing to build
            return
        self.psi_a = SinusoidalPositionEncoder(2, D)
        self.psi_s = SinusoidalPositionEncoder(2, D)
        self.cross = AttentionBlock(D, h, encoder.dropout)
        self.social = AttentionBlock(D, h, encoder.dropout)
        self.ffn = FeedForward(D)

    def forward(
        self, Ft: torch.Tensor, agent_valid: torch.Tensor, agent_pos: torch.Tensor, Z: torch.Tensor, ref: torch.Tensor
    ) -> torch.Tensor:
        """Forward pass; shapes in the class docstring."""
        if not self.enabled:
            return Ft
        pa = self.psi_a(agent_pos)
        Fc = self.cross(Ft, Z, pos_q=pa, pos_k=self.psi_s(ref))
        C = self.ffn(self.social(Fc, Fc, valid=agent_valid, pos_q=pa, pos_k=pa))
        return C * agent_valid[..., None]


class DenseFuture(nn.Module):
    """A coarse future for every agent, encoded back into its context token.

    ``(mu, log_b) = MLP(c_i)``: (T_f, 2) offsets from the agent's current position (target
    frame) and Laplace log-scales; ``c_i <- LN(c_i + MLP([c_i; enc(mu_i)]))``.

    Shapes: C (B, N, D), agent_valid (B, N) -> C (B, N, D), future (B, N, T_f, 4) ``[mu_x, mu_y, log_b_x, log_b_y]``.
    """

    def __init__(self, encoder: EncoderConfig, data: DataConfig) -> None:
        super().__init__()
        D, T = encoder.hidden_dim, data.future_steps
        self.T = T
        self.head = MLP(D, D, T * 4)
        self.encode = MLP(T * 2, D, D)
        self.fuse = MLP(2 * D, D, D)
        self.norm = nn.LayerNorm(D)

    def forward(self, C: torch.Tensor, agent_valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Forward pass; shapes in the class docstring."""
        B, N, _ = C.shape
        fut = self.head(C).view(B, N, self.T, 4)
        mu = fut[..., :2]
        enc = self.encode(mu.detach().flatten(-2) / 10.0)
        C = self.norm(C + self.fuse(torch.cat([C, enc], -1))) * agent_valid[..., None]
        return C, fut
