"""Batched primal-dual interior-point solver of the projection problem (the fast path).

The problem of :mod:`kinprior.feasibility.projection`, for a batch of N trajectories at once::

    min_x  sum_t w_t |x_t - y_t|^2      s.t.  l_o <= g_o(q_k .. q_{k+3}) <= u_o   for every stencil k, quantity o

where ``q = [history, x]`` and every constraint is a function of one 4-point stencil: the first
velocity, acceleration (with its longitudinal / lateral parts, curvature and yaw rate) and jerk
of the window, built by :func:`kinprior.kinematics.trajectory_kinematics` on CasADi symbols of
the stencil's 3 differences ``d_a = q_{a+1} - q_a`` (every quantity is translation invariant).
Curvature and yaw rate are bounded without their division by ``D^(3/2)``
(the ``turning`` rows of :func:`kinprior.feasibility.constraints.solver_rows`). CasADi differentiates
the stencil function and forms its 6 x 6 block
of the Newton matrix; the instruction list is run over all stencils of all trajectories at once
(:mod:`kinprior.feasibility.sxvec`).

Structure: the blocks are summed into a band matrix C over the differences and lifted to the
positions, ``A = D^T C D`` (D the difference operator); A couples only points within 3 steps
(half bandwidth 7 variables). The batch's matrices are one block-diagonal band matrix, factorised
by one call of LAPACK's banded Cholesky.

Formulation: each finite bound is a one-sided constraint ``c_i(x) = u - g`` or ``g - l >= 0``,
made elastic, ``c_i(x) + r_i - s_i = 0`` with ``s_i, r_i >= 0`` and the exact l1 penalty
``rho sum r`` (``rho`` raised tenfold where a solution still needs ``r > 0``), so the start
``s = max(c, 0) + kappa``, ``r = s - c`` is interior however infeasible the input. With multipliers
``z`` (of ``s``) and ``v`` (of ``r``) the perturbed KKT conditions are::

    grad f - J^T z = 0,   z + v = rho,   s z = mu,   r v = mu,   c + r - s = 0

and the Newton step, condensed (Nocedal & Wright, *Numerical Optimization*, 2nd ed., ch. 19)::

    Sigma = 1 / (r / v + s / z)
    e     = -(c + r - s) - (mu - r v + r (z + v - rho)) / v + (mu - s z) / z
    (H + J^T Sigma J) dx = -grad f + J^T (z + Sigma e),      H = 2W - sum_i z_i hess c_i
    dz = Sigma (e - J dx),   dv = -(z + v - rho) - dz,   ds = (mu - s z - s dz) / z,   dr = (mu - r v - r dv) / v

* barrier: Fiacco-McCormick as IPOPT's monotone mode, ``mu <- max(tol / 10, min(0.2 mu, mu^1.5))``
  once the barrier problem is solved to ``10 mu``;
* inertia: ``delta I`` added where the Cholesky fails, per trajectory (IPOPT's rule for the next
  trial value);
* fraction to the boundary ``max(0.99, 1 - mu)``; backtracking with a one-entry filter on
  ``theta = |c + r - s|_1`` and ``phi = f + rho sum r - mu sum (log s + log r)``, and IPOPT's
  switching rule (Armijo on ``phi`` once nearly feasible and the step is a descent);
* converged when the scaled dual, complementarity and primal errors are below ``tol``, or below
  ``acceptable_tol`` when no step is accepted any more (IPOPT's "acceptable" level); a
  trajectory that accepts no step three times in a row is left unconverged (its state would no
  longer change);
* at standstill the yaw-rate bound's ``cross |c|`` has no derivative (0/0 in the instruction
  list): those terms are zeroed, and a step that is not finite is not taken.

What it returns is checked by the caller with the strict audit; anything unconverged or rejected
goes to IPOPT, started from the last iterate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from kinprior import kinematics as K
from kinprior.feasibility.constraints import (
    AUDIT_CURVATURE_EPS_MPS,
    FEASIBLE_SET,
    FeasibleSet,
    gate_floor,
    solver_rows,
)
from kinprior.limits import AgentLimits

_W = 4  # points per stencil
_ND = _W - 1  # differences per stencil: the stencil functions' variables are d_a = q_{a+1} - q_a


@dataclass(frozen=True)
class _Stencil:
    """The stencil functions of one (dt, limits, margin, feasible set): Q rows, one per
    :class:`kinprior.feasibility.constraints.SolverRow` (a turning constraint gives two)."""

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
def _stencil(dt_s: float, lim: AgentLimits, margin: float, feasible_set: FeasibleSet = FEASIBLE_SET) -> _Stencil:
    import casadi as ca

    from kinprior.feasibility.sxvec import VectorisedSX

    # every quantity is translation invariant, so a function of the stencil's 3 differences
    # d_a = q_{a+1} - q_a: 6 variables instead of 8 (a third fewer instructions for the Newton
    # blocks); the positions are lifted back in _scatter_grad / _gather_diffs / assemble_band
    dq = ca.SX.sym("d", 2, _ND)  # columns are differences: vec(dq) = (dx0, dy0, dx1, dy1, dx2, dy2)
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
    tri = ca.vertcat(*[Bk[i, j] for i in range(2 * _ND) for j in range(i + 1)])
    cse = getattr(ca, "cse", lambda e: e)  # merges common subexpressions; without it: same values, more operations
    value = VectorisedSX(ca.Function("stencil_value", [x, R], cse([g])))
    full = VectorisedSX(ca.Function("stencil_full", [x, R, lam, d], cse([g, ca.densify(ca.vec(G.T)), ca.densify(tri)])))
    return _Stencil(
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


def _padded(x: np.ndarray, hist: np.ndarray) -> np.ndarray:
    """(N, T, 2) and the (N, <= 3, 2) history kept -> ``q = [history, x, last point twice]`` (the
    two pad points complete the last stencils; what they touch is masked out)."""
    return np.concatenate([hist, x, np.repeat(x[:, -1:], 2, axis=1)], axis=1)


def curvature_reference(c_mps: np.ndarray, lim: AgentLimits) -> np.ndarray:
    """(..., n, 2) central velocities of the *input* -> (..., n) ``R = D^(3/2)``,
    ``D = |c|^2 + eps^2`` (at least ``v_min^2``: curvature is bounded only where the input moves at
    ``v_min`` or faster): the scale of the curvature and yaw-rate bounds written without the
    division, ``+-cross <= kappa_max D^(3/2)`` (this module's and IPOPT's)."""
    v = lim.min_speed_for_curvature_mps
    v_floor = v if math.isfinite(v) and v > 0 else 0.1
    den = np.maximum(_denominator(c_mps), v_floor**2)
    return den * np.sqrt(den)


def _denominator(c_mps: np.ndarray) -> np.ndarray:
    """(..., n, 2) -> (..., n) the curvature's ``D = |c|^2 + eps^2`` (audit's eps)."""
    return K.curvature_terms(c_mps[..., 0], c_mps[..., 1], 0.0, 0.0, AUDIT_CURVATURE_EPS_MPS)[1]


def _central(q: np.ndarray, n_win: int, dt_s: float) -> np.ndarray:
    """(N, Q, 2) padded positions -> (N, n_win, 2) each stencil's central velocity (the
    kinematics module's, at the stencil's first acceleration)."""
    return K.trajectory_kinematics(q, dt_s).central_velocity_mps[:, :n_win]


def _reference(q: np.ndarray, n_win: int, dt_s: float, lim: AgentLimits) -> np.ndarray:
    """(N, Q, 2) padded input positions -> (N, n_win) :func:`curvature_reference` of each stencil."""
    return curvature_reference(_central(q, n_win, dt_s), lim)


def _history_kept(h_m: np.ndarray | None, N: int, L: "BandLayout") -> np.ndarray:
    """The last ``L.H`` (<= 3) history points: no constraint touches an earlier one."""
    return np.zeros((N, 0, 2)) if h_m is None else h_m[:, h_m.shape[1] - L.H :]


def _windows(q: np.ndarray, n_win: int) -> np.ndarray:
    """(N, Q, 2) padded positions -> (6, N * n_win) stencils' differences, ``(dx0, dy0, dx1, ...)``."""
    N = q.shape[0]
    dq = np.diff(q, axis=1)
    w = np.stack([dq[:, a : a + n_win] for a in range(_ND)], axis=2)  # (N, K, 3, 2)
    return w.reshape(N * n_win, 2 * _ND).T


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


