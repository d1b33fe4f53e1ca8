"""Track smoothing: constant-acceleration Kalman filter + Rauch-Tung-Striebel smoother.

Model, per axis (x and y independent, same noise), state ``s = [p, v, a]``::

    s_{k+1} = F(dt_k) s_k + w_k,   F(dt) = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]]
    z_k     = p_k + n_k,           n_k ~ N(0, sigma_position^2)

with continuous white-noise jerk of spectral density ``q = sigma_jerk^2`` (m^2/s^5), whose exact
discretisation over ``dt`` is::

    Q(dt) = q [[dt^5/20, dt^4/8, dt^3/6], [dt^4/8, dt^3/3, dt^2/2], [dt^3/6, dt^2/2, dt]]

(``filterpy.common.Q_continuous_white_noise(dim=3)``). ``dt_k`` is the time between observed
rows, so irregular timestamps are exact; a missed observation (NaN row) is a skipped update.

Two implementations of the same equations:

* :func:`smooth_track_filterpy`: the reference, ``filterpy.kalman.KalmanFilter.batch_filter`` +
  ``rts_smoother`` on the 6-state ``[x, vx, ax, y, vy, ay]``, one track at a time.
* :func:`smooth_batch`: numpy, vectorised over tracks (the 3x3 covariance is shared by both axes
  because it does not depend on the measurements), Joseph-form update as filterpy does.

A per-track origin (the first observed position) is subtracted before filtering so city-frame
coordinates (~1e5 m) keep their precision.

Stationary model (both paths, ``detect_stationary=True`` by default): per axis a constant
position (``F = 1``, ``Q = 0``); a track takes it (``v = a = 0``, flag ``stationary``) when its
innovation log-likelihood beats the CA model's and the CA speed stays below the class's gate
(:func:`choose_stationary`). Below that gate speed curvature and yaw rate are shrunk towards 0 by
their uncertainty (:func:`gate_curvature`). See docs/smoothing.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from kinprior import kinematics as K
from kinprior.core.errors import KinpriorInputError
from kinprior.core.limits import AGENT_CLASSES, default_limits
from kinprior.core.tracks import Track

__all__ = [
    "DEFAULT_NOISE",
    "SmootherNoise",
    "SmoothedTrack",
    "StateIndex",
    "fit_noise",
    "fit_noise_by_class",
    "gate_curvature",
    "hold_heading",
    "smooth_batch",
    "stationary_batch",
    "smooth_track_filterpy",
    "smooth_tracks",
]


class StateIndex:
    """Named indices of the 6-state vector ``[x, vx, ax, y, vy, ay]`` (filterpy order_by_dim)."""

    X, VX, AX, Y, VY, AY = range(6)
    POSITION = (X, Y)
    VELOCITY = (VX, VY)
    ACCELERATION = (AX, AY)


@dataclass(frozen=True)
class SmootherNoise:
    """Noise of the constant-acceleration model.

    Attributes:
        sigma_position_m: measurement noise std per axis.
        sigma_jerk_mps3: white-noise jerk intensity, ``q = sigma_jerk^2`` (m^2/s^5): over 1 s the
            acceleration random-walks by ``sigma_jerk`` m/s^2 (1 std).
        initial_speed_std_mps: prior std of each velocity component before the first update.
        initial_acceleration_std_mps2: prior std of each acceleration component.
    """

    sigma_position_m: float = 0.1
    sigma_jerk_mps3: float = 2.0
    initial_speed_std_mps: float = 15.0
    initial_acceleration_std_mps2: float = 4.0

    def __post_init__(self) -> None:
        for name in ("sigma_position_m", "sigma_jerk_mps3", "initial_speed_std_mps", "initial_acceleration_std_mps2"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise KinpriorInputError(f"{name} must be a finite number > 0, got {value!r}", name)


#: Per-class defaults. Vehicle: chosen on real Argoverse 1 tracker output (2,400 training
#: scenarios, ``python -m validation.smoothing_real --tune``): the last state's constant-velocity
#: rollout error is lowest for a jerk / position ratio of about 6-7 1/s^2 (the Kalman gains depend
#: only on that ratio); 0.3 m is the *effective* position noise of a box-centre tracker, whose
#: jitter is not white (the white-noise maximum-likelihood fit gives 0.21-0.22 m and 1.5-2.0 m/s^3
#: depending on the subset, ratios 7-10, an equal or worse rollout; see docs/smoothing.md). The
#: vehicle acceleration prior is 2 m/s^2 (tuned with it). The other classes: 0.1 m-class lidar noise and the jerk
#: intensities of kinprior.md section 2. Use :func:`fit_noise` (``kinprior describe
#: --fit-noise``) to fit them to your own tracker.
DEFAULT_NOISE: dict[str, SmootherNoise] = {
    "vehicle": SmootherNoise(0.3, 2.0, 15.0, 2.0),
    "large_vehicle": SmootherNoise(0.15, 1.5, 12.0, 3.0),
    "cyclist": SmootherNoise(0.1, 2.5, 6.0, 3.0),
    "pedestrian": SmootherNoise(0.08, 3.0, 2.0, 2.0),
    "other": SmootherNoise(0.1, 1.0, 2.0, 2.0),
}
assert set(DEFAULT_NOISE) == set(AGENT_CLASSES)


def transition_matrix(dt_s: np.ndarray) -> np.ndarray:
    """dt (...,) -> F (..., 3, 3)."""
    F = np.zeros(dt_s.shape + (3, 3))
    F[..., 0, 0] = F[..., 1, 1] = F[..., 2, 2] = 1.0
    F[..., 0, 1] = F[..., 1, 2] = dt_s
    F[..., 0, 2] = 0.5 * dt_s**2
    return F


def process_noise(dt_s: np.ndarray, q: np.ndarray | float) -> np.ndarray:
    """dt (...,) -> Q (..., 3, 3), continuous white-noise jerk, exact discretisation."""
    d1, d2, d3, d4, d5 = dt_s, dt_s**2, dt_s**3, dt_s**4, dt_s**5
    Q = np.empty(dt_s.shape + (3, 3))
    Q[..., 0, 0] = d5 / 20.0
    Q[..., 0, 1] = Q[..., 1, 0] = d4 / 8.0
    Q[..., 0, 2] = Q[..., 2, 0] = d3 / 6.0
    Q[..., 1, 1] = d3 / 3.0
    Q[..., 1, 2] = Q[..., 2, 1] = d2 / 2.0
    Q[..., 2, 2] = d1
    return Q * np.asarray(q)[..., None, None]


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


def _prior_position_var(t: np.ndarray, observed: np.ndarray, noise: SmootherNoise) -> float:
    """Prior position variance at the first row: measurement noise, plus the drift allowed by
    the prior speed when the first rows are missed observations."""
    first = int(np.argmax(observed))
    lag = t[first] - t[0]
    return (noise.sigma_position_m + noise.initial_speed_std_mps * lag) ** 2


@dataclass
class SmoothedTrack:
    """Smoothed states of one track at each of its T rows (observed or missed).

    Attributes:
        track_id, object_class: as the input track.
        timestamps_s: (T,).
        observed: (T,) bool, False where the row was a missed observation.
        position_m, velocity_mps, acceleration_mps2, jerk_mps3: (T, 2). Jerk is the derivative
            of the smoothed acceleration (the CA model has no jerk state).
        speed_mps, heading_rad, curvature_1pm, yaw_rate_radps: (T,), through
            :mod:`kinprior.kinematics` on the smoothed velocity and acceleration; heading is held
            (or taken from the box yaw) below the class's ``min_speed_for_curvature_mps``, and
            curvature and yaw rate are shrunk towards 0 there (:func:`gate_curvature`).
        longitudinal_acceleration_mps2, lateral_acceleration_mps2: (T,).
        covariance_axis: (T, 3, 3) covariance of [p, v, a] of each axis (the axes are
            independent with equal noise, so both share it); :attr:`covariance` gives (T, 6, 6).
        position_std_m, velocity_std_mps, acceleration_std_mps2: (T, 2) marginal stds.
        speed_std_mps: (T,) delta-method std of the speed.
        flags: what could not be estimated (``single_observation``, ``no_acceleration``,
            ``heading_undefined``) and what the reader repaired.
    """

    track_id: str
    object_class: str
    timestamps_s: np.ndarray
    observed: np.ndarray
    position_m: np.ndarray
    velocity_mps: np.ndarray
    acceleration_mps2: np.ndarray
    jerk_mps3: np.ndarray
    speed_mps: np.ndarray
    heading_rad: np.ndarray
    curvature_1pm: np.ndarray
    yaw_rate_radps: np.ndarray
    longitudinal_acceleration_mps2: np.ndarray
    lateral_acceleration_mps2: np.ndarray
    covariance_axis: np.ndarray
    position_std_m: np.ndarray
    velocity_std_mps: np.ndarray
    acceleration_std_mps2: np.ndarray
    speed_std_mps: np.ndarray
    flags: list[str] = field(default_factory=list)

    @property
    def covariance(self) -> np.ndarray:
        """(T, 6, 6) state covariance in :class:`StateIndex` order."""
        T = self.covariance_axis.shape[0]
        out = np.zeros((T, 6, 6))
        out[:, 0:3, 0:3] = out[:, 3:6, 3:6] = self.covariance_axis
        return out


def hold_heading(
    heading_rad: np.ndarray, speed_mps: np.ndarray, min_speed_mps: np.ndarray | float, yaw_rad: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Heading where it is defined, else the box yaw, else held.

    Args:
        heading_rad: (..., T) ``atan2(v_y, v_x)``.
        speed_mps: (..., T).
        min_speed_mps: scalar or (..., 1): heading is defined where ``speed >= min_speed_mps``.
        yaw_rad: optional (..., T) box yaw, used below the threshold (NaN entries: not given).

    Returns:
        (..., T) heading, and (...,) bool: whether any value was defined (False: zeros).
    """
    defined = speed_mps >= min_speed_mps
    T = heading_rad.shape[-1]
    idx = np.where(defined, np.arange(T), -1)
    np.maximum.accumulate(idx, axis=-1, out=idx)
    first = np.argmax(defined, axis=-1)[..., None]
    idx = np.where(idx < 0, first, idx)  # back-fill before the first defined value
    held = np.take_along_axis(heading_rad, idx, axis=-1)
    any_defined = defined.any(axis=-1)
    held = np.where(any_defined[..., None], held, 0.0)
    if yaw_rad is not None:
        yaw_rad = np.broadcast_to(yaw_rad, heading_rad.shape)
        use_yaw = ~defined & ~np.isnan(yaw_rad)
        held = np.where(use_yaw, yaw_rad, held)
        any_defined = any_defined | (~np.isnan(yaw_rad)).all(axis=-1)
    return held, any_defined


