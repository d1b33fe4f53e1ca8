"""Argoverse 1 forecasting -> the sample cache (:mod:`siptraj.data.dataset`) that ``train`` / ``eval`` read.

    siptraj import av1 SRC --out DIR --splits train=0.9,val=0.1 [--seed S] [--targets agent|moving]

Per scenario (F = 50 frames, the current step is frame 19):

* **Smoothing without the future.** Every track observed at frame 19 is cut to frames 0-19 and
  smoothed by kinprior with the real (jittering) frame times and the Argoverse 1 noise
  (:data:`kinprior.smoothing.presets.AV1_NOISE`); the histories are then sampled on the frame grid (step i =
  frame i, so the nominal ``dt_s`` = 0.1 s), absent frames masked. Futures are the raw positions
  of frames 20-49.
* **Targets.** Splits used for evaluation (``val``, ``test``) take the ``AGENT`` only (the Argoverse
  protocol). ``train`` takes the AGENT and, with ``--targets moving`` (default), every other track
  present in all 50 frames whose position moves at least :data:`MOVING_MIN_DISPLACEMENT_M` between
  frames 0 and 49.
* **Context.** The agents observed at frame 19 inside the target's BEV rectangle, nearest first
  (at most ``max_agents``, target in slot 0); the AV is flagged ``is_ego``.
* **BEV without sensors** (:data:`AV1_BEV_CHANNELS`), in a frame aligned with the target and shifted
  :data:`BEV_FORWARD_M` ahead of it (the future lies ahead), from the observed 2 s of all tracks:

  0. ``track_sweep``: cells crossed by observed tracks in frames 0-19 (the map-free evidence of
     drivable area), ``min(1, n_tracks / 3)`` after a 3 x 3 max filter;
  1. ``flow_cos``, 2. ``flow_sin``: the mean direction of motion of the tracks moving faster than
     1 m/s through the cell, relative to the BEV's x, as ``0.5 + 0.45 cos`` (``sin``), 0 where none;
  3-5. ``occupancy_now``, ``occupancy_0.5s``, ``occupancy_1.0s``: discs of radius
     :data:`OCCUPANCY_RADIUS_M` at the other tracks' positions at frames 19, 14, 9.

  No track's future enters the BEV.
* **Split by scenario**, reproducible: the scenarios sorted by id, permuted by
  ``numpy.random.default_rng(seed)``, cut by the fractions in order.

Besides the cache's fields each split holds ``target_history_raw_m.npy`` (S, 20, 2): the target's
raw observed positions in the target frame (for the Argoverse constant-velocity baseline).
"""

from __future__ import annotations

import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from kinprior.core.errors import KinpriorInputError
from kinprior.core.tracks import Track
from kinprior.io.av1 import AV1_FRAMES, AV1_HISTORY_FRAMES, AV1Scenario, read_av1_scenarios
from kinprior.smoothing import smooth_tracks
from kinprior.smoothing.presets import AV1_NOISE
from siptraj.config import DataConfig
from siptraj.data.bev_grid import bev_from_frame
from siptraj.data.dataset import SPLITS, DatasetError, write_split
from siptraj.data.sample import SceneAgents, rotate, se2, target_centric_sample

__all__ = [
    "AV1_BEV_CHANNELS",
    "BEV_FORWARD_M",
    "RAW_HISTORY_FILE",
    "assign_splits",
    "import_av1",
    "parse_splits",
    "scenario_samples",
    "track_bev",
]

AV1_BEV_CHANNELS = ("track_sweep", "flow_cos", "flow_sin", "occupancy_now", "occupancy_0.5s", "occupancy_1.0s")
BEV_FORWARD_M = 20.0
OCCUPANCY_RADIUS_M = 1.5
MOVING_MIN_DISPLACEMENT_M = 3.0
FLOW_MIN_SPEED_MPS = 1.0
RAW_HISTORY_FILE = "target_history_raw_m.npy"
VEHICLE_SIZE_M = (4.6, 1.9)
EVAL_SPLITS = ("val", "test")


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


