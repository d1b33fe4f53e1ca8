"""Pedestrian and interaction datasets: ETH / UCY text files and INTERACTION track CSVs.

* ETH / UCY, the ``frame ped x y`` text files of the trajectory-forecasting literature (whitespace
  or tab separated, one row per pedestrian and annotated frame, positions in metres): time is
  ``frame / fps`` (``fps`` 25 by default, the videos' rate; the files annotate every 10th frame,
  so steps of 0.4 s). Every track is a pedestrian.
* ETH ``obsmat.txt`` (BIWI): ``frame ped pos_x pos_z pos_y v_x v_z v_y``, metres, the ground
  plane in ``(pos_x, pos_y)``; time ``frame / fps`` likewise.
* INTERACTION track CSVs (``vehicle_tracks_XXX.csv``, ``pedestrian_tracks_XXX.csv``): columns
  ``track_id, frame_id, timestamp_ms, agent_type, x, y`` (and ``vx, vy, psi_rad, length, width``
  for vehicles); ``agent_type`` ``car``, ``truck``, ``pedestrian/bicycle``. The track ids of the
  pedestrian file (``P1``, ...) are kept, so both files of a scene can be read into one set.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kinprior.core.errors import KinpriorInputError
from kinprior.core.limits import canonical_class
from kinprior.core.tracks import Track
from kinprior.io.arrow import numeric_column, read_table, require_columns, string_column

__all__ = ["ETH_FPS", "INTERACTION_COLUMNS", "read_eth_ucy", "read_interaction", "sniff_text_format"]

ETH_FPS = 25.0
INTERACTION_COLUMNS = ("track_id", "frame_id", "timestamp_ms", "agent_type", "x", "y")
#: INTERACTION's agent types -> kinprior classes ("pedestrian/bicycle" is one label there: the
#: pedestrian's limits are the wider of the two on acceleration)
INTERACTION_TYPES = {
    "car": "vehicle",
    "truck": "large_vehicle",
    "bus": "large_vehicle",
    "pedestrian/bicycle": "pedestrian",
}
KITTI_TYPES = {"car", "van", "truck", "pedestrian", "person_sitting", "cyclist", "tram", "misc", "dontcare"}


def _text_rows(path: Path) -> list[list[str]]:
    if not path.exists():
        raise KinpriorInputError(f"{path}: file does not exist", str(path))
    if path.stat().st_size == 0:
        raise KinpriorInputError(f"{path}: file is empty", str(path))
    return [line.replace(",", " ").split() for line in path.read_text().splitlines() if line.strip()]


def sniff_text_format(path: Path) -> str | None:
    """``kitti`` (rows of 17 or 18 fields, a KITTI type third), ``eth-obsmat`` (8 numbers a row),
    ``eth`` (4 numbers a row) from a ``.txt`` file's first row; None when none fits."""
    try:
        with open(path) as f:
            first = next((line for line in f if line.strip()), "")
    except OSError:
        return None
    fields = first.replace(",", " ").split()
    if len(fields) in (17, 18) and fields[2].lower() in KITTI_TYPES:
        return "kitti"
    try:
        [float(x) for x in fields]
    except ValueError:
        return None
    return {8: "eth-obsmat", 4: "eth"}.get(len(fields))


