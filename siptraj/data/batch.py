"""The input batch of SIPTraj, its collation and validation, and :func:`example_batch`.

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

BEV grid convention: cell ``bev[:, r, c]`` has its centre at BEV-frame
``x = (c + 0.5 - W / 2) res``, ``y = (r + 0.5 - H / 2) res`` (rows grow with y), so the grid
coordinate of a BEV-frame point is ``(x / (W res / 2), y / (H res / 2))`` with
``align_corners=False``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch

from kinprior.core.limits import AGENT_CLASSES
from siptraj.config import N_AGENT_FEATURES, SIPTrajConfig
from siptraj.data.sample import SceneAgents, se2, target_centric_sample

__all__ = ["Batch", "BatchError", "bev_from_frame", "collate", "example_batch", "random_scene"]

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

    def validate(self, config: SIPTrajConfig) -> None:
        """Raise :class:`BatchError` naming the first field that breaks the contract of ``config``."""
        B = self.agent_hist.shape[0] if self.agent_hist.dim() == 4 else -1
        N = self.agent_hist.shape[1] if self.agent_hist.dim() == 4 else -1
        T_h, T_f = config.history_steps, config.future_steps
        expect = {
            "agent_hist": (B, N, T_h, N_AGENT_FEATURES),
            "agent_mask": (B, N, T_h),
            "agent_pos": (B, N, 2),
            "agent_vel": (B, N, 2),
            "agent_heading": (B, N),
            "phys": (B, 6),
            "bev": (B, config.bev_channels, None, None),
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


def bev_from_frame(config: SIPTrajConfig, world_from_bev: np.ndarray) -> np.ndarray:
    """(3, 3) world metres -> BEV normalised grid, for a BEV centred on the pose ``world_from_bev``."""
    hx, hy = config.bev_half_extent_m
    return np.diag([1.0 / hx, 1.0 / hy, 1.0]) @ np.linalg.inv(world_from_bev)


def random_scene(cfg: SIPTrajConfig, rng: np.random.Generator) -> tuple[SceneAgents, np.ndarray, np.ndarray]:
    """A random scene for ``cfg``: agents on constant-turn, constant-acceleration arcs within
    vehicle limits (the target, a vehicle, at index 0; the ego at 1), late-appearing agents, and a
    smooth random BEV. Returns (scene, BEV (C_b, H, W), bev_from_world (3, 3)): the inputs of
    :func:`siptraj.data.sample.target_centric_sample`."""
    n = int(rng.integers(2, cfg.max_agents + 1))
    T_h, T_f, dt = cfg.history_steps, cfg.future_steps, cfg.dt_s
    T = T_h + T_f
    classes = list(rng.choice(["vehicle", "vehicle", "vehicle", "cyclist", "pedestrian"], size=n))
    classes[0] = "vehicle"
    top = {"vehicle": 14.0, "cyclist": 6.0, "pedestrian": 1.6}
    v0 = np.array([rng.uniform(0.5, top[c]) for c in classes])
    acc = rng.uniform(-1.0, 1.0, n)
    t = np.arange(T) * dt
    v = np.clip(v0[:, None] + acc[:, None] * t, 0.2, None)
    yaw_rate = rng.uniform(-1.0, 1.0, n) * np.minimum(0.3, 2.0 / np.maximum(v.max(1), 1.0))
    yaw = rng.uniform(-np.pi, np.pi, n)[:, None] + yaw_rate[:, None] * t
    vel = np.stack([v * np.cos(yaw), v * np.sin(yaw)], -1)
    pos = rng.uniform(-30, 30, (n, 1, 2)) + np.concatenate([np.zeros((n, 1, 2)), np.cumsum(vel[:, :-1] * dt, 1)], 1)
    a_lon = np.where(v0[:, None] + acc[:, None] * t > 0.2, acc[:, None], 0.0)  # dv/dt of the clipped ramp
    accel = np.stack(
        [
            a_lon * np.cos(yaw) - v * yaw_rate[:, None] * np.sin(yaw),
            a_lon * np.sin(yaw) + v * yaw_rate[:, None] * np.cos(yaw),
        ],
        -1,
    )
    valid = np.ones((n, T), bool)
    first = rng.integers(0, T_h - 1, n)
    first[0] = 0
    valid &= np.arange(T)[None, :] >= first[:, None]
    size = {"vehicle": (4.5, 1.9), "cyclist": (1.8, 0.6), "pedestrian": (0.6, 0.6)}
    scene = SceneAgents(
        position_m=pos[:, :T_h],
        velocity_mps=vel[:, :T_h],
        acceleration_mps2=accel[:, :T_h],
        heading_rad=yaw[:, :T_h],
        valid=valid[:, :T_h],
        length_m=np.array([size[c][0] for c in classes]),
        width_m=np.array([size[c][1] for c in classes]),
        agent_class=classes,
        ego_index=1,
        future_m=pos[:, T_h:],
        future_valid=valid[:, T_h:],
    )
    coarse = rng.standard_normal((cfg.bev_channels, max(cfg.bev_height // 8, 1), max(cfg.bev_width // 8, 1)))
    bev = torch.nn.functional.interpolate(
        torch.from_numpy(coarse)[None].float(),
        size=(cfg.bev_height, cfg.bev_width),
        mode="bilinear",
        align_corners=False,
    )[0].numpy()
    ego_pose = se2(pos[1, T_h - 1, 0], pos[1, T_h - 1, 1], yaw[1, T_h - 1])
    return scene, bev, bev_from_frame(cfg, ego_pose)


def example_batch(config: SIPTrajConfig, batch_size: int = 2, seed: int = 0) -> Batch:
    """A random but physically valid batch for ``config``: agents on constant-turn-rate,
    constant-acceleration arcs within vehicle limits (target a vehicle in slot 0), a varying
    number of valid agents, late-appearing agents, a smooth random BEV centred on agent 1."""
    if batch_size < 1:
        raise BatchError(f"batch_size: expected >= 1, got {batch_size}")
    rng = np.random.default_rng(seed)
    samples = []
    for _ in range(batch_size):
        scene, bev, bev_from_world = random_scene(config, rng)
        samples.append(target_centric_sample(scene, 0, config.dt_s, config.max_agents, bev, bev_from_world))
    return collate(samples)