def _disc_mask(cfg: DataConfig, centres_m: np.ndarray, radius_m: float) -> np.ndarray:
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


def track_bev(cfg: DataConfig, scenario: AV1Scenario, world_from_bev: np.ndarray, target: int) -> np.ndarray:
    """(6, H, W) float32 BEV (channels :data:`AV1_BEV_CHANNELS`) in the frame ``world_from_bev``,
    from the frames 0-19 of every track (the target's occupancy left out)."""
    from scipy.ndimage import maximum_filter, uniform_filter

    H, W, res = cfg.bev_height, cfg.bev_width, cfg.bev_resolution_m
    hx, hy = cfg.bev_half_extent_m
    F = AV1_HISTORY_FRAMES
    inv = np.linalg.inv(world_from_bev)
    p = scenario.positions_m[:, :F]  # (A, 20, 2) city frame
    pb = p @ inv[:2, :2].T + inv[:2, 2]  # BEV frame
    out = np.zeros((6, H, W), np.float32)
    # sweep and flow: segments between consecutive observed frames, 3 points each
    a0, a1 = pb[:, :-1], pb[:, 1:]
    ok = np.isfinite(a0[..., 0]) & np.isfinite(a1[..., 0])
    dt = np.diff(scenario.frame_times_s[:F])
    vel = (a1 - a0) / dt[None, :, None]  # (A, 19, 2) BEV frame, m/s
    sub = np.array([0.0, 1 / 3, 2 / 3])
    pts = a0[..., None, :] + sub[None, None, :, None] * (a1 - a0)[..., None, :]  # (A, 19, 3, 2)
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
    for ch, frame in ((3, F - 1), (4, F - 6), (5, F - 11)):
        q = pb[others, frame]
        q = q[np.isfinite(q[:, 0])]
        out[ch] = _disc_mask(cfg, q, OCCUPANCY_RADIUS_M)
    return out


def _smoothed_scene(sc: AV1Scenario) -> tuple[SceneAgents, np.ndarray]:
    """The tracks observed at frame 19, smoothed on frames 0-19 only -> (SceneAgents, their indices)."""
    F = AV1_HISTORY_FRAMES
    present = sc.present
    keep = np.flatnonzero(present[:, F - 1])
    tracks = [
        Track(str(a), sc.frame_times_s[:F][present[a, :F]], sc.positions_m[a, :F][present[a, :F]], sc.object_class(a))
        for a in keep
    ]
    sm = smooth_tracks(tracks, noise=AV1_NOISE)
    A = len(keep)
    pos, vel, acc = (np.zeros((A, F, 2)) for _ in range(3))
    head = np.zeros((A, F))
    valid = present[keep, :F].copy()
    for i, s in enumerate(sm):
        rows = valid[i]
        pos[i, rows], vel[i, rows], acc[i, rows], head[i, rows] = (
            s.position_m,
            s.velocity_mps,
            s.acceleration_mps2,
            s.heading_rad,
        )
    fut = np.nan_to_num(sc.positions_m[keep, F:])
    fvalid = present[keep, F:]
    classes = [sc.object_class(a) for a in keep]
    ego = int(np.flatnonzero(keep == sc.av_index)[0]) if sc.av_index in keep else -1
    scene = SceneAgents(
        pos,
        vel,
        acc,
        head,
        valid,
        np.full(A, VEHICLE_SIZE_M[0]),
        np.full(A, VEHICLE_SIZE_M[1]),
        classes,
        ego,
        fut,
        fvalid,
    )
    return scene, keep


def _sub_scene(scene: SceneAgents, rows: np.ndarray) -> SceneAgents:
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


