"""Projection of trajectories onto the kinematically feasible set, with CasADi + IPOPT.

For a trajectory ``y`` (T, 2) and optional history ``h`` (H, 2) (held fixed), solve::

    min_p  sum_k w_k |p_k - y_k|^2
    s.t.   |v_k| <= v_max,  |a_k| <= a_max,  |j_k| <= j_max   (as |e|^2 / (2 e_max) <= e_max / 2),
           -decel_max <= a_lon,k <= accel_max,  |a_lat,k| <= a_lat_max,
           |kappa_k| <= kappa_max and |omega_k| <= omega_max where the input moves at >= v_min
           (as +-cross(c_k, a_k) <= kappa_max D_k^(3/2) and +-cross(c_k, a_k) |c_k| <= omega_max D_k^(3/2),
           D = |c|^2 + eps^2: the same sets without the division, see kinprior.constraints.feasible_set)

with every quantity built by :func:`kinprior.kinematics.trajectory_kinematics` on CasADi
symbols (the same definitions the audit and the losses use; the audit's curvature
regulariser). The curvature gate is decided from the input and applied through the constraint
bounds, so one solver per (T, H, dt, limits) serves every trajectory; it is built once, cached,
and warm-started from the input. Bounds are tightened by :data:`BOUND_MARGIN` so the result
passes the strict audit.

Two solvers of that one problem:

* ``"ipm"`` (default): :mod:`kinprior.projection.ipm`, a primal-dual interior-point method that works on the
  whole batch at once (the constraints as CasADi stencil functions evaluated over every stencil of
  every trajectory, the banded Newton matrices factorised together). Whatever it does not
  solve, or whose result fails the strict audit, goes on to IPOPT.
* ``"ipopt"``: CasADi ``nlpsol`` + IPOPT per trajectory, the same constraints on the whole
  trajectory's SX symbols, one retry with the adaptive barrier (and, for a hand-off from the
  interior point, a last try from the input).

Feasible inputs are returned unchanged without a solve. A solve that no solver reports as
successful, or whose result still fails the strict audit, is reported as failed (``success``
False, ``status`` says why) and its trajectory is the solver's last iterate, never silently
presented as feasible.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from enum import StrEnum
from functools import lru_cache
from typing import Any

import numpy as np

from kinprior import kinematics as K
from kinprior.constraints.feasible_set import FEASIBLE_SET, FeasibleSet, solver_rows
from kinprior.core.inputs import check_trajectory_inputs
from kinprior.core.limits import AgentLimits, resolve_limits
from kinprior.feasibility.strict import is_feasible

__all__ = ["BOUND_MARGIN", "ProjectionResult", "ProjectionStatus", "project"]

#: Relative tightening of every bound inside the solver.
BOUND_MARGIN = 1e-4

#: Initial barrier parameter of the interior point's restart from its own stalled iterate (see
#: :func:`_ipm_batch`): low, since that iterate is already nearly feasible and nearly optimal.
RESTART_MU = 1e-3

#: Largest batch the interior-point solver takes at once (about 0.3 MB of working arrays per
#: 60-step trajectory); larger inputs are solved batch by batch.
IPM_BATCH = 512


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
    rank = {"norm": 0, "abs": 1, "interval": 1, "turning": 2}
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


def curvature_gate(y: np.ndarray, h: np.ndarray | None, dt_s: float, lim: AgentLimits) -> np.ndarray:
    """(..., n_a) bool: curvature and yaw rate are constrained where the *input* moves at >= v_min
    (acceleration entries of the kinematics module with this history)."""
    return (
        K.speed(K.trajectory_kinematics(y, dt_s, history_m=h).central_velocity_mps) >= lim.min_speed_for_curvature_mps
    )


def _solve(y, h, dt_s, lim, w, variant, x0=None, feasible_set: FeasibleSet = FEASIBLE_SET):
    T = y.shape[0]
    H = 0 if h is None else h.shape[0]
    solver, rows, sizes = ipopt_solver(T, H, float(dt_s), lim, variant, feasible_set)
    lb, ub = _bounds(rows, sizes, curvature_gate(y, h, dt_s, lim))
    from kinprior.projection.ipm import curvature_reference

    R = curvature_reference(K.trajectory_kinematics(y, dt_s, history_m=h).central_velocity_mps, lim)
    p = np.concatenate([y.T.ravel(), h.T.ravel() if H else np.zeros(0), w, R])
    sol = solver(x0=(y if x0 is None else x0).T.ravel(), p=p, lbg=lb, ubg=ub)
    stats = solver.stats()
    out = np.array(sol["x"]).reshape(2, T).T
    status = str(stats.get("return_status", "unknown"))
    iters = int(stats.get("iter_count", -1))
    ok = bool(stats.get("success", False))
    if ok and not bool(is_feasible(out, dt_s, lim, h, dtype=np.float64, feasible_set=feasible_set)):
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


def _worker(args):
    return [project_with_ipopt(*a) for a in args]


def _ipm_batch(
    y: np.ndarray,
    h: np.ndarray | None,
    dt_s: float,
    lim: AgentLimits,
    w: np.ndarray,
    feasible_set: FeasibleSet = FEASIBLE_SET,
):
    """The interior-point solver on one batch: (last iterates (n, T, 2), solved and verified by the
    strict audit (n,), iterations (n,), elastic violations (n,)). A non-finite iterate is replaced
    by the input, so NaN is never handed on or judged.

    What the first run leaves (it stalls: the fraction to the boundary shrinks the steps to 0,
    typically braking to a standstill) is run once more from its last iterate, on a fresh central
    path at ``mu = RESTART_MU``; only what the restart leaves too goes to IPOPT. On the unseen
    families every such trajectory converged on the restart, in 0.1-0.3 s against IPOPT's
    0.4-2.4 s (``docs/feasibility.md``)."""
    from kinprior.projection import ipm

    gate = curvature_gate(y, h, dt_s, lim)

    def run(rows: np.ndarray, x0: np.ndarray | None, options=None):
        hr = None if h is None else h[rows]
        r = ipm.solve(y[rows], hr, dt_s, lim, w, gate[rows], BOUND_MARGIN, options, feasible_set, x0)
        finite = np.isfinite(r.x_m).all(axis=(1, 2))
        r.x_m[~finite] = (y[rows] if x0 is None else x0)[~finite]
        ok = r.converged & finite & is_feasible(r.x_m, dt_s, lim, hr, dtype=np.float64, feasible_set=feasible_set)
        return r, ok

    res, ok = run(np.arange(len(y)), None)
    left = np.flatnonzero(~ok)
    if left.size:
        again, ok2 = run(left, res.x_m[left], ipm.IPMOptions(mu_init=RESTART_MU))
        res.iterations[left] += again.iterations
        took = left[ok2]
        res.x_m[took], res.violation[took], ok[took] = again.x_m[ok2], again.violation[ok2], True
    return res.x_m, ok, res.iterations, res.violation


def _ipm_worker(args):
    return _ipm_batch(*args)


def _project_ipm(
    p: np.ndarray,
    h: np.ndarray | None,
    dt_s: float,
    lim: AgentLimits,
    w: np.ndarray,
    workers: int,
    progress: bool,
    feasible_set: FeasibleSet = FEASIBLE_SET,
):
    """The interior point on batches of at most :data:`IPM_BATCH` (dealt round the workers), then
    IPOPT, started from the interior point's last iterate, for whatever it leaves (dealt round the
    workers too).

    Returns (trajectories, success, status, iterations, time per trajectory, solver names); a
    trajectory's time is the interior-point phase's wall time over the number of trajectories
    in it (with two workers, half of what each process spends per trajectory), plus its own IPOPT
    time where it was handed on."""
    from kinprior.core.progress import progress_bar

    N = len(p)
    n_parts = max(-(-N // IPM_BATCH), min(workers, N))
    parts = np.array_split(np.arange(N), n_parts)
    jobs = [(p[j], None if h is None else h[j], float(dt_s), lim, w, feasible_set) for j in parts]
    n_w = min(workers, len(jobs))
    pool = ProcessPoolExecutor(max_workers=n_w) if n_w > 1 else None
    try:
        t0 = time.perf_counter()
        if pool is not None:
            results = list(progress_bar(pool.map(_ipm_worker, jobs), "projecting (batches)", progress))
        else:
            results = [
                _ipm_batch(*job) for job in progress_bar(jobs, "projecting (batches)", progress and len(jobs) > 1)
            ]
        per = (time.perf_counter() - t0) / max(N, 1)
        out = np.empty_like(p)
        ok = np.zeros(N, bool)
        iters = np.zeros(N, np.int64)
        viol = np.zeros(N)
        for j, (x_j, ok_j, it_j, v_j) in zip(parts, results):
            out[j], ok[j], iters[j], viol[j] = x_j, ok_j, it_j, v_j
        times = np.full(N, per)
        status = [ProjectionStatus.SOLVED if o else ProjectionStatus.FAILED for o in ok]
        message = ["" for _ in ok]
        solver = ["ipm" if o else "ipopt" for o in ok]
        success = ok.copy()
        left = np.flatnonzero(~ok)
        hand = [
            (p[i], None if h is None else h[i], float(dt_s), lim, w, out[i], float(viol[i]), feasible_set) for i in left
        ]
        if pool is not None and len(hand) > 1:
            chunks = [hand[k::n_w] for k in range(n_w)]
            order = [left[k::n_w] for k in range(n_w)]
            pairs = [(i, r) for idx, res in zip(order, pool.map(_worker, chunks)) for i, r in zip(idx, res)]
        else:
            pairs = [(i, project_with_ipopt(*a)) for i, a in zip(left, hand)]
    finally:
        if pool is not None:
            pool.shutdown()
    for i, (traj, o, st, msg, it, el) in pairs:
        out[i], success[i], status[i], message[i] = traj, o, st, msg
        times[i] += el
        iters[i] += it
    return out, success, status, message, iters, times, solver


def project(
    trajectories_m: Any,
    dt_s: float,
    limits: AgentLimits | str = "vehicle",
    history_m: Any = None,
    weights: np.ndarray | None = None,
    workers: int = 1,
    progress: bool = False,
    solver: str = "ipm",
    feasible_set: FeasibleSet = FEASIBLE_SET,
) -> ProjectionResult:
    """Nearest feasible trajectories.

    Args:
        trajectories_m: (N, T, 2) or (T, 2).
        dt_s: step, > 0.
        limits: class limits or a class name.
        history_m: optional (N, H, 2) or (H, 2), held fixed (broadcast to every trajectory).
        weights: optional (T,) positive weights of the squared distance per step.
        workers: processes for the batch (2 uses both cores of a 2-core machine): for ``"ipm"``
            the batches, then the trajectories handed on to IPOPT, are dealt round them.
        progress: progress bar on stderr (per trajectory for ``"ipopt"``, per batch of
            :data:`IPM_BATCH` for ``"ipm"``).
        solver: ``"ipm"`` (batched interior point, IPOPT for what it leaves) or ``"ipopt"``.
        feasible_set: the constraints projected onto
            (:data:`kinprior.constraints.feasible_set.FEASIBLE_SET`).

    Returns:
        A :class:`ProjectionResult` (batch axis first, N = 1 for a single trajectory).
    """
    lim = resolve_limits(limits)
    if solver not in ("ipm", "ipopt"):
        raise ValueError(f"solver must be 'ipm' or 'ipopt', got {solver!r}")
    p, h = check_trajectory_inputs(trajectories_m, dt_s, history_m)
    p = p.astype(np.float64).reshape(-1, p.shape[-2], 2)
    N, T = p.shape[:2]
    if h is not None:
        h = np.broadcast_to(h.astype(np.float64), (N,) + h.shape[-2:])
    w = np.ones(T) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (T,) or not np.all(w > 0):
        raise ValueError(f"weights must be (T,) = ({T},) positive numbers")
    feasible = is_feasible(p, dt_s, lim, h, dtype=np.float64, feasible_set=feasible_set)
    out = p.copy()
    success = feasible.copy()
    status = [ProjectionStatus.FEASIBLE_INPUT if f else ProjectionStatus.FAILED for f in feasible]
    message = ["" for _ in feasible]
    iters = np.zeros(N, dtype=np.int64)
    times = np.zeros(N)
    todo = np.flatnonzero(~feasible)
    names = ["" for _ in range(N)]
    if solver == "ipm" and todo.size:
        hs = None if h is None else np.ascontiguousarray(h[todo])
        traj, ok, st, msg, it, el, sv = _project_ipm(p[todo], hs, dt_s, lim, w, workers, progress, feasible_set)
        out[todo], success[todo], iters[todo], times[todo] = traj, ok, it, el
        for r_i, st_i, msg_i, sv_i in zip(todo, st, msg, sv, strict=True):
            status[r_i], message[r_i], names[r_i] = st_i, msg_i, sv_i
        change = np.linalg.norm(out - p, axis=-1).max(axis=-1)
        return ProjectionResult(out, success, status, iters, change, times, names, message)
    jobs = [(p[i], None if h is None else h[i], float(dt_s), lim, w, None, 0.0, feasible_set) for i in todo]
    if workers > 1 and len(jobs) > 1:
        chunks = [jobs[i::workers] for i in range(workers)]
        order = [todo[i::workers] for i in range(workers)]
        with ProcessPoolExecutor(max_workers=workers) as pool:
            results = list(pool.map(_worker, chunks))
        pairs = [(i, r) for idx, res in zip(order, results) for i, r in zip(idx, res)]
    else:
        from kinprior.core.progress import progress_bar

        pairs = [
            (i, project_with_ipopt(*job)) for i, job in progress_bar(list(zip(todo, jobs)), "projecting", progress)
        ]
    for i, (traj, ok, st, msg, it, el) in pairs:
        out[i], success[i], status[i], message[i], iters[i], times[i] = traj, ok, st, msg, it, el
        names[i] = "ipopt"
    change = np.linalg.norm(out - p, axis=-1).max(axis=-1)
    return ProjectionResult(out, success, status, iters, change, times, names, message)
