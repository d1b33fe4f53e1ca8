"""Argoverse 2 motion-forecasting scenarios -> the sample cache (:mod:`siptraj.data.dataset`) that
``siptraj train`` / ``eval`` / ``predict`` read.

    siptraj import av2 SRC --out DIR --splits train=0.9,val=0.1 [--seed S] [--targets focal|moving]
        [--preset av2 | --config TOML] [--workers N]

* **Sources.** ``SRC`` is one ``scenario_<id>.parquet``, or a folder holding them (one folder per
  scenario, as AV2 ships them, or all in one folder; found at any depth). Each is read by
  :func:`kinprior.io.av2.read_av2_scenario_file`: the tracks in the city frame and the scenario's
  ``scenario_id``, ``focal_track_id`` and ``city`` columns. The id is the file's ``<id>`` (a
  ``scenario_id`` column must agree with it).
* **The official split.** 110 frames at 10 Hz (timestep k at ``start_timestamp + 0.1 k``): frames
  0-49 are the history (5 s; frame 49 the current step), frames 50-109 the future (6 s). The data
  contract is ``dt_s`` 0.1, ``history_steps`` 50, ``future_steps`` 60: the ``av2`` preset's (the
  av1 preset's model); a config with another contract is refused naming the field.
* **Smoothing without the future.** Every track observed in the history is smoothed by kinprior
  on its history rows only (default noise per class, or ``noise``), on the frame grid of
  :mod:`siptraj.data.windows` (one window per scenario, starting at frame 0). A frame is valid
  where the track has a row: AV2 tracks are on the grid, so nothing is interpolated or
  extrapolated. The futures are the raw positions (the benchmark's ground truth), masked where
  a track has no row.
* **Targets.** The focal track (``focal_track_id``, observed at every timestep 0-109 in AV2's
  training and validation data; a file without it, or whose focal track misses a frame, is
  refused naming the file and the field). ``--targets moving`` adds, in ``train`` only, every
  other track observed at all 110 frames that moves at least
  :data:`siptraj.data.scenes.MOVING_MIN_DISPLACEMENT_M`; ``val`` and ``test`` take the focal
  track only (the benchmark's protocol).
* **Context and BEV**, as the other imports (:func:`siptraj.data.scenes.target_sample`): the
  tracks observed at frame 49 inside the target's BEV rectangle, nearest first; the AV (track
  ``AV``) flagged ``is_ego``; the tracks-only BEV of :mod:`siptraj.data.scenes` from the smoothed
  histories.
* **Split by scenario**, reproducible (:func:`siptraj.data.scenes.assign_splits` on the ids).
* **Info** per sample: ``scenario_id``, ``source`` (the file's name), ``city``, ``track_id``,
  ``agent_class``, ``scenario`` (``focal`` or ``moving_other``), ``world_from_target`` (x m, y m,
  heading rad in the city frame), ``timestamp_s`` (frame 49's time): ``siptraj predict`` writes
  city coordinates (``--format av2``: the challenge's submission parquet). Each split also holds
  ``target_history_raw_m.npy`` (S, 50, 2), the targets' raw history in the target frame.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from kinprior.core.errors import KinpriorInputError
from kinprior.io.av2 import AV2ScenarioFile, read_av2_scenario_file
from kinprior.smoothing import smooth_tracks
from siptraj.config import DataConfig
from siptraj.data.dataset import DatasetError
from siptraj.data.sample import rotate
from siptraj.data.scenes import (
    MOVING_MIN_DISPLACEMENT_M,
    assign_splits,
    check_bev_channels,
    split_jobs,
    samples_by_split,
    target_sample,
    write_scene_split,
)
from siptraj.data.windows import GridTrack, SequenceGrid, Windowing, window_scene, window_tracks

__all__ = [
    "AV2_DT_S",
    "AV2_FRAMES",
    "AV2_HISTORY_FRAMES",
    "TARGETS",
    "check_av2_contract",
    "import_av2",
    "scenario_files",
    "scenario_grid",
    "scenario_samples",
]

AV2_DT_S = 0.1
AV2_FRAMES = 110
#: frames 0-49: the history, frame 49 the current step
AV2_HISTORY_FRAMES = 50
#: ``--targets`` choices
TARGETS = ("focal", "moving")
#: the AV's track id in AV2 scenarios
AV_TRACK_ID = "AV"
#: scenarios per job of :func:`siptraj.data.scenes.samples_by_split`
SCENARIO_CHUNK = 50
WINDOW = Windowing(AV2_DT_S, AV2_HISTORY_FRAMES, AV2_FRAMES - AV2_HISTORY_FRAMES, AV2_FRAMES, AV2_FRAMES)


def check_av2_contract(data: DataConfig, contract: str = "the config") -> None:
    """Raise :class:`KinpriorInputError` naming the first field of the data contract ``data``
    (``contract`` names it, e.g. ``"the av1 preset"``) that is not AV2's (0.1 s, 50 / 60 frames)."""
    want = (
        ("dt_s", AV2_DT_S, "10 Hz"),
        ("history_steps", AV2_HISTORY_FRAMES, "5 s of history, frame 49 the current one"),
        ("future_steps", AV2_FRAMES - AV2_HISTORY_FRAMES, "6 s of future"),
    )
    for name, value, meaning in want:
        got = getattr(data, name)
        if abs(got - value) > 1e-9:
            raise KinpriorInputError(
                f"{name}: {contract}'s data contract has {name} = {got:g}, but AV2 scenarios need {name} = "
                f"{value:g} ({meaning}); use --preset av2, or a --config with {name} = {value:g} (and train with it)",
                name,
            )
    check_bev_channels(data)


