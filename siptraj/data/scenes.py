"""What every import of tracked scenes into the sample cache shares (:mod:`siptraj.data.av1`,
:mod:`siptraj.data.tracks`): splits by fraction, the tracks-only BEV, one target's sample from a
smoothed scene, the chunked sample jobs and the written split.

A scene here is a :class:`siptraj.data.sample.SceneAgents` on a uniform frame grid (its last
history frame the current step), already smoothed by kinprior on the history only, plus the
history positions of every track of the scene (also those not observed now) for the BEV.

**The tracks-only BEV** (:data:`TRACK_BEV_CHANNELS`, :func:`track_bev`), in a frame aligned with
the target and shifted :data:`BEV_FORWARD_M` ahead of it (the future lies ahead), from the
observed history of all tracks:

0. ``track_sweep``: cells crossed by observed tracks in the history frames (the map-free evidence
   of drivable area), ``min(1, n_tracks / 3)`` after a 3 x 3 max filter;
1. ``flow_cos``, 2. ``flow_sin``: the mean direction of motion of the tracks moving faster than
   :data:`FLOW_MIN_SPEED_MPS` through the cell, relative to the BEV's x, as ``0.5 + 0.45 cos``
   (``sin``), 0 where none;
3-5. ``occupancy_now``, ``occupancy_0.5s``, ``occupancy_1.0s``: discs of radius
   :data:`OCCUPANCY_RADIUS_M` at the other tracks' positions now, 0.5 s and 1.0 s ago (the history
   frames ``round(0.5 / dt_s)`` and ``round(1.0 / dt_s)`` before the current one, the first
   history frame where the history is shorter).

No track's future enters the BEV.
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Callable

import numpy as np

from kinprior.core.errors import KinpriorInputError
from siptraj.config import DataConfig
from siptraj.data.bev_grid import bev_from_frame
from siptraj.data.dataset import SPLITS, DatasetError, write_split
from siptraj.data.sample import SceneAgents, rotate, se2, target_centric_sample

__all__ = [
    "BEV_FORWARD_M",
    "FLOW_MIN_SPEED_MPS",
    "MOVING_MIN_DISPLACEMENT_M",
    "OCCUPANCY_RADIUS_M",
    "RAW_HISTORY_FILE",
    "EVAL_SPLITS",
    "TRACK_BEV_CHANNELS",
    "assign_splits",
    "check_bev_channels",
    "split_jobs",
    "disc_mask",
    "parse_splits",
    "samples_by_split",
    "sub_scene",
    "target_sample",
    "track_bev",
    "write_scene_split",
]

TRACK_BEV_CHANNELS = ("track_sweep", "flow_cos", "flow_sin", "occupancy_now", "occupancy_0.5s", "occupancy_1.0s")
BEV_FORWARD_M = 20.0
OCCUPANCY_RADIUS_M = 1.5
#: a target of ``--targets moving`` moves at least this far over its window (first observed
#: history frame to last future frame)
MOVING_MIN_DISPLACEMENT_M = 3.0
FLOW_MIN_SPEED_MPS = 1.0
#: (S, T_h, 2) the targets' raw observed history, target frame, where an import keeps it
RAW_HISTORY_FILE = "target_history_raw_m.npy"
#: how far back (s) the occupancy channels 4 and 5 look
OCCUPANCY_BACK_S = (0.5, 1.0)


def parse_splits(text: str) -> dict[str, float]:
    """``"train=0.9,val=0.1"`` -> ``{"train": 0.9, "val": 0.1}`` (fractions > 0 summing to 1)."""
    out: dict[str, float] = {}
    for part in text.split(","):
        name, eq, value = part.strip().partition("=")
        if not eq or name not in SPLITS:
            raise KinpriorInputError(
                f"--splits: expected NAME=FRACTION with NAME in {sorted(SPLITS)}, got {part!r}", "splits"
            )
        if name in out:
            raise KinpriorInputError(f"--splits: {name} is given twice", "splits")
        try:
            out[name] = float(value)
        except ValueError:
            raise KinpriorInputError(f"--splits: {name}={value!r} is not a number", "splits") from None
        if not 0 < out[name] <= 1:
            raise KinpriorInputError(f"--splits: {name}={value} must be in (0, 1]", "splits")
    if abs(sum(out.values()) - 1.0) > 1e-6:
        raise KinpriorInputError(f"--splits: the fractions must sum to 1, got {sum(out.values()):g}", "splits")
    return out


def assign_splits(scenario_ids: list[str], fractions: dict[str, float], seed: int) -> dict[str, str]:
    """Scenario id -> split: ids sorted (numerically where they are numbers), permuted by
    ``default_rng(seed)``, then cut in the order of ``fractions`` at ``round(n * cumulative)``."""
    ids = sorted(set(scenario_ids), key=lambda s: (0, int(s), "") if s.isdigit() else (1, 0, s))
    perm = np.random.default_rng(seed).permutation(len(ids))
    cuts = np.round(np.cumsum(list(fractions.values())) * len(ids)).astype(int)
    out, start = {}, 0
    for name, stop in zip(fractions, cuts):
        for i in perm[start:stop]:
            out[ids[i]] = name
        start = stop
    return out


def check_bev_channels(cfg: DataConfig) -> None:
    """Raise :class:`DatasetError` unless the contract has one BEV channel per :data:`TRACK_BEV_CHANNELS`."""
    if cfg.bev_channels != len(TRACK_BEV_CHANNELS):
        raise DatasetError(
            f"config: bev_channels must be {len(TRACK_BEV_CHANNELS)} for {TRACK_BEV_CHANNELS}, got {cfg.bev_channels}"
        )


def disc_mask(cfg: DataConfig, centres_m: np.ndarray, radius_m: float) -> np.ndarray:
    """(A, 2) BEV-frame centres -> (H, W) float 0/1: cells whose centre is within ``radius_m`` of one."""
    H, W, res = cfg.bev_height, cfg.bev_width, cfg.bev_resolution_m
    hx, hy = cfg.bev_half_extent_m
    out = np.zeros((H, W), np.float32)
    if not len(centres_m):
        return out
    n = int(np.ceil(radius_m / res)) + 1
    off = np.arange(-n, n + 1)
    c0 = np.floor((centres_m[:, 0] + hx) / res).astype(int)
    r0 = np.floor((centres_m[:, 1] + hy) / res).astype(int)
    c = c0[:, None, None] + off[None, None, :]
    r = r0[:, None, None] + off[None, :, None]
    # |cell centre - centre| <= radius, cell centre x = (c + 0.5) res - hx
    d2 = ((c + 0.5) * res - hx - centres_m[:, 0, None, None]) ** 2 + (
        (r + 0.5) * res - hy - centres_m[:, 1, None, None]
    ) ** 2
    c, r = np.broadcast_arrays(c, r)
    ok = (d2 <= radius_m**2) & (c >= 0) & (c < W) & (r >= 0) & (r < H)
    out[r[ok], c[ok]] = 1.0
    return out


def track_bev(
    cfg: DataConfig, positions_m: np.ndarray, frame_times_s: np.ndarray, world_from_bev: np.ndarray, target: int
) -> np.ndarray:
    """(6, H, W) float32 BEV (channels :data:`TRACK_BEV_CHANNELS`) in the frame ``world_from_bev``
    from the history of every track (the target's occupancy left out).

    Shapes: positions_m (A, F, 2) world frame, NaN where a track is absent; frame_times_s (F,),
    the history frames' times (the last one the current step); ``target`` indexes A.
    """
    from scipy.ndimage import maximum_filter, uniform_filter

    H, W, res = cfg.bev_height, cfg.bev_width, cfg.bev_resolution_m
    hx, hy = cfg.bev_half_extent_m
    F = positions_m.shape[1]
    inv = np.linalg.inv(world_from_bev)
    p = positions_m
    pb = p @ inv[:2, :2].T + inv[:2, 2]  # BEV frame
    out = np.zeros((6, H, W), np.float32)
    # sweep and flow: segments between consecutive observed frames, 3 points each
    a0, a1 = pb[:, :-1], pb[:, 1:]
    ok = np.isfinite(a0[..., 0]) & np.isfinite(a1[..., 0])
    dt = np.diff(frame_times_s)
    vel = (a1 - a0) / dt[None, :, None]  # (A, F - 1, 2) BEV frame, m/s
    sub = np.array([0.0, 1 / 3, 2 / 3])
    pts = a0[..., None, :] + sub[None, None, :, None] * (a1 - a0)[..., None, :]  # (A, F - 1, 3, 2)
    track = np.broadcast_to(np.arange(len(p))[:, None, None], pts.shape[:3])
    v = np.broadcast_to(vel[..., None, :], pts.shape)
    m = np.broadcast_to(ok[..., None], pts.shape[:3])
    pts, track, v = pts[m], track[m], v[m]
    c = np.floor((pts[:, 0] + hx) / res).astype(int)
    r = np.floor((pts[:, 1] + hy) / res).astype(int)
    inside = (c >= 0) & (c < W) & (r >= 0) & (r < H)
    c, r, track, v = c[inside], r[inside], track[inside], v[inside]
    flat = r * W + c
    if flat.size:
        pairs = np.unique(track * (H * W) + flat)
        n_tracks = np.bincount(pairs % (H * W), minlength=H * W).reshape(H, W).astype(np.float32)
        out[0] = np.clip(maximum_filter(n_tracks, size=3) / 3.0, 0, 1)
        speed = np.linalg.norm(v, axis=-1)
        mv = speed > FLOW_MIN_SPEED_MPS
        if mv.any():
            u = v[mv] / speed[mv, None]
            cnt = np.bincount(flat[mv], minlength=H * W).reshape(H, W).astype(np.float32)
            sc = np.bincount(flat[mv], weights=u[:, 0], minlength=H * W).reshape(H, W)
            ss = np.bincount(flat[mv], weights=u[:, 1], minlength=H * W).reshape(H, W)
            cnt, sc, ss = (uniform_filter(x, size=3) for x in (cnt, sc, ss))
            norm = np.hypot(sc, ss)
            has = (cnt > 1e-6) & (norm > 1e-6)
            out[1] = np.where(has, 0.5 + 0.45 * sc / np.maximum(norm, 1e-9), 0.0)
            out[2] = np.where(has, 0.5 + 0.45 * ss / np.maximum(norm, 1e-9), 0.0)
    others = np.arange(len(p)) != target
    frames = [F - 1] + [max(0, F - 1 - round(back / cfg.dt_s)) for back in OCCUPANCY_BACK_S]
    for ch, frame in zip((3, 4, 5), frames):
        q = pb[others, frame]
        q = q[np.isfinite(q[:, 0])]
        out[ch] = disc_mask(cfg, q, OCCUPANCY_RADIUS_M)
    return out


def sub_scene(scene: SceneAgents, rows: np.ndarray) -> SceneAgents:
    """The agents ``rows`` (in that order) of ``scene``; the ego kept where it is among them."""
    ego = int(np.flatnonzero(rows == scene.ego_index)[0]) if scene.ego_index in rows else -1
    return SceneAgents(
        scene.position_m[rows],
        scene.velocity_mps[rows],
        scene.acceleration_mps2[rows],
        scene.heading_rad[rows],
        scene.valid[rows],
        scene.length_m[rows],
        scene.width_m[rows],
        [scene.agent_class[i] for i in rows],
        ego,
        scene.future_m[rows],
        scene.future_valid[rows],
    )


def target_sample(
    cfg: DataConfig,
    scene: SceneAgents,
    i: int,
    bev_positions_m: np.ndarray,
    bev_times_s: np.ndarray,
    bev_target: int,
) -> tuple[dict, np.ndarray, np.ndarray, float]:
    """The sample of the scene's agent ``i``: the target frame at its smoothed current position
    and heading; as context the agents observed now inside the BEV rectangle (nearest first,
    :func:`siptraj.data.sample.target_centric_sample`); the BEV of :func:`track_bev` from
    ``bev_positions_m`` (A', F, 2) at ``bev_times_s`` (F,), whose row ``bev_target`` is the target.

    Returns:
        (the sample dict, the BEV (6, H, W) uint8 x 255, the target frame's origin p0 (2,) world m,
        its heading yaw0 rad).
    """
    hx, hy = cfg.bev_half_extent_m
    p0, yaw0 = scene.position_m[i, -1], float(scene.heading_rad[i, -1])
    world_from_target = se2(p0[0], p0[1], yaw0)
    world_from_bev = world_from_target @ se2(BEV_FORWARD_M, 0.0, 0.0)
    rel = rotate(scene.position_m[:, -1] - p0, -yaw0)
    inside = (np.abs(rel[:, 0] - BEV_FORWARD_M) <= hx) & (np.abs(rel[:, 1]) <= hy)
    inside[i] = True
    rows = np.r_[i, np.flatnonzero(inside & (np.arange(len(inside)) != i))]
    sub = sub_scene(scene, rows)
    bev = track_bev(cfg, bev_positions_m, bev_times_s, world_from_bev, bev_target)
    sample = target_centric_sample(sub, 0, cfg.dt_s, cfg.max_agents, bev, bev_from_frame(cfg, world_from_bev))
    return sample, np.round(np.clip(bev, 0, 1) * 255).astype(np.uint8), p0, yaw0


def samples_by_split(
    job: Callable, jobs: list[tuple], splits: dict[str, float], workers: int, progress: bool, desc: str
) -> dict[str, list[list[tuple]]]:
    """Split name -> the samples of each of its units (scenarios, windows), in the order of ``jobs``.

    ``jobs``: ``(args, split names)`` pairs; ``job(args)`` (a module-level function, so that
    ``workers`` > 1 processes can run it) returns one list of samples per unit of the chunk, and
    the split names say where each unit goes. The progress bar (``desc``) counts units.
    """
    per_split: dict[str, list] = {name: [] for name in splits}
    bar = None
    if progress and jobs:
        from tqdm import tqdm

        bar = tqdm(total=sum(len(names) for _, names in jobs), desc=desc, leave=False, dynamic_ncols=True)
    pool = ProcessPoolExecutor(workers) if workers > 1 and len(jobs) > 1 else None
    try:
        results = pool.map(job, [a for a, _ in jobs]) if pool else map(job, [a for a, _ in jobs])
        for (_, names), res in zip(jobs, results):
            for name, samples in zip(names, res):
                per_split[name].append(samples)
            if bar is not None:
                bar.update(len(names))
    finally:
        if pool:
            pool.shutdown()
        if bar is not None:
            bar.close()
    return per_split


#: The splits a model is scored on: they take the benchmark's own target only (the AGENT, the
#: focal track), never the extra training targets.
EVAL_SPLITS = ("val", "test")


def split_jobs(units: list, names: list[str], eval_target: str, targets: str, args: tuple, chunk: int) -> list[tuple]:
    """The jobs of :func:`samples_by_split` for one sample per scenario unit: chunks of ``chunk``
    units, each job ``((units, *args[:1], kinds, *args[1:]), names)``. A unit of a split in
    :data:`EVAL_SPLITS` takes ``eval_target``, the others ``targets``; ``names`` are the units'
    splits and ``args`` = ``(data, *extra)``, the job's arguments around the kinds."""
    jobs = []
    for k in range(0, len(units), chunk):
        part, split = units[k : k + chunk], names[k : k + chunk]
        kinds = [eval_target if n in EVAL_SPLITS else targets for n in split]
        jobs.append(((part, args[0], kinds, *args[1:]), split))
    return jobs


def write_scene_split(out: str | Path, name: str, groups: list[list[tuple]], data: DataConfig, seed: int) -> Path:
    """Write the split ``name`` of ``out`` from its units' samples, each a tuple (sample dict, BEV
    (6, H, W) uint8, info, raw target history (T_h, 2) target frame or None): the cache's files, and
    :data:`RAW_HISTORY_FILE` where every sample has a raw history. Stale arrays of an earlier
    import are removed."""
    flat = [s for g in groups for s in g]
    folder = Path(out) / name
    folder.mkdir(parents=True, exist_ok=True)
    for stale in folder.glob("*.npy"):
        stale.unlink()
    if flat and all(s[3] is not None for s in flat):
        np.save(folder / RAW_HISTORY_FILE, np.stack([s[3] for s in flat]))
    return write_split(
        out,
        name,
        [s[0] for s in flat],
        [s[1] for s in flat],
        np.arange(len(flat)),
        [s[2] for s in flat],
        data,
        seed,
        bev_channel_names=TRACK_BEV_CHANNELS,
    )
