"""The values the constraints of the feasible set bound, read from a trajectory's differences.

Notation: n_v, n_a, n_j: entries of the velocity, acceleration and jerk (of
:class:`kinprior.kinematics.Differences`). Every function runs on numpy, torch or CasADi alike.

* difference vectors, for ``norm`` constraints: ``(e_x, e_y)``;
* ratios, for signed constraints: ``(numerator, denominator > 0)``, the value being their quotient.
"""

from __future__ import annotations

from typing import Any

from kinprior import kinematics as K
from kinprior.kinematics import Differences

__all__ = [
    "acceleration_vector",
    "jerk_vector",
    "lateral_acceleration",
    "longitudinal_acceleration",
    "velocity_vector",
]


def velocity_vector(d: Differences) -> tuple[Any, Any]:
    """``v_k`` components (n_v)."""
    return d.vx, d.vy


def acceleration_vector(d: Differences) -> tuple[Any, Any]:
    """``a_k`` components (n_a)."""
    return d.ax, d.ay


def jerk_vector(d: Differences) -> tuple[Any, Any]:
    """``j_k`` components (n_j)."""
    return d.jx, d.jy


def _direction_norm(d: Differences) -> Any:
    """``sqrt(|c_k|^2 + eps^2)``, the lon / lat split's denominator (``DIRECTION_EPS_MPS``)."""
    return d.xp.sqrt(d.central_speed_sq + K.DIRECTION_EPS_MPS**2)


def longitudinal_acceleration(d: Differences) -> tuple[Any, Any]:
    """``a_k . c_k / |c_k|`` (n_a), m/s^2, as (numerator, denominator) (the definition of
    :func:`kinprior.kinematics.longitudinal_lateral_components`)."""
    return d.dot, _direction_norm(d)


def lateral_acceleration(d: Differences) -> tuple[Any, Any]:
    """``cross(c_k, a_k) / |c_k|`` (n_a), m/s^2, positive to the left, as (numerator, denominator)."""
    return d.cross, _direction_norm(d)
