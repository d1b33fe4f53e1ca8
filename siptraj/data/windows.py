"""Tracks on a uniform frame grid and the samples of their windows (:mod:`siptraj.data.tracks`
reads the sources, splits and writes; the rules are in its docstring; :mod:`siptraj.data.av2`
builds an Argoverse 2 scenario's one window from :func:`window_tracks` and :func:`window_scene`).

A window starting at frame ``s`` of its sequence has the history frames ``s .. s + T_h - 1`` (the
last one the current step) and the future frames ``s + T_h .. s + T_h + T_f - 1``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinprior.core.tracks import Track
from kinprior.smoothing import smooth_tracks
from siptraj.config import DataConfig
from siptraj.data.real import DEFAULT_SIZE
from siptraj.data.sample import SceneAgents
from siptraj.data.scenes import MOVING_MIN_DISPLACEMENT_M, target_sample

__all__ = [
    "GridTrack",
    "SequenceGrid",
    "TIME_TOL_S",
    "Windowing",
    "covered",
    "longest_covered_s",
    "window_samples",
    "window_scene",
    "window_tracks",
    "with_grid_rows",
]

#: two times closer than this are one (s)
TIME_TOL_S = 1e-6


@dataclass(frozen=True)
class Windowing:
    """The windows in frames of ``dt_s``: ``history_steps`` T_h (the current frame included),
    ``future_steps`` T_f, a window every ``stride_frames``, splits drawn by blocks of ``block_frames``."""

    dt_s: float
    history_steps: int
    future_steps: int
    stride_frames: int
    block_frames: int

    @property
    def frames(self) -> int:
        """T_h + T_f, a window's frames."""
        return self.history_steps + self.future_steps


@dataclass
class GridTrack:
    """One track and its place on the sequence's grid.

    Attributes:
        track_id, object_class, length_m, width_m: as the source's (sizes None where not given).
        times_s (n,), positions_m (n, 2), yaw_rad (n,) or None: its observations (no missed rows).
        max_gap_s: the longest step between observations that a frame is covered across.
        k0: the grid frame of ``grid_m[0]``.
        grid_m: (m, 2) world m at the frames ``k0 .. k0 + m - 1``, smoothed on all the
            observations (the future's ground truth); NaN where the frame is not covered.
    """

    track_id: str
    object_class: str
    length_m: float | None
    width_m: float | None
    times_s: np.ndarray
    positions_m: np.ndarray
    yaw_rad: np.ndarray | None
    max_gap_s: float
    k0: int
    grid_m: np.ndarray


@dataclass
class SequenceGrid:
    """A sequence on its frame grid: frame k at ``t0_s + k dt_s``, ``n_frames`` from the first to
    the last observation of any track; ``name`` and ``source`` as :class:`siptraj.data.tracks.Sequence`'s."""

    name: str
    source: str
    t0_s: float
    n_frames: int
    dt_s: float
    tracks: list[GridTrack]


def covered(obs_t_s: np.ndarray, t_s: np.ndarray, max_gap_s: float, before_s: float, after_s: float) -> np.ndarray:
    """(n,) bool: the times ``t_s`` (n,) that the observation times ``obs_t_s`` (m,) (increasing)
    cover: an observation at the time, observations on both sides at most ``max_gap_s`` apart, or
    within ``before_s`` before the first or ``after_s`` after the last observation."""
    m = len(obs_t_s)
    if m == 0:
        return np.zeros(len(t_s), bool)
    j = np.searchsorted(obs_t_s, t_s + TIME_TOL_S, side="right")  # obs[j - 1] <= t + tol < obs[j]
    left = obs_t_s[np.clip(j - 1, 0, m - 1)]
    right = obs_t_s[np.clip(j, 0, m - 1)]
    hit = (j >= 1) & (np.abs(t_s - left) <= TIME_TOL_S)
    inside = (j >= 1) & (j < m) & (right - left <= max_gap_s)
    before = (j == 0) & (obs_t_s[0] - t_s <= before_s)
    after = (j == m) & (t_s - obs_t_s[-1] <= after_s)
    return hit | inside | before | after


