"""From the smoothed states of N padded tracks to one :class:`SmoothedTrack` per track.

Both smoothing paths (batched and filterpy) end here: the derived quantities (jerk, speed, heading,
curvature, yaw rate, longitudinal and lateral acceleration, marginal stds) are computed for all
tracks at once on the padded arrays, then cut back to each track's rows.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from kinprior import kinematics as K
from kinprior.core.tracks import Track
from kinprior.smoothing.gating import gate_curvature, gate_speeds, hold_heading
from kinprior.smoothing.model import SmoothedTrack

__all__ = ["assemble_batch"]


def _padded_times_and_yaw(tracks: Sequence[Track], T: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, T) times (padding rows: any increasing times after the last), (N, T) box yaw (0 where
    not given) and (N,) bool: whether the track has a box yaw."""
    N = len(tracks)
    t = np.zeros((N, T))
    yaw = np.zeros((N, T))
    has_yaw = np.zeros(N, dtype=bool)
    for i, tr in enumerate(tracks):
        n = tr.timestamps_s.size
        t[i, :n] = tr.timestamps_s
        t[i, n:] = tr.timestamps_s[-1] + np.arange(1, T - n + 1)  # padding: any increasing times
        if tr.yaw_rad is not None:
            yaw[i, :n], has_yaw[i] = tr.yaw_rad, True
    return t, yaw, has_yaw


def _jerk(tracks: Sequence[Track], acc: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(N, T, 2) acceleration, (N, T) times -> (N, T, 2) jerk at each row: the mean of the forward
    differences ``(a_{k+1} - a_k) / dt_k`` on either side (one-sided at a track's first and last row)."""
    T = acc.shape[1]
    d = np.swapaxes(K.difference(np.swapaxes(acc, 1, 2), np.diff(t, axis=1)[:, None, :]), 1, 2)
    jerk = np.zeros_like(acc)
    if T >= 3:
        jerk[:, 1:-1] = np.swapaxes(K.central_average(np.swapaxes(d, 1, 2)), 1, 2)
    for i, tr in enumerate(tracks):
        n = tr.timestamps_s.size
        if n >= 2:
            jerk[i, 0], jerk[i, n - 1] = d[i, 0], d[i, n - 2]
    return jerk


def _flags(track: Track, observed: np.ndarray, defined: bool, stationary: bool) -> list[str]:
    """The reader's flags of ``track`` plus what the smoother could not estimate (fewer than 2 or 3
    observations, no defined heading) and ``stationary`` where that model was chosen."""
    flags = list(track.flags)
    n_obs = int(observed.sum())
    if n_obs < 2:
        flags.append("single_observation")
    if n_obs < 3:
        flags.append("no_acceleration")
    if not defined:
        flags.append("heading_undefined")
    if stationary:
        flags.append("stationary")
    return flags


def assemble_batch(
    tracks: Sequence[Track],
    origins: np.ndarray,
    states: np.ndarray,
    cov_axis: np.ndarray,
    stationary: np.ndarray | None = None,
) -> list[SmoothedTrack]:
    """Derived quantities for N padded tracks at once, then one SmoothedTrack per track.

    Args:
        tracks: the N input tracks.
        origins: (N, 2) subtracted origins.
        states: (N, T, 3, 2) smoothed [p, v, a] per axis.
        cov_axis: (N, T, 3, 3) per-axis covariance (both axes share it).
        stationary: optional (N,) bool, tracks the stationary model was chosen for (flagged).
    """
    T = states.shape[1]
    t, yaw, has_yaw = _padded_times_and_yaw(tracks, T)
    v_min = gate_speeds(tracks)
    observed = [tr.observed for tr in tracks]
    pos = states[:, :, 0, :] + origins[:, None, :]
    vel, acc = states[:, :, 1, :], states[:, :, 2, :]
    jerk = _jerk(tracks, acc, t)
    speed = K.speed(vel)
    heading, defined = hold_heading(K.heading(vel), speed, v_min[:, None], np.where(has_yaw[:, None], yaw, np.nan))
    lon, lat = K.longitudinal_lateral(vel, acc)
    pstd, vstd, astd = (np.repeat(np.sqrt(cov_axis[..., j, j])[..., None], 2, axis=-1) for j in range(3))
    curv = gate_curvature(K.curvature(vel, acc), speed, vstd[..., 0], astd[..., 0], v_min[:, None])
    omega = curv * speed  # omega = kappa |v|, as kinematics.yaw_rate
    # delta method: var(|v|) = u^T P_vv u = P_v (u_x^2 + u_y^2) = P_v, axes independent and equal
    out = []
    for i, tr in enumerate(tracks):
        n = tr.timestamps_s.size
        out.append(
            SmoothedTrack(
                track_id=tr.track_id,
                object_class=tr.object_class,
                timestamps_s=tr.timestamps_s,
                observed=observed[i],
                position_m=pos[i, :n],
                velocity_mps=vel[i, :n],
                acceleration_mps2=acc[i, :n],
                jerk_mps3=jerk[i, :n],
                speed_mps=speed[i, :n],
                heading_rad=heading[i, :n],
                curvature_1pm=curv[i, :n],
                yaw_rate_radps=omega[i, :n],
                longitudinal_acceleration_mps2=lon[i, :n],
                lateral_acceleration_mps2=lat[i, :n],
                covariance_axis=cov_axis[i, :n],
                position_std_m=pstd[i, :n],
                velocity_std_mps=vstd[i, :n],
                acceleration_std_mps2=astd[i, :n],
                speed_std_mps=vstd[i, :n, 0],
                flags=_flags(tr, observed[i], bool(defined[i]), stationary is not None and bool(stationary[i])),
            )
        )
    return out
