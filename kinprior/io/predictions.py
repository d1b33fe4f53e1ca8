"""Prediction readers: AV2 submission parquet, nuScenes prediction JSON, a generic long table.

All return a :class:`PredictionSet`: one row per (track, mode), positions (M, T, 2) in the
file's frame, with the sampling interval of the format (AV2 10 Hz, nuScenes 2 Hz) or ``--dt``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kinprior.core.errors import KinpriorInputError
from kinprior.io.arrow import numeric_column, read_table, require_columns, string_column

__all__ = [
    "MAX_COORDINATE_M",
    "PredictionSet",
    "check_coordinates",
    "check_dt",
    "integer_values",
    "read_predictions",
    "read_av2_submission",
    "read_nuscenes_predictions",
    "read_prediction_table",
    "write_prediction_table",
]

AV2_DT_S = 0.1
NUSCENES_DT_S = 0.5
#: Largest accepted coordinate magnitude: beyond it a file does not hold positions in metres
#: (and squared differences divided by dt^3 would overflow to inf or NaN downstream).
MAX_COORDINATE_M = 1e9


def check_dt(dt_s, path: Path) -> float:
    """A finite sampling interval > 0 s, or :class:`KinpriorInputError` naming ``--dt``."""
    if (
        dt_s is None
        or isinstance(dt_s, bool)
        or not isinstance(dt_s, (int, float, np.floating, np.integer))
        or not (0 < float(dt_s) < float("inf"))
    ):
        raise KinpriorInputError(
            f"{path}: a prediction table needs --dt (seconds per step, finite and > 0), got {dt_s!r}", "dt"
        )
    return float(dt_s)


def check_coordinates(traj: np.ndarray, path: Path, where) -> None:
    """(M, T, 2) positions: every one finite and within :data:`MAX_COORDINATE_M`; else raise
    naming the trajectory (``where(m)`` describes row m) and the step."""
    bad = ~np.isfinite(traj) | (np.abs(np.nan_to_num(traj, nan=0.0)) > MAX_COORDINATE_M)
    if bad.any():
        m, k, c = (int(i[0]) for i in np.nonzero(bad))
        v = traj[m, k, c]
        what = (
            "missing (null or NaN)"
            if np.isnan(v)
            else ("infinite" if np.isinf(v) else f"{v:.3g}, beyond {MAX_COORDINATE_M:.0e} m")
        )
        raise KinpriorInputError(
            f"{path}: {where(m)}, step {k}: {'xy'[c]} is {what}; expected a finite position in metres", "xy"[c]
        )


@dataclass
class PredictionSet:
    """Attributes:
    track_id: M strings.
    mode: (M,) mode index within its track.
    trajectories_m: (M, T, 2).
    probability: (M,) (NaN where the file gives none).
    dt_s: sampling interval.
    scenario_id: M strings ("" where the format has none).
    """

    track_id: list[str]
    mode: np.ndarray
    trajectories_m: np.ndarray
    probability: np.ndarray
    dt_s: float
    scenario_id: list[str]


def read_prediction_table(path: str | Path, dt_s: float | None) -> PredictionSet:
    """Long table (CSV / parquet / feather): ``track_id, mode, step, x_m, y_m`` (+ ``probability``,
    ``scenario_id``, ``dt_s``).

    Every (track, mode) must have the same integer steps 0..T-1 (any row order). A ``dt_s`` column
    (one value throughout, as ``siptraj predict`` writes) is the step and wins over ``dt_s``."""
    path = Path(path)
    table = read_table(path)
    if "dt_s" in table.column_names:
        values = np.unique(numeric_column(table, "dt_s", path, allow_null=False))
        if values.size != 1:
            raise KinpriorInputError(
                f"{path}: column dt_s holds {values.size} different steps ({', '.join(f'{v:g}' for v in values[:4])}); "
                "expected one",
                "dt_s",
            )
        dt_s = float(values[0])
    dt_s = check_dt(dt_s, path)
    require_columns(table, path, ["track_id", "mode", "step", "x_m", "y_m"])
    if table.num_rows == 0:
        raise KinpriorInputError(f"{path}: the table has no rows", str(path))
    if table.column("track_id").null_count:
        import pyarrow.compute as pc

        row = int(np.flatnonzero(pc.is_null(table.column("track_id")).to_numpy(zero_copy_only=False))[0]) + 1
        raise KinpriorInputError(f"{path}: column track_id, row {row}: empty value", "track_id")
    tid = string_column(table, "track_id")
    mode = integer_values(numeric_column(table, "mode", path, allow_null=False), "mode", path)
    step = integer_values(numeric_column(table, "step", path, allow_null=False), "step", path)
    x = numeric_column(table, "x_m", path, allow_null=False)
    y = numeric_column(table, "y_m", path, allow_null=False)
    prob = (
        numeric_column(table, "probability", path, allow_null=True)
        if "probability" in table.column_names
        else np.full(len(x), np.nan)
    )
    if step.min() < 0:
        raise KinpriorInputError(f"{path}: column step has negative values", "step")
    keys = {}
    for i, key in enumerate(zip(tid, mode)):
        keys.setdefault(key, []).append(i)
    T = int(step.max()) + 1
    if T * len(keys) > len(step):  # some (track, mode) lacks steps; also keeps a huge step from allocating
        sizes = {key: len(rows) for key, rows in keys.items()}
        key = min(sizes, key=sizes.get)
        raise KinpriorInputError(
            f"{path}: track {key[0]!r} mode {key[1]} lacks steps (expected 0..{T - 1}, it has {sizes[key]} rows)",
            "step",
        )
    traj = np.full((len(keys), T, 2), np.nan)
    probs = np.full(len(keys), np.nan)
    for m, (key, rows) in enumerate(keys.items()):
        rows = np.array(rows)
        steps = step[rows]
        if np.unique(steps).size != steps.size:
            raise KinpriorInputError(f"{path}: track {key[0]!r} mode {key[1]} repeats a step", "step")
        traj[m, steps, 0], traj[m, steps, 1] = x[rows], y[rows]
        probs[m] = prob[rows[0]]
    missing = np.isnan(traj[..., 0])
    if missing.any():
        m = int(np.flatnonzero(missing.any(axis=1))[0])
        key = list(keys)[m]
        raise KinpriorInputError(f"{path}: track {key[0]!r} mode {key[1]} lacks steps (expected 0..{T - 1})", "step")
    names = list(keys)
    check_coordinates(traj, path, lambda m: f"track {names[m][0]!r} mode {names[m][1]}")
    scen = [""] * len(keys)
    if "scenario_id" in table.column_names:
        sid = string_column(table, "scenario_id")
        scen = [str(sid[rows[0]]) for rows in keys.values()]
    return PredictionSet([k[0] for k in keys], np.array([k[1] for k in keys]), traj, probs, dt_s, scen)


def integer_values(values: np.ndarray, name: str, path: Path) -> np.ndarray:
    """(N,) numbers that must be whole -> int64, or raise naming the column and row."""
    values = np.asarray(values)
    if values.dtype.kind in "iu":
        return values.astype(np.int64)
    frac = values != np.round(values)
    if frac.any():
        row = int(np.flatnonzero(frac)[0]) + 1
        raise KinpriorInputError(
            f"{path}: column {name}, row {row}: {float(values[row - 1]):g} is not an integer", name
        )
    if np.abs(values).max() > 2**53:
        raise KinpriorInputError(f"{path}: column {name}: values beyond 2^53", name)
    return values.astype(np.int64)


def read_av2_submission(path: str | Path) -> PredictionSet:
    """AV2 motion-forecasting submission parquet: one row per (scenario, track, mode) with
    ``predicted_trajectory_x`` / ``_y`` lists (60 steps at 10 Hz, city frame) and ``probability``.

    Raises :class:`KinpriorInputError` for no rows, a null or empty id, a null trajectory, lists
    of different lengths, and non-numeric, null, NaN or infinite coordinates (naming the row)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    path = Path(path)
    table = read_table(path)
    cols = ["scenario_id", "track_id", "probability", "predicted_trajectory_x", "predicted_trajectory_y"]
    require_columns(table, path, cols)
    if table.num_rows == 0:
        raise KinpriorInputError(f"{path}: the submission has no rows", str(path))
    for name in ("scenario_id", "track_id"):
        col = table.column(name)
        if col.null_count:
            row = int(np.flatnonzero(pc.is_null(col).to_numpy(zero_copy_only=False))[0]) + 1
            raise KinpriorInputError(f"{path}: column {name}, row {row}: empty value", name)
    axes = []
    for name in ("predicted_trajectory_x", "predicted_trajectory_y"):
        col = table.column(name)
        t = col.type
        if not (pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t)) or not (
            pa.types.is_floating(t.value_type) or pa.types.is_integer(t.value_type)
        ):
            raise KinpriorInputError(f"{path}: column {name} must hold lists of numbers, got {t}", name)
        if col.null_count:
            row = int(np.flatnonzero(pc.is_null(col).to_numpy(zero_copy_only=False))[0]) + 1
            raise KinpriorInputError(
                f"{path}: column {name}, row {row}: null trajectory; expected a list of numbers", name
            )
        lengths = pc.list_value_length(col).to_numpy(zero_copy_only=False)
        axes.append((name, col, lengths))
    all_lengths = np.concatenate([a[2] for a in axes])
    if np.unique(all_lengths).size != 1:
        common = int(np.bincount(all_lengths).argmax())
        name, row = next((nm, int(np.flatnonzero(ln != common)[0]) + 1) for nm, _, ln in axes if (ln != common).any())
        length = int(dict((nm, ln) for nm, _, ln in axes)[name][row - 1])
        raise KinpriorInputError(
            f"{path}: column {name}, row {row}: {length} steps, other trajectories have {common}; "
            "every trajectory (x and y) must have the same length",
            name,
        )
    T = int(all_lengths[0])
    flat = [pc.list_flatten(col).to_numpy(zero_copy_only=False).astype(np.float64) for _, col, _ in axes]
    traj = np.stack([f.reshape(-1, T) for f in flat], -1) if T else np.zeros((table.num_rows, 0, 2))
    sid = [str(s) for s in table.column("scenario_id").to_pylist()]
    tid = [str(s) for s in table.column("track_id").to_pylist()]
    check_coordinates(traj, path, lambda m: f"row {m + 1} (scenario {sid[m]!r}, track {tid[m]!r})")
    modes, seen = [], {}
    for key in zip(sid, tid):
        modes.append(seen.get(key, 0))
        seen[key] = modes[-1] + 1
    return PredictionSet(
        tid, np.array(modes), traj, numeric_column(table, "probability", path, allow_null=True), AV2_DT_S, sid
    )


