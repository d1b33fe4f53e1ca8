"""Batched primal-dual interior-point solver of the projection problem (the fast path): the loop.

The problem of :mod:`kinprior.projection.project`, for a batch of N trajectories at once, each
constraint a function of one 4-point stencil (:mod:`kinprior.projection.stencil`), the Newton
matrices banded and factorised together (:mod:`kinprior.projection.band`), the iterate an elastic
l1-penalty barrier method (:mod:`kinprior.projection.iterate`, the formulation and its Newton step
written out there), tuned by :class:`kinprior.projection.options.IPMOptions`.

* converged when the scaled dual, complementarity and primal errors are below ``tol``, or below
  ``acceptable_tol`` when no step is accepted any more (IPOPT's "acceptable" level); a
  trajectory that accepts no step three times in a row is left unconverged (its state would no
  longer change);
* finished trajectories are retired from the batch (their rows dropped from the iterate); the
  others go on.

What it returns is checked by the caller with the strict audit; anything unconverged or rejected
goes to IPOPT, started from the last iterate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinprior.constraints import FEASIBLE_SET, FeasibleSet
from kinprior.core.limits import AgentLimits
from kinprior.projection.band import BandLayout, history_kept
from kinprior.projection.iterate import (
    Problem,
    Residuals,
    Slots,
    State,
    Step,
    line_search,
    newton_step,
    raise_penalty,
    residuals,
    start,
    take_step,
    update_barrier,
)
from kinprior.projection.options import IPMOptions
from kinprior.projection.stencil import build_stencil

__all__ = ["IPMResult", "solve"]


@dataclass
class IPMResult:
    """Attributes (batch axis first):
    x_m: (N, T, 2) last iterate.
    converged: (N,) bool.
    iterations: (N,) int.
    violation: (N,) the largest elastic variable at the last iterate, in the constraints'
        scaled units (roughly 1: a bound exceeded by its own size; 0 where converged). A trajectory
        left with a violation of several units after the penalty's 100 iterations is most
        likely infeasible, e.g. behind a fixed history no continuation can follow.
    """

    x_m: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    violation: np.ndarray


def solve(
    y_m: np.ndarray,
    h_m: np.ndarray | None,
    dt_s: float,
    lim: AgentLimits,
    w: np.ndarray,
    gate: np.ndarray,
    margin: float,
    options: IPMOptions | None = None,
    feasible_set: FeasibleSet = FEASIBLE_SET,
    x0_m: np.ndarray | None = None,
) -> IPMResult:
    """Project a batch.

    The loop, per iteration, on the trajectories still running::

        res = residuals(...)           # values, gradients, Newton blocks; optimality errors
        done / stuck / hopeless        # converged; penalty optimum infeasible; 3 rejected steps
        raise_penalty(...)             # rho x 10 where stuck
        retire done | hopeless         # their iterate is the result; the others go on
        update_barrier(...)            # mu
        step = newton_step(...)        # band Cholesky with inertia correction
        alpha = line_search(...)       # filter / Armijo backtracking
        take_step(...)                 # move, keep the duals near the central path

    Args:
        y_m: (N, T, 2) inputs.
        h_m: (N, H, 2) fixed history or None.
        dt_s, lim: step and limits.
        w: (T,) objective weights.
        gate: (N, K_a) bool, curvature / yaw-rate constraints on (acceleration indices of the
            kinematics module with this history).
        margin: relative tightening of every bound.
        options: :class:`IPMOptions` (defaults when None).
        feasible_set: the constraints (:data:`kinprior.constraints.FEASIBLE_SET`).
        x0_m: (N, T, 2) the primal start (None: the input); slacks, elastics and multipliers
            start as at the input (:func:`kinprior.projection.iterate.start`), so a restart from a
            stalled iterate begins on a fresh central path.
    """
    o = options or IPMOptions()
    P, x = _setup(y_m, h_m, dt_s, lim, w, gate, margin, o, feasible_set, x0_m)
    N = y_m.shape[0]
    out = IPMResult(x.x.copy(), np.zeros(N, bool), np.zeros(N, np.int64), np.zeros(N))

    for it in range(o.max_iter):
        res = residuals(P, x)
        # converged; or stalled (last step rejected) at IPOPT's "acceptable" level
        done = ((res.err <= o.tol) | ((x.n_stalled > 0) & (res.err <= o.acceptable_tol))) & (res.e_elastic <= o.tol)
        stuck = (res.err <= o.tol) & (res.e_elastic > o.tol)  # an optimum of the penalty problem that is not feasible
        if stuck.any():
            raise_penalty(x, res, stuck)
        # no step accepted 3 times in a row: the state no longer changes, so nothing will; leave it
        # unconverged (for IPOPT) instead of holding the batch
        hopeless = x.n_stalled >= 3
        last = it == o.max_iter - 1
        if done.any() or hopeless.any() or last:
            fin = np.ones(x.x.shape[0], bool) if last else (done | hopeless)
            _retire(out, x, res, fin, done, it)
            if fin.all():
                break
            x.keep(~fin)
            res.keep(~fin)
        update_barrier(P, x, res)
        step = newton_step(P, x, res)
        alpha, alpha_d, D = line_search(P, x, res, step)
        take_step(x, step, alpha, alpha_d)
        out.iterations[x.idx] = it + 1
        if o.verbose:
            _print_iteration(it, x, res, step, alpha, alpha_d, D, w)
    return out


def _setup(
    y_m: np.ndarray,
    h_m: np.ndarray | None,
    dt_s: float,
    lim: AgentLimits,
    w: np.ndarray,
    gate: np.ndarray,
    margin: float,
    o: IPMOptions,
    feasible_set: FeasibleSet,
    x0_m: np.ndarray | None,
) -> tuple[Problem, State]:
    """The problem one :func:`solve` holds fixed, and the elastic start (arguments checked)."""
    N, T = y_m.shape[:2]
    H = 0 if h_m is None else h_m.shape[1]
    st = build_stencil(float(dt_s), lim, float(margin), feasible_set)
    L = BandLayout(T, H, st.order)
    k_acc = np.flatnonzero(BandLayout(T, H, np.array([1])).exists[:, 0])  # stencils that own an acceleration entry
    if gate.shape != (N, k_acc.size):
        raise ValueError(f"gate must be (N, {k_acc.size}), got {gate.shape}")
    P = Problem(st, L, Slots(L, st, k_acc), w, o)
    if x0_m is not None and np.shape(x0_m) != y_m.shape:
        raise ValueError(f"x0_m must have the inputs' shape {y_m.shape}, got {np.shape(x0_m)}")
    return P, start(P, y_m, history_kept(h_m, N, L), gate, lim, dt_s, x0_m)


def _retire(out: IPMResult, x: State, res: Residuals, fin: np.ndarray, done: np.ndarray, it: int) -> None:
    """The finished rows ``fin`` of the iterate: their last iterate, convergence flag, iteration
    count and elastic violation written to their batch rows of ``out``."""
    out.x_m[x.idx[fin]] = x.x[fin]
    out.converged[x.idx[fin]] = done[fin]
    out.iterations[x.idx[fin]] = it
    out.violation[x.idx[fin]] = res.e_elastic[fin]


def _print_iteration(
    it: int,
    x: State,
    res: Residuals,
    step: Step,
    alpha: np.ndarray,
    alpha_d: np.ndarray,
    D: np.ndarray,
    w: np.ndarray,
) -> None:
    """One line of :attr:`IPMOptions.verbose` for the first trajectory still running."""
    print(
        f"it {it:3d} n {x.x.shape[0]:4d} err {res.err[0]:.2e} el {res.e_elastic[0]:.1e} mu {x.mu[0]:.1e} "
        f"a_p {step.alpha_p[0]:.3f} a {alpha[0]:.3e} a_d {alpha_d[0]:.3f} delta {step.delta[0]:.1e} "
        f"f {(w[:, None] * (x.x[0] - x.y[0]) ** 2).sum():.4f} D {D[0]:.2e}"
    )
