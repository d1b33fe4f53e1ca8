"""The IPOPT path of the projection: CasADi ``nlpsol`` + IPOPT per trajectory, the feasible set's
rows (:func:`kinprior.constraints.rows.solver_rows`, IPOPT scaling) on the whole trajectory's SX
symbols, one retry with the adaptive barrier (and, for a hand-off from the interior point, a
last try from the input). Each success is verified by the strict check.
"""

from __future__ import annotations

import math
import time
from functools import lru_cache

import numpy as np

from kinprior import kinematics as K
from kinprior.constraints import FEASIBLE_SET, ConstraintKind, FeasibleSet, solver_rows, strict_verdict
from kinprior.core.limits import AgentLimits
from kinprior.projection.bounds import BOUND_MARGIN, curvature_gate
from kinprior.projection.result import ProjectionStatus
from kinprior.projection.stencil import curvature_reference

__all__ = ["LIKELY_INFEASIBLE", "ipopt_solver", "ipopt_worker", "project_with_ipopt"]

#: Elastic violation (the constraints' scaled units) above which the interior point's result
#: marks a trajectory as likely infeasible; IPOPT, from the input, must confirm it. On the bench's
#: feasible hand-offs the interior point leaves at most 1, on the demo's infeasible junctions
#: (predictions behind a measured history) at least 12.
LIKELY_INFEASIBLE = 3.0


