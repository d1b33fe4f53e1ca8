"""Pick the reader for a path."""

from __future__ import annotations

from pathlib import Path

from kinprior.errors import KinpriorInputError
from kinprior.tracks import Track

__all__ = ["INPUT_FORMATS", "detect_format", "read_tracks"]

INPUT_FORMATS = ("auto", "table", "av2-scenario", "av2-sensor", "kitti", "av1")


def detect_format(path: Path) -> str:
    """``av2-sensor`` for a folder with annotations.feather, ``av1`` for a folder of Argoverse 1 CSV
    files or a CSV / parquet with the Argoverse 1 columns (``TIMESTAMP, TRACK_ID, OBJECT_TYPE``),
    ``kitti`` for a .txt under label_02, ``av2-scenario`` for a parquet named scenario_*.parquet,
    else ``table``."""
    from kinprior.io.av1 import is_av1_path

    if path.is_dir():
        if (path / "annotations.feather").exists():
            return "av2-sensor"
        if is_av1_path(path):
            return "av1"
        raise KinpriorInputError(
            f"{path}: a folder is read as an AV2 sensor log (needs annotations.feather) "
            "or as Argoverse 1 CSV files (*.csv with TIMESTAMP, TRACK_ID, OBJECT_TYPE, X, Y, CITY_NAME)",
            str(path),
        )
    if path.suffix == ".txt" and path.parent.name.startswith("label_"):
        return "kitti"
    if path.suffix == ".parquet" and path.name.startswith("scenario_"):
        return "av2-scenario"
    if is_av1_path(path):
        return "av1"
    return "table"


def read_tracks(
    path: str | Path, input_format: str = "auto", default_class: str = "vehicle", sort: bool = False
) -> list[Track]:
    """Read tracks with the reader for ``input_format`` (see :data:`INPUT_FORMATS`)."""
    from kinprior.io.av1 import read_av1
    from kinprior.io.av2 import read_av2_scenario, read_av2_sensor_log
    from kinprior.io.kitti import read_kitti_tracking
    from kinprior.io.table import read_tracks_table

    path = Path(path)
    if input_format not in INPUT_FORMATS:
        raise KinpriorInputError(
            f"input format must be one of {', '.join(INPUT_FORMATS)}, got {input_format!r}", "format"
        )
    if not path.exists():
        raise KinpriorInputError(f"{path}: does not exist", str(path))
    fmt = detect_format(path) if input_format == "auto" else input_format
    if fmt == "av2-sensor":
        return read_av2_sensor_log(path)
    if fmt == "kitti":
        return read_kitti_tracking(path)
    if fmt == "av2-scenario":
        return read_av2_scenario(path)
    if fmt == "av1":
        return read_av1(path)
    return read_tracks_table(path, default_class=default_class, sort=sort)
