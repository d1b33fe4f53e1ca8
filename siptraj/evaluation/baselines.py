"""History-only baselines and the per-model headline metrics of ``siptraj eval --format json``.

Notation: S samples, K modes, T_h history steps, T_f future steps; everything in the target frame.

* :func:`constant_velocity_mean` (``constant_velocity``): the Argoverse baselines' constant velocity,
  the whole-history mean velocity of the target's *raw* observed positions,
  ``v = (p_{T_h-1} - p_0) / (T_h - 1)`` per step, rolled out from the last raw position
  ``y_k = p_{T_h-1} + k v`` (k = 1..T_f). One mode with probability 1.
* :func:`constant_velocity_kinprior` (``constant_velocity_kinprior``): kinprior's smoothed velocity
  at the current step held, ``y_k = k dt v_now`` (the target frame's origin is the smoothed
  current position). One mode with probability 1.
* :class:`NearestNeighbour` (``nearest_neighbour``): the Argoverse "NN" baseline without map: the
  K = 6 training targets whose target-frame smoothed histories (T_h x 2, flattened) are nearest in
  Euclidean distance ``d``; their futures are the modes, probabilities ``p_k ~ 1 / (d_k + 0.1 m)``
  normalised (the nearest is the most probable).

A single-mode baseline fills the other K - 1 modes with copies at probability 0, so top-1 is the
mode and brier-minFDE = minFDE.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from siptraj.config import SIPTrajConfig
from siptraj.data.dataset import Split, load_split
from siptraj.evaluation.evaluate import raw_target_history, smoothed_ground_truth, state_prefix_of
from siptraj.evaluation.metrics import av2_metrics, prediction_metrics, summarise, verdict_metrics

__all__ = [
    "HEADLINE_KEYS",
    "NearestNeighbour",
    "constant_velocity_kinprior",
    "constant_velocity_mean",
    "evaluate_with_baselines",
    "headline_metrics",
    "raw_target_history",
    "write_nn_bank",
]

HEADLINE_KEYS = ("minADE1", "minFDE1", "minADE6", "minFDE6", "MR6", "brier_minFDE6", "infeasible_rate")


def _single_mode(traj: np.ndarray, n_modes: int) -> tuple[np.ndarray, np.ndarray]:
    prob = np.zeros((len(traj), n_modes))
    prob[:, 0] = 1.0
    return np.repeat(traj[:, None], n_modes, 1), prob


def constant_velocity_mean(split: Split, n_modes: int, future_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """(S, K, T_f, 2), (S, K): the Argoverse constant-velocity baseline (module docstring)."""
    p = raw_target_history(split)  # (S, T_h, 2)
    v_step = (p[:, -1] - p[:, 0]) / (p.shape[1] - 1)  # m per step
    k = np.arange(1, future_steps + 1)[None, :, None]
    return _single_mode(p[:, -1:, :] + k * v_step[:, None], n_modes)


def constant_velocity_kinprior(
    split: Split, n_modes: int, dt_s: float, future_steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """(S, K, T_f, 2), (S, K): kinprior's smoothed current velocity held, ``y_k = k dt_s v``."""
    v = np.asarray(split.arrays["agent_vel"])[:, 0].astype(np.float64)  # (S, 2) m/s, target frame
    k = np.arange(1, future_steps + 1)[None, :, None]
    return _single_mode(k * dt_s * v[:, None], n_modes)


class NearestNeighbour:
    """K nearest training histories -> their futures (module docstring).

    Args:
        histories_m: (S_b, T_h, 2) target-frame smoothed target histories of the bank.
        futures_m: (S_b, T_f, 2) their futures.
    """

    def __init__(self, histories_m: np.ndarray, futures_m: np.ndarray) -> None:
        from scipy.spatial import cKDTree

        self.histories_m = np.asarray(histories_m, np.float64)
        self.futures_m = np.asarray(futures_m, np.float64)
        if self.histories_m.ndim != 3 or self.futures_m.ndim != 3 or len(self.histories_m) != len(self.futures_m):
            raise ValueError(
                f"nearest-neighbour bank: expected (S, T_h, 2) and (S, T_f, 2), got "
                f"{self.histories_m.shape} and {self.futures_m.shape}"
            )
        self.tree = cKDTree(self.histories_m.reshape(len(self.histories_m), -1))

    @classmethod
    def from_split(cls, split: Split) -> "NearestNeighbour":
        """The bank of a (training) split: its targets' histories (N, T_h, 2) and futures (N, T_f, 2)."""
        return cls(np.asarray(split.arrays["agent_hist"])[:, 0, :, :2], np.asarray(split.arrays["fut"]))

    @classmethod
    def load(cls, path: str | Path) -> "NearestNeighbour":
        """The bank saved with the model (``nearest_neighbour.npz``)."""
        with np.load(path) as z:
            return cls(z["histories_m"], z["futures_m"])

    def predict(self, histories_m: np.ndarray, k: int = 6) -> tuple[np.ndarray, np.ndarray]:
        """(S, T_h, 2) -> (S, k, T_f, 2) futures of the k nearest, (S, k) probabilities."""
        h = np.asarray(histories_m, np.float64)
        if h.shape[1:] != self.histories_m.shape[1:]:
            raise ValueError(f"histories: expected (S, {self.histories_m.shape[1]}, 2), got {h.shape}")
        d, idx = self.tree.query(h.reshape(len(h), -1), k=k)
        d, idx = d.reshape(len(h), k), idx.reshape(len(h), k)
        w = 1.0 / (d + 0.1)
        return self.futures_m[idx], w / w.sum(1, keepdims=True)


