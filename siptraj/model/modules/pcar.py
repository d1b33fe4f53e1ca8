"""PGID stage 2: physics-conditioned attention refinement (PCAR)."""

from __future__ import annotations

import torch
from torch import nn

from siptraj.config import SIPTrajConfig
from siptraj.model.layers import MLP, AttentionBlock, sinusoidal_encoding
from siptraj.model.layers.basis import spline_projection


class PCAR(nn.Module):
    """``PQ = MLP(m)``; trajectory tokens ``MLP(PE(Y^j)) + time embedding``; ``MLP([tokens; PQ])``;
    temporal self-attention -> ``T~^j``; ``dY^j = MLP(T~^j)``; ``Y^j_p = Y^j + dY^j``.
    With ``physics_query`` off PQ is zero (the descriptor never enters). With ``trajectory_basis``
    > 0 the residual is projected onto that many cubic B-splines.

    Shapes: Y (B, K, T_f, 2), phys (B, 6) -> Y_p (B, K, T_f, 2), tokens (B, K, T_f, pcar_dim).

    ``bounded_rollout`` head (``controls`` (B, K, T_f, 2) of Y and ``integrate`` given): the
    residual refines the controls, ``U_p = U + dU``, ``Y_p = integrate(U_p)``; returns U_p too.
    """

    n_freqs = 8

    def __init__(self, config: SIPTrajConfig) -> None:
        super().__init__()
        Dp = config.pcar_dim
        self.use_phys = config.physics_query
        self.pq = MLP(6, Dp, Dp)
        self.token = MLP(2 * 2 * self.n_freqs, Dp, Dp)
        self.time = nn.Parameter(torch.randn(config.future_steps, Dp) * 0.02)
        self.couple = MLP(2 * Dp, Dp, Dp)
        self.temporal = AttentionBlock(Dp, config.n_heads, config.dropout)
        self.residual = MLP(Dp, Dp, 2)
        self.register_buffer(
            "smooth",
            spline_projection(config.future_steps, config.trajectory_basis or config.future_steps),
            persistent=False,
        )
        nn.init.normal_(self.residual.net[-1].weight, std=1e-3)
        nn.init.zeros_(self.residual.net[-1].bias)

    def forward(self, Y: torch.Tensor, phys: torch.Tensor, controls: torch.Tensor | None = None, integrate=None):
        """Refine Y (or its controls, with ``integrate``); shapes in the class docstring."""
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
        if integrate is not None:
            controls_p = controls + delta
            return integrate(controls_p), x, controls_p
        return Y + delta, x
