"""CTRV and CTRA smoothers on filterpy's unscented Kalman filter (alternative estimators, not the default).

State ``s = [x, y, v, psi, omega]`` (position m, speed m/s, heading rad, yaw rate rad/s), constant
turn rate and velocity::

    x' = x + v/omega [sin(psi + omega dt) - sin(psi)]      (x + v cos(psi) dt when omega -> 0)
    y' = y + v/omega [cos(psi) - cos(psi + omega dt)]      (y + v sin(psi) dt)
    v' = v,  psi' = psi + omega dt,  omega' = omega
    z  = [x, y] + n,  n ~ N(0, sigma_position^2 I)

Process noise: white longitudinal acceleration (std ``sigma_acceleration_mps2``) and white yaw
acceleration (``sigma_yaw_acceleration_radps2``) through ``G(dt, psi)``::

    Q = G diag(sigma_a^2, sigma_alpha^2) G^T / dt,
    G = [[dt^2/2 cos psi, 0], [dt^2/2 sin psi, 0], [dt, 0], [0, dt^2/2], [0, dt]]

(the ``/ dt`` makes the intensities per unit time, as the CA model's ``q``).

CTRA adds the longitudinal acceleration ``a`` to the state, ``s = [x, y, v, psi, omega, a]``::

    v' = v + a dt,  psi' = psi + omega dt,  omega' = omega,  a' = a
    x' = x + [(v + a dt) omega sin(psi') + a cos(psi') - v omega sin(psi) - a cos(psi)] / omega^2
    y' = y + [-(v + a dt) omega cos(psi') + a sin(psi') + v omega cos(psi) - a sin(psi)] / omega^2
    (omega -> 0: x' = x + (v dt + a dt^2 / 2) cos(psi), y' likewise with sin; see ctra_transition)

driven by white longitudinal jerk (``sigma_jerk_mps3``) and white yaw acceleration::

    G = [[dt^3/6 cos psi, 0], [dt^3/6 sin psi, 0], [dt^2/2, 0], [0, dt^2/2], [0, dt], [dt, 0]]

Filtering and RTS
smoothing are ``filterpy.kalman.UnscentedKalmanFilter.batch_filter`` / ``rts_smoother`` with
per-step ``dts`` and Van der Merwe sigma points; heading residuals and means are wrapped (circular
mean) and ``P`` is symmetrised before each Cholesky factorisation (kinprior.md section 2's UKF
pitfall; where it is still indefinite its eigenvalues are clipped at 1e-9). Measured against the
default in validation/smoothing_real.py (docs/smoothing.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinprior.core.errors import KinpriorInputError
from kinprior.core.tracks import Track

__all__ = [
    "CTRANoise",
    "CTRVNoise",
    "CTRVStates",
    "ctra_transition",
    "ctrv_transition",
    "smooth_track_ctra",
    "smooth_track_ctrv",
]


def _check_positive(noise) -> None:
    """Every field of a noise dataclass must be a finite number > 0 (the error names it)."""
    for name in type(noise).__dataclass_fields__:
        value = getattr(noise, name)
        if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
            raise KinpriorInputError(f"{name} must be a finite number > 0, got {value!r}", name)


@dataclass(frozen=True)
class CTRVNoise:
    """Noise of the CTRV model.

    Attributes:
        sigma_position_m: measurement noise std per axis.
        sigma_acceleration_mps2: white longitudinal acceleration intensity (std over 1 s).
        sigma_yaw_acceleration_radps2: white yaw acceleration intensity.
        initial_speed_std_mps: prior std of the speed (its mean: the first displacement's).
        initial_yaw_rate_std_radps: prior std of the yaw rate (mean 0).
    """

    sigma_position_m: float = 0.3
    sigma_acceleration_mps2: float = 2.0
    sigma_yaw_acceleration_radps2: float = 0.5
    initial_speed_std_mps: float = 5.0
    initial_yaw_rate_std_radps: float = 0.5

    def __post_init__(self) -> None:
        _check_positive(self)


@dataclass
class CTRVStates:
    """Smoothed CTRV (or CTRA) states of one track at its T rows.

    Attributes:
        track_id: as the input.
        timestamps_s: (T,).
        state: (T, 5) ``[x, y, v, psi, omega]`` (x, y with the origin added back); CTRA: (T, 6)
            with the longitudinal acceleration ``a`` last.
        covariance: (T, 5, 5) (CTRA: (T, 6, 6)).
        velocity_mps: (T, 2) ``v [cos psi, sin psi]``.
        yaw_rate_radps: (T,).
    """

    track_id: str
    timestamps_s: np.ndarray
    state: np.ndarray
    covariance: np.ndarray

    @property
    def velocity_mps(self) -> np.ndarray:
        """(T, 2) velocity ``v [cos psi, sin psi]`` (m/s)."""
        return self.state[:, 2:3] * np.stack([np.cos(self.state[:, 3]), np.sin(self.state[:, 3])], -1)

    @property
    def yaw_rate_radps(self) -> np.ndarray:
        """(T,) yaw rate omega (rad/s)."""
        return self.state[:, 4]


def ctrv_transition(s: np.ndarray, dt_s: float) -> np.ndarray:
    """(5,) state -> (5,) state after ``dt_s`` (module doc; the ``omega -> 0`` limit below 1e-6)."""
    x, y, v, psi, w = s
    if abs(w) < 1e-6:
        x, y = x + v * np.cos(psi) * dt_s, y + v * np.sin(psi) * dt_s
    else:
        x = x + v / w * (np.sin(psi + w * dt_s) - np.sin(psi))
        y = y + v / w * (np.cos(psi) - np.cos(psi + w * dt_s))
    return np.array([x, y, v, psi + w * dt_s, w])


def _wrap(a: float) -> float:
    return (a + np.pi) % (2 * np.pi) - np.pi


def ctra_transition(s: np.ndarray, dt_s: float) -> np.ndarray:
    """(6,) state ``[x, y, v, psi, omega, a]`` -> (6,) after ``dt_s`` (module doc). Below 1e-4 rad/s,
    where the closed form loses digits to cancellation, its expansion to first order in omega:
    ``x' = x + d cos(psi) - omega m sin(psi)``, ``y' = y + d sin(psi) + omega m cos(psi)`` with
    ``d = v dt + a dt^2 / 2`` and ``m = v dt^2 / 2 + a dt^3 / 3``."""
    x, y, v, psi, w, a = s
    psi2 = psi + w * dt_s
    if abs(w) < 1e-4:
        d = v * dt_s + 0.5 * a * dt_s * dt_s
        m = w * (0.5 * v * dt_s**2 + a * dt_s**3 / 3.0)
        x, y = x + d * np.cos(psi) - m * np.sin(psi), y + d * np.sin(psi) + m * np.cos(psi)
    else:
        v2 = v + a * dt_s
        x = x + (v2 * w * np.sin(psi2) + a * np.cos(psi2) - v * w * np.sin(psi) - a * np.cos(psi)) / (w * w)
        y = y + (-v2 * w * np.cos(psi2) + a * np.sin(psi2) + v * w * np.cos(psi) - a * np.sin(psi)) / (w * w)
    return np.array([x, y, v + a * dt_s, psi2, w, a])


@dataclass(frozen=True)
class CTRANoise:
    """Noise of the CTRA model.

    Attributes:
        sigma_position_m: measurement noise std per axis.
        sigma_jerk_mps3: white longitudinal jerk intensity (the acceleration random-walks by it over 1 s).
        sigma_yaw_acceleration_radps2: white yaw acceleration intensity.
        initial_speed_std_mps: prior std of the speed (its mean: the first displacement's).
        initial_yaw_rate_std_radps: prior std of the yaw rate (mean 0).
        initial_acceleration_std_mps2: prior std of the longitudinal acceleration (mean 0).
    """

    sigma_position_m: float = 0.3
    sigma_jerk_mps3: float = 2.0
    sigma_yaw_acceleration_radps2: float = 0.5
    initial_speed_std_mps: float = 5.0
    initial_yaw_rate_std_radps: float = 0.5
    initial_acceleration_std_mps2: float = 2.0

    def __post_init__(self) -> None:
        _check_positive(self)


def _ctrv_G(dt: float, psi: float) -> np.ndarray:
    """(5, 2) noise gain of CTRV: white longitudinal acceleration and yaw acceleration."""
    h = dt * dt / 2
    return np.array([[h * np.cos(psi), 0], [h * np.sin(psi), 0], [dt, 0], [0, h], [0, dt]])


def _ctra_G(dt: float, psi: float) -> np.ndarray:
    """(6, 2) noise gain of CTRA: white longitudinal jerk and yaw acceleration."""
    c, h = dt**3 / 6, dt * dt / 2
    return np.array([[c * np.cos(psi), 0], [c * np.sin(psi), 0], [h, 0], [0, h], [0, dt], [dt, 0]])


def smooth_track_ctrv(track: Track, noise: CTRVNoise | None = None) -> CTRVStates:
    """CTRV UKF + RTS smoother for one track (module doc). Needs >= 2 observed positions."""
    noise = noise or CTRVNoise()
    return _smooth_ukf(
        track,
        "CTRV",
        ctrv_transition,
        _ctrv_G,
        (noise.sigma_acceleration_mps2, noise.sigma_yaw_acceleration_radps2),
        noise.sigma_position_m,
        [noise.initial_speed_std_mps, np.pi / 4, noise.initial_yaw_rate_std_radps],
    )


def smooth_track_ctra(track: Track, noise: CTRANoise | None = None) -> CTRVStates:
    """CTRA UKF + RTS smoother for one track (module doc). Needs >= 2 observed positions.
    ``state`` is (T, 6) ``[x, y, v, psi, omega, a]``."""
    noise = noise or CTRANoise()
    return _smooth_ukf(
        track,
        "CTRA",
        ctra_transition,
        _ctra_G,
        (noise.sigma_jerk_mps3, noise.sigma_yaw_acceleration_radps2),
        noise.sigma_position_m,
        [noise.initial_speed_std_mps, np.pi / 4, noise.initial_yaw_rate_std_radps, noise.initial_acceleration_std_mps2],
    )


def _smooth_ukf(track, name, fx, gain, intensities, sigma_position_m, prior_stds) -> CTRVStates:
    """The UKF + RTS pass shared by CTRV and CTRA: state ``[x, y, v, psi, omega (, a)]``, prior
    mean ``[0, 0, first speed, first heading, 0 (, 0)]`` with ``prior_stds`` for ``v, psi, omega (, a)``."""
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    obs = np.flatnonzero(track.observed)
    if obs.size < 2:
        raise KinpriorInputError(
            f"track {track.track_id!r}: the {name} smoother needs >= 2 observed positions", "positions_m"
        )
    n = 3 + len(prior_stds) - 1
    t, z = track.timestamps_s, track.positions_m
    origin = z[obs[0]].copy()
    d = z[obs[1]] - z[obs[0]]
    speed0 = float(np.hypot(*d) / (t[obs[1]] - t[obs[0]]))

    def residual_x(a, b):
        r = a - b
        r[3] = _wrap(r[3])
        return r

    def mean_x(sigmas, Wm):
        m = Wm @ sigmas
        m[3] = np.arctan2(Wm @ np.sin(sigmas[:, 3]), Wm @ np.cos(sigmas[:, 3]))
        return m

    def sqrt_fn(P):
        # symmetrise; where rounding (or the RTS pass) leaves P indefinite, clip its eigenvalues
        P = 0.5 * (P + P.T)
        try:
            return np.linalg.cholesky(P + 1e-12 * np.eye(P.shape[0])).T
        except np.linalg.LinAlgError:
            lam, V = np.linalg.eigh(P)
            return np.linalg.cholesky((V * np.maximum(lam, 1e-9)) @ V.T).T

    points = MerweScaledSigmaPoints(n, alpha=0.3, beta=2.0, kappa=0.0, sqrt_method=sqrt_fn, subtract=residual_x)
    ukf = UnscentedKalmanFilter(
        dim_x=n, dim_z=2, dt=0.1, hx=lambda s: s[:2], fx=fx, points=points, x_mean_fn=mean_x, residual_x=residual_x
    )
    x0 = np.zeros(n)
    x0[2], x0[3] = speed0, np.arctan2(d[1], d[0])
    ukf.x = x0
    ukf.P = np.diag(np.r_[sigma_position_m**2, sigma_position_m**2, np.square(prior_stds)])
    ukf.R = np.eye(2) * sigma_position_m**2
    # rows before the first observation are dropped (the prior sits at the first observed row)
    rows = np.arange(obs[0], t.size)
    dts = np.r_[0.0, np.diff(t[rows])]
    zs = [z[k] - origin if track.observed[k] else None for k in rows]
    qd = np.diag(np.square(intensities))

    def Q_of(dt, psi):  # Q = G diag(q) G^T / dt
        G = gain(dt, psi)
        return G @ qd @ G.T / max(dt, 1e-9)

    means, covs = [], []
    for k, (zk, dt) in enumerate(zip(zs, dts)):
        if k > 0:
            ukf.Q = Q_of(dt, ukf.x[3])
            ukf.predict(dt=dt)
        if zk is not None:
            ukf.update(zk)
        ukf.P = 0.5 * (ukf.P + ukf.P.T)
        means.append(ukf.x.copy())
        covs.append(ukf.P.copy())
    Qs = [Q_of(dts[k], means[k][3]) for k in range(len(rows))]
    # rts_smoother uses dts[k] and Qs[k] to go from row k to k + 1: shift by one
    xs, Ps, _ = ukf.rts_smoother(np.array(means), np.array(covs), Qs=Qs[1:] + [Qs[-1]], dts=list(dts[1:]) + [dts[-1]])
    state = np.zeros((t.size, n))
    cov = np.zeros((t.size, n, n))
    state[rows], cov[rows] = xs, Ps
    state[: obs[0]], cov[: obs[0]] = xs[0], Ps[0]
    state[:, :2] += origin
    state[:, 3] = np.vectorize(_wrap)(state[:, 3])
    return CTRVStates(track.track_id, t, state, cov)
