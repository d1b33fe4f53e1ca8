"""The constant-acceleration model of the smoother: state layout, noise, matrices, output record.

Model, per axis (x and y independent, same noise), state ``s = [p, v, a]``::

    s_{k+1} = F(dt_k) s_k + w_k,   F(dt) = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]]
    z_k     = p_k + n_k,           n_k ~ N(0, sigma_position^2)

with continuous white-noise jerk of spectral density ``q = sigma_jerk^2`` (m^2/s^5), whose exact
discretisation over ``dt`` is::

    Q(dt) = q [[dt^5/20, dt^4/8, dt^3/6], [dt^4/8, dt^3/3, dt^2/2], [dt^3/6, dt^2/2, dt]]

(``filterpy.common.Q_continuous_white_noise(dim=3)``). ``dt_k`` is the time between observed
rows, so irregular timestamps are exact; a missed observation (NaN row) is a skipped update.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kinprior.core.errors import KinpriorInputError
from kinprior.core.tracks import Track

__all__ = [
    "SmoothedTrack",
    "SmootherNoise",
    "StateIndex",
    "check_track",
    "process_noise",
    "transition_matrix",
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
            (or taken from the box yaw) below the class's gate speed
            (:func:`kinprior.constraints.gate_speed_mps`), and curvature and yaw rate
            are shrunk towards 0 there (:func:`kinprior.smoothing.gating.gate_curvature`).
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


def check_track(track: Track) -> None:
    """Refuse a track the smoother cannot start: :class:`KinpriorInputError` when it has no observed position."""
    if track.num_observed == 0:
        raise KinpriorInputError(f"track {track.track_id!r} has no observed position", "positions_m")
