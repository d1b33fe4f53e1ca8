"""Argoverse 2 readers: motion-forecasting scenarios and sensor-dataset logs.

* Motion forecasting (``scenario_<id>.parquet``): one row per track and timestep at 10 Hz, city
  frame in metres, ``heading`` in rad, Argo's tracker velocity in m/s (kept as
  ``extras["reported_velocity_mps"]``). Times: ``start_timestamp`` (ns) + timestep * 0.1 s.
  :func:`read_av2_scenario_file` also gives the scenario's own columns ``scenario_id``,
  ``focal_track_id`` and ``city`` (one value per file; None where a file lacks the column).
* Sensor logs (``<log>/annotations.feather`` + ``<log>/city_SE3_egovehicle.feather``): 3D boxes in
  the ego frame at 10 Hz (``tx_m, ty_m, tz_m``, quaternion ``qw..qz``), brought to the city frame by
  the ego pose at the same ``timestamp_ns``: ``p_city = R_city_ego p_ego + t_city_ego``; yaw from
  ``R_city_ego R_ego_box``. The ego vehicle itself (its pose origin, the rear axle) is added as
  track ``"ego"`` at the annotation timestamps.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kinprior.core.errors import KinpriorInputError
from kinprior.core.geometry import quat_to_rotation, yaw_of_rotation
from kinprior.core.limits import canonical_class
from kinprior.core.tracks import Track
from kinprior.io.arrow import group_rows, numeric_column, read_table, require_columns, string_column

__all__ = [
    "AV2_SCENARIO_COLUMNS",
    "AV2_SCENARIO_FIELDS",
    "AV2ScenarioFile",
    "read_av2_scenario",
    "read_av2_scenario_file",
    "read_av2_sensor_log",
]

AV2_SCENARIO_COLUMNS = [
    "track_id",
    "object_type",
    "timestep",
    "position_x",
    "position_y",
    "heading",
    "velocity_x",
    "velocity_y",
    "start_timestamp",
    "end_timestamp",
    "num_timestamps",
]
AV2_SCENARIO_DT_S = 0.1


#: the scenario-level columns of an AV2 scenario (:class:`AV2ScenarioFile`), one value per file
AV2_SCENARIO_FIELDS = ("scenario_id", "focal_track_id", "city")


@dataclass
class AV2ScenarioFile:
    """One AV2 motion-forecasting scenario file: its tracks (:func:`read_av2_scenario`) and the
    scenario's own columns ``scenario_id``, ``focal_track_id`` (the track to forecast) and ``city``
    (None where the file lacks the column or leaves it empty)."""

    tracks: list[Track]
    scenario_id: str | None
    focal_track_id: str | None
    city: str | None


def scenario_field(table, path: Path, name: str) -> str | None:
    """The one value of the scenario-level column ``name`` (None where absent or empty); a file
    holding two values raises :class:`KinpriorInputError` naming the column."""
    if name not in table.column_names:
        return None
    values = sorted(set(string_column(table, name).tolist()) - {""})
    if len(values) > 1:
        raise KinpriorInputError(
            f"{path}: column {name} holds {len(values)} values ({', '.join(map(repr, values[:3]))}); "
            "a scenario file has one",
            name,
        )
    return values[0] if values else None


def read_av2_scenario_file(path: str | Path) -> AV2ScenarioFile:
    """AV2 motion-forecasting scenario parquet -> its tracks in the city frame (as
    :func:`read_av2_scenario`) and its ``scenario_id``, ``focal_track_id`` and ``city``."""
    path = Path(path)
    table = read_table(path)
    tracks = scenario_tracks(table, path)
    return AV2ScenarioFile(tracks, *(scenario_field(table, path, name) for name in AV2_SCENARIO_FIELDS))


def read_av2_scenario(path: str | Path) -> list[Track]:
    """AV2 motion-forecasting scenario parquet -> tracks in the city frame.

    Returns:
        Tracks ordered as in the file, with ``yaw_rad`` from ``heading`` and
        ``extras["reported_velocity_mps"]`` (T, 2) and ``extras["timestep"]`` (T,).
    """
    path = Path(path)
    return scenario_tracks(read_table(path), path)


def scenario_tracks(table, path: Path) -> list[Track]:
    """The tracks of a scenario's table (:func:`read_av2_scenario`), read from ``path``."""
    require_columns(table, path, AV2_SCENARIO_COLUMNS)
    if table.num_rows == 0:
        raise KinpriorInputError(f"{path}: the scenario has no rows", str(path))
    ids = string_column(table, "track_id")
    types = string_column(table, "object_type")
    step = numeric_column(table, "timestep", path, allow_null=False, dtype=np.int64)
    start_ns = numeric_column(table, "start_timestamp", path, allow_null=False)
    cols = {
        c: numeric_column(table, c, path, allow_null=True)
        for c in ("position_x", "position_y", "heading", "velocity_x", "velocity_y")
    }
    tracks = []
    for track_id, rows in group_rows(ids):
        rows = rows[np.argsort(step[rows], kind="stable")]
        t = start_ns[rows] / 1e9 + step[rows] * AV2_SCENARIO_DT_S
        classes = set(types[rows])
        if len(classes) != 1:
            raise KinpriorInputError(f"{path}: track {track_id!r} changes object_type", "object_type")
        pos = np.stack([cols["position_x"][rows], cols["position_y"][rows]], -1)
        yaw = cols["heading"][rows]
        tracks.append(
            Track(
                track_id=track_id,
                timestamps_s=t,
                positions_m=pos,
                object_class=canonical_class(classes.pop()),
                yaw_rad=None if np.isnan(yaw).any() else yaw,
                extras={
                    "reported_velocity_mps": np.stack([cols["velocity_x"][rows], cols["velocity_y"][rows]], -1),
                    "timestep": step[rows],
                },
            )
        )
    return tracks