def scenario_samples(
    sc: AV1Scenario, cfg: DataConfig, targets: str, min_history_frames: int = AV1_HISTORY_FRAMES
) -> list[tuple[dict, np.ndarray, dict, np.ndarray]]:
    """Samples of one scenario: ``targets`` ``"agent"`` or ``"moving"`` (see the module docstring);
    with ``"moving"``, the other tracks observed in at least ``min_history_frames`` of the 20
    history frames (the last one included) and in all 30 future frames (20: present in all 50).

    Returns:
        One (sample dict, BEV (6, H, W) uint8, info, raw target history (20, 2) target frame) per target.
    """
    if cfg.history_steps != AV1_HISTORY_FRAMES or cfg.future_steps != AV1_FRAMES - AV1_HISTORY_FRAMES:
        raise DatasetError(
            f"config: Argoverse 1 needs history_steps={AV1_HISTORY_FRAMES} and future_steps="
            f"{AV1_FRAMES - AV1_HISTORY_FRAMES} (the av1 preset), got {cfg.history_steps} / {cfg.future_steps}"
        )
    if cfg.bev_channels != len(AV1_BEV_CHANNELS):
        raise DatasetError(
            f"config: bev_channels must be {len(AV1_BEV_CHANNELS)} for {AV1_BEV_CHANNELS}, got {cfg.bev_channels}"
        )
    F = AV1_HISTORY_FRAMES
    scene, keep = _smoothed_scene(sc)
    present = sc.present
    enough = present[:, F - 1] & present[:, F:].all(1) & (present[:, :F].sum(1) >= min_history_frames)
    first = np.argmax(present, axis=1)  # the first observed frame
    start = sc.positions_m[np.arange(len(first)), first]
    disp = np.linalg.norm(np.nan_to_num(sc.positions_m[:, -1] - start), axis=-1)
    wanted = [sc.agent_index]
    if targets == "moving":
        wanted += [
            a
            for a in range(len(sc.track_ids))
            if a != sc.agent_index and enough[a] and disp[a] >= MOVING_MIN_DISPLACEMENT_M
        ]
    hx, hy = cfg.bev_half_extent_m
    out = []
    for a in wanted:
        i = int(np.flatnonzero(keep == a)[0])
        p0, yaw0 = scene.position_m[i, -1], float(scene.heading_rad[i, -1])
        world_from_target = se2(p0[0], p0[1], yaw0)
        world_from_bev = world_from_target @ se2(BEV_FORWARD_M, 0.0, 0.0)
        rel = rotate(scene.position_m[:, -1] - p0, -yaw0)
        inside = (np.abs(rel[:, 0] - BEV_FORWARD_M) <= hx) & (np.abs(rel[:, 1]) <= hy)
        inside[i] = True
        rows = np.r_[i, np.flatnonzero(inside & (np.arange(len(keep)) != i))]
        sub = _sub_scene(scene, rows)
        bev = track_bev(cfg, sc, world_from_bev, a)
        sample = target_centric_sample(sub, 0, cfg.dt_s, cfg.max_agents, bev, bev_from_frame(cfg, world_from_bev))
        raw = rotate(sc.positions_m[a, :F] - p0, -yaw0).astype(np.float32)
        info = {
            "scenario_id": sc.scenario_id,
            "city": sc.city,
            "track_id": sc.track_ids[a],
            "object_type": sc.object_types[a],
            "agent_class": sc.object_class(a),
            "scenario": "agent" if a == sc.agent_index else "moving_other",
            "frame_times_s": [round(float(t - sc.frame_times_s[F - 1]), 4) for t in sc.frame_times_s],
            # the target frame in the source's world frame (x m, y m, heading rad) and the current
            # frame's time: siptraj predict writes world coordinates and timestamps from them
            "world_from_target": [float(p0[0]), float(p0[1]), yaw0],
            "timestamp_s": float(sc.frame_times_s[F - 1]),
        }
        out.append((sample, np.round(np.clip(bev, 0, 1) * 255).astype(np.uint8), info, raw))
    return out


def _job(args):
    scenarios, data, targets, min_history_frames = args
    return [scenario_samples(sc, data, t, min_history_frames) for sc, t in zip(scenarios, targets)]


def check_import_options(targets: str, min_history_frames: int) -> None:
    """Raise :class:`KinpriorInputError` naming the option (``--targets``, ``--min-history-frames``)
    whose value :func:`import_av1` cannot take."""
    if targets not in ("agent", "moving"):
        raise KinpriorInputError(f"--targets: expected 'agent' or 'moving', got {targets!r}", "targets")
    if not (isinstance(min_history_frames, int) and 1 <= min_history_frames <= AV1_HISTORY_FRAMES):
        raise KinpriorInputError(
            f"--min-history-frames: expected an integer in 1..{AV1_HISTORY_FRAMES}, got {min_history_frames!r}",
            "min_history_frames",
        )


