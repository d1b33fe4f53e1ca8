"""The strict feasibility check: (...) bool, no constraint of the feasible set exceeded anywhere.

The fast path for large batches (the audit's verdict without its per-step report), on the same
definitions (:mod:`kinprior.feasibility.constraints`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from kinprior import kinematics as K
from kinprior.feasibility.constraints import FEASIBLE_SET, FeasibleSet, gate_of
from kinprior.feasibility.inputs import check_trajectory_inputs, resolve_limits
from kinprior.limits import AgentLimits

__all__ = ["is_feasible", "strict_check"]


def is_feasible(
    trajectories_m: Any,
    dt_s: float,
    limits: AgentLimits | str = "vehicle",
    history_m: Any = None,
    dtype: Any = np.float32,
    chunk: int = 2048,
    feasible_set: FeasibleSet = FEASIBLE_SET,
) -> np.ndarray:
    """The strict check alone: (...) bool, no limit exceeded at any step.

    The fast path for large batches: the same definitions as :func:`audit`, without the per-step
    report, in chunks that stay in cache. Positions are taken relative to each trajectory's
    first point (history included) in float64 and then cast to ``dtype``: in float32 that keeps
    ~1e-5 m resolution over a few hundred metres, i.e. ~1e-3 m/s^2 in acceleration. Use
    ``dtype=np.float64`` (or :func:`audit`) for decisions closer to the limits than that.
    """
    lim = resolve_limits(limits)
    p, h = check_trajectory_inputs(trajectories_m, dt_s, history_m)
    batch, T = p.shape[:-2], p.shape[-2]
    flat = p.reshape(-1, T, 2)
    hflat = None
    if h is not None:
        hflat = np.broadcast_to(h, batch + h.shape[-2:]).reshape(-1, h.shape[-2], 2)
    out = np.empty(flat.shape[0], dtype=bool)
    for start in range(0, flat.shape[0], chunk):
        part = flat[start : start + chunk]
        hpart = None if hflat is None else hflat[start : start + chunk]
        origin = (part if hpart is None else hpart)[:, :1, :].astype(np.float64)
        part = (part - origin).astype(dtype)
        if hpart is not None:
            part = np.concatenate([(hpart - origin).astype(dtype), part], axis=1)
        out[start : start + chunk] = strict_check(part, float(dt_s), lim, T, feasible_set)
    return out.reshape(batch)


def strict_check(
    p: np.ndarray, dt_s: float, lim: AgentLimits, n_keep: int, feasible_set: FeasibleSet = FEASIBLE_SET
) -> np.ndarray:
    """(N, T_all, 2) -> (N,) bool: every constraint holds at the last ``n_keep`` entries of its
    order (gated ones where the central speed reaches the gate). Any float dtype."""
    d = K.differences(p[..., 0], p[..., 1], dt_s, n_keep, K.backend_of(p))
    ok = np.ones(p.shape[0], dtype=bool)
    gate = gate_of(d, lim) if feasible_set.has_gate else None
    for c in feasible_set:
        holds = c.holds(c.value(d), lim)
        ok &= ((~gate | holds) if c.gated else holds).all(axis=-1)
    return ok
