"""The interior point's iterate: the slot axis of the one-sided constraints, the state of the
trajectories still running, its residuals, the barrier and penalty updates, the Newton step, the
line search and the step taken (the loop over them: :mod:`kinprior.projection.loop`).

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
  once the barrier problem is solved to ``10 mu`` (:func:`update_barrier`);
* inertia: ``delta I`` added where the Cholesky fails, per trajectory
  (:func:`kinprior.projection.band.regularised_band_solve`);
* fraction to the boundary ``max(0.99, 1 - mu)``; backtracking with a one-entry filter on
  ``theta = |c + r - s|_1`` and ``phi = f + rho sum r - mu sum (log s + log r)``, and IPOPT's
  switching rule (Armijo on ``phi`` once nearly feasible and the step is a descent) (:func:`line_search`);
* at standstill the yaw-rate bound's ``cross |c|`` has no derivative (0/0 in the instruction
  list): those terms are zeroed (:func:`residuals`), and a step that is not finite is not taken
  (:func:`newton_step`).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from kinprior.core.limits import AgentLimits
from kinprior.projection.band import (
    ND,
    BandLayout,
    assemble_band,
    gather_diffs,
    padded,
    regularised_band_solve,
    scatter_grad,
    windows,
)
from kinprior.projection.options import IPMOptions
from kinprior.projection.stencil import Stencil, reference

__all__ = [
    "Problem",
    "Residuals",
    "Slots",
    "State",
    "Step",
    "line_search",
    "newton_step",
    "raise_penalty",
    "residuals",
    "start",
    "take_step",
    "update_barrier",
]


class Slots:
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

    def __init__(self, L: BandLayout, st: Stencil, k_acc: np.ndarray) -> None:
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


class Problem:
    """What one :func:`kinprior.projection.loop.solve` call holds fixed: the stencil functions, the
    index bookkeeping, the objective weights and the options; with the maps between the slot axis
    and the stencil rows."""

    def __init__(self, st: Stencil, L: BandLayout, S: Slots, w: np.ndarray, options: IPMOptions) -> None:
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
        g = self.st.value(windows(padded(x, hh), self.L.K), Rk.reshape(1, -1), reuse=True)[0]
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
class State:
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
class Residuals:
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
class Step:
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


def start(
    P: Problem,
    y_m: np.ndarray,
    hist: np.ndarray,
    gate: np.ndarray,
    lim: AgentLimits,
    dt_s: float,
    x0_m: np.ndarray | None = None,
) -> State:
    """The elastic start at the input (or at ``x0_m``): ``s = max(c, 0) + kappa_s``,
    ``r = s - c >= kappa_s``, so the start is interior whatever it violates; ``z = 1``, ``v = rho - 1``."""
    o, S = P.o, P.S
    N = y_m.shape[0]
    active = np.ones((N, S.M + 1), bool)
    active[:, S.M] = False  # the dummy slot
    active[:, S.gated] = gate[:, S.gate_col]
    x = y_m.copy() if x0_m is None else np.array(x0_m, dtype=float)
    Rk = reference(padded(y_m, hist), P.L.K, dt_s, lim)  # (N, K), the input's, fixed: the product forms' scale
    c = P.constraint_values(x, hist, Rk)
    s = np.where(active, np.maximum(c, 0.0) + o.kappa_s, 1.0)
    return State(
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


def residuals(P: Problem, x: State) -> Residuals:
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
        windows(padded(x.x, x.hh), L.K),
        x.Rk.reshape(1, -1),
        lam.reshape(n * L.K, st.nq).T,
        P.pair(sig, 1.0).reshape(n * L.K, st.nq).T,
        reuse=True,
    )  # views, valid until the next call
    g = np.ascontiguousarray(g.T).reshape(n, L.K, st.nq)
    G = G.reshape(st.nq, 2 * ND, n, L.K)  # G[o, 2a + c, n, k]: as the instruction list writes it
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
    jtz = scatter_grad(_jt(-lam, G), L)  # J^T z, J of the lower side = G, of the upper = -G
    scale_d = np.maximum(1.0, (np.abs(x.z).sum(axis=1) + np.abs(x.v).sum(axis=1)) / (100.0 * x.n_act))
    zv = np.where(act, x.z + x.v - x.rho[:, None], 0.0)  # the elastic pair's dual residual (0 where inactive)
    e_dual = np.maximum(np.abs(grad_f - jtz).max(axis=(1, 2)), np.abs(zv).max(axis=1))
    # inactive entries hold s = r = 1, z = v = 0 (and zero steps), so products vanish there
    sz, rv = x.s * x.z, x.r * x.v
    e_elastic = np.where(act, x.r, 0.0).max(axis=1)
    e_primal = np.abs(r_p).max(axis=1)
    e_c = np.maximum(sz.max(axis=1), rv.max(axis=1))
    err = np.maximum.reduce([e_dual / scale_d, e_c / scale_d, e_primal])
    return Residuals(g, G, B, c, sig, zs, vs, r_p, zv, sz, rv, grad_f, scale_d, e_dual, e_primal, e_c, e_elastic, err)


def raise_penalty(x: State, res: Residuals, stuck: np.ndarray) -> None:
    """Where the penalty problem is solved but its optimum is not feasible (``r > 0``): a
    penalty ten times larger, and the terms of the residuals that depend on it."""
    x.rho = np.where(stuck, x.rho * 10.0, x.rho)
    x.v = np.where(x.act & stuck[:, None], x.v + 9.0 * x.rho[:, None] / 10.0, x.v)
    res.vs, res.rv = np.where(x.act, x.v, 1.0), x.r * x.v
    res.zv = np.where(x.act, x.z + x.v - x.rho[:, None], 0.0)


def update_barrier(P: Problem, x: State, res: Residuals) -> None:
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


def newton_step(P: Problem, x: State, res: Residuals) -> Step:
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
    rhs = -res.grad_f - scatter_grad(_jt(P.pair(kcoef, -1.0), res.G), L)  # + J^T kcoef
    dx, delta = regularised_band_solve(A, rhs.reshape(n, 2 * T), x.delta)
    dx = dx.reshape(n, T, 2)
    Gdx = np.einsum("ojnk,jnk->nko", res.G, gather_diffs(dx, L))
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
    return Step(dx, ds, dr, dz, dv, qs, qr, alpha_p, alpha_d, delta)


def line_search(P: Problem, x: State, res: Residuals, d: Step) -> tuple[np.ndarray, np.ndarray]:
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


def take_step(x: State, d: Step, alpha: np.ndarray, alpha_d: np.ndarray) -> None:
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


def _jt(m: np.ndarray, G: np.ndarray) -> np.ndarray:
    """(N, K, 9) multipliers and (9, 6, N, K) stencil Jacobians -> (6, N, K) ``sum_o m_o grad g_o``."""
    return np.einsum("onk,ojnk->jnk", np.ascontiguousarray(m.transpose(2, 0, 1)), G)


def _max_step(q: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Largest alpha <= 1 with ``v + alpha dv >= (1 - tau) v`` (v > 0) for every entry, per
    trajectory (axis 0), from the relative steps ``q = dv / v``: ``alpha (-q) <= tau``, so
    ``min(1, tau / max(-q))``."""
    worst = -np.min(q, axis=tuple(range(1, q.ndim)))
    with np.errstate(divide="ignore"):
        return np.where(worst > 0, np.minimum(1.0, tau / np.maximum(worst, 1e-300)), 1.0)
