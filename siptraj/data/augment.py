"""Training-time augmentation: the mirror image of a target-centric sample.

A sample lives in its target's frame (target at the origin, heading along +x). Its mirror image
across the target's heading axis, ``(x, y) -> (x, -y)``, is the same scene driven with every
left and right exchanged: every position, velocity, acceleration and future has its ``y``
negated, every heading ``psi -> -psi`` (so ``sin psi`` flips, ``cos psi`` does not), the signed
curvature of the descriptor flips, and the BEV is read through the mirrored frame:

    bev_from_target' = bev_from_target @ diag(1, -1, 1)

which is exact for every BEV channel that is a scalar field (occupancy, returns, paint, the
track sweep). A channel that encodes a direction relative to the BEV's x axis as
``0.5 + 0.45 sin(theta)`` (0 where there is none, :data:`SIN_CODED_BEV_CHANNELS`) is mirrored
too: ``theta -> -theta``, so ``v -> 1 - v`` where ``v > 0``.

The mirror is a bijection on the data (applying it twice gives the sample back, tested) and
makes left- and right-hand traffic equally likely: :class:`siptraj.training.train.TrainConfig`'s
``mirror_prob`` sets the share of training samples mirrored per step (0 = off, the default).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import torch

from kinprior.smoothing.descriptor import DESCRIPTOR_FIELDS
from siptraj.data.batch import Batch
from siptraj.config import AGENT_FEATURES

__all__ = ["SIN_CODED_BEV_CHANNELS", "mirror_batch"]

#: BEV channels holding ``0.5 + 0.45 sin(theta)`` of a direction (Argoverse 1's lane flow).
SIN_CODED_BEV_CHANNELS = frozenset({"flow_sin"})

_HIST_SIGNED = [AGENT_FEATURES.index(f) for f in ("y_m", "vy_mps", "ay_mps2", "sin_heading")]
_PHYS_SIGNED = [DESCRIPTOR_FIELDS.index(f) for f in ("accel_y", "heading_y", "curvature")]


def _sign(n: int, signed: Sequence[int], like: torch.Tensor) -> torch.Tensor:
    s = torch.ones(n, dtype=like.dtype, device=like.device)
    s[list(signed)] = -1.0
    return s


def mirror_batch(batch: Batch, which: torch.Tensor, bev_channel_names: Sequence[str] | None) -> Batch:
    """The batch with the samples ``which`` mirrored across their target's heading axis.

    Args:
        batch: any :class:`siptraj.Batch`.
        which: (B,) bool, the samples to mirror.
        bev_channel_names: the BEV's channel names in order (the split's manifest), to find the
            sin-coded direction channels; ``None`` when the BEV is not read (``use_bev=False``)
            or every channel is a scalar field.

    Returns:
        A new batch (the input is not modified).
    """
    which = torch.as_tensor(which, dtype=torch.bool)
    if which.shape != (batch.batch_size,):
        raise ValueError(f"which: expected a ({batch.batch_size},) bool tensor, got shape {tuple(which.shape)}")
    if not bool(which.any()):
        return batch

    def flip_last(x: torch.Tensor | None, signs: torch.Tensor) -> torch.Tensor | None:
        if x is None:
            return None
        shape = (-1,) + (1,) * (x.dim() - 2) + (x.shape[-1],)
        return torch.where(which.view(shape[:-1] + (1,)), x * signs, x)

    y_only = _sign(2, [1], batch.agent_pos)
    hist = flip_last(batch.agent_hist, _sign(batch.agent_hist.shape[-1], _HIST_SIGNED, batch.agent_hist))
    phys_sign = _sign(batch.phys.shape[-1], _PHYS_SIGNED, batch.phys)
    m = torch.diag(torch.tensor([1.0, -1.0, 1.0], dtype=batch.bev_from_target.dtype))
    bev_from_target = torch.where(which[:, None, None], batch.bev_from_target @ m, batch.bev_from_target)
    bev = batch.bev
    signed = [i for i, name in enumerate(bev_channel_names or ()) if name in SIN_CODED_BEV_CHANNELS]
    if signed:
        bev = bev.clone()
        for c in signed:
            v = bev[:, c]
            bev[:, c] = torch.where(which[:, None, None] & (v > 0), 1.0 - v, v)
    return replace(
        batch,
        agent_hist=hist,
        agent_pos=flip_last(batch.agent_pos, y_only),
        agent_vel=flip_last(batch.agent_vel, y_only),
        agent_heading=torch.where(which[:, None], -batch.agent_heading, batch.agent_heading),
        phys=flip_last(batch.phys, phys_sign),
        phys_raw=flip_last(batch.phys_raw, phys_sign),
        bev=bev,
        bev_from_target=bev_from_target,
        fut=flip_last(batch.fut, y_only),
        agent_fut=flip_last(batch.agent_fut, y_only),
    )
