"""The reference smoother: filterpy's ``KalmanFilter`` on the 6-state ``[x, vx, ax, y, vy, ay]``.

The same equations as :mod:`kinprior.smoothing.batched` (:mod:`kinprior.smoothing.model`), one
track at a time, through ``filterpy.kalman.KalmanFilter.batch_filter`` + ``rts_smoother``; with
the stationary model of :mod:`kinprior.smoothing.stationary` on a second filterpy filter.
"""

from __future__ import annotations

import numpy as np

from kinprior.constraints import gate_speed_mps
from kinprior.core.limits import default_limits
from kinprior.core.tracks import Track
from kinprior.smoothing.assemble import assemble_batch
from kinprior.smoothing.model import SmoothedTrack, SmootherNoise, StateIndex, check_track, transition_matrix
from kinprior.smoothing.presets import DEFAULT_NOISE
from kinprior.smoothing.stationary import apply_stationary, choose_stationary

__all__ = ["smooth_track_filterpy"]


def _prior_position_var(t: np.ndarray, observed: np.ndarray, noise: SmootherNoise) -> float:
    """Prior position variance at the first row: measurement noise, plus the drift allowed by
    the prior speed when the first rows are missed observations."""
    first = int(np.argmax(observed))
    lag = t[first] - t[0]
    return (noise.sigma_position_m + noise.initial_speed_std_mps * lag) ** 2


def _filterpy_log_likelihood(zs: list, means_p: np.ndarray, covs_p: np.ndarray, H: np.ndarray, R: np.ndarray) -> float:
    """Innovation log-likelihood of a filterpy ``batch_filter`` run over the observed rows after
    the first: ``sum_k log N(z_k; H x^-_k, S_k)``, ``S_k = H P^-_k H^T + R``, i.e.
    ``-1/2 sum_k [log det(2 pi S_k) + y_k^T S_k^-1 y_k]`` (numpy; ``filterpy.stats.logpdf`` gives
    the same through scipy at ~1 ms a call, which would dominate the reference's run time)."""
    total = 0.0
    for k in [k for k, z in enumerate(zs) if z is not None][1:]:
        y = zs[k] - H @ means_p[k]
        S = H @ covs_p[k] @ H.T + R
        total += -0.5 * (np.linalg.slogdet(2.0 * np.pi * S)[1] + y @ np.linalg.solve(S, y))
    return float(total)


def smooth_track_filterpy(
    track: Track, noise: SmootherNoise | None = None, detect_stationary: bool = True
) -> SmoothedTrack:
    """Reference smoother for one track on ``filterpy.kalman.KalmanFilter`` (see module doc).

    With ``detect_stationary`` a second filterpy filter runs the stationary model (state
    ``[x, y]``, ``F = I``, ``Q = 0``) and :func:`choose_stationary` picks between the two by their
    innovation likelihoods (``filterpy.stats.logpdf``).

    Per-step F and Q are passed to ``batch_filter`` (whose default ``update_first=False`` predicts
    before each update, so ``Fs[0] = I``, ``Qs[0] = 0`` makes x0/P0 the prior *at* the first row)
    and to the method ``KalmanFilter.rts_smoother``, which uses ``Fs[k+1]`` to go from k to k+1.
    Full matrices are always assigned (a scalar ``kf.R`` would be added to every entry).
    """
    from filterpy.common import Q_continuous_white_noise
    from filterpy.kalman import KalmanFilter

    check_track(track)
    noise = noise or DEFAULT_NOISE[track.object_class]
    t, z = track.timestamps_s, track.positions_m
    observed = track.observed
    origin = z[int(np.argmax(observed))].copy()
    S = StateIndex
    kf = KalmanFilter(dim_x=6, dim_z=2)
    kf.H = np.zeros((2, 6))
    kf.H[0, S.X] = kf.H[1, S.Y] = 1.0
    kf.R = np.eye(2) * noise.sigma_position_m**2
    kf.x = np.zeros(6)
    P0 = np.zeros((6, 6))
    P0[S.X, S.X] = P0[S.Y, S.Y] = _prior_position_var(t, observed, noise)
    P0[S.VX, S.VX] = P0[S.VY, S.VY] = noise.initial_speed_std_mps**2
    P0[S.AX, S.AX] = P0[S.AY, S.AY] = noise.initial_acceleration_std_mps2**2
    kf.P = P0
    q = noise.sigma_jerk_mps3**2
    Fs, Qs = [np.eye(6)], [np.zeros((6, 6))]
    for dt in np.diff(t):
        F = np.eye(6)
        F[np.ix_([S.X, S.VX, S.AX], [S.X, S.VX, S.AX])] = transition_matrix(np.asarray(dt))
        F[np.ix_([S.Y, S.VY, S.AY], [S.Y, S.VY, S.AY])] = transition_matrix(np.asarray(dt))
        Fs.append(F)
        Qs.append(Q_continuous_white_noise(dim=3, dt=float(dt), spectral_density=q, block_size=2))
    zs = [None if not observed[k] else z[k] - origin for k in range(t.size)]
    means, covs, means_p, covs_p = kf.batch_filter(zs, Fs=Fs, Qs=Qs)
    xs, Ps, _, _ = kf.rts_smoother(means, covs, Fs=Fs, Qs=Qs)
    states = np.stack([xs[:, 0:3], xs[:, 3:6]], axis=-1)[None]  # (1, T, 3, 2)
    cov_axis = Ps[None, :, 0:3, 0:3]
    stationary = np.zeros(1, dtype=bool)
    if detect_stationary:
        ks = KalmanFilter(dim_x=2, dim_z=2)
        ks.F, ks.H, ks.Q = np.eye(2), np.eye(2), np.zeros((2, 2))
        ks.R = np.eye(2) * noise.sigma_position_m**2
        ks.x, ks.P = np.zeros(2), np.eye(2) * P0[S.X, S.X]
        s_means, s_covs, s_means_p, s_covs_p = ks.batch_filter(
            zs, Fs=[np.eye(2)] * t.size, Qs=[np.zeros((2, 2))] * t.size
        )
        s_xs, s_Ps, _, _ = ks.rts_smoother(s_means, s_covs, Fs=[np.eye(2)] * t.size, Qs=[np.zeros((2, 2))] * t.size)
        ll_ca = _filterpy_log_likelihood(zs, means_p, covs_p, kf.H, kf.R)
        ll_st = _filterpy_log_likelihood(zs, s_means_p, s_covs_p, ks.H, ks.R)
        max_speed = float(np.hypot(xs[:, S.VX], xs[:, S.VY]).max())
        gate = gate_speed_mps(default_limits(track.object_class))
        stationary = choose_stationary(np.array([ll_ca]), np.array([ll_st]), np.array([max_speed]), gate)
        states, cov_axis = apply_stationary(states, cov_axis, stationary, s_xs[-1][None], s_Ps[-1][None, 0, 0])
    return assemble_batch([track], origin[None], states, cov_axis, stationary)[0]