class BandLayout:
    """Index bookkeeping of one (T, H) problem: stencils k = 0..K-1 over ``q = [h_last3, x, pad2]``.

    Args:
        T, H: predicted and history points.
        order: (Q,) difference order of each stencil row (0 velocity, 1 acceleration, 2 jerk);
            ``exists`` (K, Q) says which (stencil, row) pairs are constraints of this problem.
    """

    def __init__(self, T: int, H: int, order: np.ndarray | None = None) -> None:
        order = np.arange(3) if order is None else order
        self.T, self.H = T, min(H, 3)
        Q = self.H + T
        self.K = Q - 1
        k = np.arange(self.K)
        # quantity of order r at stencil k exists if it touches a predicted point and fits in q
        last = np.array([Q - 2, Q - 3, Q - 4])  # largest k of velocity / acceleration / jerk
        first = np.array([self.H - 1, self.H - 2, self.H - 3])
        self.exists = (k[:, None] >= first[order][None]) & (k[:, None] <= last[order][None])  # (K, Q)


class _Slots:
    """The one-sided constraints ``c_i >= 0`` of one (T, H, limits) problem, as a flat slot axis.

    Slot i is side ``lower`` (``c = g - l``) or ``upper`` (``c = u - g``) of quantity o at stencil
    k, for every (k, o) whose quantity exists and whose bound is finite; slot ``M`` is a dummy that
    is never active (it stands for a missing side in :attr:`lower_of` / :attr:`upper_of`). Slots
    whose constraint the curvature gate may switch off are listed in :attr:`gated`.

    Attributes:
        M: number of real slots.
        kq: (M + 1,) index of slot i's (k, o) in the flattened (K, 9) stencil outputs.
        sign, off: (M + 1,) ``c_i = sign_i g_kq + off_i`` (0 for the dummy).
        lower_of, upper_of: (K * 7,) slot of each (k, o)'s lower / upper side, or M.
        gated: (G,) slots of curvature and yaw rate; gate_col: (G,) their column of the gate.
    """

    def __init__(self, L: "BandLayout", st: _Stencil, k_acc: np.ndarray) -> None:
        on = np.stack(
            [L.exists & np.isfinite(st.lower)[None], L.exists & np.isfinite(st.upper)[None]], axis=-1
        )  # (K, 7, 2)
        k, o, side = np.nonzero(on)
        self.M = M = k.size
        kq = k * st.nq + o
        self.kq = np.append(kq, 0)
        lo, hi = st.lower[o], st.upper[o]
        self.sign = np.append(np.where(side == 0, 1.0, -1.0), 0.0)
        self.off = np.append(np.where(side == 0, -np.where(side == 0, lo, 0.0), np.where(side == 1, hi, 0.0)), 0.0)
        self.lower_of = np.full(L.K * st.nq, M)
        self.upper_of = np.full(L.K * st.nq, M)
        self.lower_of[kq[side == 0]] = np.flatnonzero(side == 0)
        self.upper_of[kq[side == 1]] = np.flatnonzero(side == 1)
        col = np.full(L.K, -1)
        col[k_acc] = np.arange(k_acc.size)
        g = np.isin(o, st.gated)
        self.gated = np.flatnonzero(g)
        self.gate_col = col[k[g]]


