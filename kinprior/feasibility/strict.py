"""The strict feasibility check: (...) bool, no constraint of the feasible set exceeded anywhere.

The fast path for large batches (the audit's verdict without its per-step report), on the same
definitions (:mod:`kinprior.constraints`): :func:`is_feasible` validates its inputs and runs
:func:`kinprior.constraints.verdict.strict_verdict`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from kinprior.constraints import FEASIBLE_SET, FeasibleSet
from kinprior.constraints.verdict import strict_verdict
from kinprior.core.inputs import check_trajectory_inputs
from kinprior.core.limits import AgentLimits, resolve_limits

__all__ = ["is_feasible"]


def is_feasible(
    trajectories_m: Any,
    dt_s: float,
    limits: AgentLimits | str = "vehicle",
    history_m: Any = None,
    dtype: Any = np.float32,
    chunk: int = 512,
    feasible_set: FeasibleSet = FEASIBLE_SET,
) -> np.ndarray:
    """The strict check alone: (...) bool, no limit exceeded at any step.

    The fast path for large batches: the same definitions as :func:`audit`, without the per-step
    report, in chunks that stay in cache (see :func:`kinprior.constraints.verdict.strict_check`
    for the layout; each chunk's values are checked while in cache). Positions are taken relative
    to each trajectory's first point (history included) in float64 and then cast to ``dtype``: in
    float32 that keeps ~1e-5 m resolution over a few hundred metres, i.e. ~1e-3 m/s^2 in
    acceleration. Use ``dtype=np.float64`` (or :func:`audit`) for decisions closer to the limits
    than that.
    """
    lim = resolve_limits(limits)
    p, h = check_trajectory_inputs(trajectories_m, dt_s, history_m, scan=False)
    return strict_verdict(p, h, dt_s, lim, dtype, chunk, feasible_set, scan=True)
