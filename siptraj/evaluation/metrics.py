"""Evaluation metrics, exactly as docs/siptraj.md defines them (numpy, per sample, then means).

Project metrics (K modes, probabilities ``p``, ground truth with a validity mask):

* ``ADE_k`` = mean over valid steps of ``|y_k,t - y_t|``; ``FDE_k`` = the error at the last valid step.
* ``mADE5`` = min over the 5 most probable modes of ADE; ``mADE10`` = min over all modes.
* ``mFDE1`` = FDE of the most probable mode; ``mFDE10`` = min over all modes.
* ``MR`` = share of samples with ``mFDE10 > 2.0 m``.

Official variants: :func:`av2_metrics` (K = 6; minADE and minFDE of the FDE-best mode, the
Argoverse convention; MR at FDE > 2 m; brier-minFDE = minFDE + (1 - p_best)^2) and
:func:`nuscenes_metrics` (modes sorted by probability; MinADE_k, MinFDE_k over the top k;
MissRateTopK_2: the best of the top-k modes' *maximum* pointwise error is >= 2 m; computed on
whatever points are given, the devkit uses 2 Hz points).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "av2_metrics",
    "displacement_errors",
    "feasibility_metrics",
    "nuscenes_metrics",
    "prediction_metrics",
    "summarise",
]


def _check(pred: np.ndarray, prob: np.ndarray, gt: np.ndarray, mask: np.ndarray | None):
    pred, prob, gt = np.asarray(pred, np.float64), np.asarray(prob, np.float64), np.asarray(gt, np.float64)
    if pred.ndim != 4 or pred.shape[-1] != 2:
        raise ValueError(f"predictions: expected (B, K, T, 2), got {pred.shape}")
    B, K, T, _ = pred.shape
    if prob.shape != (B, K):
        raise ValueError(f"probabilities: expected {(B, K)}, got {prob.shape}")
    if gt.shape != (B, T, 2):
        raise ValueError(f"ground_truth: expected {(B, T, 2)}, got {gt.shape}")
    mask = np.ones((B, T), bool) if mask is None else np.asarray(mask, bool)
    if mask.shape != (B, T):
        raise ValueError(f"mask: expected {(B, T)}, got {mask.shape}")
    if not mask.any(-1).all():
        raise ValueError("mask: every sample needs at least one valid ground-truth step")
    if not (np.isfinite(pred).all() and np.isfinite(prob).all() and np.isfinite(gt[mask]).all()):
        raise ValueError("predictions, probabilities or ground truth contain NaN or inf")
    return pred, prob, gt, mask


def displacement_errors(pred, gt, mask) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(B, K, T, 2), (B, T, 2), (B, T) -> per-step errors (B, K, T) (0 at missing steps), ADE (B, K)
    over the valid steps, FDE (B, K) at the last valid step."""
    m = mask[:, None, :]
    # a missing step's ground truth may be NaN: its error is set to 0 (not multiplied, NaN x 0 is NaN)
    err = np.where(m, np.linalg.norm(pred - gt[:, None], axis=-1), 0.0)
    ade = err.sum(-1) / m.sum(-1)
    last = mask.shape[1] - 1 - np.argmax(mask[:, ::-1], axis=1)
    fde = np.take_along_axis(err, last[:, None, None].repeat(err.shape[1], 1), axis=-1)[..., 0]
    return err, ade, fde


def prediction_metrics(pred, prob, gt, mask=None, miss_threshold_m: float = 2.0) -> dict[str, np.ndarray]:
    """Per-sample ``mADE5, mADE10, mFDE1, mFDE10, MR`` (MR as 0/1), definitions in the module docstring."""
    pred, prob, gt, mask = _check(pred, prob, gt, mask)
    _, ade, fde = displacement_errors(pred, gt, mask)
    order = np.argsort(-prob, axis=1, kind="stable")
    top5 = order[:, : min(5, prob.shape[1])]
    mfde10 = fde.min(1)
    return {
        "mADE5": np.take_along_axis(ade, top5, 1).min(1),
        "mADE10": ade.min(1),
        "mFDE1": np.take_along_axis(fde, order[:, :1], 1)[:, 0],
        "mFDE10": mfde10,
        "MR": (mfde10 > miss_threshold_m).astype(np.float64),
    }


