"""Below the class's gate speed the heading is held and the curvature shrunk by its uncertainty.

The gate speed is the feasible set's (:func:`kinprior.constraints.gate_speed_mps`), the
speed below which the audit does not judge curvature and yaw rate; the smoother uses it for the
heading (:func:`hold_heading`), the curvature (:func:`gate_curvature`) and the stationary model
(:func:`kinprior.smoothing.stationary.choose_stationary`).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from kinprior import kinematics as K
from kinprior.constraints import gate_speed_mps
from kinprior.core.limits import default_limits
from kinprior.core.tracks import Track

__all__ = ["gate_curvature", "gate_speeds", "hold_heading"]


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
    """(N,) each track's class gate speed (:func:`gate_speed_mps`; the curvature / stationary gate)."""
    by_class = {c: gate_speed_mps(default_limits(c)) for c in {tr.object_class for tr in tracks}}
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
    (``speed < min_speed_mps``, the class's gate speed :func:`gate_speed_mps`, the audit's gate)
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
