"""The strict verdict on validated arrays: (...) bool, no constraint of the feasible set exceeded
anywhere (:func:`strict_verdict`), fast, on the layout of :func:`strict_check`.

The public entry point, which validates its inputs first, is :func:`kinprior.feasibility.strict.is_feasible`;
the projection calls :func:`strict_verdict` on arrays it has already validated (or produced).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from kinprior import kinematics as K
from kinprior.constraints.constraint import FeasibleSet
from kinprior.constraints.feasible_set import FEASIBLE_SET, gate_speed_mps
from kinprior.core.inputs import check_extent
from kinprior.core.limits import AgentLimits

__all__ = ["PAD", "strict_check", "strict_verdict"]


def strict_verdict(
    p: np.ndarray,
    h: np.ndarray | None,
    dt_s: float,
    lim: AgentLimits,
    dtype: Any = np.float32,
    chunk: int = 512,
    feasible_set: FeasibleSet = FEASIBLE_SET,
    scan: bool = False,
) -> np.ndarray:
    """(..., T, 2) positions and a (..., H, 2) history (or None) -> (...) bool, no limit exceeded.

    The arrays are taken as :func:`kinprior.core.inputs.check_trajectory_inputs` returns them
    (shapes, ``dt_s`` and the history checked); ``scan`` checks each chunk's values too
    (:func:`kinprior.core.inputs.check_extent`, while the chunk is in cache), for trajectories
    whose values were not checked. Chunks of ``chunk`` trajectories are laid end to end
    (:func:`strict_check`); positions are taken relative to each trajectory's first point (history
    included) in float64 and then cast to ``dtype``.
    """
    batch, T = p.shape[:-2], p.shape[-2]
    flat = p.reshape(-1, T, 2)
    H = 0 if h is None else h.shape[-2]
    hflat = None
    if h is not None:
        hflat = np.broadcast_to(h, batch + h.shape[-2:]).reshape(-1, H, 2)
    out = np.empty(flat.shape[0], dtype=bool)
    for start in range(0, flat.shape[0], chunk):
        part = flat[start : start + chunk]
        if scan:
            check_extent(part, "trajectories")  # NaN, inf, absurd coordinates: while in cache
        n = part.shape[0]
        hpart = None if hflat is None else hflat[start : start + chunk]
        # (2, n, T_all) views of one (2, n T_all + PAD) buffer: x and y series end to end
        origin = (part if hpart is None else hpart)[:, :1, :].transpose(2, 0, 1)
        series = np.empty((2, n * (H + T) + PAD), dtype=dtype)
        rows = series[:, : n * (H + T)].reshape(2, n, H + T)
        if hpart is not None:
            np.subtract(hpart.transpose(2, 0, 1), origin, out=rows[:, :, :H], casting="same_kind")
        np.subtract(part.transpose(2, 0, 1), origin, out=rows[:, :, H:], casting="same_kind")
        series[:, n * (H + T) :] = 0.0
        out[start : start + chunk] = strict_check(series, n, float(dt_s), lim, T, feasible_set)
    return out.reshape(batch)


#: Points appended after the last trajectory of a chunk so that every difference order keeps at
#: least ``n * T_all`` entries (jerk, the third, loses three).
PAD = 3


def strict_check(
    series: np.ndarray,
    n: int,
    dt_s: float,
    lim: AgentLimits,
    n_keep: int,
    feasible_set: FeasibleSet = FEASIBLE_SET,
) -> np.ndarray:
    """(2, n T_all + PAD) -> (n,) bool: every constraint holds at the last ``n_keep`` entries of
    its order (gated ones where the central speed reaches the gate).

    ``series`` holds the x (row 0) and y (row 1) coordinates of ``n`` trajectories of ``T_all``
    points end to end (then :data:`PAD` points of any finite value). The differences run over the
    whole series at once, one long contiguous pass per operation instead of ``n`` short rows
    (several times faster in numpy); entry ``i`` of trajectory ``k`` is at ``k T_all + i`` for
    every order, and the entries that straddle two trajectories (``i > T_all - 1 - order``) are
    dropped when the verdicts are gathered per row.
    Each constraint is judged in per-step units, in its division-free form
    (:meth:`Constraint.strict_holds`).
    """
    L = series.shape[1] - PAD
    T_all = L // n
    with np.errstate(over="ignore", invalid="ignore"):  # the straddling entries may overflow; dropped
        d = K.differences(series[0], series[1], 1.0, L + PAD, K.backend_of(series))  # per step
        by_order: dict[int, np.ndarray] = {}
        gated: np.ndarray | None = None
        for c in feasible_set:
            holds = c.strict_holds(d, lim, dt_s, feasible_set)
            if holds is None:
                continue
            if c.gated:  # gathered, the gate applied once below
                gated = holds if gated is None else gated & holds
                continue
            holds = holds[:L]
            by_order[c.order] = holds if c.order not in by_order else by_order[c.order] & holds
        if gated is not None:
            v_gate = gate_speed_mps(lim) * dt_s  # |c| per step
            gated = (gated | (d.central_speed_sq < v_gate * v_gate))[:L]
            by_order[2] = gated if 2 not in by_order else by_order[2] & gated
    ok = np.ones(n, dtype=bool)
    for order, holds in by_order.items():
        # the few entries that fail (most trajectories pass): their row, and their index in it
        bad = np.flatnonzero(~holds)
        row, col = np.divmod(bad, T_all)
        last = T_all - order  # entries 0 .. T_all - order - 1 lie inside one trajectory
        first = max(last - n_keep, 0)
        ok[row[(col >= first) & (col < last)]] = False
    return ok