#: The annotation file of AV2 logs whose annotations include the ego vehicle's box (category
#: ``EGO_VEHICLE``), read when ``annotations.feather`` is absent.
ANNOTATIONS_WITH_EGO = "annotations_with_ego.feather"


def _log_file(log_dir: Path, name: str) -> Path:
    path = log_dir / name
    if not path.exists():
        raise KinpriorInputError(f"{log_dir}: AV2 sensor log has no {name}", name)
    return path


def _ego_poses(pose_path: Path) -> tuple[np.ndarray, np.ndarray, dict[int, int]]:
    """``city_SE3_egovehicle.feather`` -> (R_city_ego (P, 3, 3), t_city_ego (P, 3) m, timestamp_ns -> pose row)."""
    poses = read_table(pose_path)
    require_columns(poses, pose_path, ["timestamp_ns", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m"])
    pose_t = numeric_column(poses, "timestamp_ns", pose_path, allow_null=False, dtype=np.int64)
    R_city_ego = quat_to_rotation(*(numeric_column(poses, c, pose_path, False) for c in ("qw", "qx", "qy", "qz")))
    t_city_ego = np.stack([numeric_column(poses, c, pose_path, False) for c in ("tx_m", "ty_m", "tz_m")], -1)
    pose_index = {int(ts): i for i, ts in enumerate(pose_t)}
    return R_city_ego, t_city_ego, pose_index


def _box_tracks(ann, ann_path: Path, ts: np.ndarray, R_city_ego: np.ndarray, t_city_ego: np.ndarray, which):
    """The annotated boxes (rows at ego poses ``which``) -> one track per ``track_uuid``, city frame."""
    p_ego = np.stack(
        [
            numeric_column(ann, "tx_m", ann_path, False),
            numeric_column(ann, "ty_m", ann_path, False),
            numeric_column(ann, "tz_m", ann_path, False) if "tz_m" in ann.column_names else np.zeros(ann.num_rows),
        ],
        -1,
    )
    # p_city = R_city_ego p_ego + t_city_ego ; R_city_box = R_city_ego R_ego_box
    p_city = np.einsum("nij,nj->ni", R_city_ego[which], p_ego) + t_city_ego[which]
    R_ego_box = quat_to_rotation(*(numeric_column(ann, c, ann_path, False) for c in ("qw", "qx", "qy", "qz")))
    yaw_city = yaw_of_rotation(R_city_ego[which] @ R_ego_box)
    length = numeric_column(ann, "length_m", ann_path, False)
    width = numeric_column(ann, "width_m", ann_path, False)
    cats = string_column(ann, "category")
    uuids = string_column(ann, "track_uuid")
    tracks = []
    for track_id, rows in group_rows(uuids):
        rows = rows[np.argsort(ts[rows], kind="stable")]
        tracks.append(
            Track(
                track_id=track_id,
                timestamps_s=ts[rows] / 1e9,
                positions_m=p_city[rows, :2],
                object_class=canonical_class(cats[rows[0]]),
                yaw_rad=yaw_city[rows],
                length_m=float(np.median(length[rows])),
                width_m=float(np.median(width[rows])),
                extras={"category": np.array([cats[rows[0]]] * len(rows), dtype=object)},
            )
        )
    return tracks, cats


def read_av2_sensor_log(log_dir: str | Path, include_ego: bool = True) -> list[Track]:
    """AV2 sensor-dataset log -> tracks of annotated boxes in the city frame.

    Args:
        log_dir: folder holding ``annotations.feather`` (or ``annotations_with_ego.feather``) and
            ``city_SE3_egovehicle.feather``.
        include_ego: add the ego vehicle as track ``"ego"`` (from its poses), unless the
            annotations hold its box already (category ``EGO_VEHICLE``, a ``vehicle``).

    Returns:
        One track per ``track_uuid`` (class from ``category``), with box yaw and size.
    """
    log_dir = Path(log_dir)
    if not (log_dir / "annotations.feather").exists() and (log_dir / ANNOTATIONS_WITH_EGO).exists():
        ann_path = log_dir / ANNOTATIONS_WITH_EGO  # the ego's own box is one of the tracks there
    else:
        ann_path = _log_file(log_dir, "annotations.feather")
    pose_path = _log_file(log_dir, "city_SE3_egovehicle.feather")
    ann = read_table(ann_path)
    require_columns(
        ann,
        ann_path,
        ["timestamp_ns", "track_uuid", "category", "length_m", "width_m", "qw", "qx", "qy", "qz", "tx_m", "ty_m"],
    )
    R_city_ego, t_city_ego, pose_index = _ego_poses(pose_path)

    ts = numeric_column(ann, "timestamp_ns", ann_path, allow_null=False, dtype=np.int64)
    missing = sorted({int(v) for v in np.unique(ts)} - set(pose_index))
    if missing:
        raise KinpriorInputError(f"{pose_path}: no ego pose at annotation timestamp_ns {missing[0]}", "timestamp_ns")
    which = np.array([pose_index[int(v)] for v in ts])
    tracks, cats = _box_tracks(ann, ann_path, ts, R_city_ego, t_city_ego, which)
    if include_ego and not any(c.strip().lower() == "ego_vehicle" for c in set(cats.tolist())):
        stamps = np.unique(ts)
        idx = np.array([pose_index[int(v)] for v in stamps])
        tracks.append(
            Track(
                "ego",
                stamps / 1e9,
                t_city_ego[idx, :2],
                "vehicle",
                yaw_rad=yaw_of_rotation(R_city_ego[idx]),
                flags=["ego_rear_axle"],
            )
        )
    return tracks
