"""The generic tracker table: any tracker's output as CSV, parquet or feather.

Columns (one row per track and time):

| column | unit | required |
| --- | --- | --- |
| ``track_id`` | any (read as text) | yes |
| ``timestamp_s`` or ``timestamp_ns`` | s or ns | yes (one of them) |
| ``x_m``, ``y_m`` | m, any metric world frame | yes; empty / NaN = missed observation |
| ``yaw_rad`` | rad, same frame | no |
| ``object_class`` | AV2 / nuScenes / Waymo / KITTI / canonical name | no (``default_class``) |
| ``length_m``, ``width_m`` | m | no |
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kinprior.errors import KinpriorInputError
from kinprior.io.arrow import group_rows, numeric_column, read_table, require_columns, string_column
from kinprior.io.predictions import MAX_COORDINATE_M
from kinprior.limits import canonical_class
from kinprior.tracks import Track

#: Largest accepted |timestamp| (about 3,000 years; Unix time is 1.8e9 s): beyond it the column is
#: not seconds, and squared steps would overflow in the smoother.
MAX_TIMESTAMP_S = 1e11

__all__ = ["read_tracks_table", "TABLE_COLUMNS"]

TABLE_COLUMNS = (
    "track_id",
    "timestamp_s",
    "timestamp_ns",
    "x_m",
    "y_m",
    "yaw_rad",
    "object_class",
    "length_m",
    "width_m",
)


def read_tracks_table(path: str | Path, default_class: str = "vehicle", sort: bool = False) -> list[Track]:
    """Read a tracker table into tracks.

    Args:
        path: ``.csv``, ``.parquet`` or ``.feather`` file.
        default_class: class of every track when the table has no ``object_class`` column.
        sort: sort each track's rows by time (otherwise rows must already be in time order;
            a decrease is an error, not silently reordered).

    Returns:
        One :class:`Track` per ``track_id``, in order of first appearance. Rows with NaN
        positions are kept as missed observations and the track is flagged.

    Raises:
        KinpriorInputError: missing columns, non-numeric values, empty file / no rows, NaN or
            duplicated timestamps, decreasing timestamps (unless ``sort``), unknown classes,
            a class that changes within a track.
    """
    path = Path(path)
    table = read_table(path)
    require_columns(table, path, ["track_id", ("timestamp_s", "timestamp_ns"), "x_m", "y_m"])
    if table.num_rows == 0:
        raise KinpriorInputError(f"{path}: the table has no rows", str(path))
    ids = string_column(table, "track_id")
    if (ids == "").any():
        row = int(np.flatnonzero(ids == "")[0]) + 1
        raise KinpriorInputError(f"{path}: column track_id, row {row}: empty value", "track_id")
    if "timestamp_ns" in table.column_names:
        t_ns = numeric_column(table, "timestamp_ns", path, allow_null=False, dtype=np.int64)
        t = t_ns / 1e9
    else:
        t = numeric_column(table, "timestamp_s", path, allow_null=False)
    x = numeric_column(table, "x_m", path, allow_null=True)
    y = numeric_column(table, "y_m", path, allow_null=True)
    half = np.isnan(x) != np.isnan(y)
    if half.any():
        row = int(np.flatnonzero(half)[0]) + 1
        raise KinpriorInputError(f"{path}: row {row}: x_m and y_m must both be given or both be empty", "x_m")
    far_t = np.abs(t) > MAX_TIMESTAMP_S
    if far_t.any():
        row = int(np.flatnonzero(far_t)[0]) + 1
        raise KinpriorInputError(
            f"{path}: row {row}: timestamp {t[row - 1]:.3g} s is beyond {MAX_TIMESTAMP_S:.0e} s; "
            "expected seconds (timestamp_s) or nanoseconds (timestamp_ns)",
            "timestamp",
        )
    for name, values in (("x_m", x), ("y_m", y)):
        far = np.abs(np.nan_to_num(values)) > MAX_COORDINATE_M
        if far.any():
            row = int(np.flatnonzero(far)[0]) + 1
            raise KinpriorInputError(
                f"{path}: column {name}, row {row}: {values[row - 1]:.3g} is beyond {MAX_COORDINATE_M:.0e} m; "
                "expected a position in metres",
                name,
            )
    optional = {
        name: numeric_column(table, name, path, allow_null=True)
        for name in ("yaw_rad", "length_m", "width_m")
        if name in table.column_names
    }
    default_class = canonical_class(default_class)
    if "object_class" in table.column_names:
        raw_classes = string_column(table, "object_class")
        lookup = {}
        for row, name in enumerate(raw_classes):
            if name not in lookup:
                try:
                    lookup[name] = canonical_class(name)
                except KinpriorInputError as exc:
                    raise KinpriorInputError(
                        f"{path}: column object_class, row {row + 1}: {exc}", "object_class"
                    ) from None
        classes = np.array([lookup[n] for n in raw_classes], dtype=object)
    else:
        classes = None

    tracks = []
    for track_id, rows in group_rows(ids):
        tt = t[rows]
        if sort:
            order = np.argsort(tt, kind="stable")
            rows, tt = rows[order], tt[order]
        dt = np.diff(tt)
        if (dt == 0).any():
            k = int(np.flatnonzero(dt == 0)[0])
            raise KinpriorInputError(
                f"{path}: track {track_id!r} has a duplicated timestamp {tt[k + 1]!r} s "
                f"(rows {rows[k] + 1} and {rows[k + 1] + 1})",
                "timestamp",
            )
        if (dt < 0).any():
            k = int(np.flatnonzero(dt < 0)[0])
            raise KinpriorInputError(
                f"{path}: track {track_id!r}: timestamp decreases at row {rows[k + 1] + 1} "
                f"({tt[k]!r} s then {tt[k + 1]!r} s); sort the rows by time (kinprior describe --sort)",
                "timestamp",
            )
        cls = default_class
        if classes is not None:
            distinct = sorted(set(classes[rows]))
            if len(distinct) > 1:
                raise KinpriorInputError(
                    f"{path}: track {track_id!r} changes object_class ({', '.join(distinct)})", "object_class"
                )
            cls = distinct[0]
        pos = np.stack([x[rows], y[rows]], axis=-1)
        flags = []
        n_missing = int(np.isnan(pos[:, 0]).sum())
        if n_missing == len(rows):
            flags.append("no_observed_position")
        elif n_missing:
            flags.append(f"missed_observations:{n_missing}")
        yaw = optional.get("yaw_rad")
        yaw_rows = None
        if yaw is not None and not np.isnan(yaw[rows]).all():
            yaw_rows = yaw[rows]
            if np.isnan(yaw_rows).any():
                # held from the nearest given value: a missing yaw is not a reason to drop a row
                idx = np.where(~np.isnan(yaw_rows), np.arange(len(rows)), 0)
                np.maximum.accumulate(idx, out=idx)
                first = int(np.flatnonzero(~np.isnan(yaw_rows))[0])
                idx[:first] = first
                yaw_rows = yaw_rows[idx]
                flags.append("yaw_filled")
        size = {
            k: float(np.nanmedian(optional[k][rows]))
            if k in optional and not np.isnan(optional[k][rows]).all()
            else None
            for k in ("length_m", "width_m")
        }
        tracks.append(Track(track_id, tt, pos, cls, yaw_rows, size["length_m"], size["width_m"], flags))
    return tracks
