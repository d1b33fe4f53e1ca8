"""An example batch: random but physically valid scenes for a config (no dataset needed), the input
of ``siptraj.example_batch`` and of the tests."""

from __future__ import annotations

import numpy as np
import torch

from siptraj.config import DataConfig, SIPTrajConfig
from siptraj.data.batch import Batch, BatchError, collate
from siptraj.data.bev_grid import bev_from_frame
from siptraj.data.sample import SceneAgents, se2, target_centric_sample

__all__ = ["example_batch", "random_scene"]


def random_scene(cfg: DataConfig, rng: np.random.Generator) -> tuple[SceneAgents, np.ndarray, np.ndarray]:
    """A random scene for the data contract ``cfg``: agents on constant-turn, constant-acceleration arcs within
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
    data = config.data
    rng = np.random.default_rng(seed)
    samples = []
    for _ in range(batch_size):
        scene, bev, bev_from_world = random_scene(data, rng)
        samples.append(target_centric_sample(scene, 0, data.dt_s, data.max_agents, bev, bev_from_world))
    return collate(samples)
