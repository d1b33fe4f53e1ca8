"""CTRV smoother on filterpy's unscented Kalman filter (an alternative estimator, not the default).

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

(the ``/ dt`` makes the intensities per unit time, as the CA model's ``q``). Filtering and RTS
smoothing are ``filterpy.kalman.UnscentedKalmanFilter.batch_filter`` / ``rts_smoother`` with
per-step ``dts`` and Van der Merwe sigma points; heading residuals and means are wrapped (circular
mean) and ``P`` is symmetrised before each Cholesky factorisation (kinprior.md section 2's UKF
pitfall; where it is still indefinite its eigenvalues are clipped at 1e-9). Measured against the
default in validation/smoothing_real.py (docs/smoothing.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinprior.errors import KinpriorInputError
from kinprior.tracks import Track

__all__ = ["CTRVNoise", "CTRVStates", "ctrv_transition", "smooth_track_ctrv"]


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
        for name in (
            "sigma_position_m",
            "sigma_acceleration_mps2",
            "sigma_yaw_acceleration_radps2",
            "initial_speed_std_mps",
            "initial_yaw_rate_std_radps",
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise KinpriorInputError(f"{name} must be a finite number > 0, got {value!r}", name)


@dataclass
class CTRVStates:
    """Smoothed CTRV states of one track at its T rows.

    Attributes:
        track_id: as the input.
        timestamps_s: (T,).
        state: (T, 5) ``[x, y, v, psi, omega]`` (x, y with the origin added back).
        covariance: (T, 5, 5).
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


def smooth_track_ctrv(track: Track, noise: CTRVNoise | None = None) -> CTRVStates:
    """CTRV UKF + RTS smoother for one track (module doc). Needs >= 2 observed positions."""
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    noise = noise or CTRVNoise()
    obs = np.flatnonzero(track.observed)
    if obs.size < 2:
        raise KinpriorInputError(
            f"track {track.track_id!r}: the CTRV smoother needs >= 2 observed positions", "positions_m"
        )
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

    points = MerweScaledSigmaPoints(5, alpha=0.3, beta=2.0, kappa=0.0, sqrt_method=sqrt_fn, subtract=residual_x)
    ukf = UnscentedKalmanFilter(
        dim_x=5,
        dim_z=2,
        dt=0.1,
        hx=lambda s: s[:2],
        fx=ctrv_transition,
        points=points,
        x_mean_fn=mean_x,
        residual_x=residual_x,
    )
    ukf.x = np.array([0.0, 0.0, speed0, np.arctan2(d[1], d[0]), 0.0])
    ukf.P = np.diag(
        [
            noise.sigma_position_m**2,
            noise.sigma_position_m**2,
            noise.initial_speed_std_mps**2,
            (np.pi / 4) ** 2,
            noise.initial_yaw_rate_std_radps**2,
        ]
    )
    ukf.R = np.eye(2) * noise.sigma_position_m**2
    # rows before the first observation are dropped (the prior sits at the first observed row)
    rows = np.arange(obs[0], t.size)
    dts = np.r_[0.0, np.diff(t[rows])]
    zs = [z[k] - origin if track.observed[k] else None for k in rows]
    qa, qw = noise.sigma_acceleration_mps2**2, noise.sigma_yaw_acceleration_radps2**2
    means, covs = [], []
    for k, (zk, dt) in enumerate(zip(zs, dts)):
        if k > 0:
            psi = ukf.x[3]
            G = np.array([[dt**2 / 2 * np.cos(psi), 0], [dt**2 / 2 * np.sin(psi), 0], [dt, 0], [0, dt**2 / 2], [0, dt]])
            ukf.Q = G @ np.diag([qa, qw]) @ G.T / max(dt, 1e-9)
            ukf.predict(dt=dt)
        if zk is not None:
            ukf.update(zk)
        ukf.P = 0.5 * (ukf.P + ukf.P.T)
        means.append(ukf.x.copy())
        covs.append(ukf.P.copy())
    Qs = []
    for k in range(len(rows)):
        psi, dt = means[k][3], dts[k]
        G = np.array([[dt**2 / 2 * np.cos(psi), 0], [dt**2 / 2 * np.sin(psi), 0], [dt, 0], [0, dt**2 / 2], [0, dt]])
        Qs.append(G @ np.diag([qa, qw]) @ G.T / max(dt, 1e-9))
    # rts_smoother uses dts[k] and Qs[k] to go from row k to k + 1: shift by one
    xs, Ps, _ = ukf.rts_smoother(np.array(means), np.array(covs), Qs=Qs[1:] + [Qs[-1]], dts=list(dts[1:]) + [dts[-1]])
    state = np.zeros((t.size, 5))
    cov = np.zeros((t.size, 5, 5))
    state[rows], cov[rows] = xs, Ps
    state[: obs[0]], cov[: obs[0]] = xs[0], Ps[0]
    state[:, :2] += origin
    state[:, 3] = np.vectorize(_wrap)(state[:, 3])
    return CTRVStates(track.track_id, t, state, cov)
