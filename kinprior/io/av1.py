"""Argoverse 1 motion forecasting: the original CSV files, a folder of them, and a parquet bundle.

Format (one row per track and frame; one CSV file = one scenario, 5 s at about 10 Hz):

| column | unit | meaning |
| --- | --- | --- |
| ``TIMESTAMP`` | s | the frame's time; shared by every track of the frame, jitters around 0.1 s steps |
| ``TRACK_ID`` | text | the tracker's id |
| ``OBJECT_TYPE`` | ``AGENT`` / ``AV`` / ``OTHERS`` | the target (all 50 frames), the recording vehicle, the rest |
| ``X``, ``Y`` | m | the tracker's object centre, city frame |
| ``CITY_NAME`` | ``MIA`` / ``PIT`` | the city |

A parquet bundle (``.parquet``) holds many scenarios with the same columns plus ``SCENARIO`` (the
original file's number). A folder is read as every ``*.csv`` in it, one scenario each (the file's
stem is the scenario id).

Frames: the AGENT is present in all :data:`AV1_FRAMES` frames, so its timestamps are the
scenario's frame grid; every other row must fall on one of them (``|t - t_frame| <= 1 ms``).
:class:`AV1Scenario` keeps positions on that grid, (A, F, 2) with NaN where a track is absent
(``OTHERS`` tracks have gaps), and the real frame times, so that samples index frames while the
smoother uses the true, jittering timestamps.

Classes: Argoverse 1 has none. ``AGENT`` and ``AV`` are vehicles. ``OTHERS`` mixes cars, trucks,
cyclists, pedestrians and the tracker's spurious objects, so it gets kinprior's ``other`` class:
the loosest road-user limits (vehicle-like speed and acceleration, turning not judged). Noise
(the smoother's preset :data:`kinprior.smoothing.presets.AV1_NOISE`): the tracker's object centres
jitter far more than box labels; the position noise and jerk intensity were fitted by maximum
likelihood on the AGENT histories of the shared 3,000 scenarios, and on the OTHERS present through
the 2 s (``python validation/av1_noise.py``, see docs/argoverse1.md): about 0.21 m and 2.1 m/s^3,
twice the position noise of box labels.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kinprior.core.errors import KinpriorInputError
from kinprior.core.tracks import Track
from kinprior.io.arrow import numeric_column, read_table, require_columns

__all__ = [
    "AV1_CLASS",
    "AV1_COLUMNS",
    "AV1_FRAMES",
    "AV1_HISTORY_FRAMES",
    "AV1Scenario",
    "is_av1_path",
    "read_av1",
    "read_av1_scenarios",
    "scenario_tracks",
]

AV1_COLUMNS = ("TIMESTAMP", "TRACK_ID", "OBJECT_TYPE", "X", "Y", "CITY_NAME")
AV1_FRAMES = 50
AV1_HISTORY_FRAMES = 20
AV1_CLASS = {"AGENT": "vehicle", "AV": "vehicle", "OTHERS": "other"}
FRAME_TOLERANCE_S = 1e-3


@dataclass
class AV1Scenario:
    """One Argoverse 1 scenario on its frame grid.

    Notation: A tracks, F = 50 frames.

    Attributes:
        scenario_id: the file's stem or the bundle's ``SCENARIO``, as text.
        city: ``CITY_NAME``.
        frame_times_s: (F,) the AGENT's timestamps (increasing, about 0.1 s apart).
        track_ids: A ids (as in the file).
        object_types: A of ``AGENT`` / ``AV`` / ``OTHERS``.
        positions_m: (A, F, 2) city frame; NaN where the track is absent.
        agent_index: index of the AGENT; ``av_index`` of the AV (-1 if none).
    """

    scenario_id: str
    city: str
    frame_times_s: np.ndarray
    track_ids: list[str]
    object_types: list[str]
    positions_m: np.ndarray
    agent_index: int
    av_index: int

    @property
    def present(self) -> np.ndarray:
        """(A, F) bool: the track was observed at the frame."""
        return ~np.isnan(self.positions_m[..., 0])

    def object_class(self, a: int) -> str:
        """kinprior's class of track ``a`` (AGENT and AV: vehicle; OTHERS: other)."""
        return AV1_CLASS[self.object_types[a]]


