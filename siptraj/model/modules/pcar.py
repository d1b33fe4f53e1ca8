"""PGID stage 2: physics-conditioned attention refinement (PCAR)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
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

    With ``factored`` (the default) the coupling's first layer is applied by parts, the same sum
    in another order: with ``tok = W_t h + b_t + time`` (``h`` the token MLP's last hidden
    layer) and the coupling's first weight split as ``[W_a, W_b]``::

        W_a tok + W_b pq + b = (W_a W_t) h + (W_a (b_t + time) + b) + W_b pq

    so the products act on the (B K T_f) steps once, at width pcar_dim, and ``W_b pq`` once per
    scene (PQ is the same at every step of every mode), instead of twice at width 2 pcar_dim.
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
        #: the coupling's first layer by parts (class docstring); off: on the concatenation
        self.factored = True

    def forward(
        self, Y: torch.Tensor, phys: torch.Tensor, parameters: torch.Tensor, head: ModeHead
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Refine the mode's parameters; shapes in the class docstring."""
        B, K, T, _ = Y.shape
        x = self._coupled(sinusoidal_encoding(Y, self.n_freqs, 200.0), phys).reshape(B * K, T, -1)
        Dp = x.shape[-1]
        x = self.temporal(x, x).view(B, K, T, Dp)
        delta = torch.einsum("ts,bksc->bktc", self.smooth, self.residual(x))
        parameters_p = parameters + delta
        return head(parameters_p), x, parameters_p

    def _coupled(self, encoded: torch.Tensor, phys: torch.Tensor) -> torch.Tensor:
        """``couple([token(encoded) + time; PQ])``: (B, K, T_f, 4 n_freqs), (B, 6) -> (B, K, T_f, pcar_dim)."""
        B = encoded.shape[0]
        Dp = self.time.shape[-1]
        pq = self.pq(phys) if self.use_phys else phys.new_zeros(B, Dp)  # (B, Dp): the same at every step
        if not self.factored:
            tok = self.token(encoded) + self.time
            return self.couple(torch.cat([tok, pq[:, None, None].expand_as(tok)], -1))
        hidden = self.token.net[:-1](encoded)  # the token MLP up to its last layer
        last, first = self.token.net[-1], self.couple.net[0]
        w_a, w_b = first.weight[:, :Dp], first.weight[:, Dp:]
        per_step = F.linear(self.time + last.bias, w_a, first.bias)  # (T_f, Dp)
        per_scene = pq @ w_b.T  # (B, Dp)
        pre = F.linear(hidden, w_a @ last.weight) + per_step + per_scene[:, None, None]
        return self.couple.net[1:](pre)
