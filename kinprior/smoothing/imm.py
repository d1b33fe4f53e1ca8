"""An interacting multiple model (IMM) filter on filterpy's ``IMMEstimator`` (an alternative
estimator, not the default).

Modes: constant-acceleration models of :mod:`kinprior.smoothing.model` (the same ``F(dt)`` and
``Q(dt)``, :func:`transition_matrix` / :func:`process_noise`) that differ in their white-noise
jerk intensity, e.g. a calm mode (1 m/s^3: lane keeping) and a manoeuvring one (6 m/s^3: braking,
turning). Per mode, on the 6-state ``[x, vx, ax, y, vy, ay]``::

    s_{k+1} = blockdiag(F, F) s_k + w,   w ~ N(0, blockdiag(Q_m, Q_m)),   Q_m = sigma_jerk_m^2 Q(dt)
    z_k     = [x, y] + n,                n ~ N(0, sigma_position^2 I)

and a Markov chain over the modes, ``P(m_k = j | m_{k-1} = i) = M_ij`` with ``M_ii = p_stay``.
filterpy's ``IMMEstimator`` does the mixing, the mode-matched predictions / updates and the mode
probabilities (Blom and Bar-Shalom 1988). Per step ``F`` and ``Q`` are set from that step's
``dt`` (irregular timestamps are exact); a missed observation (NaN row) is a prediction without
an update (filterpy's IMM then keeps the last mode probabilities).

It is a *filter*: the state at row k uses rows 0..k only, which is what a predictor reads at the
last observed row (an RTS smoother's last state is the filtered one too). filterpy has no IMM
smoother. Measured against the default in ``validation/smoothing_real.py`` (docs/smoothing.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinprior.core.errors import KinpriorInputError
from kinprior.core.tracks import Track
from kinprior.smoothing.model import process_noise, transition_matrix

__all__ = ["IMMNoise", "IMMStates", "filter_track_imm"]


@dataclass(frozen=True)
class IMMNoise:
    """Noise and mode switching of the IMM.

    Attributes:
        sigma_position_m: measurement noise std per axis.
        sigma_jerks_mps3: one white-noise jerk intensity per mode (at least two, all > 0).
        p_stay: probability of staying in a mode from one row to the next (0 < p_stay < 1).
        initial_speed_std_mps: prior std of each velocity component.
        initial_acceleration_std_mps2: prior std of each acceleration component.
    """

    sigma_position_m: float = 0.3
    sigma_jerks_mps3: tuple[float, ...] = (1.0, 6.0)
    p_stay: float = 0.95
    initial_speed_std_mps: float = 15.0
    initial_acceleration_std_mps2: float = 2.0

    def __post_init__(self) -> None:
        for name in ("sigma_position_m", "initial_speed_std_mps", "initial_acceleration_std_mps2"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise KinpriorInputError(f"{name} must be a finite number > 0, got {value!r}", name)
        jerks = tuple(self.sigma_jerks_mps3)
        if len(jerks) < 2 or not all(isinstance(j, (int, float)) and np.isfinite(j) and j > 0 for j in jerks):
            raise KinpriorInputError(
                f"sigma_jerks_mps3 must be at least two finite numbers > 0, got {self.sigma_jerks_mps3!r}",
                "sigma_jerks_mps3",
            )
        if not (isinstance(self.p_stay, (int, float)) and 0 < self.p_stay < 1):
            raise KinpriorInputError(f"p_stay must be in (0, 1), got {self.p_stay!r}", "p_stay")


@dataclass
class IMMStates:
    """Filtered IMM states of one track at its T rows (rows before the first observation hold
    the first filtered state).

    Attributes:
        track_id: as the input.
        timestamps_s: (T,).
        position_m, velocity_mps, acceleration_mps2: (T, 2) the mode-mixed estimate.
        covariance: (T, 6, 6) of ``[x, vx, ax, y, vy, ay]``.
        mode_probability: (T, M) the probability of each mode after the row.
    """

    track_id: str
    timestamps_s: np.ndarray
    position_m: np.ndarray
    velocity_mps: np.ndarray
    acceleration_mps2: np.ndarray
    covariance: np.ndarray
    mode_probability: np.ndarray


def _blockdiag(A: np.ndarray) -> np.ndarray:
    """(3, 3) -> (6, 6) ``blockdiag(A, A)`` (x block, then y block)."""
    out = np.zeros((6, 6))
    out[:3, :3] = out[3:, 3:] = A
    return out


def filter_track_imm(track: Track, noise: IMMNoise | None = None) -> IMMStates:
    """IMM filter over CA modes for one track (module doc). Needs >= 1 observed position."""
    from filterpy.kalman import IMMEstimator, KalmanFilter

    noise = noise or IMMNoise()
    obs = np.flatnonzero(track.observed)
    if obs.size < 1:
        raise KinpriorInputError(f"track {track.track_id!r}: the IMM needs an observed position", "positions_m")
    t, z = track.timestamps_s, track.positions_m
    origin = z[obs[0]].copy()  # city-frame coordinates keep their precision
    H = np.zeros((2, 6))
    H[0, 0] = H[1, 3] = 1.0
    P0 = np.diag(
        [noise.sigma_position_m**2, noise.initial_speed_std_mps**2, noise.initial_acceleration_std_mps2**2] * 2
    )
    filters = []
    for _ in noise.sigma_jerks_mps3:
        kf = KalmanFilter(dim_x=6, dim_z=2)
        kf.x = np.zeros(6)
        kf.P = P0.copy()
        kf.H = H
        kf.R = np.eye(2) * noise.sigma_position_m**2
        filters.append(kf)
    n_modes = len(filters)
    M = np.full((n_modes, n_modes), (1.0 - noise.p_stay) / (n_modes - 1))
    np.fill_diagonal(M, noise.p_stay)
    imm = IMMEstimator(filters, np.full(n_modes, 1.0 / n_modes), M)
    imm.update(z[obs[0]] - origin)
    rows = np.arange(obs[0], t.size)
    xs = np.zeros((t.size, 6))
    Ps = np.zeros((t.size, 6, 6))
    mus = np.zeros((t.size, n_modes))
    xs[obs[0]], Ps[obs[0]], mus[obs[0]] = imm.x, imm.P, imm.mu
    for k in rows[1:]:
        dt = np.asarray(t[k] - t[k - 1], dtype=float)
        F = _blockdiag(transition_matrix(dt))
        Q1 = process_noise(dt, 1.0)
        for kf, sj in zip(filters, noise.sigma_jerks_mps3):
            kf.F = F
            kf.Q = _blockdiag(Q1 * sj**2)
        imm.predict()
        if track.observed[k]:
            imm.update(z[k] - origin)
        xs[k], Ps[k], mus[k] = imm.x, imm.P, imm.mu
    xs[: obs[0]], Ps[: obs[0]], mus[: obs[0]] = xs[obs[0]], Ps[obs[0]], mus[obs[0]]
    return IMMStates(
        track.track_id,
        t,
        xs[:, [0, 3]] + origin,
        xs[:, [1, 4]],
        xs[:, [2, 5]],
        Ps,
        mus,
    )