def _dictionary(table, name: str) -> tuple[np.ndarray, list[str]]:
    """A text column -> (codes (R,), distinct values) without a Python object per row."""
    import pyarrow as pa
    import pyarrow.compute as pc

    col = table.column(name)
    if not (pa.types.is_string(col.type) or pa.types.is_large_string(col.type) or pa.types.is_dictionary(col.type)):
        col = pc.cast(col, pa.string())
    enc = pc.dictionary_encode(col.combine_chunks())
    codes = enc.indices.to_numpy(zero_copy_only=False)
    values = ["" if v is None else str(v) for v in enc.dictionary.to_pylist()]
    if enc.null_count:
        codes = np.where(pc.is_null(enc).to_numpy(zero_copy_only=False), len(values), codes)
        values = values + [""]
    return np.asarray(codes, np.int64), values


def _check_types_and_ids(
    where: str, tid: np.ndarray, tid_values: list[str], typ: np.ndarray, typ_values: list[str], first_row: int
) -> None:
    """Every OBJECT_TYPE one of :data:`AV1_CLASS`'s, every TRACK_ID non-empty."""
    bad = ~np.isin(typ, [i for i, v in enumerate(typ_values) if v in AV1_CLASS])
    if bad.any():
        r = int(np.flatnonzero(bad)[0])
        raise KinpriorInputError(
            f"{where}: column OBJECT_TYPE, row {first_row + r + 1}: {typ_values[typ[r]]!r}; "
            "expected AGENT, AV or OTHERS",
            "OBJECT_TYPE",
        )
    empty = [i for i in np.unique(tid) if tid_values[i] == ""]
    if empty:
        r = int(np.flatnonzero(np.isin(tid, empty))[0])
        raise KinpriorInputError(f"{where}: column TRACK_ID, row {first_row + r + 1}: empty value", "TRACK_ID")


def _agent_frames(where: str, t: np.ndarray, tid: np.ndarray, typ: np.ndarray, typ_values: list[str]) -> np.ndarray:
    """(F,) the one AGENT's sorted timestamps, the scenario's frame grid (exactly :data:`AV1_FRAMES`)."""
    is_agent = typ == (typ_values.index("AGENT") if "AGENT" in typ_values else -1)
    agent_ids = np.unique(tid[is_agent])
    if agent_ids.size == 0:
        raise KinpriorInputError(
            f"{where}: no track has OBJECT_TYPE AGENT (the target); expected exactly one", "OBJECT_TYPE"
        )
    if agent_ids.size > 1:
        raise KinpriorInputError(
            f"{where}: {agent_ids.size} tracks have OBJECT_TYPE AGENT; expected exactly one", "OBJECT_TYPE"
        )
    frames = np.sort(t[is_agent])
    if frames.size != AV1_FRAMES or np.unique(frames).size != AV1_FRAMES:
        raise KinpriorInputError(
            f"{where}: the AGENT has {np.unique(frames).size} distinct frames "
            f"({frames.size} rows); expected {AV1_FRAMES} (2 s observed + 3 s to predict)",
            "TIMESTAMP",
        )
    return frames


def _frame_of_rows(where: str, t: np.ndarray, frames: np.ndarray, first_row: int) -> np.ndarray:
    """(R,) each row's nearest frame index; a row farther than :data:`FRAME_TOLERANCE_S` from it is an error."""
    k = np.clip(np.searchsorted(frames, t), 1, AV1_FRAMES - 1)
    k = np.where(np.abs(t - frames[k - 1]) <= np.abs(t - frames[k]), k - 1, k)
    off = np.abs(t - frames[k]) > FRAME_TOLERANCE_S
    if off.any():
        r = int(np.flatnonzero(off)[0])
        raise KinpriorInputError(
            f"{where}: column TIMESTAMP, row {first_row + r + 1}: {t[r]!r} s is not one of the "
            f"AGENT's {AV1_FRAMES} frames",
            "TIMESTAMP",
        )
    return k


