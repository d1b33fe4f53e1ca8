"""Projection of trajectories onto the kinematically feasible set, with CasADi + IPOPT.

For a trajectory ``y`` (T, 2) and optional history ``h`` (H, 2) (held fixed), solve::

    min_p  sum_k w_k |p_k - y_k|^2
    s.t.   |v_k| <= v_max,  |a_k| <= a_max,  |j_k| <= j_max   (as |e|^2 / (2 e_max) <= e_max / 2),
           -decel_max <= a_lon,k <= accel_max,  |a_lat,k| <= a_lat_max,
           |kappa_k| <= kappa_max and |omega_k| <= omega_max where the input moves at >= v_min
           (as +-cross(c_k, a_k) <= kappa_max D_k^(3/2) and +-cross(c_k, a_k) |c_k| <= omega_max D_k^(3/2),
           D = |c|^2 + eps^2: the same sets without the division, see kinprior.feasibility.ipm.turning_bounds)

with every quantity built by :func:`kinprior.kinematics.trajectory_kinematics` on CasADi
symbols (the same definitions the audit and the losses use; the audit's curvature
regulariser). The curvature gate is decided from the input and applied through the constraint
bounds, so one solver per (T, H, dt, limits) serves every trajectory; it is built once, cached,
and warm-started from the input. Bounds are tightened by :data:`BOUND_MARGIN` so the result
passes the strict audit.

Two solvers of that one problem:

* ``"ipm"`` (default): :mod:`kinprior.feasibility.ipm`, a primal-dual interior-point method that works on the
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
from functools import lru_cache
from typing import Any

import numpy as np

from kinprior import kinematics as K
from kinprior.feasibility.audit import AUDIT_CURVATURE_EPS_MPS, check_trajectory_inputs, is_feasible, resolve_limits
from kinprior.limits import AgentLimits

__all__ = ["BOUND_MARGIN", "ProjectionResult", "project"]

#: Relative tightening of every bound inside the solver.
BOUND_MARGIN = 1e-4

#: Largest batch the interior-point solver takes at once (about 0.3 MB of working arrays per
#: 60-step trajectory); larger inputs are solved batch by batch.
IPM_BATCH = 512

@dataclass
class ProjectionResult:
    """Attributes:
        trajectories_m: (N, T, 2) projected (inputs unchanged where already feasible).
        success: (N,) bool: feasible input, or solved and verified by the strict audit.
        status: N strings: ``feasible_input``, ``solved``, ``solved_on_retry`` (an IPOPT
            retry succeeded), ``infeasible: ...`` (the interior point and IPOPT both found no
            feasible trajectory, e.g. behind a history that no continuation can follow within
            the limits), or the solver's / audit's failure of every try.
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
    status: list[str]
    iterations: np.ndarray
    max_change_m: np.ndarray
    solve_time_s: np.ndarray
    solver: list[str] = field(default_factory=list)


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
def _solver(T: int, H: int, dt_s: float, lim: AgentLimits, variant: str = "monotone"):
    import casadi as ca

    P = ca.SX.sym("p", T, 2)
    Y = ca.SX.sym("y", T, 2)
    Hs = ca.SX.sym("h", H, 2) if H else None
    W = ca.SX.sym("w", T)
    # history as a symbol: trajectory_kinematics wants numpy history for CasADi, so prepend here
    full = ca.vertcat(Hs, P) if H else P
    k = K.trajectory_kinematics(full, dt_s, curvature_eps_mps=AUDIT_CURVATURE_EPS_MPS)
    n_keep = T

    def tail(e):
        return e[e.shape[0] - n_keep:, :] if e.shape[0] > n_keep else e

    v, a, j = tail(k.velocity_mps), tail(k.acceleration_mps2), tail(k.jerk_mps3)
    lon = tail(k.longitudinal_acceleration_mps2)
    lat = tail(k.lateral_acceleration_mps2)
    # curvature and yaw rate without the division by D^(3/2), as the interior point has them
    from kinprior.feasibility.ipm import turning_bounds

    c = tail(k.central_velocity_mps)
    Rs = ca.SX.sym("R", int(c.shape[0]))  # the input's D^(3/2), a parameter
    turns = turning_bounds(c, a, Rs, lim, 1.0 - BOUND_MARGIN)
    sq = lambda e: e[:, 0] ** 2 + e[:, 1] ** 2  # noqa: E731  squared magnitude of rows
    def scaled_sq(e, limit):  # |e|^2 / (2 limit): smooth, gradient e / limit ~ a unit vector at the bound
        return sq(e) / (2.0 * (limit if math.isfinite(limit) else 1.0))

    g = ca.vertcat(scaled_sq(v, lim.max_speed_mps), scaled_sq(a, lim.max_total_acceleration_mps2),
                   scaled_sq(j, lim.max_jerk_mps3), lon, lat, *turns)
    obj = ca.sum1(W * sq(P - Y))
    params = ca.vertcat(ca.vec(Y), ca.vec(Hs) if H else ca.DM.zeros(0, 1), W, Rs)
    nlp = {"x": ca.vec(P), "p": params, "f": obj, "g": g}
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 300,
            "ipopt.tol": 1e-8, "ipopt.acceptable_tol": 1e-6, **_VARIANTS[variant]}
    solver = ca.nlpsol("project", "ipopt", nlp, opts)
    sizes = [int(v.shape[0]), int(a.shape[0]), int(j.shape[0]), int(lon.shape[0]), int(lat.shape[0])] + [int(c.shape[0])] * 4
    return solver, sizes


