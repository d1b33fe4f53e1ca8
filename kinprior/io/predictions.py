"""Prediction readers: AV2 submission parquet, nuScenes prediction JSON, a generic long table.

All return a :class:`PredictionSet`: one row per (track, mode), positions (M, T, 2) in the
file's frame, with the sampling interval of the format (AV2 10 Hz, nuScenes 2 Hz) or ``--dt``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kinprior.errors import KinpriorInputError
from kinprior.io.arrow import numeric_column, read_table, require_columns, string_column

__all__ = ["PredictionSet", "read_predictions", "read_av2_submission", "read_nuscenes_predictions", "read_prediction_table",
           "write_prediction_table"]

AV2_DT_S = 0.1
NUSCENES_DT_S = 0.5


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
    """Long table (CSV / parquet / feather): ``track_id, mode, step, x_m, y_m`` (+ ``probability``).

    Every (track, mode) must have the same steps 0..T-1 (any row order)."""
    path = Path(path)
    if dt_s is None or not dt_s > 0:
        raise KinpriorInputError(f"{path}: a prediction table needs --dt (seconds per step, > 0), got {dt_s!r}", "dt")
    table = read_table(path)
    require_columns(table, path, ["track_id", "mode", "step", "x_m", "y_m"])
    if table.num_rows == 0:
        raise KinpriorInputError(f"{path}: the table has no rows", str(path))
    tid = string_column(table, "track_id")
    mode = numeric_column(table, "mode", path, allow_null=False, dtype=np.int64)
    step = numeric_column(table, "step", path, allow_null=False, dtype=np.int64)
    x = numeric_column(table, "x_m", path, allow_null=False)
    y = numeric_column(table, "y_m", path, allow_null=False)
    prob = numeric_column(table, "probability", path, allow_null=True) if "probability" in table.column_names else np.full(len(x), np.nan)
    T = int(step.max()) + 1
    if step.min() < 0:
        raise KinpriorInputError(f"{path}: column step has negative values", "step")
    keys = {}
    for i, key in enumerate(zip(tid, mode)):
        keys.setdefault(key, []).append(i)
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
    return PredictionSet([k[0] for k in keys], np.array([k[1] for k in keys]), traj, probs, float(dt_s), [""] * len(keys))


def read_av2_submission(path: str | Path) -> PredictionSet:
    """AV2 motion-forecasting submission parquet: one row per (scenario, track, mode) with
    ``predicted_trajectory_x`` / ``_y`` lists (60 steps at 10 Hz, city frame) and ``probability``."""
    path = Path(path)
    table = read_table(path)
    require_columns(table, path, ["scenario_id", "track_id", "probability", "predicted_trajectory_x", "predicted_trajectory_y"])
    xs = table.column("predicted_trajectory_x").to_pylist()
    ys = table.column("predicted_trajectory_y").to_pylist()
    lengths = {len(v) for v in xs} | {len(v) for v in ys}
    if len(lengths) != 1:
        raise KinpriorInputError(f"{path}: predicted trajectories have different lengths {sorted(lengths)}", "predicted_trajectory_x")
    traj = np.stack([np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64)], -1)
    sid = [str(s) for s in table.column("scenario_id").to_pylist()]
    tid = [str(s) for s in table.column("track_id").to_pylist()]
    modes, seen = [], {}
    for key in zip(sid, tid):
        modes.append(seen.get(key, 0))
        seen[key] = modes[-1] + 1
    return PredictionSet(tid, np.array(modes), traj, numeric_column(table, "probability", path, allow_null=True), AV2_DT_S, sid)


def read_nuscenes_predictions(path: str | Path) -> PredictionSet:
    """nuScenes prediction-challenge JSON: a list of ``{"instance", "sample", "prediction":
    (K, 12, 2), "probabilities": (K,)}`` at 2 Hz in the global frame."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise KinpriorInputError(f"{path}: file does not exist", str(path)) from None
    except json.JSONDecodeError as exc:
        raise KinpriorInputError(f"{path}: not valid JSON: {exc}", str(path)) from None
    if not isinstance(data, list) or not data:
        raise KinpriorInputError(f"{path}: expected a non-empty list of predictions", str(path))
    tids, sids, modes, trajs, probs = [], [], [], [], []
    for i, entry in enumerate(data):
        try:
            pred = np.asarray(entry["prediction"], dtype=np.float64)
            prob = np.asarray(entry.get("probabilities", [np.nan] * len(pred)), dtype=np.float64)
            inst, sample = str(entry["instance"]), str(entry["sample"])
        except (KeyError, TypeError, ValueError) as exc:
            raise KinpriorInputError(f"{path}: entry {i}: malformed ({exc}); expected instance, sample, prediction (K, T, 2)", "prediction") from None
        if pred.ndim != 3 or pred.shape[-1] != 2:
            raise KinpriorInputError(f"{path}: entry {i}: prediction must be (K, T, 2), got {pred.shape}", "prediction")
        for k in range(pred.shape[0]):
            tids.append(inst), sids.append(sample), modes.append(k), trajs.append(pred[k])
            probs.append(prob[k] if k < prob.size else np.nan)
    if len({t.shape for t in trajs}) != 1:
        raise KinpriorInputError(f"{path}: predictions have different lengths", "prediction")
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
            raise KinpriorInputError(f"{path}: cannot be read as parquet: {str(exc).splitlines()[0]}", str(path)) from None
        if "predicted_trajectory_x" in names:
            return read_av2_submission(path)
    return read_prediction_table(path, dt_s)


def write_prediction_table(path: str | Path, preds: PredictionSet, trajectories_m: np.ndarray, extra: dict[str, np.ndarray]) -> None:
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