def gate_speeds(tracks: Sequence[Track]) -> np.ndarray:
    """(N,) each track's class ``min_speed_for_curvature_mps`` (the curvature / stationary gate)."""
    by_class = {c: default_limits(c).min_speed_for_curvature_mps for c in {tr.object_class for tr in tracks}}
    return np.array([by_class[tr.object_class] for tr in tracks], dtype=np.float64)


def gate_curvature(
    curvature_1pm: np.ndarray,
    speed_mps: np.ndarray,
    velocity_std_mps: np.ndarray,
    acceleration_std_mps2: np.ndarray,
    min_speed_mps: np.ndarray | float,
    eps_mps: float = K.CURVATURE_EPS_MPS,
) -> np.ndarray:
    """Shrink curvature towards 0 by its own uncertainty below the speed gate.

    All arrays (..., T) (``min_speed_mps`` scalar or broadcastable). Below the gate
    (``speed < min_speed_mps``, the class's ``min_speed_for_curvature_mps``, the audit's gate)
    curvature is multiplied by the shrinkage factor of a normal estimate with std ``sigma_kappa``::

        w = kappa^2 / (kappa^2 + sigma_kappa^2)
        sigma_kappa^2 = sigma_a^2 v^2 / D^3 + 4 kappa^2 sigma_v^2 v^2 / D^2,   D = v^2 + eps^2

    (first-order delta method on ``kappa = v a_perp / D^(3/2)``, per-axis stds ``sigma_v``,
    ``sigma_a`` of the smoother, their covariance ignored). At or above the gate ``w = 1``. A
    parked car (v = 0.3 m/s, sigma_a = 0.5 m/s^2: sigma_kappa ~ 5 1/m) keeps ~1 % of its
    noise curvature; a car turning at 10 m/s keeps all of it. Yaw rate is ``w kappa v``.

    Returns:
        (..., T) gated curvature in 1/m.
    """
    v2 = speed_mps**2
    D = v2 + eps_mps**2
    var = acceleration_std_mps2**2 * v2 / D**3 + 4.0 * curvature_1pm**2 * velocity_std_mps**2 * v2 / D**2
    k2 = curvature_1pm**2
    w = np.where(k2 > 0, k2 / np.maximum(k2 + var, 1e-300), 0.0)
    return np.where(speed_mps < min_speed_mps, w * curvature_1pm, curvature_1pm)


