"""KITTI tracking labels + oxts -> tracks in a local world frame (metres, z up).

Label rows (``label_02/<seq>.txt``): ``frame track_id type truncated occluded alpha
bbox(4) h w l x y z rotation_y``, boxes in the rectified camera frame (x right, y down, z
forward), ``(x, y, z)`` the bottom centre. Frames are at 10 Hz (``t = frame * 0.1 s``).
``DontCare`` rows are dropped.

Chain to the world: ``p_world = T_world_imu(frame) inv(T_velo_imu) inv(T_cam_velo) inv(R_rect) p_rect``
with ``Tr_velo_cam`` (velodyne -> camera), ``Tr_imu_velo`` (imu -> velodyne), ``R_rect`` from the
calibration file, and the oxts pose: Mercator position with the scale of the first frame's
latitude, rotation ``Rz(yaw) Ry(pitch) Rx(roll)``, expressed relative to the first frame.
The heading of a box is its x axis in the rectified camera frame, ``(cos ry, 0, -sin ry)``,
rotated to the world.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kinprior.core.errors import KinpriorInputError
from kinprior.core.geometry import se3
from kinprior.core.limits import canonical_class
from kinprior.core.tracks import Track

__all__ = ["read_kitti_tracking", "oxts_poses", "KITTI_DT_S"]

KITTI_DT_S = 0.1
EARTH_RADIUS_M = 6378137.0


def _read_rows(path: Path, min_cols: int) -> list[list[str]]:
    if not path.exists():
        raise KinpriorInputError(f"{path}: file does not exist", str(path))
    if path.stat().st_size == 0:
        raise KinpriorInputError(f"{path}: file is empty", str(path))
    rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
    for i, row in enumerate(rows):
        if len(row) < min_cols:
            raise KinpriorInputError(
                f"{path}: line {i + 1} has {len(row)} fields, expected at least {min_cols}", str(path)
            )
    return rows


def _floats(path: Path, line: int, values: list[str]) -> np.ndarray:
    try:
        return np.array([float(v) for v in values])
    except ValueError:
        raise KinpriorInputError(f"{path}: line {line}: non-numeric value in {' '.join(values)!r}", str(path)) from None


def _calib(path: Path) -> dict[str, np.ndarray]:
    """KITTI tracking calibration: keys ``R_rect``, ``Tr_velo_cam``, ``Tr_imu_velo`` as 4x4."""
    out = {}
    for i, row in enumerate(_read_rows(path, 2)):
        key = row[0].rstrip(":")
        out[key] = _floats(path, i + 1, row[1:])
    result = {}
    for key, shape in (("R_rect", (3, 3)), ("Tr_velo_cam", (3, 4)), ("Tr_imu_velo", (3, 4))):
        if key not in out or out[key].size != shape[0] * shape[1]:
            raise KinpriorInputError(f"{path}: missing or malformed {key}", key)
        m = out[key].reshape(shape)
        result[key] = se3(m, np.zeros(3)) if shape == (3, 3) else se3(m[:, :3], m[:, 3])
    return result


def oxts_poses(path: str | Path) -> np.ndarray:
    """oxts file -> (F, 4, 4) ``T_world_imu`` per frame, world = the first frame's imu pose."""
    path = Path(path)
    rows = _read_rows(path, 6)
    data = np.stack([_floats(path, i + 1, r[:6]) for i, r in enumerate(rows)])
    lat, lon, alt, roll, pitch, yaw = data.T
    scale = np.cos(np.deg2rad(lat[0]))
    # Mercator: x = s R lon, y = s R log(tan(pi/4 + lat/2))
    tx = scale * EARTH_RADIUS_M * np.deg2rad(lon)
    ty = scale * EARTH_RADIUS_M * np.log(np.tan(np.deg2rad(90.0 + lat) / 2.0))
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    F = lat.size
    Rx = np.zeros((F, 3, 3))
    Rx[:, 0, 0] = 1
    Rx[:, 1, 1] = cr
    Rx[:, 1, 2] = -sr
    Rx[:, 2, 1] = sr
    Rx[:, 2, 2] = cr
    Ry = np.zeros((F, 3, 3))
    Ry[:, 1, 1] = 1
    Ry[:, 0, 0] = cp
    Ry[:, 0, 2] = sp
    Ry[:, 2, 0] = -sp
    Ry[:, 2, 2] = cp
    Rz = np.zeros((F, 3, 3))
    Rz[:, 2, 2] = 1
    Rz[:, 0, 0] = cy
    Rz[:, 0, 1] = -sy
    Rz[:, 1, 0] = sy
    Rz[:, 1, 1] = cy
    T = se3(Rz @ Ry @ Rx, np.stack([tx, ty, alt], -1))
    return np.linalg.inv(T[0]) @ T


def read_kitti_tracking(
    label_path: str | Path, oxts_path: str | Path | None = None, calib_path: str | Path | None = None
) -> list[Track]:
    """KITTI tracking sequence -> tracks in the world frame of the first oxts pose.

    Args:
        label_path: ``.../label_02/<seq>.txt``.
        oxts_path: defaults to ``../oxts/<seq>.txt`` beside ``label_02``.
        calib_path: defaults to ``../calib/<seq>.txt``.
    """
    label_path = Path(label_path)
    root, seq = label_path.parent.parent, label_path.stem
    oxts_path = Path(oxts_path) if oxts_path else root / "oxts" / f"{seq}.txt"
    calib_path = Path(calib_path) if calib_path else root / "calib" / f"{seq}.txt"
    calib = _calib(calib_path)
    poses = oxts_poses(oxts_path)
    T_imu_rect = (
        np.linalg.inv(calib["Tr_imu_velo"]) @ np.linalg.inv(calib["Tr_velo_cam"]) @ np.linalg.inv(calib["R_rect"])
    )
    rows = [r for r in _read_rows(label_path, 17) if r[2] != "DontCare"]
    if not rows:
        raise KinpriorInputError(f"{label_path}: no labelled objects", str(label_path))
    by_track: dict[str, list[list[str]]] = {}
    for r in rows:
        by_track.setdefault(r[1], []).append(r)
    tracks = []
    for track_id, rs in by_track.items():
        frames = np.array([int(r[0]) for r in rs])
        if frames.max() >= poses.shape[0]:
            raise KinpriorInputError(f"{oxts_path}: no pose for frame {frames.max()}", "frame")
        vals = np.stack([_floats(label_path, 0, r[10:17]) for r in rs])  # h w l x y z ry
        h, w, length, x, y, z, ry = vals.T
        centre = np.stack([x, y - h / 2.0, z, np.ones_like(x)], -1)
        direction = np.stack([np.cos(ry), np.zeros_like(ry), -np.sin(ry), np.zeros_like(ry)], -1)
        T = poses[frames] @ T_imu_rect
        p_world = np.einsum("nij,nj->ni", T, centre)
        d_world = np.einsum("nij,nj->ni", T, direction)
        order = np.argsort(frames, kind="stable")
        tracks.append(
            Track(
                track_id=track_id,
                timestamps_s=frames[order] * KITTI_DT_S,
                positions_m=p_world[order, :2],
                object_class=canonical_class(rs[0][2]),
                yaw_rad=np.arctan2(d_world[order, 1], d_world[order, 0]),
                length_m=float(np.median(length)),
                width_m=float(np.median(w)),
            )
        )
    return tracks
