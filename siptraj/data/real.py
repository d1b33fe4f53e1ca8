"""Target-centric samples from real tracks (any tracker: AV2 logs and scenarios, KITTI, a CSV) and
a BEV raster from a real lidar sweep.

Histories are smoothed by kinprior using only the observations up to the sample time (the RTS
pass would otherwise leak the future into the inputs); futures are the tracks' own positions.
The BEV has the benchmark's six channels (:data:`siptraj.data.bev_grid.BEV_CHANNELS`): from a lidar
sweep the static channels are real returns (ground points, elevated points near the ground such
as curbs, bright ground points such as paint), otherwise zero; the occupancy channels are the
tracked boxes now, 0.5 s and 1 s ago. These samples show the pipeline runs on real data; they are
far too few to train or to claim accuracy.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kinprior.core.tracks import Track
from kinprior.smoothing import smooth_tracks
from siptraj.config import DataConfig
from siptraj.data.bev_grid import BEV_CHANNELS, bev_from_frame, boxes_mask, cell_centres
from siptraj.data.sample import SceneAgents, se2, target_centric_sample

__all__ = ["ego_pose_se2", "lidar_bev", "read_av2_sweep", "scene_at", "samples_at"]

DEFAULT_SIZE = {
    "vehicle": (4.6, 1.9),
    "large_vehicle": (10.0, 2.6),
    "cyclist": (1.8, 0.6),
    "pedestrian": (0.6, 0.6),
    "other": (1.0, 1.0),
}


def _row_at(t: np.ndarray, ok: np.ndarray, when: float, tol: float) -> int:
    if not ok.any():
        return -1
    i = int(np.argmin(np.where(ok, np.abs(t - when), np.inf)))
    return i if abs(t[i] - when) <= tol else -1


def _pose_at(track: Track, when: float) -> tuple[float, float, float] | None:
    ok = np.isfinite(track.positions_m).all(-1)
    i = _row_at(track.timestamps_s, ok, when, 0.06)
    if i < 0:
        return None
    yaw = float(track.yaw_rad[i]) if track.yaw_rad is not None else 0.0
    return float(track.positions_m[i, 0]), float(track.positions_m[i, 1]), yaw


def scene_at(
    tracks: list[Track], t_now_s: float, cfg: DataConfig, ego_id: str | None = None
) -> tuple[SceneAgents, list[str]]:
    """Tracks observed at ``t_now_s`` -> a :class:`SceneAgents` on the time grid of the data
    contract ``cfg``, and their ids."""
    dt, T_h, T_f = cfg.dt_s, cfg.history_steps, cfg.future_steps
    tol = 0.3 * min(dt, 0.1)
    grid_h = t_now_s + (np.arange(T_h) - (T_h - 1)) * dt
    grid_f = t_now_s + np.arange(1, T_f + 1) * dt
    past = []
    for tr in tracks:
        keep = tr.timestamps_s <= t_now_s + tol
        obs = np.isfinite(tr.positions_m).all(-1)
        if not (keep & obs).any() or _row_at(tr.timestamps_s, obs & keep, t_now_s, tol) < 0:
            continue
        past.append(
            Track(
                tr.track_id,
                tr.timestamps_s[keep],
                tr.positions_m[keep],
                tr.object_class,
                None if tr.yaw_rad is None else tr.yaw_rad[keep],
                tr.length_m,
                tr.width_m,
            )
        )
    if not past:
        raise ValueError(f"t_now_s: no track is observed at {t_now_s:.3f} s")
    sm = smooth_tracks(past)
    by_id = {tr.track_id: tr for tr in tracks}
    A = len(sm)
    pos, vel, acc = (np.zeros((A, T_h, 2)) for _ in range(3))
    head, valid = np.zeros((A, T_h)), np.zeros((A, T_h), bool)
    fut, fvalid = np.zeros((A, T_f, 2)), np.zeros((A, T_f), bool)
    for a, s in enumerate(sm):
        for i, t in enumerate(grid_h):
            r = _row_at(s.timestamps_s, s.observed, t, tol)
            if r >= 0:
                pos[a, i], vel[a, i], acc[a, i] = s.position_m[r], s.velocity_mps[r], s.acceleration_mps2[r]
                head[a, i], valid[a, i] = s.heading_rad[r], True
        full = by_id[s.track_id]
        ok = np.isfinite(full.positions_m).all(-1)
        for k, t in enumerate(grid_f):
            r = _row_at(full.timestamps_s, ok, t, tol)
            if r >= 0:
                fut[a, k], fvalid[a, k] = full.positions_m[r], True
    classes = [s.object_class for s in sm]
    size = np.array(
        [[p.length_m or DEFAULT_SIZE[c][0], p.width_m or DEFAULT_SIZE[c][1]] for p, c in zip(past, classes)]
    )
    ids = [s.track_id for s in sm]
    ego = ids.index(ego_id) if ego_id in ids else -1
    return SceneAgents(pos, vel, acc, head, valid, size[:, 0], size[:, 1], classes, ego, fut, fvalid), ids


def read_av2_sweep(path: str | Path) -> np.ndarray:
    """AV2 lidar sweep (feather, ego frame) -> (P, 4) x, y, z (m) and intensity (0-255)."""
    from kinprior.io.arrow import numeric_column, read_table, require_columns

    path = Path(path)
    t = read_table(path)
    require_columns(t, path, ["x", "y", "z", "intensity"])
    return np.stack([numeric_column(t, c, path, allow_null=False) for c in ("x", "y", "z", "intensity")], -1)


def lidar_bev(
    cfg: DataConfig, points_ego: np.ndarray | None, tracks: list[Track], t_now_s: float, world_from_bev: np.ndarray
) -> np.ndarray:
    """(6, H, W) BEV in the frame ``world_from_bev`` (usually the ego at the sweep time).

    From the sweep (ego frame, z up from the ground plane): ``road_returns`` = share of cells'
    points with ``z < 0.3 m`` (ground), ``curb_returns`` = points with ``0.1 < z < 0.5 m`` (low
    edges), ``lane_paint`` = ground points brighter than intensity 40 (retro-reflective paint).
    Occupancy from the tracked boxes at ``t_now_s``, -0.5 s, -1 s.
    """
    if cfg.bev_channels != len(BEV_CHANNELS):
        raise ValueError(f"bev_channels: expected {len(BEV_CHANNELS)} for {BEV_CHANNELS}, got {cfg.bev_channels}")
    H, W, res = cfg.bev_height, cfg.bev_width, cfg.bev_resolution_m
    hx, hy = cfg.bev_half_extent_m
    out = np.zeros((6, H, W), np.float32)
    if points_ego is not None and len(points_ego):
        p = points_ego
        c = np.floor((p[:, 0] + hx) / res).astype(int)
        r = np.floor((p[:, 1] + hy) / res).astype(int)
        inside = (c >= 0) & (c < W) & (r >= 0) & (r < H)
        p, c, r = p[inside], c[inside], r[inside]
        flat = r * W + c
        total = np.bincount(flat, minlength=H * W).astype(np.float32)
        ground = p[:, 2] < 0.3
        for ch, sel in ((0, ground), (1, (p[:, 2] > 0.1) & (p[:, 2] < 0.5)), (2, ground & (p[:, 3] > 40))):
            n = np.bincount(flat[sel], minlength=H * W).astype(np.float32)
            out[ch] = np.clip(n / np.maximum(total, 1.0) * (total > 0), 0, 1).reshape(H, W)
    cells = cell_centres(cfg).reshape(-1, 2)
    inv = np.linalg.inv(world_from_bev)
    yaw_bev = np.arctan2(world_from_bev[1, 0], world_from_bev[0, 0])
    for ch, back in ((3, 0.0), (4, 0.5), (5, 1.0)):
        cs, ys, ss = [], [], []
        for tr in tracks:
            pose = _pose_at(tr, t_now_s - back)
            if pose is None:
                continue
            cs.append(inv[:2, :2] @ np.array(pose[:2]) + inv[:2, 2])
            ys.append(pose[2] - yaw_bev)
            ss.append([tr.length_m or DEFAULT_SIZE[tr.object_class][0], tr.width_m or DEFAULT_SIZE[tr.object_class][1]])
        if cs:
            out[ch] = boxes_mask(cells, np.array(cs), np.array(ys), np.array(ss), 0.25 * res).reshape(H, W)
    return out


def samples_at(
    tracks: list[Track],
    t_now_s: float,
    cfg: DataConfig,
    bev: np.ndarray,
    world_from_bev: np.ndarray,
    ego_id: str | None = None,
    classes: tuple[str, ...] = ("vehicle", "large_vehicle", "cyclist"),
    min_history: int = 3,
    max_range_m: float | None = None,
) -> tuple[list[dict], list[str]]:
    """Samples for every track of ``classes`` observed now with ``min_history`` history steps."""
    scene, ids = scene_at(tracks, t_now_s, cfg, ego_id)
    bev_from_world = bev_from_frame(cfg, world_from_bev)
    rng_max = max_range_m if max_range_m is not None else 0.8 * min(cfg.bev_half_extent_m)
    centre = world_from_bev[:2, 2]
    out, who = [], []
    for a, tid in enumerate(ids):
        if scene.agent_class[a] not in classes or scene.valid[a].sum() < min_history or not scene.valid[a, -1]:
            continue
        if np.linalg.norm(scene.position_m[a, -1] - centre) > rng_max:
            continue
        out.append(target_centric_sample(scene, a, cfg.dt_s, cfg.max_agents, bev, bev_from_world))
        who.append(tid)
    return out, who


def ego_pose_se2(tracks: list[Track], ego_id: str, when: float) -> np.ndarray:
    """(3, 3) the pose of the track ``ego_id`` at ``when`` (s), world_from_ego (the frame of its BEV)."""
    pose = _pose_at(next(t for t in tracks if t.track_id == ego_id), when)
    if pose is None:
        raise ValueError(f"ego track {ego_id!r} is not observed at {when:.3f} s")
    return se2(*pose)