def _assemble_batch(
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
    N, T = states.shape[:2]
    t = np.zeros((N, T))
    yaw = np.zeros((N, T))
    has_yaw = np.zeros(N, dtype=bool)
    v_min = gate_speeds(tracks)
    observed = [tr.observed for tr in tracks]
    for i, tr in enumerate(tracks):
        n = tr.timestamps_s.size
        t[i, :n] = tr.timestamps_s
        t[i, n:] = tr.timestamps_s[-1] + np.arange(1, T - n + 1)  # padding: any increasing times
        if tr.yaw_rad is not None:
            yaw[i, :n], has_yaw[i] = tr.yaw_rad, True
    pos = states[:, :, 0, :] + origins[:, None, :]
    vel, acc = states[:, :, 1, :], states[:, :, 2, :]
    # jerk at each row: mean of the forward differences (a_{k+1} - a_k) / dt_k on either side
    # (one-sided at a track's first and last row)
    d = np.swapaxes(K.difference(np.swapaxes(acc, 1, 2), np.diff(t, axis=1)[:, None, :]), 1, 2)
    jerk = np.zeros_like(acc)
    if T >= 3:
        jerk[:, 1:-1] = np.swapaxes(K.central_average(np.swapaxes(d, 1, 2)), 1, 2)
    for i, tr in enumerate(tracks):
        n = tr.timestamps_s.size
        if n >= 2:
            jerk[i, 0], jerk[i, n - 1] = d[i, 0], d[i, n - 2]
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
        flags = list(tr.flags)
        n_obs = int(observed[i].sum())
        if n_obs < 2:
            flags.append("single_observation")
        if n_obs < 3:
            flags.append("no_acceleration")
        if not defined[i]:
            flags.append("heading_undefined")
        if stationary is not None and stationary[i]:
            flags.append("stationary")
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
                flags=flags,
            )
        )
    return out


