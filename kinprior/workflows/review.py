"""Audit and project a :class:`~kinprior.io.predictions.PredictionSet`: what ``kinprior audit``
and ``kinprior project`` do, as pure functions (tracks themselves: :mod:`kinprior.workflows.track_review`).

History: when tracks are given, each prediction whose ``track_id`` matches a track gets the
last :data:`HISTORY_POINTS` smoothed positions of that track as its history prefix (so a jump
from the present into step 0 is judged), and that track's class; the others are judged alone
with the default class. A history whose spacing does not match the prediction's ``dt`` (1 %) is
not used, and the trajectory is flagged ``history_dt_mismatch``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from kinprior.core.limits import canonical_class
from kinprior.core.tracks import Track
from kinprior.feasibility.audit import QUANTITIES, audit
from kinprior.feasibility.tolerance import STRICT, TolerancePolicy
from kinprior.io.predictions import PredictionSet
from kinprior.workflows.tolerances import check_finite_report, tolerance_name, tolerance_policy

__all__ = [
    "HISTORY_POINTS",
    "ReviewResult",
    "audit_predictions",
    "project_predictions",
]

HISTORY_POINTS = 3


@dataclass
class ReviewResult:
    """Per trajectory (M rows) of a prediction set."""

    feasible: np.ndarray
    worst: list[dict]
    object_class: list[str]
    history: list[np.ndarray | None]
    flags: list[list[str]] = field(default_factory=list)
    reports: list = field(default_factory=list)  # (indices, AuditReport) per group
    summary: dict = field(default_factory=dict)


def _histories(preds: PredictionSet, tracks: Sequence[Track] | None, default_class: str):
    M = len(preds.track_id)
    classes = [canonical_class(default_class)] * M
    hist: list[np.ndarray | None] = [None] * M
    flags: list[list[str]] = [[] for _ in range(M)]
    if not tracks:
        return classes, hist, flags
    from kinprior.smoothing.kalman import smooth_tracks

    usable = [t for t in tracks if t.num_observed >= 1]
    smoothed = {st.track_id: st for st in smooth_tracks(usable)}
    for m, tid in enumerate(preds.track_id):
        st = smoothed.get(tid)
        if st is None:
            flags[m].append("no_history")
            continue
        classes[m] = st.object_class
        rows = np.flatnonzero(st.observed)[-HISTORY_POINTS:]
        if rows.size < HISTORY_POINTS:
            flags[m].append("history_too_short")
            continue
        spacing = np.diff(st.timestamps_s[rows])
        if np.any(np.abs(spacing - preds.dt_s) > 0.01 * preds.dt_s):
            flags[m].append("history_dt_mismatch")
            continue
        hist[m] = st.position_m[rows]
    return classes, hist, flags


def class_groups(classes: list[str], hist: list[np.ndarray | None]):
    """Yield ``(class, indices (n,), histories (n, H, 2) or None)``: the trajectories of one class
    with a history, or of one class without, in order of first appearance (one batched call each)."""
    groups: dict[tuple[str, bool], list[int]] = {}
    for m in range(len(classes)):
        groups.setdefault((classes[m], hist[m] is not None), []).append(m)
    for (cls, has_hist), idx in groups.items():
        yield cls, np.array(idx), (np.stack([hist[m] for m in idx]) if has_hist else None)


def audit_predictions(
    preds: PredictionSet,
    tracks: Sequence[Track] | None = None,
    default_class: str = "vehicle",
    tolerance: str | TolerancePolicy = STRICT,
) -> ReviewResult:
    """Audit every trajectory, grouped by class and by whether it has a history, with the
    tolerance policy (a :class:`TolerancePolicy` or ``"strict"`` / ``"measured"``)."""
    policy = tolerance_policy(tolerance)
    classes, hist, flags = _histories(preds, tracks, default_class)
    M = len(preds.track_id)
    feasible = np.zeros(M, dtype=bool)
    worst: list[dict] = [{}] * M
    reports = []
    for cls, idx_arr, h in class_groups(classes, hist):
        idx = idx_arr.tolist()
        rep = audit(preds.trajectories_m[idx_arr], preds.dt_s, cls, history_m=h, tolerance=policy)
        check_finite_report(rep, "predictions")
        reports.append((idx_arr, rep))
        for j, m in enumerate(idx):
            feasible[m] = bool(rep.feasible[j])
            worst[m] = {
                "quantity": QUANTITIES[int(rep.worst_quantity[j])],
                "step": int(rep.worst_step[j]),
                "value": float(rep.worst_value[j]),
                "limit": float(rep.worst_limit[j]),
            }
    per_q = {q: 0 for q in QUANTITIES}
    per_limit: dict[str, int] = {}
    for _, rep in reports:
        for q in QUANTITIES:
            per_q[q] += int(rep.violated(q).sum())
        for v in rep.violations():
            per_limit[v["limit"]] = per_limit.get(v["limit"], 0) + 1
    summary = {
        "trajectories": M,
        "infeasible": int((~feasible).sum()),
        "infeasible_rate": float((~feasible).mean()) if M else 0.0,
        "strictly_infeasible": int(sum(int((~rep.strictly_feasible).sum()) for _, rep in reports)),
        "violations_by_quantity": per_q,
        # trajectories exceeding each AgentLimits field (a braking excess counts under the deceleration)
        "violations_by_limit": dict(sorted(per_limit.items())),
        "dt_s": preds.dt_s,
        "tolerance": tolerance_name(policy),
    }
    return ReviewResult(feasible, worst, classes, hist, flags, reports, summary)


def project_predictions(
    preds: PredictionSet,
    tracks: Sequence[Track] | None = None,
    default_class: str = "vehicle",
    workers: int = 1,
    progress: bool = False,
):
    """Project every trajectory (history held fixed); returns (trajectories (M, T, 2), the
    per-trajectory columns success / status / message / iterations / max_change_m / object_class)."""
    from kinprior.projection.project import project

    classes, hist, flags = _histories(preds, tracks, default_class)
    M = len(preds.track_id)
    out = preds.trajectories_m.copy()
    cols = {
        "success": np.zeros(M, dtype=bool),
        "status": np.empty(M, dtype=object),
        "message": np.empty(M, dtype=object),
        "iterations": np.zeros(M, dtype=np.int64),
        "max_change_m": np.zeros(M),
    }
    for cls, idx_arr, h in class_groups(classes, hist):
        r = project(preds.trajectories_m[idx_arr], preds.dt_s, cls, history_m=h, workers=workers, progress=progress)
        out[idx_arr] = r.trajectories_m
        cols["success"][idx_arr] = r.success
        cols["status"][idx_arr] = np.array([str(st) for st in r.status], dtype=object)
        cols["message"][idx_arr] = np.array(r.message, dtype=object)
        cols["iterations"][idx_arr] = r.iterations
        cols["max_change_m"][idx_arr] = r.max_change_m
    cols["object_class"] = np.array(classes, dtype=object)
    return out, cols