def av2_metrics(pred, prob, gt, mask=None, k: int = 6, miss_threshold_m: float = 2.0) -> dict[str, np.ndarray]:
    """Per-sample AV2 metrics on the ``k`` most probable modes (probabilities renormalised over them)."""
    pred, prob, gt, mask = _check(pred, prob, gt, mask)
    order = np.argsort(-prob, axis=1, kind="stable")[:, :k]
    pred = np.take_along_axis(pred, order[:, :, None, None], 1)
    prob = np.take_along_axis(prob, order, 1)
    prob = prob / prob.sum(1, keepdims=True)
    _, ade, fde = displacement_errors(pred, gt, mask)
    best = fde.argmin(1)
    rows = np.arange(len(best))
    min_fde = fde[rows, best]
    return {
        "minADE": ade[rows, best],
        "minFDE": min_fde,
        "MR": (min_fde > miss_threshold_m).astype(np.float64),
        "brier_minFDE": min_fde + (1.0 - prob[rows, best]) ** 2,
    }


def nuscenes_metrics(
    pred, prob, gt, mask=None, ks: tuple[int, ...] = (1, 5, 10), miss_threshold_m: float = 2.0
) -> dict[str, np.ndarray]:
    """Per-sample ``MinADE_k``, ``MinFDE_k``, ``MissRateTopK_2_k`` (modes sorted by probability)."""
    pred, prob, gt, mask = _check(pred, prob, gt, mask)
    order = np.argsort(-prob, axis=1, kind="stable")
    pred = np.take_along_axis(pred, order[:, :, None, None], 1)
    err, ade, fde = displacement_errors(pred, gt, mask)
    max_err = np.where(mask[:, None], err, -np.inf).max(-1)
    out = {}
    for k in ks:
        kk = min(k, pred.shape[1])
        out[f"MinADE_{k}"] = ade[:, :kk].min(1)
        out[f"MinFDE_{k}"] = fde[:, :kk].min(1)
        out[f"MissRateTopK_2_{k}"] = (max_err[:, :kk].min(1) >= miss_threshold_m).astype(np.float64)
    return out


def summarise(per_sample: dict[str, np.ndarray]) -> dict[str, float]:
    """Means of per-sample metrics."""
    return {name: float(np.mean(v)) for name, v in per_sample.items()}


def feasibility_metrics(pred, classes: list[str], dt_s: float, history=None) -> dict[str, float]:
    """Share of predicted modes kinprior's audit (strict) calls infeasible, and per limit the
    share of modes exceeding it and the mean excess over the steps that exceed it.

    Args:
        pred: (B, K, T, 2) predicted positions.
        classes: B canonical class names (each sample is judged against its class's limits).
        dt_s: step.
        history: optional (B, H, 2) observed points before the prediction (the target's last ones).
    """
    from kinprior.feasibility.audit import QUANTITIES, audit

    pred = np.asarray(pred, np.float64)
    B, K = pred.shape[:2]
    if len(classes) != B:
        raise ValueError(f"classes: expected {B} names, got {len(classes)}")
    infeasible = np.zeros((B, K), bool)
    exceeded = {q: np.zeros((B, K), bool) for q in QUANTITIES}
    excess_sum = {q: 0.0 for q in QUANTITIES}
    excess_n = {q: 0 for q in QUANTITIES}
    for cls in sorted(set(classes)):
        rows = np.array([i for i, c in enumerate(classes) if c == cls])
        h = None if history is None else np.asarray(history, np.float64)[rows][:, None]
        rep = audit(pred[rows], dt_s, cls, history_m=h)
        infeasible[rows] = ~rep.strictly_feasible
        for q in QUANTITIES:
            ex = rep.excess[q]
            exceeded[q][rows] = (ex > 0).any(-1)
            excess_sum[q] += float(ex[ex > 0].sum())
            excess_n[q] += int((ex > 0).sum())
    out = {"infeasible_rate": float(infeasible.mean())}
    for q in QUANTITIES:
        out[f"infeasible_rate_{q}"] = float(exceeded[q].mean())
        out[f"mean_excess_{q}"] = excess_sum[q] / excess_n[q] if excess_n[q] else 0.0
    return out


