"""Feature-wise linear modulation (Perez et al., 2018)."""

from __future__ import annotations

import torch
from torch import nn


class FiLM(nn.Module):
    """``x * (1 + gamma(c)) + beta(c)``; the modulation starts at identity (zero-initialised).

    Shapes: x (..., D), condition (..., D_c) broadcastable to x's leading dims -> (..., D).
    """

    def __init__(self, dim: int, cond_dim: int) -> None:
        super().__init__()
        self.to_gamma_beta = nn.Linear(cond_dim, 2 * dim)
        nn.init.zeros_(self.to_gamma_beta.weight)
        nn.init.zeros_(self.to_gamma_beta.bias)

    def forward(self, x: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        """(..., D) features modulated by the (..., D_c) condition -> (..., D)."""
        gamma, beta = self.to_gamma_beta(condition).chunk(2, dim=-1)
        return x * (1.0 + gamma) + beta