#: IPOPT settings of the first solve and of the retry after a failed or unverified one.
_VARIANTS = {
    "monotone": {"ipopt.mu_strategy": "monotone"},
    "adaptive": {"ipopt.mu_strategy": "adaptive", "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-2},
}


@lru_cache(maxsize=32)
def ipopt_solver(
    T: int, H: int, dt_s: float, lim: AgentLimits, variant: str = "monotone", feasible_set: FeasibleSet = FEASIBLE_SET
):
    """The CasADi IPOPT solver of one problem shape (cached), on the whole trajectory's symbols:
    the feasible set's rows (IPOPT scaling), the history and the input's ``D^(3/2)`` (the turning
    rows' scale) as parameters. Returns the solver and the rows (for their bounds)."""
    import casadi as ca

    P = ca.SX.sym("p", T, 2)
    Y = ca.SX.sym("y", T, 2)
    Hs = ca.SX.sym("h", H, 2) if H else None
    W = ca.SX.sym("w", T)
    full = ca.vertcat(Hs, P) if H else P
    xp = K.backend_of(full)
    px, py = xp.components(full)
    d = K.differences(px, py, dt_s, T, xp)  # the entries that touch a predicted point
    Rs = ca.SX.sym("R", int(d.cx.shape[0]))  # the input's D^(3/2), a parameter
    rows = solver_rows(d, Rs, lim, BOUND_MARGIN, "ipopt", feasible_set)
    # norms, then the signed accelerations, then the turning rows: the order IPOPT's linear
    # algebra has always seen (row order changes its pivoting, so its path on hard cases)
    rank = {ConstraintKind.NORM: 0, ConstraintKind.ABS: 1, ConstraintKind.INTERVAL: 1, ConstraintKind.TURNING: 2}
    rows.sort(key=lambda r: rank[feasible_set[r.constraint].kind])
    g = ca.vertcat(*[r.expr for r in rows])
    obj = ca.sum1(W * ((P - Y)[:, 0] ** 2 + (P - Y)[:, 1] ** 2))
    params = ca.vertcat(ca.vec(Y), ca.vec(Hs) if H else ca.DM.zeros(0, 1), W, Rs)
    nlp = {"x": ca.vec(P), "p": params, "f": obj, "g": g}
    opts = {
        "ipopt.print_level": 0,
        "print_time": False,
        "ipopt.sb": "yes",
        "ipopt.max_iter": 300,
        "ipopt.tol": 1e-8,
        "ipopt.acceptable_tol": 1e-6,
        **_VARIANTS[variant],
    }
    solver = ca.nlpsol("project", "ipopt", nlp, opts)
    sizes = [int(r.expr.shape[0]) for r in rows]
    return solver, [(r.lower, r.upper, r.gated) for r in rows], sizes


def _bounds(rows: list[tuple[float, float, bool]], sizes: list[int], gate: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row bounds, each row's entries in one block; gated rows unbounded where the gate is off."""
    lb, ub = [], []
    for (lo, hi, gated), n in zip(rows, sizes):
        if gated:
            lb.append(np.where(gate, lo, -math.inf))
            ub.append(np.where(gate, hi, math.inf))
        else:
            lb.append(np.full(n, lo))
            ub.append(np.full(n, hi))
    return np.concatenate(lb), np.concatenate(ub)


def _solve(y, h, dt_s, lim, w, variant, x0=None, feasible_set: FeasibleSet = FEASIBLE_SET):
    """One IPOPT solve of one trajectory: (trajectory, verified success, status, iterations)."""
    T = y.shape[0]
    H = 0 if h is None else h.shape[0]
    solver, rows, sizes = ipopt_solver(T, H, float(dt_s), lim, variant, feasible_set)
    lb, ub = _bounds(rows, sizes, curvature_gate(y, h, dt_s, lim))
    R = curvature_reference(K.trajectory_kinematics(y, dt_s, history_m=h).central_velocity_mps, lim)
    p = np.concatenate([y.T.ravel(), h.T.ravel() if H else np.zeros(0), w, R])
    sol = solver(x0=(y if x0 is None else x0).T.ravel(), p=p, lbg=lb, ubg=ub)
    stats = solver.stats()
    out = np.array(sol["x"]).reshape(2, T).T
    status = str(stats.get("return_status", "unknown"))
    iters = int(stats.get("iter_count", -1))
    ok = bool(stats.get("success", False))
    if ok and not bool(strict_verdict(out, h, dt_s, lim, np.float64, feasible_set=feasible_set, scan=True)):
        ok, status = False, "audit_failed_after_solve"
    return out, ok, status, iters


def project_with_ipopt(
    y: np.ndarray,
    h: np.ndarray | None,
    dt_s: float,
    lim: AgentLimits,
    w: np.ndarray,
    x0: np.ndarray | None = None,
    violation: float = 0.0,
    feasible_set: FeasibleSet = FEASIBLE_SET,
):
    """One solve started from ``x0`` (by default the input); if IPOPT fails or the audit rejects
    its result, a retry from the same start with the adaptive barrier strategy (a different path
    often escapes where the first stalled); where ``x0`` was given (the interior point's last
    iterate), a last try from the input. On the bench's hand-offs, retrying from the interior
    point's iterate solved more, in less time, than retrying from the input.

    ``violation``: the interior point's elastic violation. At :data:`LIKELY_INFEASIBLE` or more
    the input is tried first, and if IPOPT also finds the problem infeasible the trajectory is
    reported so (:attr:`ProjectionStatus.INFEASIBLE`) without the other tries.

    Returns (trajectory, success, status, message, iterations, seconds)."""
    t0 = time.perf_counter()
    tries = [("monotone", x0), ("adaptive", x0)] + ([("monotone", None)] if x0 is not None else [])
    likely = x0 is not None and violation >= LIKELY_INFEASIBLE
    if likely:
        tries = [("monotone", None), ("monotone", x0), ("adaptive", x0)]
    iters, statuses = 0, []
    message = ""
    for k, (variant, start) in enumerate(tries):
        out_k, ok, ipopt_status, it = _solve(y, h, dt_s, lim, w, variant, start, feasible_set)
        iters += it
        statuses.append(ipopt_status)
        if k == 0 or ok:
            out = out_k
        if ok:
            status = ProjectionStatus.SOLVED if k == 0 else ProjectionStatus.SOLVED_ON_RETRY
            message = "; ".join(statuses) if k else ""
            break
        if likely and k == 0 and ipopt_status == "Infeasible_Problem_Detected":
            status = ProjectionStatus.INFEASIBLE
            message = (
                f"the interior point's elastic slack stayed at {violation:.1f} (scaled constraint units), "
                f"and IPOPT from the input: {ipopt_status}"
            )
            break
    else:
        status, message = ProjectionStatus.FAILED, "; retry: ".join(statuses)
    return out, ok, status, message, iters, time.perf_counter() - t0


def ipopt_worker(args):
    """:func:`project_with_ipopt` on each argument tuple of ``args`` (one process's share)."""
    return [project_with_ipopt(*a) for a in args]
