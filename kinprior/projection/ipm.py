"""Batched primal-dual interior-point solver of the projection problem (the fast path).

The problem of :mod:`kinprior.projection.project`, for a batch of N trajectories at once::

    min_x  sum_t w_t |x_t - y_t|^2      s.t.  l_o <= g_o(q_k .. q_{k+3}) <= u_o   for every stencil k, quantity o

where ``q = [history, x]`` and every constraint is a function of one 4-point stencil: the first
velocity, acceleration (with its longitudinal / lateral parts, curvature and yaw rate) and jerk
of the window, built by :func:`kinprior.kinematics.trajectory_kinematics` on CasADi symbols of
the stencil's 3 differences ``d_a = q_{a+1} - q_a`` (every quantity is translation invariant).
Curvature and yaw rate are bounded without their division by ``D^(3/2)``
(the ``turning`` rows of :func:`kinprior.constraints.feasible_set.solver_rows`). CasADi differentiates
the stencil function and forms its 6 x 6 block
of the Newton matrix; the instruction list is run over all stencils of all trajectories at once
(:mod:`kinprior.projection.sxvec`).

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
from dataclasses import dataclass, fields
from functools import lru_cache

import numpy as np

from kinprior import kinematics as K
from kinprior.constraints.feasible_set import (
    AUDIT_CURVATURE_EPS_MPS,
    FEASIBLE_SET,
    FeasibleSet,
    gate_floor,
    solver_rows,
)
from kinprior.core.limits import AgentLimits

_W = 4  # points per stencil
_ND = _W - 1  # differences per stencil: the stencil functions' variables are d_a = q_{a+1} - q_a


@dataclass(frozen=True)
class _Stencil:
    """The stencil functions of one (dt, limits, margin, feasible set): Q rows, one per
    :class:`kinprior.constraints.feasible_set.SolverRow` (a turning constraint gives two)."""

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

    from kinprior.projection.sxvec import VectorisedSX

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


class _Problem:
    """What one :func:`solve` call holds fixed: the stencil functions, the index bookkeeping, the
    objective weights and the options; with the maps between the slot axis and the stencil rows."""

    def __init__(self, st: _Stencil, L: BandLayout, S: _Slots, w: np.ndarray, options: IPMOptions) -> None:
        self.st, self.L, self.S, self.o = st, L, S, options
        self.w = w
        self.wv = w[None, :, None]  # (1, T, 1)

    def cons(self, g: np.ndarray) -> np.ndarray:
        """(N, K, Q) stencil values -> (N, M + 1) one-sided values ``c_i >= 0``."""
        return g.reshape(g.shape[0], -1)[:, self.S.kq] * self.S.sign + self.S.off

    def pair(self, a: np.ndarray, sign_lo: float) -> np.ndarray:
        """(N, M + 1) slot values -> (N, K, Q): ``a_upper + sign_lo a_lower`` per (k, o)."""
        S = self.S
        return (a[:, S.upper_of] + sign_lo * a[:, S.lower_of]).reshape(a.shape[0], self.L.K, self.st.nq)

    def constraint_values(self, x: np.ndarray, hh: np.ndarray, Rk: np.ndarray) -> np.ndarray:
        """(n, T, 2) iterates -> (n, M + 1) ``c(x)`` (a new array)."""
        n = x.shape[0]
        g = self.st.value(_windows(_padded(x, hh), self.L.K), Rk.reshape(1, -1), reuse=True)[0]
        return self.cons(g.T.reshape(n, self.L.K, self.st.nq))

    def merit(self, x, s, r, y, hh, Rk, act, mu, rho) -> tuple[np.ndarray, np.ndarray]:
        """The line search's two measures at a trial point, per trajectory: the infeasibility
        ``theta = |c + r - s|_1`` and the barrier objective ``phi = f + rho sum r - mu sum log(s r)``."""
        c = self.constraint_values(x, hh, Rk)
        theta = np.abs(np.where(act, c + r - s, 0.0)).sum(axis=1)
        # inactive entries: s = r = 1, so log(s r) = 0 and they add a constant rho to sum r
        phi = (self.wv * (x - y) ** 2).sum(axis=(1, 2)) + rho * r.sum(axis=1) - mu * np.log(s * r).sum(axis=1)
        return theta, phi


@dataclass
class _State:
    """The iterate of the trajectories still running (row i is trajectory ``idx[i]`` of the batch).

    Attributes (n rows each): x, y (n, T, 2) iterate and input; hh (n, 3, 2) the history kept;
    Rk (n, K) the turning rows' fixed scale; act, s, r, z, v (n, M + 1) active slots, slacks,
    elastic variables and their multipliers; n_act (n,) active slots; mu, rho (n,) barrier
    parameter and l1 penalty; idx (n,) batch row; delta (n,) last inertia correction; n_stalled
    (n,) consecutive iterations without an accepted step.
    """

    x: np.ndarray
    y: np.ndarray
    hh: np.ndarray
    Rk: np.ndarray
    act: np.ndarray
    n_act: np.ndarray
    s: np.ndarray
    r: np.ndarray
    z: np.ndarray
    v: np.ndarray
    mu: np.ndarray
    rho: np.ndarray
    idx: np.ndarray
    delta: np.ndarray
    n_stalled: np.ndarray

    def keep(self, mask: np.ndarray) -> None:
        """Drop the rows where ``mask`` is False (trajectories that finished)."""
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name)[mask])


@dataclass
class _Residuals:
    """What the Newton step and the convergence test read at the present iterate (n rows each).

    Attributes: g (n, K, Q) stencil values; G (Q, 6, n, K) their gradients; B (6 x 6 triangle,
    n, K) the Newton blocks; c (n, M + 1) one-sided values; sig the elastic pair's ``Sigma``;
    zs, vs the multipliers with 1 where inactive; r_p ``c + r - s``; zv ``z + v - rho``; sz, rv
    the complementarity products; grad_f (n, T, 2); scale_d IPOPT's dual scaling; e_dual,
    e_primal, e_c, e_elastic, err the optimality errors.
    """

    g: np.ndarray
    G: np.ndarray
    B: np.ndarray
    c: np.ndarray
    sig: np.ndarray
    zs: np.ndarray
    vs: np.ndarray
    r_p: np.ndarray
    zv: np.ndarray
    sz: np.ndarray
    rv: np.ndarray
    grad_f: np.ndarray
    scale_d: np.ndarray
    e_dual: np.ndarray
    e_primal: np.ndarray
    e_c: np.ndarray
    e_elastic: np.ndarray
    err: np.ndarray

    def keep(self, mask: np.ndarray) -> None:
        """Drop the rows where ``mask`` is False (the batch axis is 2 of G, 1 of B, else 0)."""
        for f in fields(self):
            a = getattr(self, f.name)
            setattr(self, f.name, a[:, :, mask] if f.name == "G" else a[:, mask] if f.name == "B" else a[mask])


@dataclass
class _Step:
    """The Newton direction and its fraction-to-the-boundary step lengths (n rows each)."""

    dx: np.ndarray
    ds: np.ndarray
    dr: np.ndarray
    dz: np.ndarray
    dv: np.ndarray
    qs: np.ndarray  # ds / s
    qr: np.ndarray  # dr / r
    alpha_p: np.ndarray
    alpha_d: np.ndarray
    delta: np.ndarray  # the inertia correction used


def _start(
    P: _Problem,
    y_m: np.ndarray,
    hist: np.ndarray,
    gate: np.ndarray,
    lim: AgentLimits,
    dt_s: float,
    x0_m: np.ndarray | None = None,
) -> _State:
    """The elastic start at the input (or at ``x0_m``): ``s = max(c, 0) + kappa_s``,
    ``r = s - c >= kappa_s``, so the start is interior whatever it violates; ``z = 1``, ``v = rho - 1``."""
    o, S = P.o, P.S
    N = y_m.shape[0]
    active = np.ones((N, S.M + 1), bool)
    active[:, S.M] = False  # the dummy slot
    active[:, S.gated] = gate[:, S.gate_col]
    x = y_m.copy() if x0_m is None else np.array(x0_m, dtype=float)
    Rk = _reference(_padded(y_m, hist), P.L.K, dt_s, lim)  # (N, K), the input's, fixed: the product forms' scale
    c = P.constraint_values(x, hist, Rk)
    s = np.where(active, np.maximum(c, 0.0) + o.kappa_s, 1.0)
    return _State(
        x=x,
        y=y_m,
        hh=hist,
        Rk=Rk,
        act=active,
        n_act=np.maximum(active.sum(axis=1), 1),
        s=s,
        r=np.where(active, s - c, 1.0),
        z=np.where(active, 1.0, 0.0),
        v=np.where(active, o.rho - 1.0, 0.0),
        mu=np.full(N, float(o.mu_init)),
        rho=np.full(N, float(o.rho)),
        idx=np.arange(N),
        delta=np.zeros(N),
        n_stalled=np.zeros(N, np.int64),
    )


def _residuals(P: _Problem, x: _State) -> _Residuals:
    """Stencil values, gradients and Newton blocks at the iterate (one run of the instruction
    list over every stencil), and the scaled optimality errors (IPOPT's scaling of the dual ones)."""
    st, L = P.st, P.L
    n = x.x.shape[0]
    act = x.act
    lam = P.pair(x.z, -1.0)  # (n, K, Q) z_upper - z_lower: H = 2W + sum lam hess g
    zs, vs = np.where(act, x.z, 1.0), np.where(act, x.v, 1.0)
    sig = np.where(act, 1.0 / (x.r / vs + x.s / zs), 0.0)  # effective S^-1 Z of the elastic pair
    # g, G and the Newton blocks sum lam hess g + sum_o (d_lo + d_up) G_o G_o^T per stencil
    g, G, B = st.full(
        _windows(_padded(x.x, x.hh), L.K),
        x.Rk.reshape(1, -1),
        lam.reshape(n * L.K, st.nq).T,
        P.pair(sig, 1.0).reshape(n * L.K, st.nq).T,
        reuse=True,
    )  # views, valid until the next call
    g = np.ascontiguousarray(g.T).reshape(n, L.K, st.nq)
    G = G.reshape(st.nq, 2 * _ND, n, L.K)  # G[o, 2a + c, n, k]: as the instruction list writes it
    B = B.reshape(-1, n, L.K)
    # the yaw-rate bound cross |c| has no derivative at standstill (|c| = 0): CasADi gives 0/0 there.
    # Such a stencil's yaw-rate constraint is off (gated by the input's speed) and weighs 0, so
    # its terms are 0; an active one that reaches standstill gets no curvature information
    # from that stencil for that step, and the audit still judges the result.
    if not (np.isfinite(G.sum()) and np.isfinite(B.sum())):  # a sum is finite iff every term is (or overflows)
        G = np.nan_to_num(G, nan=0.0, posinf=0.0, neginf=0.0)
        B = np.nan_to_num(B, nan=0.0, posinf=0.0, neginf=0.0)
    c = P.cons(g)
    r_p = np.where(act, c + x.r - x.s, 0.0)
    grad_f = 2.0 * P.wv * (x.x - x.y)
    jtz = _scatter_grad(_jt(-lam, G), L)  # J^T z, J of the lower side = G, of the upper = -G
    scale_d = np.maximum(1.0, (np.abs(x.z).sum(axis=1) + np.abs(x.v).sum(axis=1)) / (100.0 * x.n_act))
    zv = np.where(act, x.z + x.v - x.rho[:, None], 0.0)  # the elastic pair's dual residual (0 where inactive)
    e_dual = np.maximum(np.abs(grad_f - jtz).max(axis=(1, 2)), np.abs(zv).max(axis=1))
    # inactive entries hold s = r = 1, z = v = 0 (and zero steps), so products vanish there
    sz, rv = x.s * x.z, x.r * x.v
    e_elastic = np.where(act, x.r, 0.0).max(axis=1)
    e_primal = np.abs(r_p).max(axis=1)
    e_c = np.maximum(sz.max(axis=1), rv.max(axis=1))
    err = np.maximum.reduce([e_dual / scale_d, e_c / scale_d, e_primal])
    return _Residuals(g, G, B, c, sig, zs, vs, r_p, zv, sz, rv, grad_f, scale_d, e_dual, e_primal, e_c, e_elastic, err)


def _raise_penalty(x: _State, res: _Residuals, stuck: np.ndarray) -> None:
    """Where the penalty problem is solved but its optimum is not feasible (``r > 0``): a
    penalty ten times larger, and the terms of the residuals that depend on it."""
    x.rho = np.where(stuck, x.rho * 10.0, x.rho)
    x.v = np.where(x.act & stuck[:, None], x.v + 9.0 * x.rho[:, None] / 10.0, x.v)
    res.vs, res.rv = np.where(x.act, x.v, 1.0), x.r * x.v
    res.zv = np.where(x.act, x.z + x.v - x.rho[:, None], 0.0)


def _update_barrier(P: _Problem, x: _State, res: _Residuals) -> None:
    """Fiacco-McCormick as IPOPT's monotone mode: ``mu <- max(tol / 10, min(0.2 mu, mu^1.5))``
    once the barrier problem is solved to ``10 mu`` (at most four decreases per iteration)."""
    tol, act, mu = P.o.tol, x.act, x.mu
    # max |s z - mu| over the active entries is max(max sz - mu, mu - min sz): the extremes once
    c_lo = np.minimum(np.where(act, res.sz, np.inf).min(axis=1), np.where(act, res.rv, np.inf).min(axis=1))
    for _ in range(4):
        e_mu = np.maximum(np.maximum(res.e_dual, res.e_primal), np.maximum(res.e_c - mu, mu - c_lo)) / res.scale_d
        dec = e_mu <= 10.0 * mu
        if not dec.any():
            break
        mu = np.where(dec, np.maximum(tol / 10.0, np.minimum(0.2 * mu, mu**1.5)), mu)
    x.mu = mu


def _newton_step(P: _Problem, x: _State, res: _Residuals) -> _Step:
    """The condensed Newton step (module docstring) and the fraction-to-the-boundary lengths.

    ``(H + J^T Sigma J) dx = -grad f + J^T (z + Sigma e)`` on the band matrix, with inertia
    correction; the slack and multiplier steps from ``dx``. A step that is not finite (a singular
    Newton matrix) is replaced by 0."""
    L, S, T = P.L, P.S, P.L.T
    n = x.x.shape[0]
    act, s, r, z = x.act, x.s, x.r, x.z
    m4 = x.mu[:, None]
    cs, cr = np.where(act, m4 - res.sz, 0.0), np.where(act, m4 - res.rv, 0.0)  # complementarity residuals
    e = -res.r_p - (cr + r * res.zv) / res.vs + cs / res.zs  # 0 where inactive (r_p = zv = cs = cr = 0)
    kcoef = z + res.sig * e
    A = assemble_band(res.B, L, np.broadcast_to(2.0 * P.wv, (n, T, 2)).reshape(n, 2 * T))
    rhs = -res.grad_f - _scatter_grad(_jt(P.pair(kcoef, -1.0), res.G), L)  # + J^T kcoef
    dx, delta = regularised_band_solve(A, rhs.reshape(n, 2 * T), x.delta)
    dx = dx.reshape(n, T, 2)
    Gdx = np.einsum("ojnk,jnk->nko", res.G, _gather_diffs(dx, L))
    Jdx = Gdx.reshape(n, -1)[:, S.kq] * S.sign
    dz = res.sig * (e - Jdx)  # 0 where inactive (sig = 0)
    dv = -res.zv - dz  # the steps are 0 where inactive
    ds = (cs - s * dz) / res.zs
    dr = (cr - r * dv) / res.vs
    # a sum is finite iff every term is (or it overflows, which is not a step to take either)
    finite = np.isfinite(dx.sum(axis=(1, 2)) + ds.sum(axis=1) + dr.sum(axis=1) + dz.sum(axis=1) + dv.sum(axis=1))
    if not finite.all():
        bad = ~finite[:, None]
        dx = np.where(~finite[:, None, None], 0.0, dx)
        ds, dr, dz, dv = (np.where(bad, 0.0, a) for a in (ds, dr, dz, dv))
    tau = np.maximum(0.99, 1.0 - x.mu)
    qs, qr = ds / s, dr / r  # relative steps: fraction to the boundary, and the barrier's slope
    alpha_p = np.minimum(_max_step(qs, tau), _max_step(qr, tau))
    alpha_d = np.minimum(_max_step(dz / res.zs, tau), _max_step(dv / res.vs, tau))
    return _Step(dx, ds, dr, dz, dv, qs, qr, alpha_p, alpha_d, delta)


def _line_search(P: _Problem, x: _State, res: _Residuals, d: _Step) -> tuple[np.ndarray, np.ndarray]:
    """Backtracking from ``alpha_p`` (halving, at most 9 times, evaluating only the rejected),
    with a one-entry filter on ``(theta, phi)`` and IPOPT's switching rule (Armijo on ``phi``
    once nearly feasible and the step is a descent). Returns the primal and dual step lengths
    (0 where no step is accepted) and the directional derivative ``D`` of ``phi``."""
    theta_cap = P.o.theta_cap
    mu, rho = x.mu, x.rho
    D = (res.grad_f * d.dx).sum(axis=(1, 2)) + rho * d.dr.sum(axis=1) - mu * (d.qs.sum(axis=1) + d.qr.sum(axis=1))
    theta0 = np.abs(res.r_p).sum(axis=1)
    phi0 = (P.wv * (x.x - x.y) ** 2).sum(axis=(1, 2)) + rho * x.r.sum(axis=1) - mu * np.log(x.s * x.r).sum(axis=1)
    switching = (theta0 <= 1e-4) & (D < 0)

    def accept(th, ph, al, t0, p0, sw, dd):
        armijo = ph <= p0 + 1e-4 * al * dd + 1e-14 * np.abs(p0)  # round-off slack near the optimum
        filt = (th <= (1.0 - 1e-5) * t0) | (ph <= p0 - 1e-5 * t0 + 1e-14 * np.abs(p0))
        return np.where(sw, armijo & (th <= np.maximum(theta_cap, 10.0 * t0)), filt) & (th <= 1e4)

    a_p = d.alpha_p
    th1, ph1 = P.merit(
        x.x + a_p[:, None, None] * d.dx,
        x.s + a_p[:, None] * d.ds,
        x.r + a_p[:, None] * d.dr,
        x.y,
        x.hh,
        x.Rk,
        x.act,
        mu,
        rho,
    )
    alpha = np.where(accept(th1, ph1, a_p, theta0, phi0, switching, D), a_p, 0.0)
    back = np.flatnonzero(alpha == 0.0)
    for step in 0.5 ** np.arange(1, 10):  # halve where rejected, evaluating only those
        if not back.size:
            break
        a_b = a_p[back] * step
        th_b, ph_b = P.merit(
            x.x[back] + a_b[:, None, None] * d.dx[back],
            x.s[back] + a_b[:, None] * d.ds[back],
            x.r[back] + a_b[:, None] * d.dr[back],
            x.y[back],
            x.hh[back],
            x.Rk[back],
            x.act[back],
            mu[back],
            rho[back],
        )
        ok = accept(th_b, ph_b, a_b, theta0[back], phi0[back], switching[back], D[back])
        alpha[back[ok]] = a_b[ok]
        back = back[~ok]
    return alpha, np.where(alpha > 0, d.alpha_d, 0.0), D


def _take_step(x: _State, d: _Step, alpha: np.ndarray, alpha_d: np.ndarray) -> None:
    """Move the iterate; keep the duals within a factor of the central path (IPOPT's
    ``kappa_sigma`` safeguard)."""
    x.n_stalled = np.where(alpha == 0.0, x.n_stalled + 1, 0)
    a3, a4, ad4 = alpha[:, None, None], alpha[:, None], alpha_d[:, None]
    x.x = x.x + a3 * d.dx
    x.r = x.r + a4 * d.dr  # the steps are 0 where inactive
    x.s = x.s + a4 * d.ds
    z = x.z + ad4 * d.dz
    v = x.v + ad4 * d.dv
    m4 = x.mu[:, None]
    q = m4 / x.s
    x.z = np.where(x.act, np.clip(z, 1e-10 * q, 1e10 * q), 0.0)
    q = m4 / x.r
    x.v = np.where(x.act, np.clip(v, 1e-10 * q, 1e10 * q), 0.0)
    x.delta = d.delta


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

        res = _residuals(...)          # values, gradients, Newton blocks; optimality errors
        done / stuck / hopeless        # converged; penalty optimum infeasible; 3 rejected steps
        _raise_penalty(...)            # rho x 10 where stuck
        retire done | hopeless         # their iterate is the result; the others go on
        _update_barrier(...)           # mu
        step = _newton_step(...)       # band Cholesky with inertia correction
        alpha = _line_search(...)      # filter / Armijo backtracking
        _take_step(...)                # move, keep the duals near the central path

    Args:
        y_m: (N, T, 2) inputs.
        h_m: (N, H, 2) fixed history or None.
        dt_s, lim: step and limits.
        w: (T,) objective weights.
        gate: (N, K_a) bool, curvature / yaw-rate constraints on (acceleration indices of the
            kinematics module with this history).
        margin: relative tightening of every bound.
        options: :class:`IPMOptions` (defaults when None).
        feasible_set: the constraints (:data:`kinprior.constraints.feasible_set.FEASIBLE_SET`).
        x0_m: (N, T, 2) the primal start (None: the input); slacks, elastics and multipliers
            start as at the input (``_start``), so a restart from a stalled iterate begins on
            a fresh central path.
    """
    o = options or IPMOptions()
    N, T = y_m.shape[:2]
    H = 0 if h_m is None else h_m.shape[1]
    st = _stencil(float(dt_s), lim, float(margin), feasible_set)
    L = BandLayout(T, H, st.order)
    k_acc = np.flatnonzero(BandLayout(T, H, np.array([1])).exists[:, 0])  # stencils that own an acceleration entry
    if gate.shape != (N, k_acc.size):
        raise ValueError(f"gate must be (N, {k_acc.size}), got {gate.shape}")
    P = _Problem(st, L, _Slots(L, st, k_acc), w, o)
    if x0_m is not None and np.shape(x0_m) != y_m.shape:
        raise ValueError(f"x0_m must have the inputs' shape {y_m.shape}, got {np.shape(x0_m)}")
    x = _start(P, y_m, _history_kept(h_m, N, L), gate, lim, dt_s, x0_m)
    out_x = x.x.copy()
    converged = np.zeros(N, bool)
    iters = np.zeros(N, np.int64)
    violation = np.zeros(N)

    for it in range(o.max_iter):
        res = _residuals(P, x)
        # converged; or stalled (last step rejected) at IPOPT's "acceptable" level
        done = ((res.err <= o.tol) | ((x.n_stalled > 0) & (res.err <= o.acceptable_tol))) & (res.e_elastic <= o.tol)
        stuck = (res.err <= o.tol) & (res.e_elastic > o.tol)  # an optimum of the penalty problem that is not feasible
        if stuck.any():
            _raise_penalty(x, res, stuck)
        # no step accepted 3 times in a row: the state no longer changes, so nothing will; leave it
        # unconverged (for IPOPT) instead of holding the batch
        hopeless = x.n_stalled >= 3
        last = it == o.max_iter - 1
        if done.any() or hopeless.any() or last:
            fin = np.ones(x.x.shape[0], bool) if last else (done | hopeless)
            out_x[x.idx[fin]] = x.x[fin]
            converged[x.idx[fin]] = done[fin]
            iters[x.idx[fin]] = it
            violation[x.idx[fin]] = res.e_elastic[fin]
            if fin.all():
                break
            x.keep(~fin)
            res.keep(~fin)
        _update_barrier(P, x, res)
        step = _newton_step(P, x, res)
        alpha, alpha_d, D = _line_search(P, x, res, step)
        _take_step(x, step, alpha, alpha_d)
        iters[x.idx] = it + 1
        if o.verbose:
            print(
                f"it {it:3d} n {x.x.shape[0]:4d} err {res.err[0]:.2e} el {res.e_elastic[0]:.1e} mu {x.mu[0]:.1e} "
                f"a_p {step.alpha_p[0]:.3f} a {alpha[0]:.3e} a_d {alpha_d[0]:.3f} delta {step.delta[0]:.1e} "
                f"f {(w[:, None] * (x.x[0] - x.y[0]) ** 2).sum():.4f} D {D[0]:.2e}"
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