def read_eth_ucy(path: str | Path, fps: float = ETH_FPS, obsmat: bool | None = None) -> list[Track]:
    """ETH / UCY pedestrians -> tracks (every one a pedestrian); see the module docstring.

    Args:
        path: a ``frame ped x y`` text file, or ``obsmat.txt`` (``obsmat``: by its 8 columns
            when None).
        fps: frames per second of the frame numbers (25 for the original ETH / UCY videos).
    """
    path = Path(path)
    if not (isinstance(fps, (int, float)) and 0 < fps < float("inf")):
        raise KinpriorInputError(f"fps must be a number > 0, got {fps!r}", "fps")
    rows = _text_rows(path)
    width = len(rows[0])
    if obsmat is None:
        obsmat = width == 8
    need = 8 if obsmat else 4
    values = np.empty((len(rows), need))
    for i, row in enumerate(rows):
        if len(row) != width or len(row) < need:
            raise KinpriorInputError(
                f"{path}: line {i + 1} has {len(row)} fields, expected {need} "
                f"({'frame ped pos_x pos_z pos_y v_x v_z v_y' if obsmat else 'frame ped x y'})",
                str(path),
            )
        try:
            values[i] = [float(v) for v in row[:need]]
        except ValueError:
            raise KinpriorInputError(
                f"{path}: line {i + 1}: a non-numeric value in {' '.join(row)!r}", str(path)
            ) from None
    if not np.isfinite(values).all():
        row = int(np.flatnonzero(~np.isfinite(values).all(1))[0]) + 1
        raise KinpriorInputError(f"{path}: line {row}: NaN or inf", str(path))
    frame, ped = values[:, 0], values[:, 1]
    xy = values[:, [2, 4]] if obsmat else values[:, 2:4]
    tracks = []
    for pid in dict.fromkeys(ped.tolist()):
        sel = np.flatnonzero(ped == pid)
        order = sel[np.argsort(frame[sel], kind="stable")]
        f = frame[order]
        if (np.diff(f) == 0).any():
            k = int(np.flatnonzero(np.diff(f) == 0)[0])
            raise KinpriorInputError(
                f"{path}: pedestrian {pid:g} appears twice in frame {f[k]:g} "
                f"(lines {order[k] + 1} and {order[k + 1] + 1})",
                "frame",
            )
        tid = str(int(pid)) if float(pid).is_integer() else f"{pid:g}"
        tracks.append(Track(tid, f / fps, xy[order], "pedestrian", None, None, None, []))
    return tracks


def read_interaction(path: str | Path) -> list[Track]:
    """An INTERACTION track CSV -> tracks (see the module docstring); ``psi_rad``, ``length``,
    ``width`` are kept where given."""
    path = Path(path)
    table = read_table(path)
    require_columns(table, path, list(INTERACTION_COLUMNS))
    if table.num_rows == 0:
        raise KinpriorInputError(f"{path}: the table has no rows", str(path))
    ids = string_column(table, "track_id")
    t = numeric_column(table, "timestamp_ms", path, allow_null=False) / 1e3
    x = numeric_column(table, "x", path, allow_null=False)
    y = numeric_column(table, "y", path, allow_null=False)
    kinds = string_column(table, "agent_type")
    extra = {
        name: numeric_column(table, name, path, allow_null=True)
        for name in ("psi_rad", "length", "width")
        if name in table.column_names
    }
    lookup: dict[str, str] = {}
    for row, kind in enumerate(kinds):
        if kind not in lookup:
            key = kind.strip().lower()
            try:
                lookup[kind] = INTERACTION_TYPES[key] if key in INTERACTION_TYPES else canonical_class(kind)
            except KinpriorInputError:
                raise KinpriorInputError(
                    f"{path}: column agent_type, row {row + 1}: unknown type {kind!r}; expected one of "
                    f"{', '.join(INTERACTION_TYPES)} or a class kinprior knows",
                    "agent_type",
                ) from None
    tracks = []
    for tid in dict.fromkeys(ids.tolist()):
        rows = np.flatnonzero(ids == tid)
        rows = rows[np.argsort(t[rows], kind="stable")]
        tt = t[rows]
        if (np.diff(tt) == 0).any():
            k = int(np.flatnonzero(np.diff(tt) == 0)[0])
            raise KinpriorInputError(
                f"{path}: track {tid!r} has a duplicated timestamp_ms at rows {rows[k] + 1} and {rows[k + 1] + 1}",
                "timestamp_ms",
            )
        classes = {lookup[kinds[r]] for r in rows}
        if len(classes) > 1:
            raise KinpriorInputError(
                f"{path}: track {tid!r} changes agent_type ({', '.join(sorted(classes))})", "agent_type"
            )
        yaw = extra["psi_rad"][rows] if "psi_rad" in extra and not np.isnan(extra["psi_rad"][rows]).any() else None
        size = [
            float(np.nanmedian(extra[k][rows])) if k in extra and not np.isnan(extra[k][rows]).all() else None
            for k in ("length", "width")
        ]
        pos = np.stack([x[rows], y[rows]], -1)
        tracks.append(Track(tid, tt, pos, classes.pop(), yaw, size[0], size[1], []))
    return tracks