def _scatter_grad(Gp: np.ndarray, L: BandLayout) -> np.ndarray:
    """(6, N, K) per-stencil gradients in the stencil's differences (row ``2a + c``: difference
    a, coordinate c) -> (N, T, 2) gradient in the predicted positions.

    With ``d_j = q_{j+1} - q_j``: ``dF/dq_j = dF/dd_{j-1} - dF/dd_j``."""
    N = Gp.shape[1]
    gd = np.zeros((N, L.K + _ND + 1, 2))  # row j + 1: dF/dd_j (row 0: d_{-1}, none)
    for a in range(_ND):
        gd[:, 1 + a : 1 + a + L.K] += Gp[2 * a : 2 * a + 2].transpose(1, 2, 0)
    return gd[:, L.H : L.H + L.T] - gd[:, L.H + 1 : L.H + L.T + 1]


#: Half bandwidth of the Newton matrix in variables: points within 3 steps, 2 coordinates each.
BAND = 2 * (_W - 1) + 1
#: ... and of its blocks in the differences: differences within 2 steps.
_DBAND = 2 * (_ND - 1) + 1


def assemble_band(B_tri: np.ndarray, L: BandLayout, diag: np.ndarray) -> np.ndarray:
    """(21, N, K) lower triangles of the stencil blocks (in the differences) + (N, 2T) diagonal ->
    the Newton matrix in the positions, in LAPACK's upper band storage, column-major per
    trajectory: (N, 2T, BAND + 1) with ``ab[n, j, BAND + i - j] = A[i, j]`` (variables
    ``i = 2t + c``), so ``ab[n].T`` is the Fortran-ordered ``(ldab, 2T)`` array LAPACK takes
    without a copy; the entries above the matrix (``i < 0``) are 0, so trajectories can be stacked.

    1. The blocks summed in the differences of the padded positions, C (band 5): stencil k's entry
       (p, q) lands on band row ``p - q`` at column ``2k + p``.
    2. Lifted with ``d = D q``: ``A = D^T C D``, i.e. per entry
       ``A[r, c] = C[r-2, c-2] + C[r, c] - C[r-2, c] - C[r, c-2]`` (a shift of one point is 2
       variables), which in band storage (offset ``o = c - r``) reads
       ``a[o, c] = C[o, c-2] + C[o, c] - C[o+2, c] - (C[o-2, c-2] if o >= 2 else C[2-o, c-o])``.
    3. The predicted points' rows and columns kept (history and pad points are fixed)."""
    N, T = B_tri.shape[1], L.T
    m = 2 * (L.K + _ND - 1)  # the padded positions' differences, 2 coordinates each
    # cb[:, o, 2 + j] = C[j - o, j]; 2 zero columns each side and 4 zero offsets above for the shifts
    cb = np.zeros((N, BAND + 3, m + 4))
    # entries on the same band row whose columns have the same parity differ by whole stencils:
    # summed in stencil space first (contiguous), then written to every other column once
    tri_index = {(p, q): e for e, (p, q) in enumerate((p, q) for p in range(2 * _ND) for q in range(p + 1))}
    for o in range(2 * _ND):
        for par in range(2):
            ps = [p for p in range(o, 2 * _ND) if p % 2 == par]
            if not ps:
                continue
            acc = np.zeros((N, L.K + _ND - 1))
            for p in ps:
                sh = (p - par) // 2
                acc[:, sh : sh + L.K] += B_tri[tri_index[p, p - o]]
            cb[:, o, 2 + par : 2 + par + 2 * acc.shape[1] : 2] = acc
    v0 = 2 * L.H
    cols = slice(v0, v0 + 2 * T)  # the predicted points' variables
    ab = (
        cb[:, 0 : BAND + 1, cols]
        + cb[:, 0 : BAND + 1, 2 + v0 : 2 + v0 + 2 * T]
        - cb[:, 2 : BAND + 3, 2 + v0 : 2 + v0 + 2 * T]
    )
    ab[:, 2:] -= cb[:, 0 : BAND - 1, cols]
    ab[:, 0] -= cb[:, 2, 2 + v0 : 2 + v0 + 2 * T]
    ab[:, 1] -= cb[:, 1, 1 + v0 : 1 + v0 + 2 * T]
    for o in range(1, BAND + 1):
        ab[:, o, :o] = 0.0  # rows above the first predicted point: history, fixed
    ab[:, 0] += diag
    return np.ascontiguousarray(ab[:, ::-1].transpose(0, 2, 1))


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
    st = _stencil(float(dt_s), lim, 0.0, feasible_set)
    L = BandLayout(T, H, st.order)
    q = _padded(x_m, _history_kept(h_m, N, L))
    c_m = _central(q, L.K, dt_s)  # (N, K, 2) each stencil's central velocity
    D = _denominator(c_m)
    R = D**1.5
    g = st.value(_windows(q, L.K), R.reshape(1, -1))[0].T.reshape(N, L.K, st.nq)
    speed = np.sqrt((c_m**2).sum(-1))
    out = {}
    for o, name in enumerate(st.names):
        c, e = feasible_set[name], L.exists[:, o]
        if c.kind == "norm":
            out[name] = g[:, e, o] * st.scale[o]
            continue
        if st.sides[o] < 0:  # the +1 side reads the signed value back
            continue
        bound = c.upper_limit(lim)
        if c.kind == "turning":  # g = (cross - u D_f^((3-p)/2)) / (u D^((3-p)/2)) at R = D^(3/2)
            v = lim.min_speed_for_curvature_mps
            ratio = gate_floor(D, v * v, np.sqrt) / D
            if c.speed_power == 0:
                val = (g[..., o] + ratio**1.5) * bound
            else:  # cross / D, times |c| / sqrt(D): the audit's cross |c| / D^(3/2)
                val = (g[..., o] + ratio) * bound * speed / np.sqrt(D)
            out[name] = val[:, e]
        else:
            out[name] = g[:, e, o] * st.scale[o]
    return out


