"""The generic tracker table: any tracker's output as CSV, parquet or feather.

Columns (one row per track and time):

| column | unit | required |
| --- | --- | --- |
| ``track_id`` | any (read as text) | yes |
| ``timestamp_s``, ``timestamp_ms``, ``timestamp_us`` or ``timestamp_ns`` | s, ms, us or ns | yes (one of them) |
| ``x_m``, ``y_m`` | m, any metric world frame | yes; empty / NaN = missed observation |
| ``yaw_rad`` | rad, same frame | no |
| ``object_class`` | AV2 / nuScenes / Waymo / KITTI / canonical name | no (``default_class``) |
| ``length_m``, ``width_m`` | m | no |

Other column names are mapped onto these with ``columns`` (``{"track_id": "ID", "x_m": "X"}``;
on the command line ``--columns track_id=ID,x_m=X``). :func:`unit_warnings` says when the steps
or speeds are implausible for the units given (seconds read as milliseconds, feet as metres).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kinprior.core.errors import KinpriorInputError
from kinprior.core.limits import canonical_class
from kinprior.core.tracks import Track
from kinprior.io.arrow import group_rows, numeric_column, read_table, require_columns, string_column
from kinprior.io.predictions import MAX_COORDINATE_M

#: Largest accepted |timestamp| (about 3,000 years; Unix time is 1.8e9 s): beyond it the column is
#: not seconds, and squared steps would overflow in the smoother.
MAX_TIMESTAMP_S = 1e11

__all__ = ["TABLE_COLUMNS", "TIME_COLUMNS", "parse_column_mapping", "read_tracks_table", "unit_warnings"]

#: The time columns and their factor to seconds, in the order they are looked for.
TIME_COLUMNS = {"timestamp_ns": 1e-9, "timestamp_us": 1e-6, "timestamp_ms": 1e-3, "timestamp_s": 1.0}

#: :func:`unit_warnings` thresholds: a median time step above this is likely milliseconds read as
#: seconds (or a frame index); a speed above this, for most of a track, is not a road user in metres.
IMPLAUSIBLE_STEP_S = 10.0
IMPLAUSIBLE_SPEED_MPS = 100.0

TABLE_COLUMNS = (
    "track_id",
    "timestamp_s",
    "timestamp_ms",
    "timestamp_us",
    "timestamp_ns",
    "x_m",
    "y_m",
    "yaw_rad",
    "object_class",
    "length_m",
    "width_m",
)


def parse_column_mapping(spec: str) -> dict[str, str]:
    """``"track_id=ID,x_m=X"`` -> ``{"track_id": "ID", "x_m": "X"}`` (the table's columns named
    by the standard names they stand for); an unknown standard name or a malformed pair is an error."""
    out: dict[str, str] = {}
    for item in (s.strip() for s in spec.split(",")):
        if not item:
            continue
        std, eq, own = (x.strip() for x in item.partition("="))
        if not eq or not std or not own:
            raise KinpriorInputError(
                f"--columns: expected STANDARD=COLUMN pairs separated by commas, got {item!r}", "columns"
            )
        if std not in TABLE_COLUMNS:
            raise KinpriorInputError(
                f"--columns: {std!r} is not a table column; expected one of {', '.join(TABLE_COLUMNS)}", "columns"
            )
        if std in out:
            raise KinpriorInputError(f"--columns: {std!r} is mapped twice", "columns")
        out[std] = own
    return out


def _apply_mapping(table, path: Path, columns: dict[str, str]):
    names = list(table.column_names)
    for std, own in columns.items():
        if own not in names:
            raise KinpriorInputError(
                f"{path}: --columns maps {std} to {own!r}, which is not a column; found {', '.join(names)}", std
            )
        if std in names and std != own:
            raise KinpriorInputError(
                f"{path}: --columns maps {std} to {own!r}, but the table has a column {std} too", std
            )
    rename = {own: std for std, own in columns.items()}
    return table.rename_columns([rename.get(n, n) for n in names])


def unit_warnings(tracks: list[Track]) -> list[str]:
    """Sentences for steps or speeds implausible for seconds and metres (empty when plausible):
    a median time step over :data:`IMPLAUSIBLE_STEP_S`, or a median speed over
    :data:`IMPLAUSIBLE_SPEED_MPS` on the tracks that move (raw differences of observed points)."""
    steps, speeds = [], []
    for t in tracks:
        ok = ~np.isnan(t.positions_m[:, 0])
        tt, pp = t.timestamps_s[ok], t.positions_m[ok]
        if len(tt) >= 2:
            dt = np.diff(tt)
            steps.append(np.median(dt))
            speeds.append(np.median(np.linalg.norm(np.diff(pp, axis=0), axis=1) / dt))
    out = []
    if steps and np.median(steps) > IMPLAUSIBLE_STEP_S:
        out.append(
            f"the median time step is {np.median(steps):.3g} s (over {IMPLAUSIBLE_STEP_S:g} s): are the times "
            "milliseconds or frame numbers? use timestamp_ms / timestamp_us / timestamp_ns, or --columns"
        )
    if speeds and np.median(speeds) > IMPLAUSIBLE_SPEED_MPS:
        out.append(
            f"the median speed is {np.median(speeds):.3g} m/s (over {IMPLAUSIBLE_SPEED_MPS:g} m/s): are the "
            "positions in metres and the times in seconds?"
        )
    return out


def read_tracks_table(
    path: str | Path, default_class: str = "vehicle", sort: bool = False, columns: dict[str, str] | None = None
) -> list[Track]:
    """Read a tracker table into tracks.

    Args:
        path: ``.csv``, ``.parquet`` or ``.feather`` file.
        columns: the table's own names of standard columns (``{"x_m": "X", ...}``, see
            :func:`parse_column_mapping`).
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
    if columns:
        table = _apply_mapping(table, path, columns)
    require_columns(table, path, ["track_id", tuple(TIME_COLUMNS), "x_m", "y_m"])
    if table.num_rows == 0:
        raise KinpriorInputError(f"{path}: the table has no rows", str(path))
    ids, t, x, y = _required_columns(table, path)
    optional = {
        name: numeric_column(table, name, path, allow_null=True)
        for name in ("yaw_rad", "length_m", "width_m")
        if name in table.column_names
    }
    default_class = canonical_class(default_class)
    classes = _class_column(table, path)
    columns_read = {"t": t, "x": x, "y": y, "classes": classes, **optional}
    return [_one_track(path, track_id, rows, columns_read, default_class, sort) for track_id, rows in group_rows(ids)]