def read_nuscenes_predictions(path: str | Path) -> PredictionSet:
    """nuScenes prediction-challenge JSON: a list of ``{"instance", "sample", "prediction":
    (K, 12, 2), "probabilities": (K,)}`` at 2 Hz in the global frame (``probabilities`` may be
    absent or null: NaN)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise KinpriorInputError(f"{path}: file does not exist", str(path)) from None
    except json.JSONDecodeError as exc:
        raise KinpriorInputError(f"{path}: not valid JSON: {exc}", str(path)) from None
    except UnicodeDecodeError:
        raise KinpriorInputError(f"{path}: not valid JSON: not UTF-8 text", str(path)) from None
    except RecursionError:
        raise KinpriorInputError(f"{path}: not valid JSON: nested too deeply", str(path)) from None
    except OSError as exc:
        raise KinpriorInputError(f"{path}: cannot be read: {exc.strerror or exc}", str(path)) from None
    if not isinstance(data, list) or not data:
        raise KinpriorInputError(f"{path}: expected a non-empty list of predictions", str(path))
    tids, sids, modes, trajs, probs = [], [], [], [], []
    for i, entry in enumerate(data):
        if not isinstance(entry, dict):
            raise KinpriorInputError(
                f"{path}: entry {i}: expected an object with instance, sample, prediction (K, T, 2), "
                f"got {type(entry).__name__}",
                "prediction",
            )
        for key in ("instance", "sample", "prediction"):
            if entry.get(key) is None:
                raise KinpriorInputError(
                    f"{path}: entry {i}: {key} is missing or null; expected instance, sample, prediction (K, T, 2)", key
                )
        inst, sample = entry["instance"], entry["sample"]
        if (
            not isinstance(inst, (str, int))
            or not isinstance(sample, (str, int))
            or isinstance(inst, bool)
            or isinstance(sample, bool)
        ):
            raise KinpriorInputError(f"{path}: entry {i}: instance and sample must be strings", "instance")
        try:
            pred = np.asarray(entry["prediction"], dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            raise KinpriorInputError(
                f"{path}: entry {i}: prediction must be a (K, T, 2) array of numbers (same T for every mode)",
                "prediction",
            ) from None
        if pred.ndim != 3 or pred.shape[-1] != 2 or pred.shape[0] == 0:
            raise KinpriorInputError(
                f"{path}: entry {i}: prediction must be (K, T, 2) with K >= 1, got {pred.shape}", "prediction"
            )
        check_coordinates(pred, path, lambda k, i=i: f"entry {i} mode {k}")
        raw_prob = entry.get("probabilities")
        if raw_prob is None:
            prob = np.full(pred.shape[0], np.nan)
        else:
            try:
                prob = np.asarray(raw_prob, dtype=np.float64)
            except (TypeError, ValueError, OverflowError):
                raise KinpriorInputError(
                    f"{path}: entry {i}: probabilities must be K numbers", "probabilities"
                ) from None
            if prob.shape != (pred.shape[0],):
                raise KinpriorInputError(
                    f"{path}: entry {i}: probabilities must have shape ({pred.shape[0]},), got {prob.shape}",
                    "probabilities",
                )
        for k in range(pred.shape[0]):
            tids.append(str(inst)), sids.append(str(sample)), modes.append(k), trajs.append(pred[k])
            probs.append(prob[k])
    lengths = sorted({t.shape[0] for t in trajs})
    if len(lengths) != 1:
        raise KinpriorInputError(
            f"{path}: predictions have different lengths {lengths}; every entry needs the same T", "prediction"
        )
    return PredictionSet(tids, np.array(modes), np.stack(trajs), np.array(probs), NUSCENES_DT_S, sids)


def read_predictions(path: str | Path, dt_s: float | None = None) -> PredictionSet:
    """By file: ``.json`` nuScenes; a parquet with ``predicted_trajectory_x`` AV2; else the long table."""
    path = Path(path)
    if not path.exists():
        raise KinpriorInputError(f"{path}: does not exist", str(path))
    if path.suffix.lower() == ".json":
        return read_nuscenes_predictions(path)
    if path.suffix.lower() in (".parquet", ".pq"):
        import pyarrow.parquet as pq

        try:
            names = pq.read_schema(path).names
        except Exception as exc:  # pyarrow raises several types for a corrupt file
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise KinpriorInputError(f"{path}: cannot be read as parquet: {first}", str(path)) from None
        if "predicted_trajectory_x" in names:
            return read_av2_submission(path)
    return read_prediction_table(path, dt_s)


def write_prediction_table(
    path: str | Path, preds: PredictionSet, trajectories_m: np.ndarray, extra: dict[str, np.ndarray]
) -> None:
    """Write the long table (``.csv`` or ``.parquet``) with per-trajectory ``extra`` columns."""
    import pyarrow as pa

    path = Path(path)
    M, T = trajectories_m.shape[:2]
    cols = {
        "track_id": np.repeat(np.array(preds.track_id, dtype=object), T),
        "mode": np.repeat(preds.mode, T),
        "step": np.tile(np.arange(T), M),
        "x_m": trajectories_m[..., 0].ravel(),
        "y_m": trajectories_m[..., 1].ravel(),
        "probability": np.repeat(preds.probability, T),
    }
    for name, values in extra.items():
        cols[name] = np.repeat(np.asarray(values), T)
    table = pa.table({k: pa.array(list(v) if v.dtype == object else v) for k, v in cols.items()})
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".parquet":
        import pyarrow.parquet as pq

        pq.write_table(table, path)
    elif path.suffix.lower() == ".csv":
        import pyarrow.csv as pcsv

        pcsv.write_csv(table, path)
    else:
        raise KinpriorInputError(f"--out must end in .csv or .parquet, got {path.name}", "out")