@dataclass(frozen=True)
class IPMOptions:
    """Tuning of :func:`solve`.

    Attributes:
        tol: scaled tolerance of the primal, dual and complementarity errors.
        max_iter: iteration limit (300: on the unseen families of ``validation/families.py`` it left
            4 of 198 infeasible inputs to IPOPT where 100 left 12, for 0.1-0.7 s more per family;
            the iterations past 100 run on the few trajectories still unconverged).
        rho: initial l1 penalty of the elastic variables (in scratch runs 1000 took fewer
            iterations than 100 at the same share solved; larger penalties gained little).
        kappa_s: initial slack above ``max(c, 0)`` (constraints are scaled to O(1)).
        theta_cap: largest constraint violation ``theta`` a step accepted by the Armijo branch
            may reach (or ten times the present one).
        acceptable_tol: tolerance accepted when the line search rejects every step.
        mu_init: initial barrier parameter.
        verbose: print one line per iteration for the first trajectory of the batch.
    """

    tol: float = 1e-8
    max_iter: int = 300
    rho: float = 1000.0
    kappa_s: float = 1.0
    theta_cap: float = 1.0
    acceptable_tol: float = 1e-4
    mu_init: float = 0.1
    verbose: bool = False

    def __post_init__(self) -> None:
        for name in ("tol", "rho", "kappa_s", "theta_cap", "acceptable_tol", "mu_init"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0 and math.isfinite(v)):
                raise ValueError(f"IPMOptions.{name} must be a finite number > 0, got {v!r}")
        if not (isinstance(self.max_iter, int) and self.max_iter >= 1):
            raise ValueError(f"IPMOptions.max_iter must be an integer >= 1, got {self.max_iter!r}")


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
) -> IPMResult:
    """Project a batch.

    Args:
        y_m: (N, T, 2) inputs.
        h_m: (N, H, 2) fixed history or None.
        dt_s, lim: step and limits.
        w: (T,) objective weights.
        gate: (N, K_a) bool, curvature / yaw-rate constraints on (acceleration indices of the
            kinematics module with this history).
        margin: relative tightening of every bound.
        options: :class:`IPMOptions` (defaults when None).
        feasible_set: the constraints (:data:`kinprior.feasibility.constraints.FEASIBLE_SET`).
    """
    o = options or IPMOptions()
    tol, max_iter, rho, kappa_s = o.tol, o.max_iter, o.rho, o.kappa_s
    theta_cap, acceptable_tol, mu_init, verbose = o.theta_cap, o.acceptable_tol, o.mu_init, o.verbose
    N, T = y_m.shape[:2]
    H = 0 if h_m is None else h_m.shape[1]
    st = _stencil(float(dt_s), lim, float(margin), feasible_set)
    L = BandLayout(T, H, st.order)
    hist = _history_kept(h_m, N, L)
    k_acc = np.flatnonzero(BandLayout(T, H, np.array([1])).exists[:, 0])  # stencils that own an acceleration entry
    if gate.shape != (N, k_acc.size):
        raise ValueError(f"gate must be (N, {k_acc.size}), got {gate.shape}")
    S = _Slots(L, st, k_acc)
    active = np.ones((N, S.M + 1), bool)
    active[:, S.M] = False  # the dummy slot
    active[:, S.gated] = gate[:, S.gate_col]
    n_act = np.maximum(active.sum(axis=1), 1)

    def cons(g):  # (N, K, 9) -> (N, M + 1) one-sided values c_i >= 0
        return g.reshape(g.shape[0], -1)[:, S.kq] * S.sign + S.off

    def pair(a, sign_lo):  # (N, M + 1) slot values -> (N, K, 9): a_upper + sign_lo a_lower per (k, o)
        return (a[:, S.upper_of] + sign_lo * a[:, S.lower_of]).reshape(a.shape[0], L.K, st.nq)

    def evaluate_value(x, hh, RR):
        n = x.shape[0]
        g = st.value(_windows(_padded(x, hh), L.K), RR.reshape(1, -1), reuse=True)[0].T.reshape(n, L.K, st.nq)
        return cons(g)  # a new array

    wv = w[None, :, None]
    x = y_m.copy()
    Rk = _reference(_padded(x, hist), L.K, dt_s, lim)  # (N, K), fixed: the product forms' scale
    c = evaluate_value(x, hist, Rk)
    # elastic start: c + r = s > 0 with r >= kappa_s, so the start is interior whatever y violates
    s = np.where(active, np.maximum(c, 0.0) + kappa_s, 1.0)
    r = np.where(active, s - c, 1.0)
    z = np.where(active, 1.0, 0.0)
    v = np.where(active, rho - 1.0, 0.0)
    mu = np.full(N, float(mu_init))
    rho_n = np.full(N, float(rho))
    out_x = x.copy()
    converged = np.zeros(N, bool)
    iters = np.zeros(N, np.int64)
    idx = np.arange(N)
    y, hh, act = y_m, hist, active
    steps = 0.5 ** np.arange(10)
    delta_prev = np.zeros(N)
    n_stalled = np.zeros(N, np.int64)  # consecutive iterations without an accepted step
    violation = np.zeros(N)
    red = 1  # the slot axis

    for it in range(max_iter):
        n = x.shape[0]
        lam = pair(z, -1.0)  # (n, K, 9) z_upper - z_lower: H = 2W + sum lam hess g
        zs, vs = np.where(act, z, 1.0), np.where(act, v, 1.0)
        sig = np.where(act, 1.0 / (r / vs + s / zs), 0.0)  # effective S^-1 Z of the elastic pair
        # g, G and the Newton blocks sum lam hess g + sum_o (d_lo + d_up) G_o G_o^T per stencil
        g, G, B_tri = st.full(
            _windows(_padded(x, hh), L.K),
            Rk.reshape(1, -1),
            lam.reshape(n * L.K, st.nq).T,
            pair(sig, 1.0).reshape(n * L.K, st.nq).T,
            reuse=True,
        )  # views, valid until the next iteration's call
        g = np.ascontiguousarray(g.T).reshape(n, L.K, st.nq)
        G = G.reshape(st.nq, 2 * _ND, n, L.K)  # G[o, 2a + c, n, k]: as the instruction list writes it
        B_tri = B_tri.reshape(-1, n, L.K)
        # the yaw-rate bound cross |c| has no derivative at standstill (|c| = 0): CasADi gives 0/0 there.
        # Such a stencil's yaw-rate constraint is off (gated by the input's speed) and weighs 0, so
        # its terms are 0; an active one that reaches standstill gets no curvature information
        # from that stencil for that step, and the audit still judges the result.
        if not (np.isfinite(G.sum()) and np.isfinite(B_tri.sum())):  # a sum is finite iff every term is (or overflows)
            G, B_tri = (
                np.nan_to_num(G, nan=0.0, posinf=0.0, neginf=0.0),
                np.nan_to_num(B_tri, nan=0.0, posinf=0.0, neginf=0.0),
            )
        c = cons(g)
        r_p = np.where(act, c + r - s, 0.0)
        grad_f = 2.0 * wv * (x - y)
        rho4 = rho_n[:, None]
        # optimality errors (IPOPT's scaling of the dual ones)
        jtz = _scatter_grad(_jt(-lam, G), L)  # J^T z, J of the lower side = G, of the upper = -G
        scale_d = np.maximum(1.0, (np.abs(z).sum(axis=red) + np.abs(v).sum(axis=red)) / (100.0 * n_act))
        zv = np.where(act, z + v - rho4, 0.0)  # the elastic pair's dual residual (0 where inactive)
        e_dual = np.maximum(np.abs(grad_f - jtz).max(axis=(1, 2)), np.abs(zv).max(axis=red))

        # inactive entries hold s = r = 1, z = v = 0 (and zero steps), so products vanish there
        sz, rv = s * z, r * v

        e_elastic = np.where(act, r, 0.0).max(axis=red)
        e_primal = np.abs(r_p).max(axis=red)
        e_c = np.maximum(sz.max(axis=red), rv.max(axis=red))
        err = np.maximum.reduce([e_dual / scale_d, e_c / scale_d, e_primal])
        # converged; or stalled (last step rejected) at IPOPT's "acceptable" level
        done = ((err <= tol) | ((n_stalled > 0) & (err <= acceptable_tol))) & (e_elastic <= tol)
        stuck = (err <= tol) & (e_elastic > tol)  # an optimum of the penalty problem that is not feasible
        if stuck.any():  # a larger penalty, and go on
            rho_n = np.where(stuck, rho_n * 10.0, rho_n)
            v = np.where(act & stuck[:, None], v + 9.0 * rho_n[:, None] / 10.0, v)
            rho4 = rho_n[:, None]
            vs, rv = np.where(act, v, 1.0), r * v
            zv = np.where(act, z + v - rho4, 0.0)
        # no step accepted 3 times in a row: the state no longer changes, so nothing will; leave it
        # unconverged (for IPOPT) instead of holding the batch
        hopeless = n_stalled >= 3
        if done.any() or hopeless.any() or it == max_iter - 1:
            fin = (done | hopeless) if it < max_iter - 1 else np.ones(n, bool)
            out_x[idx[fin]] = x[fin]
            converged[idx[fin]] = done[fin]
            iters[idx[fin]] = it
            violation[idx[fin]] = e_elastic[fin]
            keep = ~fin
            if not keep.any():
                break
            x, y, hh, Rk, act, n_act, s, r, z, v, mu, rho_n, idx, delta_prev, n_stalled = (
                a[keep] for a in (x, y, hh, Rk, act, n_act, s, r, z, v, mu, rho_n, idx, delta_prev, n_stalled)
            )
            g, c, grad_f, scale_d, e_dual, rho4, r_p, e_primal, e_c, sig, zs, vs, sz, rv, zv = (
                a[keep] for a in (g, c, grad_f, scale_d, e_dual, rho4, r_p, e_primal, e_c, sig, zs, vs, sz, rv, zv)
            )
            G, B_tri = G[:, :, keep], B_tri[:, keep]
            n = x.shape[0]
        # barrier parameter: Fiacco-McCormick as IPOPT's monotone mode (decrease once the barrier
        # problem is solved to 10 mu)
        # max |s z - mu| over the active entries is max(max sz - mu, mu - min sz): the extremes once
        c_lo = np.minimum(np.where(act, sz, np.inf).min(axis=red), np.where(act, rv, np.inf).min(axis=red))
        for _ in range(4):
            e_mu = np.maximum(np.maximum(e_dual, e_primal), np.maximum(e_c - mu, mu - c_lo)) / scale_d
            dec = e_mu <= 10.0 * mu
            if not dec.any():
                break
            mu = np.where(dec, np.maximum(tol / 10.0, np.minimum(0.2 * mu, mu**1.5)), mu)
        m4 = mu[:, None]
        cs, cr = np.where(act, m4 - sz, 0.0), np.where(act, m4 - rv, 0.0)  # complementarity residuals
        e = -r_p - (cr + r * zv) / vs + cs / zs  # 0 where inactive (r_p = zv = cs = cr = 0)
        kcoef = z + sig * e
        A = assemble_band(B_tri, L, np.broadcast_to(2.0 * wv, (n, T, 2)).reshape(n, 2 * T))
        rhs = -grad_f - _scatter_grad(_jt(pair(kcoef, -1.0), G), L)  # + J^T kcoef
        dx, delta = regularised_band_solve(A, rhs.reshape(n, 2 * T), delta_prev)
        delta_prev = delta
        dx = dx.reshape(n, T, 2)
        Gdx = np.einsum("ojnk,jnk->nko", G, _gather_diffs(dx, L))
        Jdx = Gdx.reshape(n, -1)[:, S.kq] * S.sign
        dz = sig * (e - Jdx)  # 0 where inactive (sig = 0)
        dv = -zv - dz  # the steps are 0 where inactive
        ds = (cs - s * dz) / zs
        dr = (cr - r * dv) / vs
        # a step that is not finite (a singular Newton matrix) is not taken; a sum is finite iff
        # every term is (or it overflows, which is not a step to take either)
        finite = np.isfinite(
            dx.sum(axis=(1, 2)) + ds.sum(axis=red) + dr.sum(axis=red) + dz.sum(axis=red) + dv.sum(axis=red)
        )
        if not finite.all():
            bad4 = ~finite[:, None]
            dx = np.where(~finite[:, None, None], 0.0, dx)
            ds, dr, dz, dv = (np.where(bad4, 0.0, a) for a in (ds, dr, dz, dv))
        tau = np.maximum(0.99, 1.0 - mu)
        qs, qr = ds / s, dr / r  # relative steps: fraction to the boundary, and the barrier's slope
        alpha_p = np.minimum(_max_step(qs, tau), _max_step(qr, tau))
        alpha_d = np.minimum(_max_step(dz / zs, tau), _max_step(dv / vs, tau))
        # line search: a one-entry filter on (theta = |c + r - s|_1, phi = barrier objective), with
        # IPOPT's switching rule (Armijo on phi once nearly feasible and the step is a descent)
        D = (grad_f * dx).sum(axis=(1, 2)) + rho_n * dr.sum(axis=red) - mu * (qs.sum(axis=red) + qr.sum(axis=red))

        def measures(xx, ss, rr, yy, hh_, RR, act_, mu_, rho_):
            cc = evaluate_value(xx, hh_, RR)
            theta_ = np.abs(np.where(act_, cc + rr - ss, 0.0)).sum(axis=red)
            # inactive entries: ss = rr = 1, so log(ss rr) = 0 and they add a constant rho to sum r
            phi_ = (
                (wv * (xx - yy) ** 2).sum(axis=(1, 2)) + rho_ * rr.sum(axis=red) - mu_ * np.log(ss * rr).sum(axis=red)
            )
            return theta_, phi_

        theta0 = np.abs(r_p).sum(axis=red)
        phi0 = (wv * (x - y) ** 2).sum(axis=(1, 2)) + rho_n * r.sum(axis=red) - mu * np.log(s * r).sum(axis=red)
        switching = (theta0 <= 1e-4) & (D < 0)

        def accept(th, ph, al, t0, p0, sw, d):
            armijo = ph <= p0 + 1e-4 * al * d + 1e-14 * np.abs(p0)  # round-off slack near the optimum
            filt = (th <= (1.0 - 1e-5) * t0) | (ph <= p0 - 1e-5 * t0 + 1e-14 * np.abs(p0))
            return np.where(sw, armijo & (th <= np.maximum(theta_cap, 10.0 * t0)), filt) & (th <= 1e4)

        th1, ph1 = measures(
            x + alpha_p[:, None, None] * dx,
            s + alpha_p[:, None] * ds,
            r + alpha_p[:, None] * dr,
            y,
            hh,
            Rk,
            act,
            mu,
            rho_n,
        )
        alpha = np.where(accept(th1, ph1, alpha_p, theta0, phi0, switching, D), alpha_p, 0.0)
        back = np.flatnonzero(alpha == 0.0)
        for step in steps[1:]:  # halve where rejected, evaluating only those
            if not back.size:
                break
            a_b = alpha_p[back] * step
            th_b, ph_b = measures(
                x[back] + a_b[:, None, None] * dx[back],
                s[back] + a_b[:, None] * ds[back],
                r[back] + a_b[:, None] * dr[back],
                y[back],
                hh[back],
                Rk[back],
                act[back],
                mu[back],
                rho_n[back],
            )
            ok = accept(th_b, ph_b, a_b, theta0[back], phi0[back], switching[back], D[back])
            alpha[back[ok]] = a_b[ok]
            back = back[~ok]
        alpha_d = np.where(alpha > 0, alpha_d, 0.0)
        n_stalled = np.where(alpha == 0.0, n_stalled + 1, 0)
        a3 = alpha[:, None, None]
        a4 = alpha[:, None]
        x = x + a3 * dx
        r = r + a4 * dr  # the steps are 0 where inactive
        s = s + a4 * ds
        ad4 = alpha_d[:, None]
        z = z + ad4 * dz
        v = v + ad4 * dv
        # duals stay within a factor of the central path (IPOPT's kappa_sigma safeguard)
        q = m4 / s
        z = np.where(act, np.clip(z, 1e-10 * q, 1e10 * q), 0.0)
        q = m4 / r
        v = np.where(act, np.clip(v, 1e-10 * q, 1e10 * q), 0.0)
        iters[idx] = it + 1
        if verbose:
            print(
                f"it {it:3d} n {n:4d} err {err[0]:.2e} el {e_elastic[0]:.1e} mu {mu[0]:.1e} "
                f"a_p {alpha_p[0]:.3f} a {alpha[0]:.3e} a_d {alpha_d[0]:.3f} delta {delta[0]:.1e} "
                f"f {(w[:, None] * (x[0] - y[0]) ** 2).sum():.4f} D {D[0]:.2e}"
            )
    return IPMResult(out_x, converged, iters, violation)