def samples_by_split(
    scenarios: list[AV1Scenario],
    which: dict[str, str],
    splits: dict[str, float],
    data: DataConfig,
    targets: str,
    min_history_frames: int,
    workers: int,
    progress: bool,
) -> dict[str, list[list[tuple]]]:
    """Split name -> the samples of each of its scenarios (:func:`scenario_samples`, in the order
    of ``scenarios``), computed in chunks of 50 scenarios by ``workers`` processes; ``which`` maps
    a scenario id to its split (evaluation splits take the AGENT only)."""
    per_split: dict[str, list] = {name: [] for name in splits}
    jobs = []
    chunk = 50
    for k in range(0, len(scenarios), chunk):
        part = scenarios[k : k + chunk]
        kinds = [("agent" if which[s.scenario_id] in EVAL_SPLITS else targets) for s in part]
        jobs.append((part, data, kinds, min_history_frames))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(scenarios), desc="importing av1", leave=False, dynamic_ncols=True)
    pool = ProcessPoolExecutor(workers) if workers > 1 and len(jobs) > 1 else None
    try:
        results = pool.map(_job, jobs) if pool else map(_job, jobs)
        for (part, *_), res in zip(jobs, results):
            for sc, samples in zip(part, res):
                per_split[which[sc.scenario_id]].append(samples)
            if bar is not None:
                bar.update(len(part))
    finally:
        if pool:
            pool.shutdown()
        if bar is not None:
            bar.close()
    return per_split


def write_av1_split(out: str | Path, name: str, groups: list[list[tuple]], data: DataConfig, seed: int) -> Path:
    """Write the split ``name`` of ``out`` from its scenarios' samples (:func:`scenario_samples`):
    the cache's files and :data:`RAW_HISTORY_FILE`; stale arrays of an earlier import are removed."""
    flat = [s for g in groups for s in g]
    folder = Path(out) / name
    folder.mkdir(parents=True, exist_ok=True)
    for stale in folder.glob("*.npy"):
        stale.unlink()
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
        bev_channel_names=AV1_BEV_CHANNELS,
    )


def import_av1(
    src: str | Path,
    out: str | Path,
    splits: dict[str, float],
    data: DataConfig,
    seed: int = 0,
    targets: str = "moving",
    workers: int = 2,
    progress: bool = True,
    min_history_frames: int = AV1_HISTORY_FRAMES,
) -> dict[str, Path]:
    """Read ``src`` (CSV file / folder / parquet bundle), write one cache split per entry of ``splits``
    for the data contract ``data`` (the av1 preset's).

    ``targets`` and ``min_history_frames`` apply to ``train``; ``val`` and ``test`` always take
    the AGENT only. Returns the written split folders.
    """
    check_import_options(targets, min_history_frames)
    t0 = time.time()
    scenarios = read_av1_scenarios(src)
    which = assign_splits([s.scenario_id for s in scenarios], splits, seed)
    if len(which) != len(scenarios):
        raise KinpriorInputError(
            f"{src}: scenario ids are not unique ({len(scenarios)} scenarios, {len(which)} ids)", "SCENARIO"
        )
    per_split = samples_by_split(scenarios, which, splits, data, targets, min_history_frames, workers, progress)
    written = {}
    for name, groups in per_split.items():
        if not any(groups):
            raise DatasetError(
                f"split {name}: no scenario fell into it ({len(scenarios)} scenarios, fraction {splits[name]})"
            )
        written[name] = write_av1_split(out, name, groups, data, seed)
        if progress:
            n_samples = sum(len(g) for g in groups)
            print(f"{name}: {n_samples} samples from {len(groups)} scenarios -> {written[name]}")
    if progress:
        print(f"imported {len(scenarios)} scenarios in {time.time() - t0:.0f} s")
    return written
