"""The synthetic benchmark's sensor-like BEV (:data:`siptraj.data.bev_grid.BEV_CHANNELS`): what a
lidar + detector stack could provide, never a clean map raster.

Channels (ego frame, rows grow with y, see :mod:`siptraj.data.bev_grid`), values in [0, 1]:

0. ``road_returns``: lidar returns from the road surface; a cell returns with probability
   ``p(r) = clip(1 - r / (1.3 r_max), 0.1, 1)`` (range dropout), intensity ~ N(0.5, 0.1);
1. ``curb_returns``: returns from the road edge (the boundary of the drivable area), brighter,
   same dropout;
2. ``lane_paint``: intensity of painted lane boundaries, with dropout and noise;
3-5. ``occupancy_now``, ``occupancy_0.5s``, ``occupancy_1.0s``: boxes of the other agents
   (and the ego) now and 0.5 s / 1 s ago, as a detector would give them.

Channels 0-2 are occluded behind every other agent's box as seen from the sensor at the ego's
origin (no return from cells in a box's angular shadow beyond its nearest corner).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import binary_erosion
from scipy.spatial import cKDTree

from siptraj.config import DataConfig
from siptraj.data.bev_grid import BEV_CHANNELS, boxes_mask, cell_centres

__all__ = ["SIZES", "render_bev"]

#: Box (length, width) in m of each class in the synthetic scenes.
SIZES = {"vehicle": (4.6, 1.9), "cyclist": (1.8, 0.6), "pedestrian": (0.6, 0.6)}


def render_bev(truth, cfg: DataConfig, ego_pose: np.ndarray, past: list[int], rng: np.random.Generator) -> np.ndarray:
    """(6, H, W) float32 in the frame of ``ego_pose`` (world_from_ego)."""
    if cfg.bev_channels != len(BEV_CHANNELS):
        raise ValueError(
            f"bev_channels: the synthetic benchmark renders {len(BEV_CHANNELS)} channels "
            f"{BEV_CHANNELS}, the config asks for {cfg.bev_channels}"
        )
    H, W = cfg.bev_height, cfg.bev_width
    cells = cell_centres(cfg).reshape(-1, 2)
    world = cells @ ego_pose[:2, :2].T + ego_pose[:2, 2]
    lay = truth.layout
    pts = np.concatenate([r.points_m for r in lay.routes])
    dist, _ = cKDTree(pts).query(world, distance_upper_bound=lay.lane_width_m * 2)
    road = (dist < 0.5 * lay.lane_width_m + 0.3).reshape(H, W)
    curb = road & ~binary_erosion(road)
    bounds = []
    for r in lay.routes:
        d = np.gradient(r.points_m, axis=0)
        n = np.stack([-d[:, 1], d[:, 0]], -1) / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        bounds += [r.points_m + 0.5 * lay.lane_width_m * n, r.points_m - 0.5 * lay.lane_width_m * n]
    bd, _ = cKDTree(np.concatenate(bounds)).query(world, distance_upper_bound=cfg.bev_resolution_m)
    paint = (bd < 0.5 * cfg.bev_resolution_m).reshape(H, W) & road

    # range dropout and occlusion, sensor at the ego origin
    rng_m = np.linalg.norm(cells, axis=1)
    r_max = np.hypot(*cfg.bev_half_extent_m)
    p_ret = np.clip(1.0 - rng_m / (1.3 * r_max), 0.1, 1.0)
    now = past[0]
    inv = np.linalg.inv(ego_pose)
    others = [a for a in range(len(truth.classes)) if a != truth.ego]
    shadow = np.zeros(len(cells), bool)
    ang_cells = np.arctan2(cells[:, 1], cells[:, 0])
    for a in others:
        cw = inv[:2, :2] @ truth.centre_m[a, now] + inv[:2, 2]
        yaw = truth.yaw_rad[a, now] - np.arctan2(ego_pose[1, 0], ego_pose[0, 0])
        L, Wd = SIZES[truth.classes[a]]
        corners = np.array([[L, Wd], [L, -Wd], [-L, Wd], [-L, -Wd]]) / 2
        corners = corners @ np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]]) + cw
        r_near = np.linalg.norm(corners, axis=1).min()
        if r_near < 1.0:
            continue
        centre_ang = np.arctan2(cw[1], cw[0])
        rel = np.angle(np.exp(1j * (np.arctan2(corners[:, 1], corners[:, 0]) - centre_ang)))
        d_ang = np.angle(np.exp(1j * (ang_cells - centre_ang)))
        shadow |= (d_ang >= rel.min()) & (d_ang <= rel.max()) & (rng_m > r_near)
    visible = (rng.random(len(cells)) < p_ret) & ~shadow

    out = np.zeros((6, H, W), np.float32)
    road_i = np.clip(rng.normal(0.5, 0.1, len(cells)), 0, 1) * (road.reshape(-1) & visible)
    curb_i = np.clip(rng.normal(0.9, 0.1, len(cells)), 0, 1) * (curb.reshape(-1) & visible)
    paint_vis = paint.reshape(-1) & ~shadow & (rng.random(len(cells)) < 0.85)
    paint_i = np.clip(rng.normal(0.8, 0.15, len(cells)), 0, 1) * paint_vis
    out[0], out[1], out[2] = road_i.reshape(H, W), curb_i.reshape(H, W), paint_i.reshape(H, W)
    sizes = np.array([SIZES[c] for c in truth.classes])
    for ch, t in zip((3, 4, 5), past):
        cw = truth.centre_m[:, t] @ inv[:2, :2].T + inv[:2, 2]
        yaw = truth.yaw_rad[:, t] - np.arctan2(ego_pose[1, 0], ego_pose[0, 0])
        out[ch] = boxes_mask(cells, cw, yaw, sizes, 0.25 * cfg.bev_resolution_m).reshape(H, W)
    return out
