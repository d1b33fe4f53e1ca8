"""Gated fusion and gated residuals."""

from __future__ import annotations

import torch
from torch import nn


class GatedResidual(nn.Module):
    """``LN(f + sigmoid(W_g [f; s]) * s)``: write ``s`` into ``f`` through a learned gate.

    Shapes: f (..., D), s (..., D) -> (..., D).
    """

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.gate = nn.Linear(2 * dim, dim)
        self.norm = nn.LayerNorm(dim)

    def forward(self, f: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """(..., D) ``f`` with (..., D) ``s`` gated in -> (..., D)."""
        return self.norm(f + torch.sigmoid(self.gate(torch.cat([f, s], dim=-1))) * s)


class GatedFusion(nn.Module):
    """``GateFuse(x, c, e) = LN(x + e + sigmoid(W_g [x; c; e]) * W_c c)``.

    The paper's ``GateFuse`` of the modulated query ``x``, the agent context ``c`` and the
    reference embedding ``e`` (the paper leaves its form open; this is the choice, see
    docs/siptraj.md). Shapes: x, c, e (..., D) -> (..., D).
    """

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.gate = nn.Linear(3 * dim, dim)
        self.value = nn.Linear(dim, dim)
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor, c: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
        """(..., D) query ``x``, context ``c`` and reference embedding ``e`` -> (..., D) fused."""
        g = torch.sigmoid(self.gate(torch.cat([x, c, e], dim=-1)))
        return self.norm(x + e + g * self.value(c))
