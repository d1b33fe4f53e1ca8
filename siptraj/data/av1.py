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
* **BEV without sensors**: the tracks-only BEV of :mod:`siptraj.data.scenes`
  (:data:`AV1_BEV_CHANNELS`), from the observed 2 s (frames 0-19, raw positions) of all tracks.
* **Split by scenario**, reproducible: the scenarios sorted by id, permuted by
  ``numpy.random.default_rng(seed)``, cut by the fractions in order.

Besides the cache's fields each split holds ``target_history_raw_m.npy`` (S, 20, 2): the target's
raw observed positions in the target frame (for the Argoverse constant-velocity baseline).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from kinprior.core.errors import KinpriorInputError
from kinprior.core.tracks import Track
from kinprior.io.av1 import AV1_FRAMES, AV1_HISTORY_FRAMES, AV1Scenario, read_av1_scenarios
from kinprior.smoothing import smooth_tracks
from kinprior.smoothing.presets import AV1_NOISE
from siptraj.config import DataConfig
from siptraj.data.dataset import DatasetError
from siptraj.data.sample import SceneAgents, rotate
from siptraj.data.scenes import (
    BEV_FORWARD_M,
    MOVING_MIN_DISPLACEMENT_M,
    RAW_HISTORY_FILE,
    TRACK_BEV_CHANNELS,
    assign_splits,
    check_bev_channels,
    split_jobs,
    parse_splits,
    samples_by_split,
    target_sample,
    write_scene_split,
)

__all__ = [
    "AV1_BEV_CHANNELS",
    "BEV_FORWARD_M",
    "RAW_HISTORY_FILE",
    "assign_splits",
    "import_av1",
    "parse_splits",
    "scenario_samples",
]

#: the tracks-only BEV's channels (:mod:`siptraj.data.scenes`)
AV1_BEV_CHANNELS = TRACK_BEV_CHANNELS
VEHICLE_SIZE_M = (4.6, 1.9)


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
    check_bev_channels(cfg)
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
    out = []
    for a in wanted:
        i = int(np.flatnonzero(keep == a)[0])
        sample, bev, p0, yaw0 = target_sample(cfg, scene, i, sc.positions_m[:, :F], sc.frame_times_s[:F], a)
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
        out.append((sample, bev, info, raw))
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


def scenario_jobs(
    scenarios: list[AV1Scenario], which: dict[str, str], data: DataConfig, targets: str, min_history_frames: int
) -> list[tuple]:
    """The jobs of :func:`siptraj.data.scenes.samples_by_split`: chunks of 50 scenarios, each with
    its scenarios' splits; ``which`` maps a scenario id to its split (evaluation splits take the
    AGENT only)."""
    names = [which[s.scenario_id] for s in scenarios]
    return split_jobs(scenarios, names, "agent", targets, (data, min_history_frames), chunk=50)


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
    jobs = scenario_jobs(scenarios, which, data, targets, min_history_frames)
    per_split = samples_by_split(_job, jobs, splits, workers, progress, "importing av1")
    written = {}
    for name, groups in per_split.items():
        if not any(groups):
            raise DatasetError(
                f"split {name}: no scenario fell into it ({len(scenarios)} scenarios, fraction {splits[name]})"
            )
        written[name] = write_scene_split(out, name, groups, data, seed)
        if progress:
            n_samples = sum(len(g) for g in groups)
            print(f"{name}: {n_samples} samples from {len(groups)} scenarios -> {written[name]}")
    if progress:
        print(f"imported {len(scenarios)} scenarios in {time.time() - t0:.0f} s")
    return written