def _track_slots(where: str, tid: np.ndarray, tid_values: list[str], k: np.ndarray, first_row: int):
    """Tracks in order of first appearance: (ids (A,), order (A,), each row's track (R,), each
    track's first row (A,), each row's slot ``track * F + frame`` (R,)); two rows in a slot are an error."""
    ids, inv = np.unique(tid, return_inverse=True)
    # tracks in order of first appearance
    first = np.full(ids.size, len(tid))
    np.minimum.at(first, inv, np.arange(len(tid)))
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    a_idx = rank[inv]
    slot = a_idx * AV1_FRAMES + k
    if np.unique(slot).size != slot.size:
        dup = np.flatnonzero(np.bincount(slot) > 1)[0]
        rows = np.flatnonzero(slot == dup)
        raise KinpriorInputError(
            f"{where}: track {tid_values[tid[rows[0]]]!r} has two rows at frame {dup % AV1_FRAMES} "
            f"(rows {first_row + rows[0] + 1} and {first_row + rows[1] + 1})",
            "TIMESTAMP",
        )
    return ids, order, a_idx, first[order], slot


def _scenario(
    path: Path,
    scenario_id: str,
    t: np.ndarray,
    tid: np.ndarray,
    tid_values: list[str],
    typ: np.ndarray,
    typ_values: list[str],
    x: np.ndarray,
    y: np.ndarray,
    city: np.ndarray,
    city_values: list[str],
    first_row: int,
) -> AV1Scenario:
    """One scenario from its rows (R,): the columns as arrays (text columns as dictionary codes and
    values); ``first_row``: the file row of the first one (for the messages)."""
    where = f"{path}" if scenario_id == path.stem else f"{path}: scenario {scenario_id}"
    _check_types_and_ids(where, tid, tid_values, typ, typ_values, first_row)
    frames = _agent_frames(where, t, tid, typ, typ_values)
    k = _frame_of_rows(where, t, frames, first_row)
    ids, order, a_idx, first_rows, slot = _track_slots(where, tid, tid_values, k, first_row)
    A = ids.size
    pos = np.full((A * AV1_FRAMES, 2), np.nan)
    pos[slot, 0], pos[slot, 1] = x, y
    # first_rows: the first row of each track, in track order
    changed = typ != typ[first_rows][a_idx]
    if changed.any():
        r = int(np.flatnonzero(changed)[0])
        raise KinpriorInputError(
            f"{where}: track {tid_values[tid[r]]!r} changes OBJECT_TYPE (row {first_row + r + 1})", "OBJECT_TYPE"
        )
    track_types = [typ_values[v] for v in typ[first_rows]]
    cities = np.unique(city)
    if cities.size != 1:
        raise KinpriorInputError(
            f"{where}: CITY_NAME changes within the scenario ({', '.join(city_values[c] for c in cities)})", "CITY_NAME"
        )
    avs = [a for a in range(A) if track_types[a] == "AV"]
    return AV1Scenario(
        scenario_id=scenario_id,
        city=city_values[int(cities[0])],
        frame_times_s=frames,
        track_ids=[tid_values[ids[order[a]]] for a in range(A)],
        object_types=track_types,
        positions_m=pos.reshape(A, AV1_FRAMES, 2),
        agent_index=track_types.index("AGENT"),
        av_index=avs[0] if avs else -1,
    )


