"""The interior point's band algebra: the stencils' layout over the padded positions, the lifts
between a stencil's differences and the positions, and the banded Newton matrix with its
Cholesky factorisation and inertia correction.

Layout: the ``N`` trajectories' positions are padded to ``q = [history kept (<= 3), x, last point
twice]`` (:func:`padded`); stencil ``k`` is the 4 points ``q_k .. q_{k+3}``, a function of its 3
differences ``d_a = q_{a+1} - q_a`` (:func:`windows`); :class:`BandLayout` says which stencil rows
exist for one (T, H).

Structure: the stencils' blocks are summed into a band matrix C over the differences and lifted
to the positions, ``A = D^T C D`` (D the difference operator); A couples only points within 3
steps (half bandwidth :data:`BAND` = 7 variables). The batch's matrices are one block-diagonal
band matrix, factorised by one call of LAPACK's banded Cholesky (:func:`regularised_band_solve`):
``delta I`` is added where the factorisation fails, per trajectory (IPOPT's rule for the next
trial value).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "BAND",
    "DBAND",
    "ND",
    "W",
    "BandLayout",
    "assemble_band",
    "gather_diffs",
    "history_kept",
    "padded",
    "regularised_band_solve",
    "scatter_grad",
    "windows",
]

#: Points per stencil.
W = 4
#: Differences per stencil: the stencil functions' variables are ``d_a = q_{a+1} - q_a``.
ND = W - 1


def padded(x: np.ndarray, hist: np.ndarray) -> np.ndarray:
    """(N, T, 2) and the (N, <= 3, 2) history kept -> ``q = [history, x, last point twice]`` (the
    two pad points complete the last stencils; what they touch is masked out)."""
    return np.concatenate([hist, x, np.repeat(x[:, -1:], 2, axis=1)], axis=1)


def history_kept(h_m: np.ndarray | None, N: int, L: BandLayout) -> np.ndarray:
    """The last ``L.H`` (<= 3) history points: no constraint touches an earlier one."""
    return np.zeros((N, 0, 2)) if h_m is None else h_m[:, h_m.shape[1] - L.H :]


def windows(q: np.ndarray, n_win: int) -> np.ndarray:
    """(N, Q, 2) padded positions -> (6, N * n_win) stencils' differences, ``(dx0, dy0, dx1, ...)``."""
    N = q.shape[0]
    dq = np.diff(q, axis=1)
    w = np.stack([dq[:, a : a + n_win] for a in range(ND)], axis=2)  # (N, K, 3, 2)
    return w.reshape(N * n_win, 2 * ND).T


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


def scatter_grad(Gp: np.ndarray, L: BandLayout) -> np.ndarray:
    """(6, N, K) per-stencil gradients in the stencil's differences (row ``2a + c``: difference
    a, coordinate c) -> (N, T, 2) gradient in the predicted positions.

    With ``d_j = q_{j+1} - q_j``: ``dF/dq_j = dF/dd_{j-1} - dF/dd_j``."""
    N = Gp.shape[1]
    gd = np.zeros((N, L.K + ND + 1, 2))  # row j + 1: dF/dd_j (row 0: d_{-1}, none)
    for a in range(ND):
        gd[:, 1 + a : 1 + a + L.K] += Gp[2 * a : 2 * a + 2].transpose(1, 2, 0)
    return gd[:, L.H : L.H + L.T] - gd[:, L.H + 1 : L.H + L.T + 1]


def gather_diffs(dx: np.ndarray, L: BandLayout) -> np.ndarray:
    """(N, T, 2) position steps -> (6, N, K) steps of each stencil's differences (row ``2a + c``;
    history and pad points do not move)."""
    N = dx.shape[0]
    q = np.zeros((N, L.K + W - 1, 2))
    q[:, L.H : L.H + L.T] = dx
    return np.ascontiguousarray(windows(q, L.K).reshape(2 * ND, N, L.K))


#: Half bandwidth of the Newton matrix in variables: points within 3 steps, 2 coordinates each.
BAND = 2 * (W - 1) + 1


#: ... and of its blocks in the differences: differences within 2 steps.
DBAND = 2 * (ND - 1) + 1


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
    m = 2 * (L.K + ND - 1)  # the padded positions' differences, 2 coordinates each
    # cb[:, o, 2 + j] = C[j - o, j]; 2 zero columns each side and 4 zero offsets above for the shifts
    cb = np.zeros((N, BAND + 3, m + 4))
    # entries on the same band row whose columns have the same parity differ by whole stencils:
    # summed in stencil space first (contiguous), then written to every other column once
    tri_index = {(p, q): e for e, (p, q) in enumerate((p, q) for p in range(2 * ND) for q in range(p + 1))}
    for o in range(2 * ND):
        for par in range(2):
            ps = [p for p in range(o, 2 * ND) if p % 2 == par]
            if not ps:
                continue
            acc = np.zeros((N, L.K + ND - 1))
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
