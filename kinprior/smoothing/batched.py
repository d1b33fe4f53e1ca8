"""The constant-acceleration Kalman filter + RTS smoother in numpy, vectorised over tracks.

The equations of :mod:`kinprior.smoothing.model`, on a structure of arrays with the track axis
last: the 3x3 per-axis covariance is shared by both axes (it does not depend on the
measurements), and the update is in Joseph form, as filterpy's. :func:`pack_tracks` pads tracks
into the arrays :func:`smooth_batch` takes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from kinprior.core.tracks import Track
from kinprior.smoothing.model import SmootherNoise, process_noise

__all__ = ["BatchResult", "pack_tracks", "smooth_batch"]


def _F_rows(A: np.ndarray, d: np.ndarray, h: np.ndarray) -> np.ndarray:
    """``F A`` for F = [[1, d, h], [0, 1, d], [0, 0, 1]]; A (3, m, N), d and h (N,)."""
    out = A.copy()
    out[0] += d * A[1] + h * A[2]
    out[1] += d * A[2]
    return out


def _F_cols(A: np.ndarray, d: np.ndarray, h: np.ndarray) -> np.ndarray:
    """``A F^T`` for A (3, 3, N)."""
    out = A.copy()
    out[:, 0] += d * A[:, 1] + h * A[:, 2]
    out[:, 1] += d * A[:, 2]
    return out


def _matmul3(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """(3, 3, N) @ (3, m, N) per track: ``C_ij = sum_k A_ik B_kj``."""
    return (A[:, :, None, :] * B[None, :, :, :]).sum(axis=1)


def _inv_sym3(A: np.ndarray) -> np.ndarray:
    """(3, 3, N) symmetric positive definite -> inverse, by the adjugate (vectorised closed
    form; the RTS gain's only inverse)."""
    a, b, c = A[0, 0], A[0, 1], A[0, 2]
    d, e, f = A[1, 1], A[1, 2], A[2, 2]
    c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
    c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * c00 + b * c01 + c * c02
    return np.stack([c00, c01, c02, c01, c11, c12, c02, c12, c22]).reshape(3, 3, -1) / det


@dataclass
class BatchResult:
    """Raw output of :func:`smooth_batch`.

    Notation: N tracks, T padded rows, per axis state [p, v, a].

    Attributes:
        states: (N, T, 3, 2) smoothed [p, v, a] for the x and y axes (origin subtracted).
        covariance: (N, T, 3, 3) smoothed per-axis covariance (shared by both axes).
        filtered_states: (N, T, 3, 2) causal filter estimates (what the descriptor may use).
        filtered_covariance: (N, T, 3, 3).
        innovation: (N, T, 2) measurement residuals before each update (0 where missed).
        innovation_var: (N, T) their variance (per axis).
    """

    states: np.ndarray
    covariance: np.ndarray
    filtered_states: np.ndarray
    filtered_covariance: np.ndarray
    innovation: np.ndarray
    innovation_var: np.ndarray


def _filter_forward(
    x: np.ndarray,
    P: np.ndarray,
    dt: np.ndarray,
    half_dt2: np.ndarray,
    Qm: np.ndarray,
    r2: np.ndarray,
    obs: np.ndarray,
    z: np.ndarray,
) -> tuple[np.ndarray, ...]:
    """The causal filter from the prior ``x`` (3, 2, N), ``P`` (3, 3, N) over T rows: ``dt``,
    ``half_dt2``, ``obs`` (T, N), ``Qm`` (T, 3, 3, N), ``r2`` (N,), ``z`` (T, 2, N). Returns the
    filtered ``xs_f`` (T, 3, 2, N), ``Ps_f`` (T, 3, 3, N), the predicted ``xs_p``, ``Ps_p`` (same
    shapes), the innovations (T, 2, N) and their variance (T, N)."""
    T, N = obs.shape
    xs_f = np.empty((T, 3, 2, N))
    Ps_f = np.empty((T, 3, 3, N))
    xs_p = np.empty((T, 3, 2, N))
    Ps_p = np.empty((T, 3, 3, N))
    innov = np.empty((T, 2, N))
    innov_var = np.empty((T, N))
    for k in range(T):
        d, h = dt[k], half_dt2[k]
        # predict: x = F x ; P = F P F^T + Q, F = [[1, d, d^2/2], [0, 1, d], [0, 0, 1]]
        x = _F_rows(x, d, h)
        P = _F_cols(_F_rows(P, d, h), d, h) + Qm[k]
        xs_p[k], Ps_p[k] = x, P
        # update, scalar measurement of p per axis: S = P00 + r^2, K = P[:, 0] / S
        # (a missed row gets gain 0, which leaves x and P exactly as predicted)
        m = obs[k]
        S = P[0, 0] + r2
        gain = P[:, 0] * (m / S)  # (3, N)
        y = (z[k] - x[0]) * m  # (2, N)
        x = x + gain[:, None, :] * y[None, :, :]
        # Joseph form, as filterpy: P = (I - K H) P (I - K H)^T + K R K^T with H = e_0, i.e.
        # P_ij - K_i P_0j - P_i0 K_j + K_i K_j (P_00 + r^2)
        KP = gain[:, None, :] * P[0][None, :, :]
        P = P - KP - KP.transpose(1, 0, 2) + gain[:, None, :] * gain[None, :, :] * S
        innov[k], innov_var[k] = y, S * m
        xs_f[k], Ps_f[k] = x, P
    return xs_f, Ps_f, xs_p, Ps_p, innov, innov_var


def _smooth_backward(
    xs_f: np.ndarray, Ps_f: np.ndarray, xs_p: np.ndarray, Ps_p: np.ndarray, dt: np.ndarray, half_dt2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The RTS pass over the outputs of :func:`_filter_forward` -> smoothed (T, 3, 2, N), (T, 3, 3, N)."""
    T = xs_f.shape[0]
    xs, Ps = xs_f.copy(), Ps_f.copy()
    for k in range(T - 2, -1, -1):
        # C = P_k F_{k+1}^T (P^-_{k+1})^-1 ; x_k += C (x_{k+1} - x^-_{k+1})
        # P_k += C (P_{k+1} - P^-_{k+1}) C^T
        C = _matmul3(_F_cols(Ps_f[k], dt[k + 1], half_dt2[k + 1]), _inv_sym3(Ps_p[k + 1]))
        xs[k] = xs_f[k] + _matmul3(C, xs[k + 1] - xs_p[k + 1])
        Ps[k] = Ps_f[k] + _matmul3(_matmul3(C, Ps[k + 1] - Ps_p[k + 1]), C.transpose(1, 0, 2))
    return xs, Ps


def _to_user(a: np.ndarray) -> np.ndarray:
    """(T, ..., N) -> (N, T, ...), contiguous."""
    return np.ascontiguousarray(np.moveaxis(a, -1, 0))


def smooth_batch(
    dt_s: np.ndarray,
    z_m: np.ndarray,
    observed: np.ndarray,
    sigma_position_m: np.ndarray | float,
    sigma_jerk_mps3: np.ndarray | float,
    prior_position_var_m2: np.ndarray | float,
    prior_velocity_var: np.ndarray | float,
    prior_acceleration_var: np.ndarray | float,
    smooth: bool = True,
) -> BatchResult:
    """Vectorised CA Kalman filter + RTS smoother over N tracks.

    Args:
        dt_s: (N, T) time from row k-1 to row k; ``dt_s[:, 0]`` is ignored (the prior is at row
            0). Padding rows after a track's end must have ``dt = 0`` and ``observed = False``;
            they then change nothing.
        z_m: (N, T, 2) measured positions, origin already subtracted (ignored where missed).
        observed: (N, T) bool.
        sigma_position_m, sigma_jerk_mps3: scalars or (N,) noise per track.
        prior_position_var_m2, prior_velocity_var, prior_acceleration_var: scalars or (N,),
            the prior at row 0 (mean: zero position, velocity, acceleration).
        smooth: False returns the filter only (``states`` = filtered).

    Returns:
        A :class:`BatchResult`.
    """
    # Layout: structure of arrays with the track axis last, so every operation below is on
    # contiguous (N,) rows: x (3, 2, N) = [p, v, a] x [axis x, axis y]; P (3, 3, N).
    N, T = observed.shape
    dt = np.array(dt_s, dtype=np.float64, copy=True).T  # (T, N)
    dt[0] = 0.0
    half_dt2 = 0.5 * dt**2
    q = np.broadcast_to(np.asarray(sigma_jerk_mps3, dtype=np.float64) ** 2, (N,))
    Qm = np.moveaxis(process_noise(dt, q[None, :]), 1, -1)  # (T, 3, 3, N)
    r2 = np.broadcast_to(np.asarray(sigma_position_m, dtype=np.float64) ** 2, (N,))
    obs = observed.T.astype(np.float64)  # (T, N)
    z = np.where(observed[..., None], z_m, 0.0).transpose(1, 2, 0)  # (T, 2, N)

    x = np.zeros((3, 2, N))
    P = np.zeros((3, 3, N))
    P[0, 0] = prior_position_var_m2
    P[1, 1] = prior_velocity_var
    P[2, 2] = prior_acceleration_var
    xs_f, Ps_f, xs_p, Ps_p, innov, innov_var = _filter_forward(x, P, dt, half_dt2, Qm, r2, obs, z)
    if smooth:
        xs, Ps = _smooth_backward(xs_f, Ps_f, xs_p, Ps_p, dt, half_dt2)
    else:
        xs, Ps = xs_f, Ps_f
    return BatchResult(
        states=_to_user(xs),
        covariance=_to_user(Ps),
        filtered_states=_to_user(xs_f),
        filtered_covariance=_to_user(Ps_f),
        innovation=_to_user(innov),
        innovation_var=np.ascontiguousarray(innov_var.T),
    )


def pack_tracks(tracks: Sequence[Track], noises: Sequence[SmootherNoise]) -> dict[str, np.ndarray]:
    """Pad tracks into the arrays :func:`smooth_batch` takes (vectorised over all rows)."""
    N = len(tracks)
    lengths = np.array([tr.timestamps_s.size for tr in tracks])
    T = int(lengths.max())
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    t_all = np.concatenate([tr.timestamps_s for tr in tracks])
    p_all = np.concatenate([tr.positions_m for tr in tracks])
    row = np.repeat(np.arange(N), lengths)
    col = np.arange(t_all.size) - np.repeat(starts, lengths)
    obs_all = ~np.isnan(p_all[:, 0])
    first_obs = np.minimum.reduceat(np.where(obs_all, np.arange(t_all.size), t_all.size), starts)
    origins = p_all[first_obs]
    dt = np.zeros((N, T))
    step = np.diff(t_all, prepend=t_all[0])
    step[starts] = 0.0
    dt[row, col] = step
    z = np.zeros((N, T, 2))
    z[row, col] = np.where(obs_all[:, None], p_all - origins[row], 0.0)
    observed = np.zeros((N, T), dtype=bool)
    observed[row, col] = obs_all
    sigma_p = np.array([nz.sigma_position_m for nz in noises])
    speed_std = np.array([nz.initial_speed_std_mps for nz in noises])
    lag = t_all[first_obs] - t_all[starts]
    return {
        "dt_s": dt,
        "z_m": z,
        "observed": observed,
        "origins": origins,
        "sigma_position_m": sigma_p,
        "sigma_jerk_mps3": np.array([nz.sigma_jerk_mps3 for nz in noises]),
        # as filterpy_path's prior: measurement noise plus the prior speed times the lead-in gap
        "prior_position_var_m2": (sigma_p + speed_std * lag) ** 2,
        "prior_velocity_var": speed_std**2,
        "prior_acceleration_var": np.array([nz.initial_acceleration_std_mps2**2 for nz in noises]),
    }
