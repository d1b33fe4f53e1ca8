"""PGID stage 2: physics-conditioned attention refinement (PCAR)."""

from __future__ import annotations

import torch
from torch import nn

from siptraj.config import SIPTrajConfig
from siptraj.model.layers import MLP, AttentionBlock, sinusoidal_encoding
from siptraj.model.layers.basis import spline_projection
from siptraj.model.modules.heads import ModeHead


class PCAR(nn.Module):
    """``PQ = MLP(m)``; trajectory tokens ``MLP(PE(Y^j)) + time embedding``; ``MLP([tokens; PQ])``;
    temporal self-attention -> ``T~^j``; ``dU^j = MLP(T~^j)``; the mode's parameters refined,
    ``U^j_p = U^j + dU^j``, and read as positions by the output head, ``Y^j_p = head(U^j_p)``
    (:mod:`siptraj.model.modules.heads`: with ``positions`` U is Y, so ``Y^j_p = Y^j + dY^j``;
    with ``bounded_rollout`` U are the controls). With ``physics_query`` off PQ is zero (the
    descriptor never enters). With ``trajectory_basis`` > 0 the residual is projected onto that
    many cubic B-splines.

    Shapes: Y (B, K, T_f, 2), phys (B, 6), parameters (B, K, T_f, 2) of Y -> Y_p (B, K, T_f, 2),
    tokens (B, K, T_f, pcar_dim), parameters_p (B, K, T_f, 2).
    """

    n_freqs = 8

    def __init__(self, config: SIPTrajConfig) -> None:
        super().__init__()
        Dp, T = config.decoder.pcar_dim, config.data.future_steps
        self.use_phys = config.ablations.physics_query
        self.pq = MLP(6, Dp, Dp)
        self.token = MLP(2 * 2 * self.n_freqs, Dp, Dp)
        self.time = nn.Parameter(torch.randn(T, Dp) * 0.02)
        self.couple = MLP(2 * Dp, Dp, Dp)
        self.temporal = AttentionBlock(Dp, config.encoder.n_heads, config.encoder.dropout)
        self.residual = MLP(Dp, Dp, 2)
        self.register_buffer("smooth", spline_projection(T, config.decoder.trajectory_basis or T), persistent=False)
        nn.init.normal_(self.residual.net[-1].weight, std=1e-3)
        nn.init.zeros_(self.residual.net[-1].bias)

    def forward(
        self, Y: torch.Tensor, phys: torch.Tensor, parameters: torch.Tensor, head: ModeHead
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Refine the mode's parameters; shapes in the class docstring."""
        B, K, T, _ = Y.shape
        tok = self.token(sinusoidal_encoding(Y, self.n_freqs, 200.0)) + self.time
        Dp = tok.shape[-1]
        if self.use_phys:
            pq = self.pq(phys)[:, None, None].expand(B, K, T, Dp)
        else:
            pq = torch.zeros_like(tok)
        x = self.couple(torch.cat([tok, pq], -1)).reshape(B * K, T, Dp)
        x = self.temporal(x, x).view(B, K, T, Dp)
        delta = torch.einsum("ts,bksc->bktc", self.smooth, self.residual(x))
        parameters_p = parameters + delta
        return head(parameters_p), x, parameters_p
