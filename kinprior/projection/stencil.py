"""The interior point's stencil: the projection problem's constraints as functions of one
4-point stencil, their derivatives and Newton blocks (CasADi), and the turning rows' scale.

The problem of :mod:`kinprior.projection.project`, for a batch of N trajectories at once::

    min_x  sum_t w_t |x_t - y_t|^2      s.t.  l_o <= g_o(q_k .. q_{k+3}) <= u_o   for every stencil k, quantity o

where ``q = [history, x]`` and every constraint is a function of one 4-point stencil: the first
velocity, acceleration (with its longitudinal / lateral parts, curvature and yaw rate) and jerk
of the window, built by :func:`kinprior.kinematics.trajectory_kinematics` on CasADi symbols of
the stencil's 3 differences ``d_a = q_{a+1} - q_a`` (every quantity is translation invariant).
Curvature and yaw rate are bounded without their division by ``D^(3/2)`` (the ``TURNING`` rows of
:func:`kinprior.constraints.rows.solver_rows`). CasADi differentiates the stencil function and
forms its 6 x 6 block of the Newton matrix; the instruction list is run over all stencils of all
trajectories at once (:mod:`kinprior.projection.sxvec`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from kinprior import kinematics as K
from kinprior.constraints import (
    AUDIT_CURVATURE_EPS_MPS,
    FEASIBLE_SET,
    ConstraintKind,
    FeasibleSet,
    gate_floor,
    gate_speed_mps,
    solver_rows,
)
from kinprior.core.limits import AgentLimits
from kinprior.projection.band import ND, BandLayout, history_kept, padded, windows

__all__ = [
    "Stencil",
    "build_stencil",
    "central",
    "curvature_reference",
    "denominator",
    "reference",
    "stencil_quantities",
]


@dataclass(frozen=True)
class Stencil:
    """The stencil functions of one (dt, limits, margin, feasible set): Q rows, one per
    :class:`kinprior.constraints.rows.SolverRow` (a turning constraint gives two)."""

    value: object  # VectorisedSX: d (6, P) differences, R (1, P) -> g (Q, P)
    # VectorisedSX: d (6, P), R (1, P), lam (Q, P), sig (Q, P) -> g (Q, P), G (6Q, P), lower triangle of B (21, P)
    full: object
    lower: np.ndarray  # (Q,) scaled lower bounds (-inf: none)
    upper: np.ndarray  # (Q,)
    scale: np.ndarray  # (Q,) g * scale = the quantity (|e|^2 for norms); turning rows: (g + 1) * scale at R = D^(3/2)
    order: np.ndarray  # (Q,) difference of each row: 0 velocity, 1 acceleration, 2 jerk
    gated: np.ndarray  # (G,) rows switched off by the curvature gate
    names: tuple  # (Q,) the constraint of each row
    sides: np.ndarray  # (Q,) +1 / -1 (the two sides of a turning constraint)

    @property
    def nq(self) -> int:
        """Rows per stencil."""
        return len(self.names)


@lru_cache(maxsize=16)
def build_stencil(dt_s: float, lim: AgentLimits, margin: float, feasible_set: FeasibleSet = FEASIBLE_SET) -> Stencil:
    """The :class:`Stencil` of one (dt, limits, margin, feasible set), cached: the rows of
    :func:`kinprior.constraints.rows.solver_rows` (``"ipm"`` scaling) on CasADi symbols of one
    stencil's differences, their gradients and the lower triangle of the stencil's Newton block
    ``sum_o lam_o hess g_o + G^T diag(d) G``, as vectorised instruction lists."""
    import casadi as ca

    from kinprior.projection.sxvec import VectorisedSX

    # every quantity is translation invariant, so a function of the stencil's 3 differences
    # d_a = q_{a+1} - q_a: 6 variables instead of 8 (a third fewer instructions for the Newton
    # blocks); the positions are lifted back in band.scatter_grad / gather_diffs / assemble_band
    dq = ca.SX.sym("d", 2, ND)  # columns are differences: vec(dq) = (dx0, dy0, dx1, dy1, dx2, dy2)
    q = ca.horzcat(ca.SX.zeros(2, 1), dq[:, 0], dq[:, 0] + dq[:, 1], dq[:, 0] + dq[:, 1] + dq[:, 2])
    diffs = K.trajectory_differences(q.T, dt_s)
    R = ca.SX.sym("R")
    # the window's first entry of every row (velocity 0, acceleration 0, jerk 0 of the stencil)
    rows = solver_rows(diffs, R, lim, margin, "ipm", feasible_set)
    g = ca.vertcat(*[r.expr[0] for r in rows])
    nq = len(rows)
    lam = ca.SX.sym("lam", nq)
    x = ca.vec(dq)
    G = ca.jacobian(g, x)  # (Q, 6)
    d = ca.SX.sym("d", nq)
    # the stencil's block of the Newton matrix, sum_o lam_o hess g_o + G^T diag(d) G, lower
    # triangle only, common subexpressions merged
    Bk = ca.hessian(ca.dot(lam, g), x)[0] + G.T @ ca.diag(d) @ G
    tri = ca.vertcat(*[Bk[i, j] for i in range(2 * ND) for j in range(i + 1)])
    cse = getattr(ca, "cse", lambda e: e)  # merges common subexpressions; without it: same values, more operations
    value = VectorisedSX(ca.Function("stencil_value", [x, R], cse([g])))
    full = VectorisedSX(ca.Function("stencil_full", [x, R, lam, d], cse([g, ca.densify(ca.vec(G.T)), ca.densify(tri)])))
    return Stencil(
        value,
        full,
        np.array([r.lower for r in rows]),
        np.array([r.upper for r in rows]),
        np.array([r.scale for r in rows]),
        np.array([r.order - 1 for r in rows]),
        np.array([i for i, r in enumerate(rows) if r.gated], dtype=np.int64),
        tuple(r.constraint for r in rows),
        np.array([r.side for r in rows]),
    )


def curvature_reference(c_mps: np.ndarray, lim: AgentLimits) -> np.ndarray:
    """(..., n, 2) central velocities of the *input* -> (..., n) ``R = D^(3/2)``,
    ``D = |c|^2 + eps^2`` (at least ``v_min^2``: curvature is bounded only where the input moves at
    ``v_min`` or faster): the scale of the curvature and yaw-rate bounds written without the
    division, ``+-cross <= kappa_max D^(3/2)`` (this module's and IPOPT's)."""
    v = gate_speed_mps(lim)
    v_floor = v if math.isfinite(v) and v > 0 else 0.1
    den = np.maximum(denominator(c_mps), v_floor**2)
    return den * np.sqrt(den)


def denominator(c_mps: np.ndarray) -> np.ndarray:
    """(..., n, 2) -> (..., n) the curvature's ``D = |c|^2 + eps^2`` (audit's eps)."""
    return K.curvature_terms(c_mps[..., 0], c_mps[..., 1], 0.0, 0.0, AUDIT_CURVATURE_EPS_MPS)[1]


def central(q: np.ndarray, n_win: int, dt_s: float) -> np.ndarray:
    """(N, Q, 2) padded positions -> (N, n_win, 2) each stencil's central velocity (the
    kinematics module's, at the stencil's first acceleration)."""
    return K.trajectory_kinematics(q, dt_s).central_velocity_mps[:, :n_win]


def reference(q: np.ndarray, n_win: int, dt_s: float, lim: AgentLimits) -> np.ndarray:
    """(N, Q, 2) padded input positions -> (N, n_win) :func:`curvature_reference` of each stencil."""
    return curvature_reference(central(q, n_win, dt_s), lim)


def stencil_quantities(
    x_m: np.ndarray, h_m: np.ndarray | None, dt_s: float, lim: AgentLimits, feasible_set: FeasibleSet = FEASIBLE_SET
) -> dict[str, np.ndarray]:
    """The solver's constraint functions, unscaled, in the kinematics module's index convention.

    Args:
        x_m: (N, T, 2); h_m: (N, H, 2) or None; lim: with finite curvature and yaw-rate bounds.

    Returns:
        ``{constraint: (N, n)}``: squared magnitudes for the norms (speed, total acceleration,
        jerk); the signed values of the others (the turning ones read back from their
        division-free left-side rows with ``x``'s own references), for checking the rows against
        the audit's values. A constraint the solvers drop (a side that cannot bind) is absent.
    """
    N, T = x_m.shape[:2]
    H = 0 if h_m is None else h_m.shape[1]
    st = build_stencil(float(dt_s), lim, 0.0, feasible_set)
    L = BandLayout(T, H, st.order)
    q = padded(x_m, history_kept(h_m, N, L))
    c_m = central(q, L.K, dt_s)  # (N, K, 2) each stencil's central velocity
    D = denominator(c_m)
    R = D**1.5
    g = st.value(windows(q, L.K), R.reshape(1, -1))[0].T.reshape(N, L.K, st.nq)
    speed = np.sqrt((c_m**2).sum(-1))
    out = {}
    for o, name in enumerate(st.names):
        c, e = feasible_set[name], L.exists[:, o]
        if c.kind == ConstraintKind.NORM:
            out[name] = g[:, e, o] * st.scale[o]
            continue
        if st.sides[o] < 0:  # the +1 side reads the signed value back
            continue
        bound = c.upper_limit(lim)
        if c.kind == ConstraintKind.TURNING:  # g = (cross - u D_f^((3-p)/2)) / (u D^((3-p)/2)) at R = D^(3/2)
            v = gate_speed_mps(lim)
            ratio = gate_floor(D, v * v, np.sqrt) / D
            if c.speed_power == 0:
                val = (g[..., o] + ratio**1.5) * bound
            else:  # cross / D, times |c| / sqrt(D): the audit's cross |c| / D^(3/2)
                val = (g[..., o] + ratio) * bound * speed / np.sqrt(D)
            out[name] = val[:, e]
        else:
            out[name] = g[:, e, o] * st.scale[o]
    return out