def write_nn_bank(split: Split, path: str | Path) -> Path:
    """Save a training split's target histories and futures for :class:`NearestNeighbour` (.npz)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez(
        tmp,
        histories_m=np.asarray(split.arrays["agent_hist"])[:, 0, :, :2].astype(np.float32),
        futures_m=np.asarray(split.arrays["fut"]).astype(np.float32),
    )
    tmp.replace(path)
    return path


def headline_metrics(
    pred: np.ndarray, prob: np.ndarray, split: Split, dt_s: float, rows=None, state=None, distance_sample: int = 200
) -> dict:
    """The keys of :data:`HEADLINE_KEYS` plus the paper's five metrics, the verdicts of
    :func:`siptraj.evaluation.metrics.verdict_metrics` (strict alone, after the state, after the smoothed
    history; the projection distance of the modes that fail after the state), ``n`` and a per-city
    breakdown (``by_city``, when the info has ``city``). ``state``: (S, 3, 2) the prefix of the
    state the modes start from (default: the target's smoothed state,
    :func:`siptraj.evaluation.evaluate.state_prefix_of`).

    minADE_k / minFDE_k: the k most probable modes, the FDE-best of them (the Argoverse convention:
    its ADE is minADE); MR6: that mode's FDE > 2 m; brier_minFDE6 = minFDE6 + (1 - p_best)^2 with the
    probabilities renormalised over the 6 (see :func:`siptraj.evaluation.metrics.av2_metrics`).
    """
    rows = np.arange(len(split)) if rows is None else np.asarray(rows)
    gt = np.asarray(split.arrays["fut"])[rows].astype(np.float64)
    mask = np.asarray(split.arrays["fut_mask"])[rows]
    pred, prob = np.asarray(pred, np.float64), np.asarray(prob, np.float64)
    k1 = av2_metrics(pred, prob, gt, mask, k=1)
    k6 = av2_metrics(pred, prob, gt, mask, k=6)
    per = {
        "minADE1": k1["minADE"],
        "minFDE1": k1["minFDE"],
        "minADE6": k6["minADE"],
        "minFDE6": k6["minFDE"],
        "MR6": k6["MR"],
        "brier_minFDE6": k6["brier_minFDE"],
        **prediction_metrics(pred, prob, gt, mask),
    }
    out = summarise(per)
    # the standard error over scenarios of each headline figure (std / sqrt(n))
    for k in HEADLINE_KEYS:
        if k in per and len(per[k]) > 1:
            out[f"{k}_se"] = float(np.std(per[k], ddof=1) / np.sqrt(len(per[k])))
    info = [split.info[i] for i in rows]
    classes = [i["agent_class"] for i in info]
    hist = np.asarray(split.arrays["agent_hist"])[rows, 0, -3:, :2]
    if state is None:
        state = state_prefix_of(split, rows, dt_s)
    out.update(verdict_metrics(pred, classes, dt_s, state, hist, distance_sample))
    out["n"] = len(rows)
    if info and all("city" in i for i in info):
        out["by_city"] = {}
        for city in sorted({i["city"] for i in info}):
            sel = np.array([i["city"] == city for i in info])
            out["by_city"][city] = {
                **{k: float(np.mean(per[k][sel])) for k in HEADLINE_KEYS if k in per},
                "n": int(sel.sum()),
            }
    return out


def evaluate_with_baselines(
    pred: np.ndarray,
    prob: np.ndarray,
    split: Split,
    cfg: SIPTrajConfig,
    model_dir: str | Path | None = None,
    data_dir: str | Path | None = None,
    nn_bank: str | Path | None = None,
) -> dict:
    """``{model: headline_metrics}`` for ``siptraj`` (``pred``, ``prob``) and the three baselines.

    The nearest-neighbour bank: ``nn_bank``, else ``model_dir/nearest_neighbour.npz`` (written by
    ``siptraj train``), else the ``train`` split of ``data_dir``; without any, it is left out.
    """
    dt_s, future_steps = cfg.data.dt_s, cfg.data.future_steps
    K = max(6, pred.shape[1])
    out = {"siptraj": headline_metrics(pred, prob, split, dt_s)}
    # the smoothed ground truth, judged after its own smoothed state: what the verdict says of
    # real motion (validation.after_state_verdict calibrates it on this)
    gt_future, gt_state = smoothed_ground_truth(split, dt_s)
    out["ground_truth_smoothed"] = headline_metrics(*_single_mode(gt_future, K), split, dt_s, state=gt_state)
    out["constant_velocity"] = headline_metrics(*constant_velocity_mean(split, K, future_steps), split, dt_s)
    out["constant_velocity_kinprior"] = headline_metrics(
        *constant_velocity_kinprior(split, K, dt_s, future_steps), split, dt_s
    )
    nn = None
    if nn_bank is not None:
        nn = NearestNeighbour.load(nn_bank)
    elif model_dir is not None and (Path(model_dir) / "nearest_neighbour.npz").exists():
        nn = NearestNeighbour.load(Path(model_dir) / "nearest_neighbour.npz")
    elif data_dir is not None and (Path(data_dir) / "train" / "manifest.json").exists():
        nn = NearestNeighbour.from_split(load_split(data_dir, "train", cfg.data))
    if nn is not None:
        p, q = nn.predict(np.asarray(split.arrays["agent_hist"])[:, 0, :, :2], k=6)
        out["nearest_neighbour"] = headline_metrics(p, q, split, dt_s)
    return out
