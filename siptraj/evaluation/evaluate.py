"""Evaluation on a split: every metric of the network issue, breakdowns, feasibility, projection."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from siptraj.data.dataset import Split
from siptraj.evaluation.metrics import (
    av2_metrics,
    feasibility_metrics,
    nuscenes_metrics,
    prediction_metrics,
    summarise,
    verdict_metrics,
)
from siptraj.model.network import SIPTraj

__all__ = [
    "FALLBACK_POLE",
    "PREDICTION_COLUMNS",
    "constant_velocity",
    "evaluate_predictions",
    "feasible_after_state",
    "ground_truth_feasibility",
    "predict",
    "project_infeasible",
    "raw_target_history",
    "smoothed_ground_truth",
    "smoothed_history_prefix",
    "state_prefix_of",
    "validation_metrics",
    "write_predictions",
]


def smoothed_history_prefix(split: Split, rows, dt_s: float) -> np.ndarray:
    """(n, 3, 2) the target's last three smoothed history points, the prefix the "after the
    smoothed history" rates judge the modes after: where one of those steps is unobserved (its
    stored point is padding, not a position), the three points implied by the current position,
    smoothed velocity and acceleration, ``p - v dt - (v - a dt) dt, p - v dt, p`` (the start the
    output heads of :mod:`siptraj.model.modules.heads` use)."""
    h = np.asarray(split.arrays["agent_hist"])[rows, 0]
    ok = np.asarray(split.arrays["agent_mask"])[rows, 0, -3:].all(-1)
    p = np.asarray(split.arrays["agent_pos"])[rows, 0]
    v = np.asarray(split.arrays["agent_vel"])[rows, 0]
    a = h[:, -1, 4:6]
    implied = np.stack([p - v * dt_s - (v - a * dt_s) * dt_s, p - v * dt_s, p], 1)
    return np.where(ok[:, None, None], h[:, -3:, :2], implied)


def raw_target_history(split: Split) -> np.ndarray:
    """(S, T_h, 2) the target's raw observed positions (``target_history_raw_m.npy`` written by
    the Argoverse 1 import), else its smoothed history from ``agent_hist``."""
    from siptraj.data.av1 import RAW_HISTORY_FILE

    path = Path(split.path) / RAW_HISTORY_FILE
    if path.exists():
        return np.load(path).astype(np.float64)
    return np.asarray(split.arrays["agent_hist"])[:, 0, :, :2].astype(np.float64)


def state_prefix_of(split: Split, rows, dt_s: float) -> np.ndarray:
    """(n, 3, 2) the prefix the "after the state" verdict judges a target's modes after: the
    three points implied by the state the model was given, its smoothed current position ``p``
    (the target frame's origin), velocity ``v`` and acceleration ``a``
    (:func:`kinprior.kinematics.state_prefix`), where the ``bounded_rollout`` head and
    ``feasible_output="track"`` start."""
    from kinprior.kinematics import state_prefix

    p = np.asarray(split.arrays["agent_pos"])[rows, 0].astype(np.float64)
    v = np.asarray(split.arrays["agent_vel"])[rows, 0].astype(np.float64)
    a = np.asarray(split.arrays["agent_hist"])[rows, 0, -1, 4:6].astype(np.float64)
    return state_prefix(p, v, a, dt_s)


def smoothed_ground_truth(split: Split, dt_s: float, rows=None, noise=None) -> tuple[np.ndarray, np.ndarray]:
    """The target's whole track (the raw history and the future together) smoothed by kinprior on
    the frame clock (step k at k dt_s), target frame: ((n, T_f, 2) its smoothed future, (n, 3, 2)
    the prefix implied by its own smoothed state at the last observed step). What a true future
    looks like once the tracker's jitter is smoothed away: the reference the "after the state"
    verdict is calibrated on (``validation.after_state_verdict``).

    The raw history is ``target_history_raw_m.npy`` (Argoverse 1 imports; the smoothing noise is
    then :data:`kinprior.smoothing.presets.AV1_NOISE` unless ``noise`` is given), else the stored history;
    unobserved steps are missed observations.
    """
    from kinprior.core.tracks import Track
    from kinprior.kinematics import state_prefix
    from kinprior.smoothing import smooth_tracks
    from siptraj.data.av1 import RAW_HISTORY_FILE

    rows = np.arange(len(split)) if rows is None else np.asarray(rows)
    if noise is None and (Path(split.path) / RAW_HISTORY_FILE).exists():
        from kinprior.smoothing.presets import AV1_NOISE

        noise = AV1_NOISE
    hist = raw_target_history(split)[rows]
    hmask = np.asarray(split.arrays["agent_mask"])[rows, 0]
    fut = np.asarray(split.arrays["fut"])[rows].astype(np.float64)
    fmask = np.asarray(split.arrays["fut_mask"])[rows]
    T_h = hist.shape[1]
    tracks = []
    for i in range(len(rows)):
        p = np.concatenate([np.where(hmask[i, :, None], hist[i], np.nan), np.where(fmask[i, :, None], fut[i], np.nan)])
        tracks.append(Track(str(i), np.arange(len(p)) * dt_s, p, split.info[rows[i]]["agent_class"]))
    sm = smooth_tracks(tracks, noise=noise)
    future = np.stack([s.position_m[T_h:] for s in sm])
    prefix = np.stack(
        [state_prefix(s.position_m[T_h - 1], s.velocity_mps[T_h - 1], s.acceleration_mps2[T_h - 1], dt_s) for s in sm]
    )
    return future, prefix


def ground_truth_feasibility(split: Split, dt_s: float, rows=None) -> dict:
    """The audit of the ground truth itself, alone and after the observed history: the reference
    for the predictions' rates (a true future after a *measured* history has a junction that
    carries the measurement noise)."""
    rows = np.arange(len(split)) if rows is None else np.asarray(rows)
    gt = np.asarray(split.arrays["fut"])[rows][:, None]
    classes = [split.info[i]["agent_class"] for i in rows]
    hist = smoothed_history_prefix(split, rows, dt_s)
    return {
        "feasibility": feasibility_metrics(gt, classes, dt_s),
        "feasibility_junction": feasibility_metrics(gt, classes, dt_s, history=hist),
    }


#: The tracker's pole for the modes the projection leaves (``kinprior.track_rollout``).
FALLBACK_POLE = 0.6


def feasible_after_state(
    pred: np.ndarray, split: Split, rows, dt_s: float, workers: int = 2
) -> tuple[np.ndarray, dict]:
    """Every mode strictly feasible on its own and after the target's state (``feasible_output =
    "project"``): a mode the strict audit rejects after :func:`state_prefix_of` is projected onto
    the class's feasible set after that prefix (:func:`kinprior.project`, the nearest feasible
    trajectory); one the solver does not bring back verified (or that the audit still rejects)
    is tracked from the state by :func:`kinprior.track_rollout` (feasible by construction when
    the state is inside the rollout's invariant; a tracked mode that still fails the strict check,
    possible only from a state outside it, is counted in ``still_infeasible``).

    Shapes: pred (n, K, T_f, 2) target frame -> the same (float64), and counts
    ``{"modes", "feasible_input", "projected", "tracked", "still_infeasible", "seconds"}``.
    """
    import time

    from kinprior.dynamics.rollout import track_rollout
    from kinprior.feasibility.audit import is_feasible
    from kinprior.projection.project import project

    t0 = time.perf_counter()
    rows = np.asarray(rows)
    out = np.array(pred, dtype=np.float64, copy=True)
    pre = state_prefix_of(split, rows, dt_s)
    classes = [split.info[i]["agent_class"] for i in rows]
    n, K = out.shape[:2]
    info = {"modes": n * K, "feasible_input": 0, "projected": 0, "tracked": 0, "still_infeasible": 0}
    for cls in sorted(set(classes)):
        idx = np.array([i for i, c in enumerate(classes) if c == cls])
        ok = is_feasible(out[idx], dt_s, cls, history_m=pre[idx][:, None], dtype=np.float64)
        info["feasible_input"] += int(ok.sum())
        bad = np.argwhere(~ok)
        if not len(bad):
            continue
        b, k = idx[bad[:, 0]], bad[:, 1]
        res = project(out[b, k], dt_s, cls, pre[b], workers=workers)
        done = res.success & is_feasible(res.trajectories_m, dt_s, cls, history_m=pre[b], dtype=np.float64)
        out[b[done], k[done]] = res.trajectories_m[done]
        info["projected"] += int(done.sum())
        if (~done).any():
            bb, kk = b[~done], k[~done]
            heading = np.asarray(split.arrays["agent_heading"])[rows[bb], 0]
            state = {
                "history_m": torch.as_tensor(pre[bb]),
                "heading_rad": torch.as_tensor(heading, dtype=torch.float64),
            }
            tracked = track_rollout(torch.as_tensor(out[bb, kk]), state, dt_s, cls, pole=FALLBACK_POLE).numpy()
            out[bb, kk] = tracked
            info["tracked"] += len(bb)
            # feasible by construction only from a state inside the rollout's invariant
            left = ~is_feasible(tracked, dt_s, cls, history_m=pre[bb], dtype=np.float64)
            info["still_infeasible"] += int(left.sum())
    info["seconds"] = time.perf_counter() - t0
    # float64: a projected mode lies within the solver's margin (1e-4 of each bound) of the
    # limits, which float32 positions (~2e-6 m at 30 m: 0.02 m/s^3 of jerk at 10 Hz) can cross
    return out, info


@torch.inference_mode()
def predict(
    model: SIPTraj,
    split: Split,
    batch_size: int = 64,
    rows: np.ndarray | None = None,
    feasible: bool = True,
    info: dict | None = None,
):
    """(S, K, T_f, 2) trajectories and (S, K) probabilities, target frame. With the model's
    ``feasible_output = "project"`` (and ``feasible``), the modes after
    :func:`feasible_after_state` (float64); ``info`` (a dict) receives its counts."""
    model.eval()
    rows = np.arange(len(split)) if rows is None else np.asarray(rows)
    preds, probs = [], []
    for i in range(0, len(rows), batch_size):
        out = model(split.batch(rows[i : i + batch_size]))
        preds.append(out.trajectories.numpy())
        probs.append(out.probabilities.numpy())
    pred, prob = np.concatenate(preds), np.concatenate(probs)
    if feasible and model.config.decoder.feasible_output == "project":
        pred, counts = feasible_after_state(pred, split, rows, model.config.data.dt_s)
        if info is not None:
            info.update(counts)
    return pred, prob


def validation_metrics(model: SIPTraj, val_split: Split) -> dict[str, float]:
    """The prediction metrics (:mod:`siptraj.evaluation.metrics`) of ``model`` on a split, averaged,
    without the feasible-output projection (cheap): what ``siptraj train`` logs per epoch
    (:func:`siptraj.training.train.train`'s ``validate``)."""
    pred, prob = predict(model, val_split, batch_size=64, feasible=False)  # no projection (cheap)
    fut, fut_mask = np.asarray(val_split.arrays["fut"]), np.asarray(val_split.arrays["fut_mask"])
    return summarise(prediction_metrics(pred, prob, fut, fut_mask))


def project_infeasible(
    pred: np.ndarray,
    prob: np.ndarray,
    split,
    rows: np.ndarray,
    dt_s: float,
    max_trajectories: int = 400,
    prefix: np.ndarray | None = None,
) -> tuple[np.ndarray, dict]:
    """Project the (first ``max_trajectories``) modes infeasible after ``prefix`` (n, H, 2) onto
    the class limits after it with kinprior (default prefix: the smoothed history's last points),
    ``siptraj eval --project`` and the demo. Returns the modes (float64) and the counts
    ``{"projected", "succeeded", "infeasible", "seconds"}``."""
    import time

    from kinprior.feasibility.audit import is_feasible
    from kinprior.projection.project import project

    out = np.array(pred, dtype=np.float64)  # projected modes sit within 1e-4 of a limit: no float32
    hist = smoothed_history_prefix(split, rows, dt_s) if prefix is None else prefix
    classes = [split.info[i]["agent_class"] for i in rows]
    todo = []
    for b in range(len(rows)):
        ok = is_feasible(pred[b], dt_s, classes[b], history_m=hist[b], dtype=np.float64)
        todo += [(b, k) for k in np.flatnonzero(~ok)]
    todo = todo[:max_trajectories]
    n_ok = n_infeasible = 0
    t0 = time.time()
    for cls in sorted({classes[b] for b, _ in todo}):
        sel = [(b, k) for b, k in todo if classes[b] == cls]
        res = project(np.stack([pred[b, k] for b, k in sel]), dt_s, cls, np.stack([hist[b] for b, _ in sel]), workers=2)
        for (b, k), traj, ok, st in zip(sel, res.trajectories_m, res.success, res.status):
            if ok:
                out[b, k] = traj
                n_ok += int(ok)
            n_infeasible += st.startswith("infeasible")
    return out, {
        "projected": len(todo),
        "succeeded": n_ok,
        "infeasible": n_infeasible,
        "seconds": round(time.time() - t0, 1),
    }


def constant_velocity(split: Split, n_modes: int, dt_s: float, future_steps: int, rows=None):
    """The baseline: the target's current (smoothed) velocity held, K identical modes."""
    rows = np.arange(len(split)) if rows is None else np.asarray(rows)
    from kinprior.dynamics.models import rollout_cv

    v = np.asarray(split.arrays["agent_vel"])[rows, 0].astype(np.float64)
    traj = rollout_cv(np.zeros_like(v), v, future_steps, dt_s)[:, 1:]  # the target frame's origin is "now"
    return np.repeat(traj[:, None], n_modes, 1), np.full((len(rows), n_modes), 1.0 / n_modes)


def evaluate_predictions(pred: np.ndarray, prob: np.ndarray, split: Split, dt_s: float, rows=None) -> dict:
    """All metrics overall, per class and per scenario type, plus feasibility of the modes."""
    rows = np.arange(len(split)) if rows is None else np.asarray(rows)
    gt = np.asarray(split.arrays["fut"])[rows]
    mask = np.asarray(split.arrays["fut_mask"])[rows]
    per = prediction_metrics(pred, prob, gt, mask)
    out = {"all": summarise(per)}
    if pred.shape[1] >= 6:
        out["av2"] = summarise(av2_metrics(pred, prob, gt, mask))
    out["nuscenes"] = summarise(nuscenes_metrics(pred, prob, gt, mask, ks=(1, 5, 10)))
    info = [split.info[i] for i in rows]
    classes = [i["agent_class"] for i in info]
    hist = smoothed_history_prefix(split, rows, dt_s)
    # the modes' own motion, and the junction with the target's observed (smoothed) history; the
    # latter also counts measurement noise of the history (see ground_truth_feasibility)
    out["feasibility"] = feasibility_metrics(pred, classes, dt_s)
    out["feasibility_junction"] = feasibility_metrics(pred, classes, dt_s, history=hist)
    # the verdicts of siptraj eval --format json, for the modes and for the smoothed ground truth
    # (judged after its own smoothed state)
    out["verdicts"] = verdict_metrics(pred, classes, dt_s, state_prefix_of(split, rows, dt_s), hist)
    gt_future, gt_state = smoothed_ground_truth(split, dt_s, rows)
    out["ground_truth_smoothed"] = verdict_metrics(gt_future[:, None], classes, dt_s, gt_state, hist)
    for key in ("agent_class", "scenario"):
        groups = sorted({i[key] for i in info})
        out[f"by_{key}"] = {
            g: {
                **{k: float(np.mean(v[[i[key] == g for i in info]])) for k, v in per.items()},
                "n": int(sum(i[key] == g for i in info)),
            }
            for g in groups
        }
    return out


def _pose(info: dict) -> tuple[float, float, float] | None:
    pose = info.get("world_from_target")
    return None if pose is None else (float(pose[0]), float(pose[1]), float(pose[2]))


#: The columns of :func:`write_predictions`' table, in order.
PREDICTION_COLUMNS = (
    "scenario_id",
    "track_id",
    "mode",
    "step",
    "timestamp_s",
    "x_m",
    "y_m",
    "probability",
    "object_class",
    "dt_s",
    "frame",
)


def sample_rows(i: int, info: dict, pred: np.ndarray, prob: np.ndarray, hist: np.ndarray, dt_s: float):
    """Sample ``i``'s rows of the prediction table and of the history table, and its frame.

    Shapes: pred (K, T, 2) and hist (T_h, 2), target frame; prob (K,). Returns (rows of
    :data:`PREDICTION_COLUMNS`, rows ``track_id, timestamp_s, x_m, y_m, object_class``, ``"world"``
    or ``"target"``)."""
    from siptraj.data.sample import rotate

    K, T, _ = pred.shape
    T_h = hist.shape[0]
    sid = str(info.get("scenario_id", ""))
    tid = f"{sid}/{info['track_id']}" if sid and "track_id" in info else str(i)
    pose = _pose(info)
    t0 = float(info.get("timestamp_s", 0.0)) if pose is not None else 0.0
    xy = pred.astype(np.float64)
    h = hist
    frame = "target"
    if pose is not None:  # world = R(yaw) target + p (siptraj.data.sample's frame convention)
        xy = rotate(xy, pose[2]) + np.array(pose[:2])
        h = rotate(h, pose[2]) + np.array(pose[:2])
        frame = "world"
    cls = info["agent_class"]
    rows = [
        [
            sid,
            tid,
            k,
            t,
            f"{t0 + (t + 1) * dt_s:.6f}",
            f"{xy[k, t, 0]:.6f}",
            f"{xy[k, t, 1]:.6f}",
            f"{prob[k]:.6f}",
            cls,
            dt_s,
            frame,
        ]
        for k in range(K)
        for t in range(T)
    ]
    # the history on the frame grid the model saw (frame j at -(T_h - 1 - j) dt)
    hist_rows = [[tid, f"{t0 - (T_h - 1 - j) * dt_s:.6f}", f"{h[j, 0]:.6f}", f"{h[j, 1]:.6f}", cls] for j in range(T_h)]
    return rows, hist_rows, frame


def write_predictions(
    path: str | Path, pred: np.ndarray, prob: np.ndarray, split: Split, dt_s: float, history_path=None
) -> dict:
    """The modes as a long table kinprior reads (``kinprior audit``, ``kinprior project``).

    Columns: :data:`PREDICTION_COLUMNS`, ``scenario_id, track_id, mode, step, timestamp_s, x_m,
    y_m, probability, object_class, dt_s, frame``. ``track_id`` is ``<scenario_id>/<target track
    id>`` where the split records them (the Argoverse 1 import does), else the sample's index;
    ``frame`` is ``world`` where the split records each target's pose (``world_from_target`` = x,
    y, heading in its info; coordinates then in the source's own world frame, timestamps absolute
    from the sample's ``timestamp_s``), else ``target`` (the target frame, time 0 = now). With
    ``history_path`` the targets' observed histories go there as a tracker table (``track_id,
    timestamp_s, x_m, y_m, object_class``, the same ids and frame, on the frame grid the model saw:
    a real tracker's jittered clock, e.g. Argoverse 1's 0.1 s +- 5 %, would not pass kinprior's
    1 % check of a history's spacing), so that ``kinprior audit PRED --history HIST`` judges every
    mode after the history it was predicted from.

    Shapes: pred (S, K, T, 2), prob (S, K). Returns {"frame": ..., "rows": ...}.
    """
    import csv

    S, K, T, _ = pred.shape
    hist = raw_target_history(split)  # (S, T_h, 2) target frame
    frames, hist_rows = [], []
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(list(PREDICTION_COLUMNS))
        for i in range(S):
            rows, h_rows, frame = sample_rows(i, split.info[i], pred[i], prob[i], hist[i], dt_s)
            w.writerows(rows)
            hist_rows += h_rows
            frames.append(frame)
    if history_path is not None:
        with open(history_path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["track_id", "timestamp_s", "x_m", "y_m", "object_class"])
            w.writerows(hist_rows)
    return {"frame": sorted(set(frames)), "rows": S * K * T}
