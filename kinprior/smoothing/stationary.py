"""The stationary model and the choice between it and the constant-acceleration model.

Per axis a constant position (``F = 1``, ``Q = 0``); a track takes it (``v = a = 0``, flag
``stationary``) when its innovation log-likelihood beats the CA model's and the CA speed stays
below the class's gate speed (:func:`choose_stationary`). See docs/smoothing.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "StationaryResult",
    "apply_stationary",
    "choose_stationary",
    "first_observed_mask",
    "innovation_log_likelihood",
    "stationary_batch",
]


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
    (:func:`kinprior.constraints.gate_speed_mps`) at every row, so a car that starts
    to move in its last frames keeps the moving model.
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
