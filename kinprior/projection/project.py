"""Projection of trajectories onto the kinematically feasible set: :func:`project`.

For a trajectory ``y`` (T, 2) and optional history ``h`` (H, 2) (held fixed), solve::

    min_p  sum_k w_k |p_k - y_k|^2
    s.t.   |v_k| <= v_max,  |a_k| <= a_max,  |j_k| <= j_max   (as |e|^2 / (2 e_max) <= e_max / 2),
           -decel_max <= a_lon,k <= accel_max,  |a_lat,k| <= a_lat_max,
           |kappa_k| <= kappa_max and |omega_k| <= omega_max where the input moves at >= v_min
           (as +-cross(c_k, a_k) <= kappa_max D_k^(3/2) and +-cross(c_k, a_k) |c_k| <= omega_max D_k^(3/2),
           D = |c|^2 + eps^2: the same sets without the division, see kinprior.constraints.rows)

with every quantity built by :func:`kinprior.kinematics.trajectory_kinematics` on CasADi
symbols (the same definitions the audit and the losses use; the audit's curvature
regulariser). The curvature gate is decided from the input and applied through the constraint
bounds, so one solver per (T, H, dt, limits) serves every trajectory; it is built once, cached,
and warm-started from the input. Bounds are tightened by
:data:`kinprior.projection.bounds.BOUND_MARGIN` so the result
passes the strict audit.

Two solvers of that one problem:

* ``"ipm"`` (default): :func:`kinprior.projection.loop.solve`, a primal-dual interior-point method that
  works on the whole batch at once (the constraints as CasADi stencil functions evaluated over every stencil of
  every trajectory, the banded Newton matrices factorised together). Whatever it does not
  solve, or whose result fails the strict audit, goes on to IPOPT.
* ``"ipopt"``: :mod:`kinprior.projection.ipopt`, CasADi ``nlpsol`` + IPOPT per trajectory, the same
  constraints on the whole trajectory's SX symbols, one retry with the adaptive barrier (and, for a hand-off from the
  interior point, a last try from the input).

Feasible inputs are returned unchanged without a solve. A solve that no solver reports as
successful, or whose result still fails the strict audit, is reported as failed (``success``
False, ``status`` says why) and its trajectory is the solver's last iterate, never silently
presented as feasible.

:func:`project` validates its inputs and runs :func:`project_validated`, which the audit's
position tolerance calls directly on the arrays it has validated.
"""

from __future__ import annotations

import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from kinprior.constraints import FEASIBLE_SET, FeasibleSet, strict_verdict
from kinprior.core.inputs import check_trajectory_inputs
from kinprior.core.limits import AgentLimits, resolve_limits
from kinprior.projection import loop
from kinprior.projection.bounds import BOUND_MARGIN, curvature_gate
from kinprior.projection.ipopt import ipopt_worker, project_with_ipopt
from kinprior.projection.options import IPMOptions
from kinprior.projection.result import ProjectionResult, ProjectionStatus

__all__ = ["IPM_BATCH", "RESTART_MU", "project", "project_validated"]

#: Initial barrier parameter of the interior point's restart from its own stalled iterate (see
#: :func:`_ipm_batch`): low, since that iterate is already nearly feasible and nearly optimal.
RESTART_MU = 1e-3


#: Largest batch the interior-point solver takes at once (about 0.3 MB of working arrays per
#: 60-step trajectory); larger inputs are solved batch by batch.
IPM_BATCH = 512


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
    gate = curvature_gate(y, h, dt_s, lim)

    def run(rows: np.ndarray, x0: np.ndarray | None, options=None):
        hr = None if h is None else h[rows]
        r = loop.solve(y[rows], hr, dt_s, lim, w, gate[rows], BOUND_MARGIN, options, feasible_set, x0)
        finite = np.isfinite(r.x_m).all(axis=(1, 2))
        r.x_m[~finite] = (y[rows] if x0 is None else x0)[~finite]
        verified = strict_verdict(r.x_m, hr, dt_s, lim, np.float64, feasible_set=feasible_set, scan=True)
        ok = r.converged & finite & verified
        return r, ok

    res, ok = run(np.arange(len(y)), None)
    left = np.flatnonzero(~ok)
    if left.size:
        again, ok2 = run(left, res.x_m[left], IPMOptions(mu_init=RESTART_MU))
        res.iterations[left] += again.iterations
        took = left[ok2]
        res.x_m[took], res.violation[took], ok[took] = again.x_m[ok2], again.violation[ok2], True
    return res.x_m, ok, res.iterations, res.violation


def _ipm_worker(args):
    """:func:`_ipm_batch` on one argument tuple (a worker process's batch)."""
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
            pairs = [(i, r) for idx, res in zip(order, pool.map(ipopt_worker, chunks)) for i, r in zip(idx, res)]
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
            (:data:`kinprior.constraints.FEASIBLE_SET`).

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
    return project_validated(p, h, dt_s, lim, w, workers, progress, solver, feasible_set)


def project_validated(
    p: np.ndarray,
    h: np.ndarray | None,
    dt_s: float,
    lim: AgentLimits,
    w: np.ndarray,
    workers: int = 1,
    progress: bool = False,
    solver: str = "ipm",
    feasible_set: FeasibleSet = FEASIBLE_SET,
) -> ProjectionResult:
    """:func:`project` on inputs it has validated (nothing is checked again).

    Args:
        p: (N, T, 2) float64 positions, finite and within range; h: (N, H, 2) float64 or None.
        dt_s: step, > 0; lim: the class limits; w: (T,) positive weights.
        workers, progress, solver ("ipm" or "ipopt"), feasible_set: as :func:`project`.
    """
    N = p.shape[0]
    feasible = strict_verdict(p, h, dt_s, lim, np.float64, feasible_set=feasible_set)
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
            results = list(pool.map(ipopt_worker, chunks))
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