def _required_columns(table, path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(R,) track ids, times in s, x and y in m (NaN: missed), each checked: no empty id, both or
    neither coordinate, times within :data:`MAX_TIMESTAMP_S`, coordinates within ``MAX_COORDINATE_M``."""
    ids = string_column(table, "track_id")
    if (ids == "").any():
        row = int(np.flatnonzero(ids == "")[0]) + 1
        raise KinpriorInputError(f"{path}: column track_id, row {row}: empty value", "track_id")
    time_col = next(c for c in TIME_COLUMNS if c in table.column_names)
    if time_col == "timestamp_ns":  # integers: float64 would round Unix nanoseconds
        t = numeric_column(table, time_col, path, allow_null=False, dtype=np.int64) / 1e9
    else:
        t = numeric_column(table, time_col, path, allow_null=False) * TIME_COLUMNS[time_col]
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
            "expected seconds (timestamp_s), or timestamp_ms / timestamp_us / timestamp_ns",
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
    return ids, t, x, y


def _class_column(table, path: Path) -> np.ndarray | None:
    """(R,) canonical class of each row from ``object_class``, or None without that column."""
    if "object_class" not in table.column_names:
        return None
    raw_classes = string_column(table, "object_class")
    lookup = {}
    for row, name in enumerate(raw_classes):
        if name not in lookup:
            try:
                lookup[name] = canonical_class(name)
            except KinpriorInputError as exc:
                raise KinpriorInputError(f"{path}: column object_class, row {row + 1}: {exc}", "object_class") from None
    return np.array([lookup[n] for n in raw_classes], dtype=object)


def _one_track(path: Path, track_id: str, rows: np.ndarray, cols: dict, default_class: str, sort: bool) -> Track:
    """The track of ``rows`` (its table rows): time order checked (or sorted), one class, flags for
    missed observations, yaw held over its gaps, median box size."""
    tt = cols["t"][rows]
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
    if cols["classes"] is not None:
        distinct = sorted(set(cols["classes"][rows]))
        if len(distinct) > 1:
            raise KinpriorInputError(
                f"{path}: track {track_id!r} changes object_class ({', '.join(distinct)})", "object_class"
            )
        cls = distinct[0]
    pos = np.stack([cols["x"][rows], cols["y"][rows]], axis=-1)
    flags = []
    n_missing = int(np.isnan(pos[:, 0]).sum())
    if n_missing == len(rows):
        flags.append("no_observed_position")
    elif n_missing:
        flags.append(f"missed_observations:{n_missing}")
    yaw_rows = _held_yaw(cols.get("yaw_rad"), rows, flags)
    size = {
        k: float(np.nanmedian(cols[k][rows])) if k in cols and not np.isnan(cols[k][rows]).all() else None
        for k in ("length_m", "width_m")
    }
    return Track(track_id, tt, pos, cls, yaw_rows, size["length_m"], size["width_m"], flags)


def _held_yaw(yaw: np.ndarray | None, rows: np.ndarray, flags: list[str]) -> np.ndarray | None:
    """The track's yaw (None where the column is absent or all empty), gaps held from the nearest
    given value (flag ``yaw_filled``): a missing yaw is not a reason to drop a row."""
    if yaw is None or np.isnan(yaw[rows]).all():
        return None
    yaw_rows = yaw[rows]
    if np.isnan(yaw_rows).any():
        # held from the nearest given value: a missing yaw is not a reason to drop a row
        idx = np.where(~np.isnan(yaw_rows), np.arange(len(rows)), 0)
        np.maximum.accumulate(idx, out=idx)
        first = int(np.flatnonzero(~np.isnan(yaw_rows))[0])
        idx[:first] = first
        yaw_rows = yaw_rows[idx]
        flags.append("yaw_filled")
    return yaw_rows