def _check_track(track: Track) -> None:
    if track.num_observed == 0:
        raise KinpriorInputError(f"track {track.track_id!r} has no observed position", "positions_m")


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

    _check_track(track)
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
        gate = default_limits(track.object_class).min_speed_for_curvature_mps
        stationary = choose_stationary(np.array([ll_ca]), np.array([ll_st]), np.array([max_speed]), gate)
        states, cov_axis = apply_stationary(states, cov_axis, stationary, s_xs[-1][None], s_Ps[-1][None, 0, 0])
    return _assemble_batch([track], origin[None], states, cov_axis, stationary)[0]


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

    def to_user(a: np.ndarray) -> np.ndarray:  # (T, ..., N) -> (N, T, ...)
        return np.ascontiguousarray(np.moveaxis(a, -1, 0))

    if smooth:
        xs, Ps = xs_f.copy(), Ps_f.copy()
        for k in range(T - 2, -1, -1):
            # C = P_k F_{k+1}^T (P^-_{k+1})^-1 ; x_k += C (x_{k+1} - x^-_{k+1})
            # P_k += C (P_{k+1} - P^-_{k+1}) C^T
            C = _matmul3(_F_cols(Ps_f[k], dt[k + 1], half_dt2[k + 1]), _inv_sym3(Ps_p[k + 1]))
            xs[k] = xs_f[k] + _matmul3(C, xs[k + 1] - xs_p[k + 1])
            Ps[k] = Ps_f[k] + _matmul3(_matmul3(C, Ps[k + 1] - Ps_p[k + 1]), C.transpose(1, 0, 2))
    else:
        xs, Ps = xs_f, Ps_f
    return BatchResult(
        states=to_user(xs),
        covariance=to_user(Ps),
        filtered_states=to_user(xs_f),
        filtered_covariance=to_user(Ps_f),
        innovation=to_user(innov),
        innovation_var=np.ascontiguousarray(innov_var.T),
    )


