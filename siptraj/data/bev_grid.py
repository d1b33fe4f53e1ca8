"""The BEV grid every source shares: its cell convention, the frame transform of a sample, box
rasters, and the six sensor-like channels of the synthetic benchmark and of real lidar sweeps.

Grid convention: cell ``bev[:, r, c]`` has its centre at BEV-frame
``x = (c + 0.5 - W / 2) res``, ``y = (r + 0.5 - H / 2) res`` (rows grow with y), so the grid
coordinate of a BEV-frame point is ``(x / (W res / 2), y / (H res / 2))`` with
``align_corners=False``. A sample stores ``bev_from_target``, target metres -> that normalised grid.

:data:`BEV_CHANNELS` (ego frame, values in [0, 1]): what a lidar + detector stack could provide,
never a clean map raster:

0. ``road_returns``: lidar returns from the road surface;
1. ``curb_returns``: returns from the road edge (the boundary of the drivable area);
2. ``lane_paint``: intensity of painted lane boundaries;
3-5. ``occupancy_now``, ``occupancy_0.5s``, ``occupancy_1.0s``: boxes of the other agents (and the
   ego) now and 0.5 s / 1 s ago, as a detector would give them.

:func:`siptraj.data.bench.bev.render_bev` simulates them, :func:`siptraj.data.real.lidar_bev`
reads them from a real sweep and tracked boxes.
"""

from __future__ import annotations

import numpy as np

from siptraj.config import DataConfig

__all__ = ["BEV_CHANNELS", "bev_from_frame", "boxes_mask", "cell_centres"]

#: The sensor-like channels, in order (module docstring).
BEV_CHANNELS = ("road_returns", "curb_returns", "lane_paint", "occupancy_now", "occupancy_0.5s", "occupancy_1.0s")


def bev_from_frame(data: DataConfig, world_from_bev: np.ndarray) -> np.ndarray:
    """(3, 3) world metres -> BEV normalised grid, for a BEV centred on the pose ``world_from_bev``."""
    hx, hy = data.bev_half_extent_m
    return np.diag([1.0 / hx, 1.0 / hy, 1.0]) @ np.linalg.inv(world_from_bev)


def cell_centres(data: DataConfig) -> np.ndarray:
    """(H, W, 2) BEV-frame cell centres (m)."""
    hx, hy = data.bev_half_extent_m
    xs = (np.arange(data.bev_width) + 0.5) * data.bev_resolution_m - hx
    ys = (np.arange(data.bev_height) + 0.5) * data.bev_resolution_m - hy
    return np.stack(np.meshgrid(xs, ys, indexing="xy"), -1)


def boxes_mask(cells: np.ndarray, centres: np.ndarray, yaws: np.ndarray, sizes: np.ndarray, pad: float) -> np.ndarray:
    """Cells (P, 2) inside any of the boxes (A, 2), (A,), (A, 2 = length, width) -> (P,) bool."""
    d = cells[None] - centres[:, None]
    c, s = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
    lon = c * d[..., 0] + s * d[..., 1]
    lat = -s * d[..., 0] + c * d[..., 1]
    return ((np.abs(lon) < sizes[:, None, 0] / 2 + pad) & (np.abs(lat) < sizes[:, None, 1] / 2 + pad)).any(0)
