"""Evaluation on a split: every metric of the network issue, breakdowns, feasibility, projection."""

from __future__ import annotations

import numpy as np
import torch

from siptraj.dataset import Split
from siptraj.metrics import av2_metrics, feasibility_metrics, nuscenes_metrics, prediction_metrics, summarise
from siptraj.model import SIPTraj

__all__ = [
    "constant_velocity",
    "evaluate_predictions",
    "ground_truth_feasibility",
    "predict",
    "smoothed_history_prefix",
]


def smoothed_history_prefix(split: Split, rows, dt_s: float) -> np.ndarray:
    """(n, 3, 2) the target's last three smoothed history points, the prefix the "after the
    smoothed history" rates judge the modes after: where one of those steps is unobserved (its
    stored point is padding, not a position), the three points implied by the current position,
    smoothed velocity and acceleration, ``p - v dt - (v - a dt) dt, p - v dt, p`` (the start the
    ``bounded_rollout`` head's :class:`siptraj.modules.decoder.ControlIntegrator` uses)."""
    h = np.asarray(split.arrays["agent_hist"])[rows, 0]
    ok = np.asarray(split.arrays["agent_mask"])[rows, 0, -3:].all(-1)
    p = np.asarray(split.arrays["agent_pos"])[rows, 0]
    v = np.asarray(split.arrays["agent_vel"])[rows, 0]
    a = h[:, -1, 4:6]
    implied = np.stack([p - v * dt_s - (v - a * dt_s) * dt_s, p - v * dt_s, p], 1)
    return np.where(ok[:, None, None], h[:, -3:, :2], implied)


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


@torch.inference_mode()
def predict(model: SIPTraj, split: Split, batch_size: int = 64, rows: np.ndarray | None = None):
    """(S, K, T_f, 2) trajectories and (S, K) probabilities, target frame."""
    model.eval()
    rows = np.arange(len(split)) if rows is None else np.asarray(rows)
    preds, probs = [], []
    for i in range(0, len(rows), batch_size):
        out = model(split.batch(rows[i : i + batch_size]))
        preds.append(out.trajectories.numpy())
        probs.append(out.probabilities.numpy())
    return np.concatenate(preds), np.concatenate(probs)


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
