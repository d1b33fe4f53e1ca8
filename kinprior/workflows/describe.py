"""Tracks in, smoothed states and descriptors out: what ``kinprior describe`` prints.

Pure functions over :class:`kinprior.core.tracks.Track` lists; the CLI only formats their output.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from kinprior.core.tracks import Track
from kinprior.smoothing.descriptor import DESCRIPTOR_FIELDS, describe_smoothed
from kinprior.smoothing.kalman import smooth_tracks
from kinprior.smoothing.model import SmoothedTrack, SmootherNoise

__all__ = ["TrackDescription", "describe_tracks", "to_json", "to_csv", "to_table"]


@dataclass
class TrackDescription:
    """One track's result: its smoothed states (``None`` when it had no observed position)
    and descriptor (raw and normalised, (6,))."""

    track: Track
    smoothed: SmoothedTrack | None
    descriptor: np.ndarray | None
    descriptor_raw: np.ndarray | None
    flags: list[str]


def describe_tracks(
    tracks: Sequence[Track],
    frame: str = "world",
    progress: bool = False,
    noise: SmootherNoise | dict[str, SmootherNoise] | None = None,
) -> list[TrackDescription]:
    """Smooth every track with an observed position and compute its descriptor.

    Tracks without any observed position are kept, flagged ``no_observed_position``, with no
    states: data is never dropped silently. ``noise``: as :func:`smooth_tracks` (None: the
    per-class defaults).
    """
    usable = [tr for tr in tracks if tr.num_observed > 0]
    smoothed = smooth_tracks(usable, noise=noise, progress=progress)
    desc = describe_smoothed(smoothed, frame=frame)
    by_id = {id(tr): (st, desc.normalised[i], desc.raw[i]) for i, (tr, st) in enumerate(zip(usable, smoothed))}
    out = []
    for tr in tracks:
        if id(tr) in by_id:
            st, d, raw = by_id[id(tr)]
            out.append(TrackDescription(tr, st, d, raw, list(dict.fromkeys(st.flags))))
        else:
            out.append(TrackDescription(tr, None, None, None, list(dict.fromkeys(tr.flags + ["no_observed_position"]))))
    return out


def _finite_list(values: np.ndarray, name: str, track_id: str) -> list:
    arr = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise RuntimeError(f"internal error: non-finite {name} for track {track_id!r}")
    return arr.tolist()


def to_json(results: Sequence[TrackDescription]) -> str:
    """JSON: ``{"tracks": [...]}``, per track the fields listed in the README."""
    tracks = []
    for r in results:
        st = r.smoothed
        entry: dict = {"track_id": r.track.track_id, "object_class": r.track.object_class, "flags": r.flags}
        if st is None:
            entry.update(
                {
                    k: []
                    for k in (
                        "timestamps_s",
                        "observed",
                        "position_m",
                        "velocity_mps",
                        "acceleration_mps2",
                        "jerk_mps3",
                        "speed_mps",
                        "heading_rad",
                        "curvature_1pm",
                        "yaw_rate_radps",
                    )
                }
            )
            entry.update({"descriptor": None, "descriptor_raw": None})
        else:
            tid = st.track_id
            entry.update(
                {
                    "timestamps_s": _finite_list(st.timestamps_s, "timestamps_s", tid),
                    "observed": st.observed.tolist(),
                    "position_m": _finite_list(st.position_m, "position_m", tid),
                    "velocity_mps": _finite_list(st.velocity_mps, "velocity_mps", tid),
                    "acceleration_mps2": _finite_list(st.acceleration_mps2, "acceleration_mps2", tid),
                    "jerk_mps3": _finite_list(st.jerk_mps3, "jerk_mps3", tid),
                    "speed_mps": _finite_list(st.speed_mps, "speed_mps", tid),
                    "speed_std_mps": _finite_list(st.speed_std_mps, "speed_std_mps", tid),
                    "heading_rad": _finite_list(st.heading_rad, "heading_rad", tid),
                    "curvature_1pm": _finite_list(st.curvature_1pm, "curvature_1pm", tid),
                    "yaw_rate_radps": _finite_list(st.yaw_rate_radps, "yaw_rate_radps", tid),
                    "descriptor": _finite_list(r.descriptor, "descriptor", tid),
                    "descriptor_raw": _finite_list(r.descriptor_raw, "descriptor_raw", tid),
                }
            )
        tracks.append(entry)
    return json.dumps({"descriptor_fields": list(DESCRIPTOR_FIELDS), "tracks": tracks}, indent=1)


CSV_COLUMNS = [
    "track_id",
    "object_class",
    "timestamp_s",
    "observed",
    "x_m",
    "y_m",
    "vx_mps",
    "vy_mps",
    "ax_mps2",
    "ay_mps2",
    "speed_mps",
    "heading_rad",
    "curvature_1pm",
    "yaw_rate_radps",
    "flags",
] + [f"descriptor_{f}" for f in DESCRIPTOR_FIELDS]


def to_csv(results: Sequence[TrackDescription]) -> str:
    """CSV: one row per track and time; the descriptor columns are filled on the row of the last
    observation (where it is computed) and empty elsewhere."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for r in results:
        st = r.smoothed
        flags = ";".join(r.flags)
        if st is None:
            w.writerow(
                [r.track.track_id, r.track.object_class] + [""] * (len(CSV_COLUMNS) - 3 - 6) + [flags] + [""] * 6
            )
            continue
        last = int(np.flatnonzero(st.observed)[-1])
        for k in range(st.timestamps_s.size):
            row = [
                st.track_id,
                st.object_class,
                repr(float(st.timestamps_s[k])),
                int(st.observed[k]),
                *st.position_m[k],
                *st.velocity_mps[k],
                *st.acceleration_mps2[k],
                st.speed_mps[k],
                st.heading_rad[k],
                st.curvature_1pm[k],
                st.yaw_rate_radps[k],
                flags,
            ]
            row += list(r.descriptor) if k == last else [""] * 6
            w.writerow([f"{v:.6g}" if isinstance(v, (float, np.floating)) else v for v in row])
    return buf.getvalue()


def to_table(results: Sequence[TrackDescription]) -> str:
    """A fixed-width summary, one line per track, at its last observation."""
    head = (
        f"{'track_id':<38} {'class':<13} {'obs':>4} {'speed':>7} {'heading':>8} {'accel':>7} {'kappa':>8}  "
        "descriptor (normalised)  flags"
    )
    lines = [head, "-" * len(head)]
    for r in results:
        tid = r.track.track_id[:38]
        if r.smoothed is None:
            lines.append(
                f"{tid:<38} {r.track.object_class:<13} {0:>4} {'-':>7} {'-':>8} {'-':>7} {'-':>8}  "
                f"{'-':<23}  {','.join(r.flags)}"
            )
            continue
        st = r.smoothed
        k = int(np.flatnonzero(st.observed)[-1])
        acc = math.hypot(*st.acceleration_mps2[k])
        d = " ".join(f"{v:+.2f}" for v in r.descriptor)
        lines.append(
            f"{tid:<38} {st.object_class:<13} {int(st.observed.sum()):>4} {st.speed_mps[k]:>7.2f} "
            f"{st.heading_rad[k]:>8.3f} {acc:>7.2f} {st.curvature_1pm[k]:>8.4f}  {d}  {','.join(r.flags)}"
        )
    return "\n".join(lines) + "\n"