def scenario_files(src: str | Path) -> list[Path]:
    """The scenario parquets of ``src``: the file itself, or every ``scenario_*.parquet`` below the
    folder (sorted); raise :class:`KinpriorInputError` where there is none."""
    src = Path(src)
    if not src.exists():
        raise KinpriorInputError(f"{src}: does not exist", str(src))
    if src.is_file():
        return [src]
    files = sorted(src.rglob("scenario_*.parquet"))
    if not files:
        raise KinpriorInputError(
            f"{src}: no scenario_<id>.parquet in it or its subfolders (AV2 motion-forecasting scenarios)", str(src)
        )
    return files


def scenario_id_of(path: Path) -> str:
    """``scenario_<id>.parquet`` -> ``<id>`` (another name: its stem)."""
    stem = path.stem
    return stem[len("scenario_") :] if stem.startswith("scenario_") and len(stem) > len("scenario_") else stem


def focal_track(sc: AV2ScenarioFile, path: Path) -> str:
    """The focal track's id, checked: named by the file, among its tracks, observed at every frame."""
    fid = sc.focal_track_id
    if fid is None:
        raise KinpriorInputError(
            f"{path}: no focal_track_id (the column is missing or empty); AV2 scenarios name the track to "
            "forecast there",
            "focal_track_id",
        )
    track = next((t for t in sc.tracks if t.track_id == fid), None)
    if track is None:
        raise KinpriorInputError(f"{path}: focal_track_id {fid!r} is not a track_id of the file", "focal_track_id")
    steps = np.asarray(track.extras["timestep"])
    ok = np.isfinite(track.positions_m[:, 0])
    missing = sorted(set(range(AV2_FRAMES)) - set(steps[ok].tolist()))
    if missing:
        raise KinpriorInputError(
            f"{path}: the focal track {fid!r} lacks timestep {missing[0]} ({len(missing)} of 0..{AV2_FRAMES - 1} "
            f"missing); the import needs all {AV2_FRAMES} (5 s history + 6 s future at 10 Hz; AV2's test split "
            "has no future)",
            "timestep",
        )
    return fid


def scenario_grid(sc: AV2ScenarioFile, path: Path, scenario_id: str) -> SequenceGrid:
    """The scenario on its 110-frame grid (:class:`siptraj.data.windows.SequenceGrid`): frame k at
    the focal track's timestep-0 time + 0.1 k; each track's rows at timesteps 0-109 with a
    position, ``grid_m`` its raw positions (NaN where it has no row) and a gap of half a frame (a
    frame is covered only where observed)."""
    focal = next(t for t in sc.tracks if t.track_id == sc.focal_track_id)
    steps_f = np.asarray(focal.extras["timestep"])
    t0 = float(focal.timestamps_s[np.flatnonzero(steps_f == 0)[0]])
    tracks = []
    for tr in sc.tracks:
        steps = np.asarray(tr.extras["timestep"])
        ok = (steps >= 0) & (steps < AV2_FRAMES) & np.isfinite(tr.positions_m).all(-1)
        if not ok.any():
            continue
        k, p = steps[ok], tr.positions_m[ok]
        yaw = None if tr.yaw_rad is None else tr.yaw_rad[ok]
        grid_m = np.full((k[-1] - k[0] + 1, 2), np.nan)
        grid_m[k - k[0]] = p
        times = t0 + k * AV2_DT_S
        tracks.append(GridTrack(tr.track_id, tr.object_class, None, None, times, p, yaw, AV2_DT_S / 2, int(k[0]), grid_m))
    return SequenceGrid(scenario_id, path.name, t0, AV2_FRAMES, AV2_DT_S, tracks)


def read_scenario(path: Path) -> tuple[AV2ScenarioFile, str, str]:
    """The checked scenario file, its id and its focal track's id; every error names the file."""
    try:
        sc = read_av2_scenario_file(path)
    except KinpriorInputError as exc:  # e.g. an unknown object_type: the message may lack the file
        if str(path) in str(exc):
            raise
        raise KinpriorInputError(f"{path}: {exc}", exc.field) from None
    sid = scenario_id_of(path)
    if sc.scenario_id is not None and sc.scenario_id != sid and path.stem.startswith("scenario_"):
        raise KinpriorInputError(
            f"{path}: column scenario_id is {sc.scenario_id!r}, the file name says {sid!r}", "scenario_id"
        )
    sid = sc.scenario_id or sid
    return sc, sid, focal_track(sc, path)


