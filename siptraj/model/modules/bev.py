"""BEV adapter: the value map every deformable attention samples."""

from __future__ import annotations

import torch
from torch import nn

from siptraj.config import GATHER_MIN_CHANNELS, DataConfig, EncoderConfig
from siptraj.model.layers.deformable import DeferredBEV, SharedRows


class BEVAdapter(nn.Module):
    """(B, C_b, H, W) -> the (B, C_v, H, W) value map, computed once per forward and shared.

    ``linear`` (paper preset: the BEV already holds backbone features) passes the map through
    untouched; each deformable attention's per-head value projection then acts on the sampled
    ``C_b`` channels, which equals projecting the whole map first (sampling is linear) at a
    fraction of the cost. ``conv`` (cpu preset: a few raw sensor-like channels) runs a small
    3x3 convolution, ReLU and 1x1 convolution to ``hidden_dim`` channels so the features can be
    nonlinear; with ``defer_pointwise`` (the default) the 1x1 layer is returned unapplied, as a
    :class:`DeferredBEV`, and applied to the samples instead (the same values up to float
    rounding, tested; ``defer_pointwise = False`` is the former, full-map computation).

    A map of at least :data:`~siptraj.config.GATHER_MIN_CHANNELS` channels is
    returned channels-last in memory (its shape stays (B, C, H, W)), the layout the deformable
    attentions gather rows from: ``conv`` computes it so from a channels-last input (a copy of
    the few input channels), ``linear`` copies the map once per forward unless the batch already
    holds it so (:meth:`siptraj.data.dataset.Split.batch` does, from 16 channels:
    :func:`siptraj.data.dataset.bev_tensor`). With ``channels_last``
    off the map keeps its layout and the attentions sample it by ``grid_sample``.
    """

    def __init__(self, encoder: EncoderConfig, data: DataConfig) -> None:
        super().__init__()
        self.kind = encoder.bev_adapter
        self.defer_pointwise = True
        #: hand out a map of GATHER_MIN_CHANNELS or more channels channels-last (class docstring)
        self.channels_last = True
        #: the deformable attentions' gathers add their gradients into one buffer
        #: (:class:`~siptraj.model.layers.deformable.SharedRows`; off: one dense gradient each)
        self.share_row_gradient = True
        if self.kind == "conv":
            D = encoder.hidden_dim
            self.net = nn.Sequential(nn.Conv2d(data.bev_channels, D, 3, padding=1), nn.ReLU(), nn.Conv2d(D, D, 1))
            self.out_channels = D
        else:
            self.net = nn.Identity()
            self.out_channels = data.bev_channels

    def forward(self, bev: torch.Tensor) -> torch.Tensor | DeferredBEV:
        """(B, C_b, H, W) BEV features -> the encoded map (a :class:`DeferredBEV` for ``conv``
        with ``defer_pointwise``); shapes in the class docstring."""
        if self.channels_last and self.out_channels >= GATHER_MIN_CHANNELS:
            bev = bev.contiguous(memory_format=torch.channels_last)
        if self.kind == "conv" and self.defer_pointwise:
            pointwise = self.net[2]
            x = self.net[1](self.net[0](bev))
            shared = None
            if self.share_row_gradient and x.requires_grad and x.is_contiguous(memory_format=torch.channels_last):
                shared = SharedRows(x)
            return DeferredBEV(x, pointwise.weight[:, :, 0, 0], pointwise.bias, shared)
        return self.net(bev)
