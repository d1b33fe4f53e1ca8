"""Multilayer perceptrons."""

from __future__ import annotations

import torch
from torch import nn


class MLP(nn.Module):
    """``Linear -> (LayerNorm) -> ReLU`` repeated, then a last ``Linear``.

    Shapes: (..., in_dim) -> (..., out_dim).
    """

    def __init__(self, in_dim: int, hidden_dim: int, out_dim: int, n_layers: int = 2, norm: bool = True) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        d = in_dim
        for _ in range(n_layers - 1):
            layers += [nn.Linear(d, hidden_dim)] + ([nn.LayerNorm(hidden_dim)] if norm else []) + [nn.ReLU()]
            d = hidden_dim
        layers.append(nn.Linear(d, out_dim))
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(..., in_dim) -> (..., out_dim)."""
        return self.net(x)


class FeedForward(nn.Module):
    """Transformer FFN with residual and post-norm: ``LN(x + W2 relu(W1 x))``. (..., D) -> (..., D)."""

    def __init__(self, dim: int, hidden_mult: int = 2, dropout: float = 0.0) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(dim, hidden_mult * dim), nn.ReLU(), nn.Dropout(dropout), nn.Linear(hidden_mult * dim, dim)
        )
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(..., D) -> (..., D): ``LN(x + FFN(x))``."""
        return self.norm(x + self.net(x))
