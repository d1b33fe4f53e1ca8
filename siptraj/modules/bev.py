"""BEV adapter: the value map every deformable attention samples."""

from __future__ import annotations

import torch
from torch import nn

from siptraj.config import SIPTrajConfig


class BEVAdapter(nn.Module):
    """(B, C_b, H, W) -> (B, C_v, H, W), computed once per forward and shared.

    ``linear`` (paper preset: the BEV already holds backbone features) passes the map through
    untouched; each deformable attention's per-head value projection then acts on the sampled
    ``C_b`` channels, which equals projecting the whole map first (sampling is linear) at a
    fraction of the cost. ``conv`` (cpu preset: a few raw sensor-like channels) runs a small
    3x3 + 1x1 convolution to ``hidden_dim`` channels so the features can be nonlinear.
    """

    def __init__(self, config: SIPTrajConfig) -> None:
        super().__init__()
        self.kind = config.bev_adapter
        if self.kind == "conv":
            D = config.hidden_dim
            self.net = nn.Sequential(nn.Conv2d(config.bev_channels, D, 3, padding=1), nn.ReLU(), nn.Conv2d(D, D, 1))
            self.out_channels = D
        else:
            self.net = nn.Identity()
            self.out_channels = config.bev_channels

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        """(B, C_b, H, W) BEV features -> the encoded map; shapes in the class docstring."""
        return self.net(bev)
