"""PGID stage 3: the iterative physics-guided decoder layer and its GMM head."""

from __future__ import annotations

import torch
from torch import nn

from siptraj.config import SIPTrajConfig
from siptraj.model.layers import MLP, AttentionBlock, DeformableBEVAttention, FeedForward, SinusoidalPositionEncoder
from siptraj.model.layers.basis import spline_projection
from siptraj.model.modules.heads import ModeHead

#: log-scales of the GMM are clamped to this range (metres: 1.8 cm .. 148 m).
LOG_SCALE_RANGE = (-4.0, 5.0)


class GMMHead(nn.Module):
    """Content -> per-step bivariate Gaussians as a residual on the detached mode, and logits.

    Shapes: content (B, K, D), parameters_p (B, K, T_f, 2) (PCAR's refined mode parameters, see
    :mod:`siptraj.model.modules.heads`) -> gmm (B, K, T_f, 5) ``[mu_x, mu_y, log_sx, log_sy, rho]``,
    logits (B, K), parameters (B, K, T_f, 2). The first two outputs are a residual on the detached
    parameters, ``U = stopgrad(U_p) + delta``, and ``mu = head(U)``: with the ``positions`` head
    ``mu = stopgrad(Y_p) + delta``, with ``bounded_rollout`` the rollout of the refined controls.
    With ``trajectory_basis`` > 0 the per-step outputs are projected onto that many cubic
    B-splines (smooth residuals).
    """

    def __init__(self, config: SIPTrajConfig) -> None:
        super().__init__()
        D, self.T = config.encoder.hidden_dim, config.data.future_steps
        self.reg = MLP(D, D, self.T * 5)
        basis = config.decoder.trajectory_basis or self.T
        self.register_buffer("smooth", spline_projection(self.T, basis), persistent=False)
        # no bias on the logit: softmax is shift invariant, a shared bias would get no gradient
        self.cls = nn.Sequential(nn.Linear(D, D), nn.LayerNorm(D), nn.ReLU(), nn.Linear(D, 1, bias=False))

    def forward(
        self, content: torch.Tensor, parameters_p: torch.Tensor, head: ModeHead
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Gaussians, logits and the mode parameters; shapes in the class docstring."""
        B, K, _ = content.shape
        out = torch.einsum("ts,bksc->bktc", self.smooth, self.reg(content).view(B, K, self.T, 5))
        log_s = out[..., 2:4].clamp(*LOG_SCALE_RANGE)
        rho = 0.95 * torch.tanh(out[..., 4:5])
        parameters = parameters_p.detach() + out[..., :2]
        mu = head(parameters)
        return torch.cat([mu, log_s, rho], -1), self.cls(content)[..., 0], parameters


class DecoderLayer(nn.Module):
    """One iteration: positional query from I and the endpoint of Y^j_p; mode self-attention;
    physics cross-attention (each mode to its own PCAR tokens); cross-attention to C (padded
    agents masked); deformable BEV attention at the endpoint; FFN; GMM head.

    Shapes: content (B, K, D), intention_pos (B, K, D), Y_p (B, K, T_f, 2), tokens
    (B, K, T_f, pcar_dim), C (B, N, D), agent_valid (B, N), agent_pos (B, N, 2), bev_value or
    None, bev_from_target (B, 3, 3), parameters_p (B, K, T_f, 2) the parameters of Y_p ->
    content (B, K, D), gmm (B, K, T_f, 5), logits (B, K), parameters (B, K, T_f, 2) of the means.
    """

    def __init__(self, config: SIPTrajConfig, value_channels: int) -> None:
        super().__init__()
        enc = config.encoder
        D, h = enc.hidden_dim, enc.n_heads
        self.end_pe = SinusoidalPositionEncoder(2, D)
        self.pos = MLP(2 * D, D, D)
        self.self_attn = AttentionBlock(D, h, enc.dropout)
        self.tok_proj = nn.Linear(config.decoder.pcar_dim, D)
        self.phys_attn = AttentionBlock(D, h, enc.dropout)
        self.agent_pe = SinusoidalPositionEncoder(2, D)
        self.scene_attn = AttentionBlock(D, h, enc.dropout)
        if config.ablations.use_bev:  # the BEV parts exist only where they are used
            self.deform = DeformableBEVAttention(D, h, enc.deform_points, enc.deform_offset_m, value_channels)
            self.norm = nn.LayerNorm(D)
        self.ffn = FeedForward(D)
        self.head = GMMHead(config)

    def forward(
        self,
        content: torch.Tensor,
        intention_pos: torch.Tensor,
        Y_p: torch.Tensor,
        tokens: torch.Tensor,
        C: torch.Tensor,
        agent_valid: torch.Tensor,
        agent_pos: torch.Tensor,
        bev_value: torch.Tensor | None,
        bev_from_target: torch.Tensor,
        parameters_p: torch.Tensor,
        head: ModeHead,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """One decoder iteration; shapes in the class docstring."""
        end = Y_p[:, :, -1].detach()
        pos = self.pos(torch.cat([intention_pos, self.end_pe(end)], -1))
        x = self.self_attn(content, content, pos_q=pos, pos_k=pos)
        x = self.phys_attn(x, tokens, pos_q=pos, kv_in=self.tok_proj)  # keys tok_proj(tokens), folded in
        x = self.scene_attn(x, C, valid=agent_valid, pos_q=pos, pos_k=self.agent_pe(agent_pos))
        if bev_value is not None:
            x = self.norm(x + self.deform(x + pos, end, bev_value, bev_from_target))
        x = self.ffn(x)
        gmm, logits, parameters = self.head(x, parameters_p, head)
        return x, gmm, logits, parameters
