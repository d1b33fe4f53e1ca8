"""Pick the reader for a path."""

from __future__ import annotations

from pathlib import Path

from kinprior.core.errors import KinpriorInputError
from kinprior.core.tracks import Track

__all__ = ["INPUT_FORMATS", "detect_format", "read_tracks"]

INPUT_FORMATS = ("auto", "table", "av2-scenario", "av2-sensor", "kitti", "av1", "eth", "eth-obsmat", "interaction")


def _csv_header(path: Path) -> list[str]:
    try:
        with open(path) as f:
            return [c.strip() for c in f.readline().strip().split(",")]
    except (OSError, UnicodeDecodeError):
        return []


def detect_format(path: Path) -> str:
    """``av2-sensor`` for a folder with annotations.feather, ``av1`` for a folder of Argoverse 1 CSV
    files or a CSV / parquet with the Argoverse 1 columns (``TIMESTAMP, TRACK_ID, OBJECT_TYPE``),
    ``kitti`` for a .txt of KITTI label rows (any folder name), ``eth`` / ``eth-obsmat`` for a .txt
    of 4 / 8 numbers a row (ETH / UCY), ``interaction`` for a CSV with the INTERACTION columns,
    ``av2-scenario`` for a parquet named scenario_*.parquet, else ``table``."""
    from kinprior.io.av1 import is_av1_path
    from kinprior.io.pedestrians import INTERACTION_COLUMNS, sniff_text_format

    if path.is_dir():
        if (path / "annotations.feather").exists() or (path / "annotations_with_ego.feather").exists():
            return "av2-sensor"
        if is_av1_path(path):
            return "av1"
        raise KinpriorInputError(
            f"{path}: a folder is read as an AV2 sensor log (needs annotations.feather or "
            "annotations_with_ego.feather) "
            "or as Argoverse 1 CSV files (*.csv with TIMESTAMP, TRACK_ID, OBJECT_TYPE, X, Y, CITY_NAME)",
            str(path),
        )
    if path.suffix == ".txt":
        sniffed = sniff_text_format(path)
        if sniffed is not None:
            return sniffed
        if path.parent.name.startswith("label"):
            return "kitti"  # the KITTI reader names what is wrong with the rows
    if path.suffix.lower() == ".csv" and set(INTERACTION_COLUMNS) <= set(_csv_header(path)):
        return "interaction"
    if path.suffix == ".parquet" and path.name.startswith("scenario_"):
        return "av2-scenario"
    if is_av1_path(path):
        return "av1"
    return "table"


def read_tracks(
    path: str | Path,
    input_format: str = "auto",
    default_class: str = "vehicle",
    sort: bool = False,
    columns: dict[str, str] | None = None,
) -> list[Track]:
    """Read tracks with the reader for ``input_format`` (see :data:`INPUT_FORMATS`); ``columns``
    maps a tracker table's own column names (:func:`kinprior.io.table.parse_column_mapping`)."""
    from kinprior.io.av1 import read_av1
    from kinprior.io.av2 import read_av2_scenario, read_av2_sensor_log
    from kinprior.io.kitti import read_kitti_tracking
    from kinprior.io.pedestrians import read_eth_ucy, read_interaction
    from kinprior.io.table import read_tracks_table

    path = Path(path)
    if input_format not in INPUT_FORMATS:
        raise KinpriorInputError(
            f"input format must be one of {', '.join(INPUT_FORMATS)}, got {input_format!r}", "format"
        )
    if not path.exists():
        raise KinpriorInputError(f"{path}: does not exist", str(path))
    fmt = detect_format(path) if input_format == "auto" else input_format
    if columns and fmt != "table":
        raise KinpriorInputError(f"{path}: --columns applies to tracker tables, not to the {fmt} format", "columns")
    if fmt == "av2-sensor":
        return read_av2_sensor_log(path)
    if fmt == "kitti":
        return read_kitti_tracking(path)
    if fmt == "av2-scenario":
        return read_av2_scenario(path)
    if fmt == "av1":
        return read_av1(path)
    if fmt in ("eth", "eth-obsmat"):
        return read_eth_ucy(path, obsmat=fmt == "eth-obsmat")
    if fmt == "interaction":
        return read_interaction(path)
    return read_tracks_table(path, default_class=default_class, sort=sort, columns=columns)