def regularised_band_solve(ab: np.ndarray, b: np.ndarray, delta_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve (A + delta I) x = b per batch entry, A as :func:`assemble_band` stores it (N, n, BAND + 1):
    delta = 0 where A is positive definite, else the smallest of ``delta_0 10^k`` that is (inertia
    correction), ``delta_0`` a third of the previous iteration's delta (IPOPT's rule) or
    ``1e-8 max|diag A|``.

    The batch is one block-diagonal band matrix of N n columns (no band entry couples two
    trajectories), so LAPACK's ``dpbtrf`` / ``dpbtrs`` factorise and solve it in one call each;
    where the factorisation stops at a trajectory that is not positive definite, that trajectory
    is regularised and the factorisation goes on from it (one call per 120 x 120 trajectory would
    cost three times as much, in call overhead)."""
    from scipy.linalg import lapack

    N, n = b.shape
    flat = ab.reshape(N * n, BAND + 1)
    work = flat.copy()  # factorised in place
    delta = np.zeros(N)
    tries = np.zeros(N, np.int64)
    start = 0
    while start < N:
        _, info = lapack.dpbtrf(work[start * n :].T, overwrite_ab=1)  # (ldab, columns), Fortran order: in place
        if info == 0:
            break
        if info < 0:
            raise ValueError(f"dpbtrf: argument {-info} is invalid")
        m = start + (info - 1) // n  # the trajectory whose block is not positive definite
        if tries[m] >= 15:
            raise np.linalg.LinAlgError("Newton matrix not positive definite after regularisation")
        d0 = delta_prev[m] / 3.0 if delta_prev[m] > 0 else 1e-8 * np.abs(ab[m, :, BAND]).max()
        delta[m] = d0 * 10.0 ** tries[m]
        tries[m] += 1
        work[m * n : (m + 1) * n] = flat[m * n : (m + 1) * n]
        work[m * n : (m + 1) * n, BAND] += delta[m]
        start = m
    x, info = lapack.dpbtrs(work.T, b.reshape(N * n, 1))
    return x.reshape(N, n), delta


def _jt(m: np.ndarray, G: np.ndarray) -> np.ndarray:
    """(N, K, 9) multipliers and (9, 6, N, K) stencil Jacobians -> (6, N, K) ``sum_o m_o grad g_o``."""
    return np.einsum("onk,ojnk->jnk", np.ascontiguousarray(m.transpose(2, 0, 1)), G)


def _gather_diffs(dx: np.ndarray, L: BandLayout) -> np.ndarray:
    """(N, T, 2) position steps -> (6, N, K) steps of each stencil's differences (row ``2a + c``;
    history and pad points do not move)."""
    N = dx.shape[0]
    q = np.zeros((N, L.K + _W - 1, 2))
    q[:, L.H : L.H + L.T] = dx
    return np.ascontiguousarray(_windows(q, L.K).reshape(2 * _ND, N, L.K))


def _max_step(q: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Largest alpha <= 1 with ``v + alpha dv >= (1 - tau) v`` (v > 0) for every entry, per
    trajectory (axis 0), from the relative steps ``q = dv / v``: ``alpha (-q) <= tau``, so
    ``min(1, tau / max(-q))``."""
    worst = -np.min(q, axis=tuple(range(1, q.ndim)))
    with np.errstate(divide="ignore"):
        return np.where(worst > 0, np.minimum(1.0, tau / np.maximum(worst, 1e-300)), 1.0)