def _bounds(lim: AgentLimits, sizes: list[int], gate: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    m = 1.0 - BOUND_MARGIN
    inf = math.inf
    nv, na, nj, nlon, nlat, nk = sizes[:6]
    def sq_bound(limit):  # the bound of scaled_sq in _solver
        return (limit * m) ** 2 / (2.0 * limit) if math.isfinite(limit) else inf

    lb = np.concatenate([np.full(nv + na + nj, -inf),
                         np.full(nlon, -lim.max_longitudinal_deceleration_mps2 * m),
                         np.full(nlat, -lim.max_lateral_acceleration_mps2 * m),
                         np.full(4 * nk, -inf)])
    ub = np.concatenate([np.full(nv, sq_bound(lim.max_speed_mps)), np.full(na, sq_bound(lim.max_total_acceleration_mps2)),
                         np.full(nj, sq_bound(lim.max_jerk_mps3)),
                         np.full(nlon, lim.max_longitudinal_acceleration_mps2 * m),
                         np.full(nlat, lim.max_lateral_acceleration_mps2 * m),
                         *[np.where(gate, 0.0, inf) if math.isfinite(lim.max_curvature_1pm) else np.full(nk, inf)] * 2,
                         *[np.where(gate, 0.0, inf) if math.isfinite(lim.max_yaw_rate_radps) else np.full(nk, inf)] * 2])
    return lb, ub


def curvature_gate(y: np.ndarray, h: np.ndarray | None, dt_s: float, lim: AgentLimits) -> np.ndarray:
    """(..., n_a) bool: curvature and yaw rate are constrained where the *input* moves at >= v_min
    (acceleration entries of the kinematics module with this history)."""
    return K.speed(K.trajectory_kinematics(y, dt_s, history_m=h).central_velocity_mps) >= lim.min_speed_for_curvature_mps


def _solve(y, h, dt_s, lim, w, variant, x0=None):
    T = y.shape[0]
    H = 0 if h is None else h.shape[0]
    solver, sizes = _solver(T, H, float(dt_s), lim, variant)
    lb, ub = _bounds(lim, sizes, curvature_gate(y, h, dt_s, lim))
    from kinprior.feasibility.ipm import curvature_reference

    R = curvature_reference(K.trajectory_kinematics(y, dt_s, history_m=h).central_velocity_mps, lim)
    p = np.concatenate([y.T.ravel(), h.T.ravel() if H else np.zeros(0), w, R])
    sol = solver(x0=(y if x0 is None else x0).T.ravel(), p=p, lbg=lb, ubg=ub)
    stats = solver.stats()
    out = np.array(sol["x"]).reshape(2, T).T
    status = str(stats.get("return_status", "unknown"))
    iters = int(stats.get("iter_count", -1))
    ok = bool(stats.get("success", False))
    if ok and not bool(is_feasible(out, dt_s, lim, h, dtype=np.float64)):
        ok, status = False, "audit_failed_after_solve"
    return out, ok, status, iters


def project_with_ipopt(y: np.ndarray, h: np.ndarray | None, dt_s: float, lim: AgentLimits, w: np.ndarray,
                 x0: np.ndarray | None = None, violation: float = 0.0):
    """One solve started from ``x0`` (by default the input); if IPOPT fails or the audit rejects
    its result, a retry from the same start with the adaptive barrier strategy (a different path
    often escapes where the first stalled); where ``x0`` was given (the interior point's last
    iterate), a last try from the input. On the bench's hand-offs, retrying from the interior
    point's iterate solved more, in less time, than retrying from the input.

    ``violation``: the interior point's elastic violation. At :data:`LIKELY_INFEASIBLE` or more
    the input is tried first, and if IPOPT also finds the problem infeasible the trajectory is
    reported so (status ``infeasible: ...``) without the other tries."""
    t0 = time.perf_counter()
    tries = [("monotone", x0), ("adaptive", x0)] + ([("monotone", None)] if x0 is not None else [])
    likely = x0 is not None and violation >= LIKELY_INFEASIBLE
    if likely:
        tries = [("monotone", None), ("monotone", x0), ("adaptive", x0)]
    iters, statuses = 0, []
    for k, (variant, start) in enumerate(tries):
        out_k, ok, status, it = _solve(y, h, dt_s, lim, w, variant, start)
        iters += it
        statuses.append(status)
        if k == 0 or ok:
            out = out_k
        if ok:
            status = "solved" if k == 0 else "solved_on_retry"
            break
        if likely and k == 0 and status == "Infeasible_Problem_Detected":
            status = (f"infeasible: the interior point's elastic slack stayed at {violation:.1f} (scaled "
                      f"constraint units), and IPOPT from the input: {status}")
            break
    else:
        status = "; retry: ".join(statuses)
    return out, ok, status, iters, time.perf_counter() - t0


def _worker(args):
    return [project_with_ipopt(*a) for a in args]


def _ipm_batch(y: np.ndarray, h: np.ndarray | None, dt_s: float, lim: AgentLimits, w: np.ndarray):
    """The interior-point solver on one batch: (last iterates (n, T, 2), solved and verified by the
    strict audit (n,), iterations (n,), elastic violations (n,)). A non-finite iterate is replaced
    by the input, so NaN is never handed on or judged."""
    from kinprior.feasibility import ipm

    res = ipm.solve(y, h, dt_s, lim, w, curvature_gate(y, h, dt_s, lim), BOUND_MARGIN)
    finite = np.isfinite(res.x_m).all(axis=(1, 2))
    res.x_m[~finite] = y[~finite]
    ok = res.converged & finite & is_feasible(res.x_m, dt_s, lim, h, dtype=np.float64)
    return res.x_m, ok, res.iterations, res.violation


def _ipm_worker(args):
    return _ipm_batch(*args)


def _project_ipm(p: np.ndarray, h: np.ndarray | None, dt_s: float, lim: AgentLimits, w: np.ndarray, workers: int,
                 progress: bool):
    """The interior point on batches of at most :data:`IPM_BATCH` (dealt round the workers), then
    IPOPT, started from the interior point's last iterate, for whatever it leaves (dealt round the
    workers too).

    Returns (trajectories, success, status, iterations, time per trajectory, solver names); a
    trajectory's time is the interior-point phase's wall time over the number of trajectories
    in it (with two workers, half of what each process spends per trajectory), plus its own IPOPT
    time where it was handed on."""
    from kinprior.progress import progress_bar

    N = len(p)
    n_parts = max(-(-N // IPM_BATCH), min(workers, N))
    parts = np.array_split(np.arange(N), n_parts)
    jobs = [(p[j], None if h is None else h[j], float(dt_s), lim, w) for j in parts]
    n_w = min(workers, len(jobs))
    pool = ProcessPoolExecutor(max_workers=n_w) if n_w > 1 else None
    try:
        t0 = time.perf_counter()
        if pool is not None:
            results = list(progress_bar(pool.map(_ipm_worker, jobs), "projecting (batches)", progress))
        else:
            results = [_ipm_batch(*job) for job in progress_bar(jobs, "projecting (batches)", progress and len(jobs) > 1)]
        per = (time.perf_counter() - t0) / max(N, 1)
        out = np.empty_like(p)
        ok = np.zeros(N, bool)
        iters = np.zeros(N, np.int64)
        viol = np.zeros(N)
        for j, (x_j, ok_j, it_j, v_j) in zip(parts, results):
            out[j], ok[j], iters[j], viol[j] = x_j, ok_j, it_j, v_j
        times = np.full(N, per)
        status = ["solved" if o else "" for o in ok]
        solver = ["ipm" if o else "ipopt" for o in ok]
        success = ok.copy()
        left = np.flatnonzero(~ok)
        hand = [(p[i], None if h is None else h[i], float(dt_s), lim, w, out[i], float(viol[i])) for i in left]
        if pool is not None and len(hand) > 1:
            chunks = [hand[k::n_w] for k in range(n_w)]
            order = [left[k::n_w] for k in range(n_w)]
            pairs = [(i, r) for idx, res in zip(order, pool.map(_worker, chunks)) for i, r in zip(idx, res)]
        else:
            pairs = [(i, project_with_ipopt(*a)) for i, a in zip(left, hand)]
    finally:
        if pool is not None:
            pool.shutdown()
    for i, (traj, o, st, it, el) in pairs:
        out[i], success[i], status[i] = traj, o, st
        times[i] += el
        iters[i] += it
    return out, success, status, iters, times, solver


def project(
    trajectories_m: Any,
    dt_s: float,
    limits: AgentLimits | str = "vehicle",
    history_m: Any = None,
    weights: np.ndarray | None = None,
    workers: int = 1,
    progress: bool = False,
    solver: str = "ipm",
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
    feasible = is_feasible(p, dt_s, lim, h, dtype=np.float64)
    out = p.copy()
    success = feasible.copy()
    status = ["feasible_input" if f else "" for f in feasible]
    iters = np.zeros(N, dtype=np.int64)
    times = np.zeros(N)
    todo = np.flatnonzero(~feasible)
    names = ["" for _ in range(N)]
    if solver == "ipm" and todo.size:
        hs = None if h is None else np.ascontiguousarray(h[todo])
        traj, ok, st, it, el, sv = _project_ipm(p[todo], hs, dt_s, lim, w, workers, progress)
        out[todo], success[todo], iters[todo], times[todo] = traj, ok, it, el
        for r_i, st_i, sv_i in zip(todo, st, sv):
            status[r_i], names[r_i] = st_i, sv_i
        change = np.linalg.norm(out - p, axis=-1).max(axis=-1)
        return ProjectionResult(out, success, status, iters, change, times, names)
    jobs = [(p[i], None if h is None else h[i], float(dt_s), lim, w) for i in todo]
    if workers > 1 and len(jobs) > 1:
        chunks = [jobs[i::workers] for i in range(workers)]
        order = [todo[i::workers] for i in range(workers)]
        with ProcessPoolExecutor(max_workers=workers) as pool:
            results = list(pool.map(_worker, chunks))
        pairs = [(i, r) for idx, res in zip(order, results) for i, r in zip(idx, res)]
    else:
        from kinprior.progress import progress_bar

        pairs = [(i, project_with_ipopt(*job)) for i, job in progress_bar(list(zip(todo, jobs)), "projecting", progress)]
    for i, (traj, ok, st, it, el) in pairs:
        out[i], success[i], status[i], iters[i], times[i] = traj, ok, st, it, el
        names[i] = "ipopt"
    change = np.linalg.norm(out - p, axis=-1).max(axis=-1)
    return ProjectionResult(out, success, status, iters, change, times, names)