@dataclass
class StationaryResult:
    """Raw output of :func:`stationary_batch` (N tracks).

    Attributes:
        position_m: (N, 2) the smoothed position (the same at every row, origin subtracted).
        position_var_m2: (N,) its variance per axis.
        log_likelihood: (N,) innovation log-likelihood over the observed rows after the first.
    """

    position_m: np.ndarray
    position_var_m2: np.ndarray
    log_likelihood: np.ndarray


def first_observed_mask(observed: np.ndarray) -> np.ndarray:
    """(N, T) bool -> (N, T) bool: True at each track's first observed row (whose innovation
    measures the prior, not the model, and is left out of the likelihoods)."""
    first = np.zeros_like(observed)
    rows = np.flatnonzero(observed.any(axis=1))
    first[rows, np.argmax(observed[rows], axis=1)] = True
    return first


def innovation_log_likelihood(innovation_m: np.ndarray, innovation_var_m2: np.ndarray, use: np.ndarray) -> np.ndarray:
    """Gaussian log-likelihood of innovations, both axes: ``-1/2 sum_k sum_axes [log(2 pi S_k) +
    y_k^2 / S_k]`` over the rows where ``use``. Shapes (N, T, 2), (N, T), (N, T) -> (N,)."""
    S = np.where(use, innovation_var_m2, 1.0)
    y2 = (innovation_m**2).sum(-1)
    return np.where(use, -0.5 * (2.0 * np.log(2.0 * np.pi * S) + y2 / S), 0.0).sum(axis=1)


def stationary_batch(
    z_m: np.ndarray,
    observed: np.ndarray,
    sigma_position_m: np.ndarray | float,
    prior_position_var_m2: np.ndarray | float,
) -> StationaryResult:
    """The stationary model, vectorised over N tracks: per axis a constant position ``p``
    (``F = 1``, ``Q = 0``, ``z_k = p + n_k``), velocity and acceleration exactly 0.

    Kalman recursion per observed row (scalar, per axis; both axes share ``P``)::

        S = P + r^2,  K = P / S,  x += K (z - x),  P = (1 - K)^2 P + K^2 r^2   (Joseph form)

    With ``F = 1`` and ``Q = 0`` the RTS gain is 1, so the smoothed position at every row is the
    last filtered one (the precision-weighted mean of the prior and the measurements).

    Args:
        z_m: (N, T, 2) positions, origin subtracted (ignored where not observed).
        observed: (N, T) bool.
        sigma_position_m, prior_position_var_m2: scalars or (N,).

    Returns:
        A :class:`StationaryResult`.
    """
    N, T = observed.shape
    r2 = np.broadcast_to(np.asarray(sigma_position_m, dtype=np.float64) ** 2, (N,))
    P = np.broadcast_to(np.asarray(prior_position_var_m2, dtype=np.float64), (N,)).copy()
    x = np.zeros((N, 2))
    use = observed & ~first_observed_mask(observed)
    ll = np.zeros(N)
    for k in range(T):
        m = observed[:, k]
        S = P + r2
        y = np.where(m[:, None], z_m[:, k] - x, 0.0)
        ll += np.where(use[:, k], -0.5 * (2.0 * np.log(2.0 * np.pi * S) + (y**2).sum(-1) / S), 0.0)
        gain = np.where(m, P / S, 0.0)
        x = x + gain[:, None] * y
        P = (1.0 - gain) ** 2 * P + gain**2 * r2
    return StationaryResult(position_m=x, position_var_m2=P, log_likelihood=ll)


