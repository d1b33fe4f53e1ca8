"""What a projection returns: :class:`ProjectionResult`, and per trajectory how it ended,
:class:`ProjectionStatus`."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

__all__ = ["ProjectionResult", "ProjectionStatus"]


class ProjectionStatus(StrEnum):
    """How one trajectory's projection ended (a ``str``: compares equal to its value).

    * ``FEASIBLE_INPUT``: the input passed the strict check; returned unchanged, no solve.
    * ``SOLVED``: the first solver's result passed the strict check.
    * ``SOLVED_ON_RETRY``: an IPOPT retry (adaptive barrier, or from the input) succeeded.
    * ``INFEASIBLE``: the interior point and IPOPT both found no feasible trajectory (e.g. behind
      a history that no continuation can follow within the limits).
    * ``FAILED``: every try failed or was rejected by the strict check; the message says how.
    """

    FEASIBLE_INPUT = "feasible_input"
    SOLVED = "solved"
    SOLVED_ON_RETRY = "solved_on_retry"
    INFEASIBLE = "infeasible"
    FAILED = "failed"


@dataclass
class ProjectionResult:
    """Attributes:
    trajectories_m: (N, T, 2) projected (inputs unchanged where already feasible).
    success: (N,) bool: feasible input, or solved and verified by the strict audit.
    status: N :class:`ProjectionStatus`.
    message: N strings: the detail behind the status (IPOPT's return status of each try,
        ``audit_failed_after_solve``, the interior point's elastic violation); ``""`` where
        there is nothing to add.
    iterations: (N,) solver iterations, the interior point's plus IPOPT's where handed on (0 for
        feasible inputs).
    max_change_m: (N,) max over steps of ``|p_k - y_k|``.
    solve_time_s: (N,) wall time per trajectory; for the batched interior-point solver the
        wall time of its phase (all batches, on all workers) divided by the number of
        trajectories in it, plus the IPOPT time of a trajectory handed on.
    solver: N strings: ``""`` (feasible input), ``"ipm"``, or ``"ipopt"`` (the solver whose
        result is returned).
    """

    trajectories_m: np.ndarray
    success: np.ndarray
    status: list[ProjectionStatus]
    iterations: np.ndarray
    max_change_m: np.ndarray
    solve_time_s: np.ndarray
    solver: list[str] = field(default_factory=list)
    message: list[str] = field(default_factory=list)
