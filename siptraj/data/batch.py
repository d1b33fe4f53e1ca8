"""The input batch of SIPTraj, its collation and its validation against the data contract.

Shapes (B batch, N agents with the target in slot 0, T_h history steps with the current step
last, T_f future steps, C_b x H x W BEV):

=================  ==================  ====================================================
field              shape               meaning
=================  ==================  ====================================================
agent_hist         (B, N, T_h, 18)     per-step features, :data:`siptraj.config.AGENT_FEATURES`
agent_mask         (B, N, T_h) bool    valid steps; a padded agent is all False
agent_pos          (B, N, 2)           current position, target frame (m)
agent_vel          (B, N, 2)           current velocity, target frame (m/s)
agent_heading      (B, N)              current heading, target frame (rad)
phys               (B, 6)              normalised kinprior descriptor of the target
bev                (B, C_b, H, W)      BEV features in their own frame
bev_from_target    (B, 3, 3)           target metres -> BEV normalised grid ``[-1, 1]^2``
fut, fut_mask      (B, T_f, 2), bool   target ground truth (optional)
agent_fut(_mask)   (B, N, T_f, 2)      all agents' futures (optional, dense-future loss)
=================  ==================  ====================================================

The BEV grid's cell convention: :mod:`siptraj.data.bev_grid`. An example batch (random scenes):
:func:`siptraj.data.example.example_batch`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch

from kinprior.core.limits import AGENT_CLASSES
from siptraj.config import N_AGENT_FEATURES, DataConfig

__all__ = ["Batch", "BatchError", "collate"]

CLASS_SLICE = slice(10, 10 + len(AGENT_CLASSES))


class BatchError(ValueError):
    """A batch field has the wrong shape, dtype or a non-finite value; the message names it."""


@dataclass
class Batch:
    """The model input for B targets; fields and shapes as in the module docstring (fut ... phys_raw optional)."""

    agent_hist: torch.Tensor
    agent_mask: torch.Tensor
    agent_pos: torch.Tensor
    agent_vel: torch.Tensor
    agent_heading: torch.Tensor
    phys: torch.Tensor
    bev: torch.Tensor
    bev_from_target: torch.Tensor
    fut: torch.Tensor | None = None
    fut_mask: torch.Tensor | None = None
    agent_fut: torch.Tensor | None = None
    agent_fut_mask: torch.Tensor | None = None
    phys_raw: torch.Tensor | None = None

    @property
    def batch_size(self) -> int:
        """B, the number of targets."""
        return self.agent_hist.shape[0]

    @property
    def agent_valid(self) -> torch.Tensor:
        """(B, N) agents observed at the current step."""
        return self.agent_mask[:, :, -1]

    @property
    def target_class_index(self) -> torch.Tensor:
        """(B,) index into kinprior's ``AGENT_CLASSES`` of each target's class."""
        return self.agent_hist[:, 0, -1, CLASS_SLICE].argmax(-1)

    @property
    def target_class(self) -> list[str]:
        """B canonical class names of the targets (from the one-hot of slot 0)."""
        onehot = self.agent_hist[:, 0, -1, CLASS_SLICE]
        return [AGENT_CLASSES[i] for i in onehot.argmax(-1).tolist()]

    def to(self, device: torch.device | str) -> "Batch":
        """A copy with every tensor field moved to ``device`` (missing optional fields stay None)."""
        return Batch(
            **{
                f.name: (None if getattr(self, f.name) is None else getattr(self, f.name).to(device))
                for f in fields(self)
            }
        )

    def validate(self, data: DataConfig) -> None:
        """Raise :class:`BatchError` naming the first field that breaks the data contract ``data``."""
        B = self.agent_hist.shape[0] if self.agent_hist.dim() == 4 else -1
        N = self.agent_hist.shape[1] if self.agent_hist.dim() == 4 else -1
        T_h, T_f = data.history_steps, data.future_steps
        expect = {
            "agent_hist": (B, N, T_h, N_AGENT_FEATURES),
            "agent_mask": (B, N, T_h),
            "agent_pos": (B, N, 2),
            "agent_vel": (B, N, 2),
            "agent_heading": (B, N),
            "phys": (B, 6),
            "bev": (B, data.bev_channels, None, None),
            "bev_from_target": (B, 3, 3),
            "fut": (B, T_f, 2),
            "fut_mask": (B, T_f),
            "agent_fut": (B, N, T_f, 2),
            "agent_fut_mask": (B, N, T_f),
            "phys_raw": (B, 6),
        }
        if B < 1:
            raise BatchError(
                f"agent_hist: expected (B, N, {T_h}, {N_AGENT_FEATURES}), got {tuple(self.agent_hist.shape)}"
            )
        for name, shape in expect.items():
            value = getattr(self, name)
            if value is None:
                if name in ("fut", "fut_mask", "agent_fut", "agent_fut_mask", "phys_raw"):
                    continue
                raise BatchError(f"{name}: missing")
            if not isinstance(value, torch.Tensor):
                raise BatchError(f"{name}: expected a torch.Tensor, got {type(value).__name__}")
            got = tuple(value.shape)
            if len(got) != len(shape) or any(s is not None and s != g for s, g in zip(shape, got)):
                want = tuple("*" if s is None else s for s in shape)
                raise BatchError(f"{name}: expected shape {want}, got {got}")
            if name.endswith("mask"):
                if value.dtype != torch.bool:
                    raise BatchError(f"{name}: expected dtype bool, got {value.dtype}")
            elif not torch.isfinite(value).all():
                raise BatchError(f"{name}: contains NaN or inf")
        if not self.agent_mask[:, 0, -1].all():
            rows = torch.nonzero(~self.agent_mask[:, 0, -1]).flatten().tolist()
            raise BatchError(f"agent_mask: the target (slot 0) must be valid at the current step; not in rows {rows}")


def collate(samples: list[dict[str, np.ndarray]]) -> Batch:
    """Stack sample dicts (from :func:`siptraj.data.sample.target_centric_sample`) into a :class:`Batch`."""
    if not samples:
        raise BatchError("samples: expected at least one sample, got an empty list")
    names = [f.name for f in fields(Batch)]
    out = {}
    for name in names:
        have = [name in s for s in samples]
        if not any(have):
            out[name] = None
            continue
        if not all(have):
            raise BatchError(f"{name}: present in some samples but not in others")
        out[name] = torch.from_numpy(np.stack([np.asarray(s[name]) for s in samples]))
    return Batch(**out)