def choose_stationary(
    log_likelihood_ca: np.ndarray,
    log_likelihood_stationary: np.ndarray,
    max_speed_ca_mps: np.ndarray,
    gate_speed_mps: np.ndarray | float,
) -> np.ndarray:
    """(N,) each -> (N,) bool: which tracks the stationary model explains better.

    A track is stationary when the stationary model's innovation likelihood is higher than the
    constant-acceleration model's (a Bayes factor > 1 at even prior odds; the CA model pays for
    its diffuse velocity prior) *and* the CA smoothed speed stays below the class's gate speed
    (``min_speed_for_curvature_mps``) at every row, so a car that starts to move in its last
    frames keeps the moving model.
    """
    return (log_likelihood_stationary > log_likelihood_ca) & (max_speed_ca_mps < gate_speed_mps)


def apply_stationary(
    states: np.ndarray,
    cov_axis: np.ndarray,
    stationary: np.ndarray,
    position_m: np.ndarray,
    position_var_m2: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Replace the chosen tracks' states by the stationary ones.

    Args:
        states: (N, T, 3, 2) [p, v, a] per axis; cov_axis: (N, T, 3, 3).
        stationary: (N,) bool; position_m: (N, 2); position_var_m2: (N,).

    Returns:
        New (states, cov_axis): p = the constant position, v = a = 0, covariance diag(P, 0, 0).
    """
    states, cov_axis = states.copy(), cov_axis.copy()
    idx = np.flatnonzero(stationary)
    states[idx] = 0.0
    states[idx, :, 0, :] = position_m[idx, None, :]
    cov_axis[idx] = 0.0
    cov_axis[idx, :, 0, 0] = position_var_m2[idx, None]
    return states, cov_axis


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
        # as _prior_position_var: measurement noise plus the prior speed times the lead-in gap
        "prior_position_var_m2": (sigma_p + speed_std * lag) ** 2,
        "prior_velocity_var": speed_std**2,
        "prior_acceleration_var": np.array([nz.initial_acceleration_std_mps2**2 for nz in noises]),
    }


def smooth_tracks(
    tracks: Sequence[Track],
    noise: SmootherNoise | dict[str, SmootherNoise] | None = None,
    method: str = "batched",
    progress: bool = False,
    detect_stationary: bool = True,
) -> list[SmoothedTrack]:
    """Smooth many tracks.

    Args:
        tracks: the tracks (each with at least one observed position).
        noise: one :class:`SmootherNoise` for all, a dict per class, or None for
            :data:`DEFAULT_NOISE`.
        method: ``"batched"`` (numpy, vectorised) or ``"filterpy"`` (the reference loop).
        progress: show a progress bar on stderr (filterpy path, or batched chunks).
        detect_stationary: also run the stationary model and use it where
            :func:`choose_stationary` says so (flag ``stationary``; v = a = 0).

    Returns:
        One :class:`SmoothedTrack` per input, in order.
    """
    if method not in ("batched", "filterpy"):
        raise KinpriorInputError(f"method must be 'batched' or 'filterpy', got {method!r}", "method")
    for tr in tracks:
        _check_track(tr)
    if isinstance(noise, SmootherNoise):
        noises = [noise] * len(tracks)
    else:
        table = {**DEFAULT_NOISE, **(noise or {})}
        noises = [table[tr.object_class] for tr in tracks]
    if not tracks:
        return []
    from kinprior.core.progress import progress_bar

    if method == "filterpy":
        return [
            smooth_track_filterpy(tr, nz, detect_stationary)
            for tr, nz in progress_bar(list(zip(tracks, noises)), "smoothing", progress)
        ]
    out: list[SmoothedTrack] = []
    chunk = 2048
    for start in progress_bar(range(0, len(tracks), chunk), "smoothing", progress and len(tracks) > chunk):
        part, part_noise = tracks[start : start + chunk], noises[start : start + chunk]
        packed = pack_tracks(part, part_noise)
        origins = packed.pop("origins")
        res = smooth_batch(**packed)
        states, cov_axis, stationary = res.states, res.covariance, None
        if detect_stationary:
            obs = packed["observed"]
            st = stationary_batch(packed["z_m"], obs, packed["sigma_position_m"], packed["prior_position_var_m2"])
            use = obs & ~first_observed_mask(obs)
            ll_ca = innovation_log_likelihood(res.innovation, res.innovation_var, use)
            # padding rows repeat the last state (dt = 0, no update), so the max is over the track
            max_speed = np.hypot(states[:, :, 1, 0], states[:, :, 1, 1]).max(axis=1)
            stationary = choose_stationary(ll_ca, st.log_likelihood, max_speed, gate_speeds(part))
            states, cov_axis = apply_stationary(states, cov_axis, stationary, st.position_m, st.position_var_m2)
        out.extend(_assemble_batch(part, origins, states, cov_axis, stationary))
    return out


def fit_noise(
    tracks: Sequence[Track],
    initial: SmootherNoise | None = None,
) -> SmootherNoise:
    """Fit ``sigma_position_m`` and ``sigma_jerk_mps3`` to a set of tracks by maximum likelihood.

    The log-likelihood of the innovations of the causal filter,
    ``-1/2 sum_k sum_axes [log(2 pi S_k) + y_k^2 / S_k]`` over observed rows after each track's
    first, is maximised over ``log sigma`` with Nelder-Mead (the priors stay as ``initial``).

    Args:
        tracks: tracks of one class (at least 3 observed rows in all beyond the firsts).
        initial: starting point and priors (default: vehicle defaults).

    Returns:
        A :class:`SmootherNoise` with the fitted sigmas.
    """
    from scipy.optimize import minimize

    initial = initial or DEFAULT_NOISE["vehicle"]
    usable = [tr for tr in tracks if tr.num_observed >= 3]
    if not usable:
        raise KinpriorInputError("fit_noise needs tracks with at least 3 observed positions", "tracks")
    packed = pack_tracks(usable, [initial] * len(usable))
    packed.pop("origins")
    first = np.zeros_like(packed["observed"])
    first[np.arange(len(usable)), np.argmax(packed["observed"], axis=1)] = True
    use = packed["observed"] & ~first

    def nll(log_sigmas: np.ndarray) -> float:
        sp, sj = np.exp(log_sigmas)
        args = {
            **packed,
            "sigma_position_m": sp,
            "sigma_jerk_mps3": sj,
            "prior_position_var_m2": np.full(len(usable), sp**2),
        }
        res = smooth_batch(**args, smooth=False)
        S = res.innovation_var[use]
        y2 = (res.innovation[use] ** 2).sum(-1)
        return float(0.5 * np.sum(2.0 * np.log(2 * np.pi * S) + y2 / S))

    x0 = np.log([initial.sigma_position_m, initial.sigma_jerk_mps3])
    result = minimize(nll, x0, method="Nelder-Mead", options={"xatol": 1e-4, "fatol": 1e-6, "maxiter": 400})
    sp, sj = np.exp(result.x)
    return SmootherNoise(float(sp), float(sj), initial.initial_speed_std_mps, initial.initial_acceleration_std_mps2)


def fit_noise_by_class(tracks: Sequence[Track], min_tracks: int = 3) -> dict[str, tuple[SmootherNoise, int]]:
    """:func:`fit_noise` per class, each started from (and keeping the priors of) the class's
    :data:`DEFAULT_NOISE`.

    Args:
        tracks: tracks of any classes.
        min_tracks: classes with fewer tracks of >= 3 observed positions keep their default.

    Returns:
        ``{class: (fitted noise, number of tracks used)}`` for the classes that were fitted.
    """
    out: dict[str, tuple[SmootherNoise, int]] = {}
    for cls in AGENT_CLASSES:
        usable = [tr for tr in tracks if tr.object_class == cls and tr.num_observed >= 3]
        if len(usable) >= min_tracks:
            out[cls] = (fit_noise(usable, DEFAULT_NOISE[cls]), len(usable))
    return out