def scenario_samples(path: str | Path, data: DataConfig, targets: str = "focal", noise=None) -> list[tuple]:
    """The samples of one scenario file (module docstring), each (sample dict, BEV (6, H, W) uint8,
    info, raw target history (50, 2) target frame): the focal track's first, then with
    ``targets="moving"`` the other moving tracks observed at every frame."""
    path = Path(path)
    check_av2_contract(data)
    sc, sid, fid = read_scenario(path)
    grid = scenario_grid(sc, path, sid)
    t_hist, entries = window_tracks(grid, 0, WINDOW)
    smoothed = smooth_tracks([tr for _, tr, _, _ in entries], noise=noise)
    scene, now, bev_positions, first = window_scene(grid, 0, WINDOW, entries, smoothed)
    ids = [grid.tracks[entries[e][0]].track_id for e in now]
    scene.ego_index = ids.index(AV_TRACK_ID) if AV_TRACK_ID in ids else -1
    wanted = [ids.index(fid)]
    if targets == "moving":
        for i, tid in enumerate(ids):
            moved = float(np.linalg.norm(scene.future_m[i, -1] - first[i]))
            full = scene.valid[i].all() and scene.future_valid[i].all()
            if tid != fid and full and moved >= MOVING_MIN_DISPLACEMENT_M:
                wanted.append(i)
    out = []
    for i in wanted:
        sample, bev, p0, yaw0 = target_sample(data, scene, i, bev_positions, t_hist, int(now[i]))
        g = grid.tracks[entries[now[i]][0]]
        raw = rotate(g.grid_m[:AV2_HISTORY_FRAMES] - p0, -yaw0).astype(np.float32)
        info = {
            "scenario_id": sid,
            "source": path.name,
            "city": sc.city,
            "track_id": g.track_id,
            "agent_class": g.object_class,
            "scenario": "focal" if g.track_id == fid else "moving_other",
            # the target frame in the city frame (x m, y m, heading rad) and frame 49's time:
            # siptraj predict writes city coordinates from them
            "world_from_target": [float(p0[0]), float(p0[1]), yaw0],
            "timestamp_s": float(t_hist[-1]),
        }
        out.append((sample, bev, info, raw))
    return out


def _job(args):
    paths, data, kinds, noise = args
    return [scenario_samples(p, data, k, noise) for p, k in zip(paths, kinds)]


def scenario_jobs(files: list[Path], splits: dict[str, float], seed: int, data: DataConfig, targets: str, noise):
    """The jobs of :func:`siptraj.data.scenes.samples_by_split` (chunks of :data:`SCENARIO_CHUNK`
    scenarios, each with its scenarios' splits; the evaluation splits take the focal track only)
    and the number of scenarios; two files of one id are refused."""
    seen: dict[str, Path] = {}
    for p in files:
        sid = scenario_id_of(p)
        if sid in seen:
            raise KinpriorInputError(f"{p}: {seen[sid]} has the same scenario id {sid!r}", "scenario_id")
        seen[sid] = p
    which = assign_splits(list(seen), splits, seed)
    names = [which[scenario_id_of(p)] for p in files]
    return split_jobs(files, names, "focal", targets, (data, noise), chunk=SCENARIO_CHUNK)


def import_av2(
    src: str | Path,
    out: str | Path,
    splits: dict[str, float],
    data: DataConfig,
    seed: int = 0,
    targets: str = "focal",
    workers: int = 1,
    progress: bool = True,
    contract: str = "the config",
    noise=None,
) -> dict[str, Path]:
    """Read the AV2 scenarios of ``src`` (a ``scenario_<id>.parquet`` or a folder of them), write
    one cache split per entry of ``splits`` for the data contract ``data`` (AV2's: the av2
    preset's; ``contract`` names it in the messages). Returns the written split folders."""
    t0 = time.time()
    if targets not in TARGETS:
        raise KinpriorInputError(f"--targets: expected one of {', '.join(TARGETS)}, got {targets!r}", "--targets")
    check_av2_contract(data, contract)
    files = scenario_files(src)
    jobs = scenario_jobs(files, splits, seed, data, targets, noise)
    per_split = samples_by_split(_job, jobs, splits, workers, progress, "importing av2")
    written = {}
    for name, groups in per_split.items():
        if not any(groups):
            raise DatasetError(
                f"split {name}: no scenario fell into it ({len(files)} scenarios, fraction {splits[name]})"
            )
        written[name] = write_scene_split(out, name, groups, data, seed)
        if progress:
            print(f"{name}: {sum(len(g) for g in groups)} samples from {len(groups)} scenarios -> {written[name]}")
    if progress:
        print(f"imported {len(files)} scenarios in {time.time() - t0:.0f} s")
    return written