def verdict_metrics(
    pred,
    classes: list[str],
    dt_s: float,
    state_prefix: np.ndarray,
    history_prefix: np.ndarray | None = None,
    distance_sample: int = 200,
) -> dict[str, float]:
    """The verdicts of kinprior's audit on predicted modes, as ``siptraj eval --format json``
    reports them for every model.

    * ``infeasible_rate``: strictly infeasible on their own;
    * ``strict_infeasible_rate_after_state`` / ``infeasible_rate_after_state``: after the prefix
      implied by the state the modes start from, strictly / with the calibrated tolerance
      :data:`kinprior.feasibility.audit.AFTER_STATE` (``validation.after_state_verdict``);
    * ``infeasible_rate_after_history``: strictly, after ``history_prefix`` (the last smoothed
      history points), when given;
    * ``projection_distance_median_m`` / ``_p90_m``: of the modes strictly infeasible after the
      state, the largest displacement of their projection onto the feasible set after it (on an
      evenly spaced sample of at most ``distance_sample`` distinct modes, ``projection_distance_n``
      solved, ``projection_distance_failed`` not).

    Args:
        pred: (B, K, T, 2). classes: B class names. state_prefix: (B, 3, 2). history_prefix:
        (B, H, 2) or None.
    """
    from kinprior.feasibility.audit import audit
    from kinprior.feasibility.tolerance import AFTER_STATE
    from kinprior.projection.project import project

    pred = np.asarray(pred, np.float64)
    B, K = pred.shape[:2]
    if len(classes) != B:
        raise ValueError(f"classes: expected {B} names, got {len(classes)}")
    state_prefix = np.asarray(state_prefix, np.float64)
    alone = np.zeros((B, K), bool)
    strict_state = np.zeros((B, K), bool)
    tol_state = np.zeros((B, K), bool)
    after_hist = np.zeros((B, K), bool)
    for cls in sorted(set(classes)):
        rows = np.array([i for i, c in enumerate(classes) if c == cls])
        alone[rows] = ~audit(pred[rows], dt_s, cls).strictly_feasible
        pre = state_prefix[rows][:, None]
        strict_state[rows] = ~audit(pred[rows], dt_s, cls, history_m=pre).strictly_feasible
        bad = np.argwhere(strict_state[rows])
        if len(bad):
            rep = audit(pred[rows][bad[:, 0], bad[:, 1]], dt_s, cls, history_m=pre[bad[:, 0], 0], tolerance=AFTER_STATE)
            tol_state[rows[bad[:, 0]], bad[:, 1]] = ~rep.feasible
        if history_prefix is not None:
            h = np.asarray(history_prefix, np.float64)[rows][:, None]
            after_hist[rows] = ~audit(pred[rows], dt_s, cls, history_m=h).strictly_feasible
    out = {
        "infeasible_rate": float(alone.mean()),
        "strict_infeasible_rate_after_state": float(strict_state.mean()),
        "infeasible_rate_after_state": float(tol_state.mean()),
    }
    if history_prefix is not None:
        out["infeasible_rate_after_history"] = float(after_hist.mean())
    # a mode equal to an earlier mode of its sample (a single-mode baseline's copies) is one mode
    same = np.zeros((B, K), bool)
    for k in range(1, K):
        same[:, k] = (np.abs(pred[:, :k] - pred[:, k : k + 1]).max(axis=(-1, -2)) == 0).any(1)
    bad = np.argwhere(strict_state & ~same)
    dist: list[float] = []
    failed = 0
    if len(bad) and distance_sample > 0:
        pick = bad[np.unique(np.linspace(0, len(bad) - 1, min(distance_sample, len(bad))).astype(int))]
        for cls in sorted({classes[b] for b, _ in pick}):
            sel = np.array([(b, k) for b, k in pick if classes[b] == cls])
            res = project(pred[sel[:, 0], sel[:, 1]], dt_s, cls, state_prefix[sel[:, 0]], workers=1)
            dist += [float(d) for d, ok in zip(res.max_change_m, res.success) if ok]
            failed += int((~res.success).sum())
    out["projection_distance_median_m"] = float(np.median(dist)) if dist else 0.0
    out["projection_distance_p90_m"] = float(np.percentile(dist, 90)) if dist else 0.0
    out["projection_distance_n"] = len(dist)
    out["projection_distance_failed"] = failed
    return out
