"""Any track source kinprior reads -> windows on a uniform frame grid -> the sample cache that
``siptraj train`` / ``eval`` / ``predict`` read.

    siptraj import tracks TABLE [TABLE ...] --out DIR --history-s H --future-s F --dt-s DT
        --splits train=0.7,val=0.3 [--targets moving|all] [--min-history-frames N]
        [--input-format auto|table|kitti|...] [--columns STD=OWN,...] [--class CLASS] [--sort]
        [--fit-noise] [--stride-s S] [--block-s B] [--seed N] [--preset P | --config TOML]

* **Sources.** Every file is read by :func:`kinprior.io.detect.read_tracks` (the generic tracker
  table with ``--columns``, KITTI tracking labels, AV2 sensor logs and scenarios, ETH / UCY,
  INTERACTION, Argoverse 1 CSVs), as ``kinprior describe`` reads it. One file is one *sequence*
  (one clock, one world frame); an Argoverse 1 file holds one sequence per scenario.
* **Frame grid and windows.** A sequence's frame k is at ``t0 + k dt`` (``t0`` its first
  timestamp). A window is ``T_h + T_f`` consecutive frames, ``T_h = H / dt`` history frames (the
  last one the current step) and ``T_f = F / dt`` future frames, one every ``--stride-s``
  (default ``H + F``: windows do not overlap). ``T_h``, ``T_f`` and ``dt`` must be the config's
  data contract (``history_steps``, ``future_steps``, ``dt_s``): a mismatch is refused naming the
  option and the contract's value (the fix: other options, or a ``--config`` with the other
  contract, given to ``train`` too).
* **Smoothing and resampling by kinprior.** The grid times are inserted into a track as missed
  observations, so that :func:`kinprior.smoothing.smooth_tracks` gives the smoothed state at them.
  Histories: per window, each track smoothed on its observations inside the window's history
  only (the RTS pass would otherwise carry the future into the inputs). Futures (the ground
  truth): each track smoothed once on all its observations. A frame is *covered* by a track where
  its observations on both sides are at most :data:`MAX_GAP_STEPS` of its median step apart (the
  gap), or where it lies within half a gap beyond the track's first or last observation; in a
  history, within a gap of the first observation where the window cut an older track, and within
  a gap after the last one (a tracker coasting a track). Frames not covered are masked (gaps, the
  track's ends).
* **Targets** (the same rule in every split: a tracker has no designated agent): every track
  covered at the current frame, in at least ``--min-history-frames`` of the ``T_h`` history frames
  (default all) and in all ``T_f`` future frames; with ``--targets moving`` (default) only those
  that move at least :data:`siptraj.data.scenes.MOVING_MIN_DISPLACEMENT_M` from their first
  covered history frame to the last future frame.
* **Context and BEV.** The tracks covered at the current frame inside the target's BEV rectangle
  (:func:`siptraj.data.scenes.target_sample`); the tracks-only BEV of
  :mod:`siptraj.data.scenes` from every track's smoothed history in the window.
* **Splits without leakage, by contiguous time blocks.** Each sequence's grid is cut into blocks
  of ``--block-s`` (default :data:`BLOCK_WINDOWS` windows); the blocks (ids ``<sequence>#<n>``)
  are assigned to the splits by :func:`siptraj.data.scenes.assign_splits` (seeded). A window
  belongs to the split of the blocks it covers; one that spans blocks of two splits is dropped.
  So no frame, and (histories using only observations inside their window) no observation of one
  split's inputs lies in another split's windows. Sequences shorter than a block are one block:
  a source of many short sequences is split by sequence.
* **Info** per sample: ``scenario_id`` ``<sequence>@<window start, s on the source's clock>``,
  ``source`` (the file's name), ``track_id``, ``agent_class``, ``scenario`` (``moving`` or
  ``slow``), ``world_from_target`` (x m, y m, heading rad in the source's world frame),
  ``timestamp_s`` (the current frame's time), ``window_start_s``: ``siptraj predict`` writes
  world coordinates, ids and timestamps from them. The stored histories are the smoothed ones
  (no raw history file: the observations are not on the grid).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from kinprior.core.errors import KinpriorInputError
from kinprior.core.tracks import Track
from kinprior.smoothing import smooth_tracks
from siptraj.config import DataConfig
from siptraj.data.dataset import DatasetError
from siptraj.data.scenes import assign_splits, check_bev_channels, samples_by_split, write_scene_split
from siptraj.data.windows import (
    GridTrack,
    SequenceGrid,
    Windowing,
    covered,
    longest_covered_s,
    window_samples,
    with_grid_rows,
)

__all__ = ["BLOCK_WINDOWS", "MAX_GAP_STEPS", "TARGETS", "check_windowing", "import_tracks", "read_sequences"]

#: a frame is covered across at most this many of a track's median steps between observations
#: (three missed observations in a row)
MAX_GAP_STEPS = 4.0
#: the default split block, in windows
BLOCK_WINDOWS = 5
#: ``--targets`` choices
TARGETS = ("moving", "all")
#: windows per job of :func:`siptraj.data.scenes.samples_by_split`
WINDOW_CHUNK = 50


@dataclass
class Sequence:
    """One clock and world frame: ``name`` (unique; the scenario ids start with it), ``source``
    (the file's name) and its tracks."""

    name: str
    source: str
    tracks: list[Track]


def whole_steps(option: str, value_s: float, dt_s: float) -> int:
    """``value_s / dt_s`` as a positive integer; a :class:`KinpriorInputError` naming ``option`` otherwise."""
    n = value_s / dt_s
    if not (math.isfinite(n) and n >= 1 - 1e-9 and abs(n - round(n)) <= 1e-6 * max(1.0, n)):
        raise KinpriorInputError(
            f"{option}: {value_s:g} s is not a positive whole number of --dt-s {dt_s:g} s steps", option
        )
    return int(round(n))


def check_windowing(
    data: DataConfig,
    history_s: float,
    future_s: float,
    dt_s: float,
    stride_s: float | None = None,
    block_s: float | None = None,
    contract: str = "the config",
) -> Windowing:
    """The windows of ``--history-s``, ``--future-s``, ``--dt-s``, ``--stride-s``, ``--block-s``,
    checked against the data contract ``data`` (``contract`` names it in the messages, e.g.
    ``"the av1 preset"``); a mismatch raises :class:`KinpriorInputError` naming the option, the
    contract's value and the two ways out."""
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise KinpriorInputError(f"--dt-s: expected a step > 0 s, got {dt_s!r}", "--dt-s")
    if abs(dt_s - data.dt_s) > 1e-9 * data.dt_s:
        raise KinpriorInputError(
            f"--dt-s: {dt_s:g} s, but {contract}'s data contract has dt_s = {data.dt_s:g} s; pass --dt-s "
            f"{data.dt_s:g}, or a --config with dt_s = {dt_s:g} (and train with it)",
            "--dt-s",
        )
    steps = {}
    for option, value, name in (("--history-s", history_s, "history_steps"), ("--future-s", future_s, "future_steps")):
        n, want = whole_steps(option, value, dt_s), getattr(data, name)
        if n != want:
            raise KinpriorInputError(
                f"{option}: {value:g} s is {n} frames of {dt_s:g} s, but {contract}'s data contract has {name} = "
                f"{want} ({option} {want * dt_s:g}); pass {option} {want * dt_s:g}, or a --config with {name} = {n} "
                "(and train with it)",
                option,
            )
        steps[name] = n
    W = steps["history_steps"] + steps["future_steps"]
    stride = W if stride_s is None else whole_steps("--stride-s", stride_s, dt_s)
    block = BLOCK_WINDOWS * W if block_s is None else int(round(block_s / dt_s))
    if block < W:
        raise KinpriorInputError(
            f"--block-s: {block_s:g} s is shorter than a window (--history-s + --future-s = {W * dt_s:g} s)",
            "--block-s",
        )
    return Windowing(dt_s, steps["history_steps"], steps["future_steps"], stride, block)


def read_sequences(
    paths: list[str | Path],
    input_format: str = "auto",
    default_class: str = "vehicle",
    columns: dict[str, str] | None = None,
    sort: bool = False,
) -> list[Sequence]:
    """The files' sequences (one per file; one per scenario of an Argoverse 1 file, named
    ``<stem>/<scenario>``), read by :func:`kinprior.io.detect.read_tracks`; two files of one stem
    are refused (their scenario ids would collide)."""
    from kinprior.io.detect import detect_format, read_tracks

    out: list[Sequence] = []
    seen: dict[str, Path] = {}
    for path in map(Path, paths):
        tracks = read_tracks(path, input_format=input_format, default_class=default_class, sort=sort, columns=columns)
        stem = path.stem if path.is_file() else path.name
        if stem in seen:
            raise KinpriorInputError(
                f"{path}: {seen[stem]} has the same name {stem!r}, so their scenario ids would collide; rename one",
                str(path),
            )
        seen[stem] = path
        if (detect_format(path) if input_format == "auto" else input_format) == "av1":
            groups: dict[str, list[Track]] = {}
            for tr in tracks:  # ids "<scenario>/<TRACK_ID>"
                scenario, _, tid = tr.track_id.partition("/")
                groups.setdefault(scenario, []).append(replace(tr, track_id=tid))
            out += [Sequence(f"{stem}/{s}", path.name, g) for s, g in groups.items()]
        else:
            out.append(Sequence(stem, path.name, tracks))
    return out


def prepare_sequence(seq: Sequence, dt_s: float, noise) -> SequenceGrid | None:
    """The sequence on its frame grid: every track with an observation smoothed once on all of them,
    at its covered frames (the futures' ground truth); None for a sequence without observations."""
    obs = []
    for tr in seq.tracks:
        ok = np.isfinite(tr.positions_m[:, 0])
        if ok.any():
            yaw = None if tr.yaw_rad is None else tr.yaw_rad[ok]
            step = float(np.median(np.diff(tr.timestamps_s[ok]))) if ok.sum() > 1 else dt_s
            obs.append((tr, tr.timestamps_s[ok], tr.positions_m[ok], yaw, MAX_GAP_STEPS * step))
    if not obs:
        return None
    t0 = min(t[0] for _, t, *_ in obs)
    n_frames = int(math.floor((max(t[-1] for _, t, *_ in obs) - t0) / dt_s + 1e-6)) + 1
    full, grids = [], []
    for tr, t, p, yaw, gap in obs:
        k0 = max(0, math.ceil((t[0] - gap / 2 - t0) / dt_s - 1e-6))
        k1 = min(n_frames - 1, math.floor((t[-1] + gap / 2 - t0) / dt_s + 1e-6))
        grid_t = t0 + np.arange(k0, k1 + 1) * dt_s
        full.append(with_grid_rows(tr, t, p, yaw, grid_t))
        grids.append((k0, covered(t, grid_t, gap, gap / 2, gap / 2)))  # the track's own ends: half a gap
    smoothed = smooth_tracks([f[0] for f in full], noise=noise)
    tracks = []
    for (tr, t, p, yaw, gap), (_, rows), (k0, cov), sm in zip(obs, full, grids, smoothed):
        grid_m = np.where(cov[:, None], sm.position_m[rows], np.nan)
        tracks.append(GridTrack(tr.track_id, tr.object_class, tr.length_m, tr.width_m, t, p, yaw, gap, k0, grid_m))
    return SequenceGrid(seq.name, seq.source, t0, n_frames, dt_s, tracks)


def window_jobs(
    grids: list[SequenceGrid], w: Windowing, splits: dict[str, float], seed: int, data: DataConfig, options: tuple
) -> tuple[list[tuple], int, int]:
    """The jobs of :func:`siptraj.data.scenes.samples_by_split` (chunks of :data:`WINDOW_CHUNK`
    windows of one sequence, each with its windows' splits), the number of windows kept and the
    number dropped for spanning blocks of two splits (module docstring)."""
    n_blocks = [-(-g.n_frames // w.block_frames) for g in grids]
    which = assign_splits([f"{g.name}#{b:06d}" for g, n in zip(grids, n_blocks) for b in range(n)], splits, seed)
    jobs, kept, dropped = [], 0, 0
    for g in grids:
        starts, names = [], []
        for s in range(0, g.n_frames - w.frames + 1, w.stride_frames):
            first, last = (
                which[f"{g.name}#{s // w.block_frames:06d}"],
                which.get(f"{g.name}#{(s + w.frames - 1) // w.block_frames:06d}"),
            )
            if first != last:
                dropped += 1
                continue
            starts.append(s)
            names.append(first)
        kept += len(starts)
        for k in range(0, len(starts), WINDOW_CHUNK):
            jobs.append(((g, starts[k : k + WINDOW_CHUNK], data, w, *options), names[k : k + WINDOW_CHUNK]))
    return jobs, kept, dropped


def _job(args):
    return window_samples(*args)


def check_target_options(targets: str, min_history_frames: int | None, w: Windowing) -> int:
    """``--min-history-frames`` (None: all ``T_h``) checked with ``--targets``; raise
    :class:`KinpriorInputError` naming the option whose value cannot be taken."""
    if targets not in TARGETS:
        raise KinpriorInputError(f"--targets: expected one of {', '.join(TARGETS)}, got {targets!r}", "--targets")
    n = w.history_steps if min_history_frames is None else min_history_frames
    if not (isinstance(n, int) and 1 <= n <= w.history_steps):
        raise KinpriorInputError(
            f"--min-history-frames: expected an integer in 1..{w.history_steps} (the history frames), got {n!r}",
            "--min-history-frames",
        )
    return n


def fitted_noise(seqs: list[Sequence]) -> dict:
    """The smoother's noise per class fitted to the tracks (maximum likelihood,
    :func:`kinprior.smoothing.fitting.fit_noise_by_class`); classes with too few tracks keep kinprior's default."""
    from kinprior.smoothing.fitting import fit_noise_by_class

    fitted = fit_noise_by_class([tr for s in seqs for tr in s.tracks])
    return {cls: noise for cls, (noise, _) in fitted.items()}


def no_target_message(paths, grids: list[SequenceGrid], w: Windowing, targets: str) -> str:
    """Why no window gave a sample: the longest covered stretch of a track against the window."""
    need_s = (w.frames - 1) * w.dt_s
    where = ", ".join(str(p) for p in paths)
    best = max(((longest_covered_s(t, w.dt_s), g.source, t.track_id) for g in grids for t in g.tracks), default=None)
    if best is None:
        return f"{where}: no track has an observed position"
    text = (
        f"{where}: no window has a target: a window needs a track covered for {need_s:g} s "
        f"({w.history_steps} + {w.future_steps} frames of {w.dt_s:g} s, --history-s + --future-s), "
        f"the longest covered stretch is {best[0]:g} s (track {best[2]!r} of {best[1]})"
    )
    if best[0] >= need_s:
        text += (
            "; tracks long enough exist, so the target rule left them out (--min-history-frames"
            + (", --targets moving: they move under 3 m" if targets == "moving" else "")
            + ") or their windows span two splits' blocks (--block-s)"
        )
    return text


def import_tracks(
    paths: list[str | Path],
    out: str | Path,
    splits: dict[str, float],
    data: DataConfig,
    history_s: float,
    future_s: float,
    dt_s: float,
    *,
    stride_s: float | None = None,
    block_s: float | None = None,
    targets: str = "moving",
    min_history_frames: int | None = None,
    input_format: str = "auto",
    default_class: str = "vehicle",
    columns: dict[str, str] | None = None,
    sort: bool = False,
    fit_noise: bool = False,
    seed: int = 0,
    workers: int = 1,
    progress: bool = True,
    contract: str = "the config",
) -> dict[str, Path]:
    """Read ``paths`` (any source :func:`kinprior.io.detect.read_tracks` reads), write one cache
    split per entry of ``splits`` for the data contract ``data`` (module docstring); ``contract``
    names ``data`` in the messages. Returns the written split folders."""
    t_start = time.time()
    check_bev_channels(data)
    w = check_windowing(data, history_s, future_s, dt_s, stride_s, block_s, contract)
    n_hist = check_target_options(targets, min_history_frames, w)
    seqs = read_sequences(paths, input_format, default_class, columns, sort)
    noise = fitted_noise(seqs) if fit_noise else None
    grids = [g for g in (prepare_sequence(s, dt_s, noise) for s in seqs) if g is not None]
    jobs, kept, dropped = window_jobs(grids, w, splits, seed, data, (targets, n_hist, noise))
    per_split = samples_by_split(_job, jobs, splits, workers, progress, "importing tracks")
    if not any(samples for groups in per_split.values() for samples in groups):
        raise DatasetError(no_target_message(paths, grids, w, targets))
    written = {}
    for name, groups in per_split.items():
        if not any(groups):
            raise DatasetError(
                f"split {name}: no window with a target fell into it ({kept} windows in blocks of "
                f"{w.block_frames * dt_s:g} s, fraction {splits[name]}); use more or longer sources, a shorter "
                "--block-s (at least --history-s + --future-s) or other --splits"
            )
        written[name] = write_scene_split(out, name, [g for g in groups if g], data, seed)
        if progress:
            n_samples = sum(len(g) for g in groups)
            print(f"{name}: {n_samples} samples from {sum(1 for g in groups if g)} windows -> {written[name]}")
    if progress:
        print(
            f"imported {kept} windows of {w.frames * dt_s:g} s from {len(grids)} sequence{'s' * (len(grids) != 1)} "
            f"({dropped} spanning two splits' blocks dropped) in {time.time() - t_start:.0f} s"
        )
    return written
