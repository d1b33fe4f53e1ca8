"""World-frame scene -> one target-centric sample (numpy), the contract of :class:`siptraj.Batch`.

Every source (the synthetic benchmark, AV2 / KITTI tracks, a user's own tracker) fills a
:class:`SceneAgents` in any world frame and calls :func:`target_centric_sample`. The target
frame has its origin at the target's current position and x along its current heading; the
BEV stays in its own frame and only its transform changes::

    bev_from_target = bev_from_world @ world_from_target

so rotating or translating the whole world (BEV frame included) leaves every sample unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinprior.core.limits import AGENT_CLASSES, canonical_class
from kinprior.smoothing.descriptor import descriptor_scales, physics_descriptor
from siptraj.config import N_AGENT_FEATURES

__all__ = ["SceneAgents", "agent_features", "context_order", "future_fields", "rotate", "se2", "target_centric_sample"]


def se2(x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
    """(3, 3) homogeneous transform of a pose."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s, x_m], [s, c, y_m], [0.0, 0.0, 1.0]])


def rotate(v: np.ndarray, yaw_rad: float) -> np.ndarray:
    """Rotate (..., 2) vectors by ``yaw_rad``."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)


@dataclass
class SceneAgents:
    """N agents of one scene in a world frame at 1 / dt Hz, current step = last history step.

    Attributes:
        position_m: (N, T_h, 2) smoothed positions (NaN where unobserved is allowed only with mask False).
        velocity_mps, acceleration_mps2: (N, T_h, 2) smoothed states.
        heading_rad: (N, T_h).
        valid: (N, T_h) bool.
        length_m, width_m: (N,).
        agent_class: N canonical class names (kinprior's classes, or any dataset name it maps).
        ego_index: index of the ego agent or -1.
        future_m: (N, T_f, 2) future positions, future_valid (N, T_f) (zeros/False when unknown).
    """

    position_m: np.ndarray
    velocity_mps: np.ndarray
    acceleration_mps2: np.ndarray
    heading_rad: np.ndarray
    valid: np.ndarray
    length_m: np.ndarray
    width_m: np.ndarray
    agent_class: list[str]
    ego_index: int = -1
    future_m: np.ndarray | None = None
    future_valid: np.ndarray | None = None


def context_order(scene: SceneAgents, target: int, max_agents: int) -> list[int]:
    """The agents of a sample, by slot: ``target`` first, then the other agents observed at the
    current step, nearest first (ties in index order), at most ``max_agents`` in all."""
    now = scene.valid[:, -1]
    p0 = scene.position_m[target, -1]
    dist = np.linalg.norm(scene.position_m[:, -1] - p0, axis=-1)
    dist = np.where(now, dist, np.inf)
    dist[target] = -1.0
    return [i for i in np.argsort(dist, kind="stable") if np.isfinite(dist[i])][:max_agents]


def agent_features(scene: SceneAgents, i: int, target: int, p0: np.ndarray, yaw0: float, time_s: np.ndarray):
    """Agent ``i`` in the target frame (origin ``p0``, x along ``yaw0``): (its (T_h, 18) features
    :data:`siptraj.config.AGENT_FEATURES`, positions (T_h, 2), velocities (T_h, 2), headings (T_h,))."""
    T_h = len(time_s)
    rel = rotate(scene.position_m[i] - p0, -yaw0)
    vr = rotate(scene.velocity_mps[i], -yaw0)
    ar = rotate(scene.acceleration_mps2[i], -yaw0)
    hr = scene.heading_rad[i] - yaw0
    cls = canonical_class(scene.agent_class[i])
    onehot = np.zeros(len(AGENT_CLASSES))
    onehot[AGENT_CLASSES.index(cls)] = 1.0
    feats = np.concatenate(
        [
            rel,
            vr,
            ar,
            np.sin(hr)[:, None],
            np.cos(hr)[:, None],
            np.full((T_h, 1), scene.length_m[i]),
            np.full((T_h, 1), scene.width_m[i]),
            np.broadcast_to(onehot, (T_h, len(AGENT_CLASSES))),
            np.full((T_h, 1), float(i == target)),
            np.full((T_h, 1), float(i == scene.ego_index)),
            time_s[:, None],
        ],
        axis=-1,
    )
    return feats, rel, vr, hr


def future_fields(scene: SceneAgents, order: list[int], max_agents: int, p0: np.ndarray, yaw0: float) -> dict:
    """The sample's ground truth in the target frame: ``fut`` (T_f, 2) and ``fut_mask`` (T_f,) of
    the target, ``agent_fut`` (N, T_f, 2) and ``agent_fut_mask`` (N, T_f) of every slot of ``order``."""
    T_f = scene.future_m.shape[1]
    fut = np.zeros((max_agents, T_f, 2), np.float32)
    fmask = np.zeros((max_agents, T_f), bool)
    for slot, i in enumerate(order):
        fut[slot] = np.where(scene.future_valid[i][:, None], rotate(scene.future_m[i] - p0, -yaw0), 0.0)
        fmask[slot] = scene.future_valid[i]
    return {"fut": fut[0], "fut_mask": fmask[0], "agent_fut": fut, "agent_fut_mask": fmask}


def target_centric_sample(
    scene: SceneAgents, target: int, dt_s: float, max_agents: int, bev: np.ndarray, bev_from_world: np.ndarray
) -> dict[str, np.ndarray]:
    """One sample for ``target``: the target in slot 0, the nearest other valid agents after it.

    Args:
        scene: the agents.
        target: index of the target (must be valid at the current step).
        dt_s: step.
        max_agents: N of the batch; the farthest agents beyond it are dropped.
        bev: (C_b, H, W) BEV features in their own frame.
        bev_from_world: (3, 3) world metres -> BEV normalised grid coordinates.

    Returns:
        A dict of float32 / bool arrays named as the fields of :class:`siptraj.Batch` (no batch axis).
    """
    N, T_h = scene.valid.shape
    if not scene.valid[target, -1]:
        raise ValueError(f"target {target}: not observed at the current step")
    p0 = scene.position_m[target, -1]
    yaw0 = float(scene.heading_rad[target, -1])
    order = context_order(scene, target, max_agents)

    hist = np.zeros((max_agents, T_h, N_AGENT_FEATURES), np.float32)
    mask = np.zeros((max_agents, T_h), bool)
    pos = np.zeros((max_agents, 2), np.float32)
    vel = np.zeros((max_agents, 2), np.float32)
    head = np.zeros((max_agents,), np.float32)
    time_s = (np.arange(T_h) - (T_h - 1)) * dt_s
    for slot, i in enumerate(order):
        v = scene.valid[i]
        feats, rel, vr, hr = agent_features(scene, i, target, p0, yaw0, time_s)
        hist[slot] = np.where(v[:, None], feats, 0.0)
        mask[slot] = v
        pos[slot], vel[slot], head[slot] = rel[-1], vr[-1], np.arctan2(np.sin(hr[-1]), np.cos(hr[-1]))

    tc = canonical_class(scene.agent_class[target])
    d = physics_descriptor(
        scene.velocity_mps[target, -1:],
        scene.acceleration_mps2[target, -1:],
        scene.heading_rad[target, -1:],
        descriptor_scales(tc),
        frame_heading_rad=yaw0,
    )
    world_from_target = se2(p0[0], p0[1], yaw0)
    out = {
        "agent_hist": hist,
        "agent_mask": mask,
        "agent_pos": pos,
        "agent_vel": vel,
        "agent_heading": head,
        "phys": d.normalised[0].astype(np.float32),
        "phys_raw": d.raw[0].astype(np.float32),
        "bev": np.asarray(bev, np.float32),
        "bev_from_target": (np.asarray(bev_from_world) @ world_from_target).astype(np.float32),
    }
    if scene.future_m is not None:
        out.update(future_fields(scene, order, max_agents, p0, yaw0))
    return out