def with_grid_rows(
    tr: Track, t_s: np.ndarray, p_m: np.ndarray, yaw_rad: np.ndarray | None, grid_s: np.ndarray
) -> tuple[Track, np.ndarray]:
    """The observations (n,) ``t_s``, (n, 2) ``p_m`` of ``tr`` with the times ``grid_s`` (k,) that
    no observation falls on inserted as missed rows (NaN), so that the smoother's state at them is
    the resampled one. Returns (the track, (k,) the row of each grid time)."""
    n = len(t_s)
    j = np.searchsorted(t_s, grid_s)
    near_r, near_l = np.clip(j, 0, n - 1), np.clip(j - 1, 0, n - 1)
    hit_r = np.abs(t_s[near_r] - grid_s) <= TIME_TOL_S
    hit = hit_r | (np.abs(t_s[near_l] - grid_s) <= TIME_TOL_S)
    new = grid_s[~hit]
    times = np.concatenate([t_s, new])
    order = np.argsort(times, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    rows = np.empty(len(grid_s), np.int64)
    rows[hit] = rank[np.where(hit_r, near_r, near_l)[hit]]
    rows[~hit] = rank[n + np.arange(len(new))]
    pos = np.concatenate([p_m, np.full((len(new), 2), np.nan)])[order]
    yaw = None if yaw_rad is None else np.concatenate([yaw_rad, np.full(len(new), np.nan)])[order]
    return Track(tr.track_id, times[order], pos, tr.object_class, yaw, tr.length_m, tr.width_m), rows


def longest_covered_s(track: GridTrack, dt_s: float) -> float:
    """The longest run of consecutive covered frames of ``track``, as seconds from its first to its last frame."""
    ok = np.isfinite(track.grid_m[:, 0]).astype(np.int8)
    if not ok.any():
        return 0.0
    edges = np.flatnonzero(np.diff(np.r_[0, ok, 0]))
    return float((edges[1::2] - edges[::2]).max() - 1) * dt_s


def window_tracks(grid: SequenceGrid, s: int, w: Windowing) -> tuple[np.ndarray, list[tuple]]:
    """The history frames' times (T_h,) of the window at ``s`` and its tracks: ``(track index,
    the track cut to the window's history with its grid rows inserted (:func:`with_grid_rows`),
    the grid rows (T_h,), the covered history frames (T_h,) bool)`` for each track covering one."""
    t_hist = grid.t0_s + (s + np.arange(w.history_steps)) * w.dt_s
    lo, hi = t_hist[0] - TIME_TOL_S, t_hist[-1] + TIME_TOL_S
    out = []
    for a, g in enumerate(grid.tracks):
        if g.times_s[-1] < lo or g.times_s[0] > hi:
            continue
        i0, i1 = np.searchsorted(g.times_s, lo, side="left"), np.searchsorted(g.times_s, hi, side="right")
        if i1 <= i0:
            continue
        t, p = g.times_s[i0:i1], g.positions_m[i0:i1]
        # before the window's first observation: up to a gap where the window cut the track (it
        # was observed before), half a gap where the track begins; after the last one (the
        # current frame): up to a gap, as a tracker coasts a track it may see again
        before_s = g.max_gap_s if i0 > 0 else g.max_gap_s / 2
        cov = covered(t, t_hist, g.max_gap_s, before_s, g.max_gap_s)
        if cov.any():
            yaw = None if g.yaw_rad is None else g.yaw_rad[i0:i1]
            proto = Track(g.track_id, t, p, g.object_class, yaw, g.length_m, g.width_m)
            track, rows = with_grid_rows(proto, t, p, yaw, t_hist)
            out.append((a, track, rows, cov))
    return t_hist, out


def window_scene(grid: SequenceGrid, s: int, w: Windowing, entries: list[tuple], smoothed: list):
    """The window's scene from its tracks (:func:`window_tracks`) smoothed on their history.

    Returns:
        (the :class:`SceneAgents` of the tracks covered at the current frame, their rows in
        ``entries`` (A,), the history of every entry (E, T_h, 2) world m with NaN where not covered
        (the BEV's input), the first covered history frame's position of each scene agent (A, 2)).
    """
    T_h, T_f = w.history_steps, w.future_steps
    E = len(entries)
    pos, vel, acc = (np.zeros((E, T_h, 2)) for _ in range(3))
    head = np.zeros((E, T_h))
    valid = np.stack([cov for *_, cov in entries]) if E else np.zeros((0, T_h), bool)
    fut = np.full((E, T_f, 2), np.nan)
    frames = s + T_h + np.arange(T_f)
    for e, ((a, _, rows, _), sm) in enumerate(zip(entries, smoothed)):
        pos[e], vel[e], acc[e], head[e] = (
            sm.position_m[rows],
            sm.velocity_mps[rows],
            sm.acceleration_mps2[rows],
            sm.heading_rad[rows],
        )
        g = grid.tracks[a]
        k = frames - g.k0
        inside = (k >= 0) & (k < len(g.grid_m))
        fut[e, inside] = g.grid_m[k[inside]]
    bev_positions = np.where(valid[..., None], pos, np.nan)
    now = np.flatnonzero(valid[:, -1])
    gt = [grid.tracks[entries[e][0]] for e in now]
    sizes = np.array(
        [[g.length_m or DEFAULT_SIZE[g.object_class][0], g.width_m or DEFAULT_SIZE[g.object_class][1]] for g in gt]
    )
    sizes = sizes.reshape(-1, 2)
    v = valid[now]
    scene = SceneAgents(
        np.where(v[..., None], pos[now], 0.0),
        np.where(v[..., None], vel[now], 0.0),
        np.where(v[..., None], acc[now], 0.0),
        np.where(v, head[now], 0.0),
        v,
        sizes[:, 0],
        sizes[:, 1],
        [g.object_class for g in gt],
        -1,
        np.nan_to_num(fut[now]),
        np.isfinite(fut[now, :, 0]),
    )
    first = bev_positions[now, np.argmax(v, axis=1)] if len(now) else np.zeros((0, 2))
    return scene, now, bev_positions, first


def window_samples(
    grid: SequenceGrid,
    starts: list[int],
    data: DataConfig,
    w: Windowing,
    targets: str,
    min_history_frames: int,
    noise,
) -> list[list[tuple]]:
    """The samples of the windows starting at the frames ``starts`` of ``grid``, one list per
    window of (sample dict, BEV (6, H, W) uint8, info, None) per target (rules:
    :mod:`siptraj.data.tracks`); the histories of all the windows smoothed in one call."""
    per_window = [window_tracks(grid, s, w) for s in starts]
    smoothed = smooth_tracks([tr for _, entries in per_window for _, tr, _, _ in entries], noise=noise)
    out, k = [], 0
    for s, (t_hist, entries) in zip(starts, per_window):
        sm, k = smoothed[k : k + len(entries)], k + len(entries)
        scene, now, bev_positions, first = window_scene(grid, s, w, entries, sm)
        samples = []
        for i in range(len(now)):
            moved = float(np.linalg.norm(scene.future_m[i, -1] - first[i]))
            if scene.valid[i].sum() < min_history_frames or not scene.future_valid[i].all():
                continue
            if targets == "moving" and moved < MOVING_MIN_DISPLACEMENT_M:
                continue
            sample, bev, p0, yaw0 = target_sample(data, scene, i, bev_positions, t_hist, int(now[i]))
            g = grid.tracks[entries[now[i]][0]]
            info = {
                "scenario_id": f"{grid.name}@{t_hist[0]:.3f}",
                "source": grid.source,
                "track_id": g.track_id,
                "agent_class": g.object_class,
                "scenario": "moving" if moved >= MOVING_MIN_DISPLACEMENT_M else "slow",
                # the target frame in the source's world frame (x m, y m, heading rad) and the
                # current frame's time: siptraj predict writes world coordinates and timestamps
                "world_from_target": [float(p0[0]), float(p0[1]), yaw0],
                "timestamp_s": float(t_hist[-1]),
                "window_start_s": float(t_hist[0]),
            }
            samples.append((sample, bev, info, None))
        out.append(samples)
    return out