def _read_file(path: Path) -> list[AV1Scenario]:
    table = read_table(path)
    bundle = "SCENARIO" in table.column_names
    require_columns(table, path, list(AV1_COLUMNS))
    if table.num_rows == 0:
        raise KinpriorInputError(f"{path}: the file has no rows (expected one row per track and frame)", str(path))
    t = numeric_column(table, "TIMESTAMP", path, allow_null=False)
    x = numeric_column(table, "X", path, allow_null=False)
    y = numeric_column(table, "Y", path, allow_null=False)
    tid, tid_values = _dictionary(table, "TRACK_ID")
    typ, typ_values = _dictionary(table, "OBJECT_TYPE")
    city, city_values = _dictionary(table, "CITY_NAME")
    if not bundle:
        return [_scenario(path, path.stem, t, tid, tid_values, typ, typ_values, x, y, city, city_values, 0)]
    sc = numeric_column(table, "SCENARIO", path, allow_null=False, dtype=np.int64)
    uniq, inverse = np.unique(sc, return_inverse=True)
    order = np.argsort(inverse, kind="stable")
    bounds = np.concatenate([[0], np.cumsum(np.bincount(inverse, minlength=uniq.size))])
    out = []
    for g, sid in enumerate(uniq):
        rows = order[bounds[g] : bounds[g + 1]]
        out.append(
            _scenario(
                path,
                str(int(sid)),
                t[rows],
                tid[rows],
                tid_values,
                typ[rows],
                typ_values,
                x[rows],
                y[rows],
                city[rows],
                city_values,
                int(rows[0]),
            )
        )
    return out


def read_av1_scenarios(path: str | Path) -> list[AV1Scenario]:
    """Read Argoverse 1 scenarios from a CSV file, a folder of CSV files or a parquet bundle.

    Returns:
        The scenarios, in file order (a folder: files sorted by name, numerically where the stems
        are numbers; a bundle: by ``SCENARIO``).

    Raises:
        KinpriorInputError: naming the file (and scenario, row, column) for a missing column, a
            non-numeric or empty value, an empty file or folder, no AGENT or more than one, an
            AGENT without 50 frames, a row off the AGENT's frames, a duplicated (track, frame), an
            unknown OBJECT_TYPE, or a city or type that changes.
    """
    path = Path(path)
    if not path.exists():
        raise KinpriorInputError(f"{path}: does not exist", str(path))
    if path.is_dir():
        files = sorted(path.glob("*.csv"), key=lambda p: (0, int(p.stem), "") if p.stem.isdigit() else (1, 0, p.stem))
        if not files:
            raise KinpriorInputError(f"{path}: the folder has no Argoverse 1 .csv files", str(path))
        out = []
        for f in files:
            out += _read_file(f)
        return out
    return _read_file(path)


def scenario_tracks(scenario: AV1Scenario, last_frame: int | None = None, prefix: bool = True) -> list[Track]:
    """Tracks of one scenario with the real frame times (absent frames dropped, not NaN rows).

    Args:
        last_frame: keep frames ``<= last_frame`` only (e.g. 19: the observed 2 s); tracks with
            no frame left are dropped.
        prefix: ids as ``"<scenario>/<TRACK_ID>"`` (unique across scenarios).
    """
    F = AV1_FRAMES if last_frame is None else last_frame + 1
    out = []
    for a, tid in enumerate(scenario.track_ids):
        ok = scenario.present[a, :F]
        if not ok.any():
            continue
        out.append(
            Track(
                f"{scenario.scenario_id}/{tid}" if prefix else tid,
                scenario.frame_times_s[:F][ok],
                scenario.positions_m[a, :F][ok],
                scenario.object_class(a),
                extras={"object_type": np.array([scenario.object_types[a]] * int(ok.sum()), dtype=object)},
            )
        )
    return out


def read_av1(path: str | Path) -> list[Track]:
    """All tracks of every scenario (ids ``"<scenario>/<TRACK_ID>"``, unique across scenarios)."""
    return [tr for sc in read_av1_scenarios(path) for tr in scenario_tracks(sc)]


def is_av1_path(path: str | Path) -> bool:
    """True for a CSV / parquet whose header has the Argoverse 1 columns, or a folder of such CSVs."""
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("*.csv"))
        return bool(files) and is_av1_path(files[0])
    try:
        if path.suffix.lower() == ".csv":
            with open(path, encoding="utf-8", errors="replace") as f:
                names = {c.strip().strip('"') for c in f.readline().strip().split(",")}
        elif path.suffix.lower() in (".parquet", ".pq"):
            import pyarrow.parquet as pq

            names = set(pq.read_schema(path).names)
        else:
            return False
    except Exception:  # noqa: BLE001 - an unreadable file is not detected as AV1; its reader reports it
        return False
    return {"TIMESTAMP", "TRACK_ID", "OBJECT_TYPE"} <= names
