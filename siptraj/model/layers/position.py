"""Sinusoidal position encodings of metric coordinates and of time."""

from __future__ import annotations

import math

import torch
from torch import nn


def sinusoidal_encoding(x: torch.Tensor, n_freqs: int, max_period: float) -> torch.Tensor:
    """Sinusoids of each coordinate at geometric frequencies.

    ``PE(x)_k = [sin(x w_k), cos(x w_k)]`` with ``w_k = (2 pi / max_period) * max_period ** (k / n_freqs)``
    for ``k = 0 .. n_freqs - 1``: the slowest wave has period ``max_period`` (in the units of ``x``),
    the fastest ``max_period ** (1 / n_freqs)``.

    Shapes: (..., C) -> (..., C * 2 * n_freqs).
    """
    k = torch.arange(n_freqs, dtype=x.dtype, device=x.device)
    w = (2.0 * math.pi / max_period) * max_period ** (k / n_freqs)
    arg = x[..., None] * w  # (..., C, F)
    return torch.cat([arg.sin(), arg.cos()], dim=-1).flatten(-2)


class SinusoidalPositionEncoder(nn.Module):
    """``phi(PE(x))``: sinusoids then a small MLP to the hidden size. (..., C) -> (..., D)."""

    def __init__(self, in_dim: int, dim: int, n_freqs: int = 16, max_period: float = 200.0) -> None:
        super().__init__()
        self.n_freqs, self.max_period = n_freqs, max_period
        self.proj = nn.Sequential(nn.Linear(in_dim * 2 * n_freqs, dim), nn.ReLU(), nn.Linear(dim, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(..., C) coordinates -> (..., D) encodings."""
        return self.proj(sinusoidal_encoding(x, self.n_freqs, self.max_period))
