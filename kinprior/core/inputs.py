"""Validation of trajectory inputs (shared by the audit, the strict check, the projection, the
losses and the rollout): shapes, a positive step, finite coordinates within range."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from kinprior.core.errors import KinpriorInputError

__all__ = ["MAX_COORDINATE_M", "check_extent", "check_trajectory_inputs"]

#: Largest coordinate accepted (the readers' bound too): beyond it, third differences over 0.1 s
#: steps would overflow float64 long before any physics is judged.
MAX_COORDINATE_M = 1e9


def check_extent(a: np.ndarray, field: str) -> None:
    """Raise :class:`KinpriorInputError` naming ``field`` if ``a`` holds a NaN or an inf, or a
    coordinate beyond :data:`MAX_COORDINATE_M`. One pass each for ``max`` and ``min`` (they
    propagate NaN and reach +-inf), no temporary the size of ``a``."""
    if a.size == 0:
        return
    hi, lo = float(a.max()), float(a.min())
    if not (math.isfinite(hi) and math.isfinite(lo)):
        what = "trajectories contain" if field == "trajectories" else f"{field} contains"
        hint = "; mask or drop those steps first" if field == "trajectories" else ""
        raise KinpriorInputError(f"{what} NaN or inf{hint}", field)
    if max(hi, -lo) > MAX_COORDINATE_M:
        what = "trajectories have" if field == "trajectories" else f"{field} has"
        hint = " (their differences would overflow); expected positions in metres" if field == "trajectories" else ""
        raise KinpriorInputError(f"{what} coordinates beyond {MAX_COORDINATE_M:g} m{hint}", field)


def check_trajectory_inputs(
    trajectories_m: Any, dt_s: float, history_m: Any, scan: bool = True
) -> tuple[np.ndarray, np.ndarray | None]:
    """Validate (..., T, 2) trajectories, a positive ``dt_s`` and an optional (..., H, 2) history;
    return them as float arrays or raise :class:`KinpriorInputError` naming the field.

    ``scan=False`` leaves the trajectories' values to the caller (:func:`check_extent` on each
    chunk it reads, while the chunk is in cache); shapes, dtype and the history are checked."""
    p = np.asarray(trajectories_m)
    if p.dtype.kind not in "fiu":
        raise KinpriorInputError(f"trajectories must be numeric, got dtype {p.dtype}", "trajectories")
    if p.ndim < 2 or p.shape[-1] != 2:
        raise KinpriorInputError(f"trajectories must have shape (..., T, 2), got {p.shape}", "trajectories")
    if not isinstance(dt_s, (int, float)) or isinstance(dt_s, bool) or not (dt_s > 0 and math.isfinite(dt_s)):
        raise KinpriorInputError(f"dt_s must be a finite number > 0 s, got {dt_s!r}", "dt_s")
    if scan:
        check_extent(p, "trajectories")
    h = None
    if history_m is not None:
        h = np.asarray(history_m, dtype=np.float64)
        if h.ndim < 2 or h.shape[-1] != 2:
            raise KinpriorInputError(f"history must have shape (..., H, 2), got {h.shape}", "history")
        check_extent(h, "history")
        try:
            np.broadcast_shapes(h.shape[:-2], p.shape[:-2])
        except ValueError:
            raise KinpriorInputError(
                f"history batch shape {h.shape[:-2]} does not broadcast to {p.shape[:-2]}", "history"
            ) from None
    n_all = p.shape[-2] + (0 if h is None else h.shape[-2])
    if n_all < 4:
        raise KinpriorInputError(
            f"need at least 4 points (history included) to judge jerk, got {n_all}", "trajectories"
        )
    return p, h
