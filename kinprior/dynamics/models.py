"""Motion models: rollouts vectorised over agents, and the inverse bicycle.

Notation:
    N: agents (any batch shape ``...`` works where noted), T: steps, dt: step in s.

State of the unicycle and the bicycle (named indices :class:`State`): ``[x, y, yaw, v]`` in
metres, rad, m/s. The **kinematic bicycle** is referenced at the **rear axle** (where the path
curvature is ``tan(delta) / L``)::

    x' = v cos(yaw)      y' = v sin(yaw)      yaw' = v tan(delta) / L      v' = a

controls ``[a, delta]`` (m/s^2, rad) held constant over each step. The **unicycle** is the same
with ``yaw' = omega``, controls ``[a, omega]``; CTRV / CTRA are the unicycle with constant
controls, CV / CA are closed forms. Integration is classical RK4 with ``substeps`` per step.

The inverse bicycle (:func:`inverse_bicycle`) recovers ``[a, delta]`` from a state sequence
exactly for this discretisation's continuous model (``v`` is linear and ``yaw`` integrates
``v kappa`` exactly within a step): ``a_k = (v_{k+1} - v_k) / dt`` and
``kappa_k = (yaw_{k+1} - yaw_k) / (v_k dt + a_k dt^2 / 2)``, ``delta = atan(kappa L)``.
:func:`inverse_bicycle_from_positions` first estimates the states from positions with
:mod:`kinprior.kinematics` (heading and speed of the central velocity).
"""

from __future__ import annotations

import numpy as np

from kinprior import kinematics as K
from kinprior.core.geometry import wrap_angle

__all__ = [
    "State",
    "bicycle_step",
    "inverse_bicycle",
    "inverse_bicycle_from_positions",
    "rollout_bicycle",
    "rollout_ca",
    "rollout_ctra",
    "rollout_ctrv",
    "rollout_cv",
    "rollout_unicycle",
]


class State:
    """Named indices of ``[x, y, yaw, v]``."""

    X, Y, YAW, V = range(4)


def _check_dt(dt_s: float) -> None:
    if not (isinstance(dt_s, (int, float)) and dt_s > 0):
        raise ValueError(f"dt_s must be > 0, got {dt_s!r}")


def _rk4(state: np.ndarray, deriv, dt: float, substeps: int) -> np.ndarray:
    h = dt / substeps
    s = state
    for _ in range(substeps):
        k1 = deriv(s)
        k2 = deriv(s + 0.5 * h * k1)
        k3 = deriv(s + 0.5 * h * k2)
        k4 = deriv(s + h * k3)
        s = s + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return s


def _rollout(state0: np.ndarray, controls: np.ndarray, dt_s: float, substeps: int, yaw_rate_of) -> np.ndarray:
    """Generic [x, y, yaw, v] rollout with controls (..., T, 2) = [a, u], ``yaw' = yaw_rate_of(v, u)``."""
    _check_dt(dt_s)
    state0 = np.asarray(state0, dtype=np.float64)
    controls = np.asarray(controls, dtype=np.float64)
    if state0.shape[-1] != 4 or controls.shape[-1] != 2 or controls.shape[:-2] != state0.shape[:-1]:
        raise ValueError(
            f"expected state0 (..., 4) and controls (..., T, 2) with the same batch shape, "
            f"got {state0.shape} and {controls.shape}"
        )
    T = controls.shape[-2]
    out = np.empty(state0.shape[:-1] + (T + 1, 4))
    out[..., 0, :] = s = state0
    for k in range(T):
        a, u = controls[..., k, 0:1], controls[..., k, 1:2]

        def deriv(x, u=u, a=a):
            v, yaw = x[..., 3:4], x[..., 2:3]
            return np.concatenate([v * np.cos(yaw), v * np.sin(yaw), yaw_rate_of(v, u), a], axis=-1)

        s = _rk4(s, deriv, dt_s, substeps)
        out[..., k + 1, :] = s
    return out


def rollout_bicycle(
    state0: np.ndarray, controls: np.ndarray, dt_s: float, wheelbase_m: float | np.ndarray, substeps: int = 4
) -> np.ndarray:
    """Kinematic bicycle at the rear axle.

    Args:
        state0: (..., 4) ``[x, y, yaw, v]``.
        controls: (..., T, 2) ``[a, delta]`` per step.
        dt_s: step.
        wheelbase_m: scalar or (..., 1) broadcastable.
        substeps: RK4 substeps per step.

    Returns:
        (..., T + 1, 4) states, the first being ``state0``.
    """
    L = np.asarray(wheelbase_m, dtype=np.float64)
    if np.any(L <= 0):
        raise ValueError(f"wheelbase_m must be > 0, got {wheelbase_m!r}")
    return _rollout(state0, controls, dt_s, substeps, lambda v, delta: v * np.tan(delta) / L)


def bicycle_step(
    state: np.ndarray, accel_mps2: np.ndarray, steer_rad: np.ndarray, dt_s: float, wheelbase_m: float, substeps: int = 4
) -> np.ndarray:
    """One step of :func:`rollout_bicycle` for a batch, value for value, without its checks and
    per-call set-up (:class:`kinprior.dynamics.lqr.LQRPathTracker` calls it once per simulated step).

    Shapes: state (N, 4) ``[x, y, yaw, v]``, accel_mps2 and steer_rad (N,) -> (N, 4). The same RK4
    as :func:`_rk4`, component by component: with ``h = dt / substeps`` and
    ``f(x, y, yaw, v) = (v cos yaw, v sin yaw, v tan(delta) / L, a)``, each substep is
    ``s + h / 6 (k1 + 2 k2 + 2 k3 + k4)``, ``k1 = f(s)``, ``k2 = f(s + h k1 / 2)``,
    ``k3 = f(s + h k2 / 2)``, ``k4 = f(s + h k3)``; the operations per element are those of
    :func:`rollout_bicycle`, so the results are equal to the bit (tested).
    """
    h = dt_s / substeps
    tan_delta = np.tan(steer_rad)
    a = accel_mps2
    x, y, yaw, v = state[:, 0], state[:, 1], state[:, 2], state[:, 3]

    def f(yaw, v):
        return v * np.cos(yaw), v * np.sin(yaw), v * tan_delta / wheelbase_m

    for _ in range(substeps):
        k1x, k1y, k1w = f(yaw, v)
        k2x, k2y, k2w = f(yaw + 0.5 * h * k1w, v + 0.5 * h * a)
        k3x, k3y, k3w = f(yaw + 0.5 * h * k2w, v + 0.5 * h * a)
        k4x, k4y, k4w = f(yaw + h * k3w, v + h * a)
        x = x + (h / 6.0) * (k1x + 2 * k2x + 2 * k3x + k4x)
        y = y + (h / 6.0) * (k1y + 2 * k2y + 2 * k3y + k4y)
        yaw = yaw + (h / 6.0) * (k1w + 2 * k2w + 2 * k3w + k4w)
        v = v + (h / 6.0) * (a + 2 * a + 2 * a + a)
    return np.stack([x, y, yaw, v], -1)


def rollout_unicycle(state0: np.ndarray, controls: np.ndarray, dt_s: float, substeps: int = 4) -> np.ndarray:
    """Unicycle: controls (..., T, 2) ``[a, omega]``; returns (..., T + 1, 4)."""
    return _rollout(state0, controls, dt_s, substeps, lambda v, omega: np.broadcast_to(omega, v.shape))


def rollout_ctrv(state0: np.ndarray, yaw_rate_radps: np.ndarray, n_steps: int, dt_s: float) -> np.ndarray:
    """Constant turn rate and velocity: (..., 4), (...,) -> (..., n_steps + 1, 4)."""
    return rollout_ctra(state0, np.zeros(np.shape(state0)[:-1]), yaw_rate_radps, n_steps, dt_s)


def rollout_ctra(
    state0: np.ndarray, accel_mps2: np.ndarray, yaw_rate_radps: np.ndarray, n_steps: int, dt_s: float
) -> np.ndarray:
    """Constant turn rate and acceleration: (..., 4), (...,), (...,) -> (..., n_steps + 1, 4)."""
    state0 = np.asarray(state0, dtype=np.float64)
    u = np.stack(np.broadcast_arrays(np.asarray(accel_mps2, float), np.asarray(yaw_rate_radps, float)), -1)
    controls = np.broadcast_to(u[..., None, :], state0.shape[:-1] + (n_steps, 2))
    return rollout_unicycle(state0, controls, dt_s, substeps=8)


def rollout_cv(position_m: np.ndarray, velocity_mps: np.ndarray, n_steps: int, dt_s: float) -> np.ndarray:
    """Constant velocity: (..., 2), (..., 2) -> (..., n_steps + 1, 2) positions, ``p + v t``."""
    return rollout_ca(position_m, velocity_mps, np.zeros_like(np.asarray(velocity_mps, float)), n_steps, dt_s)


def rollout_ca(
    position_m: np.ndarray, velocity_mps: np.ndarray, acceleration_mps2: np.ndarray, n_steps: int, dt_s: float
) -> np.ndarray:
    """Constant acceleration: ``p + v t + a t^2 / 2`` -> (..., n_steps + 1, 2)."""
    _check_dt(dt_s)
    t = (np.arange(n_steps + 1) * dt_s)[:, None]
    p, v, a = (np.asarray(x, dtype=np.float64)[..., None, :] for x in (position_m, velocity_mps, acceleration_mps2))
    return p + v * t + 0.5 * a * t**2


def inverse_bicycle(states: np.ndarray, dt_s: float, wheelbase_m: float) -> np.ndarray:
    """Controls that drive the bicycle through ``states``: (..., T + 1, 4) -> (..., T, 2) ``[a, delta]``.

    Exact for states produced by :func:`rollout_bicycle` up to its integration error. Where the
    distance travelled in a step is below 1e-9 m the steering is undetermined and returned as 0.
    """
    _check_dt(dt_s)
    s = np.asarray(states, dtype=np.float64)
    v = s[..., State.V]
    a = K.difference(v, dt_s)
    dist = v[..., :-1] * dt_s + 0.5 * a * dt_s**2
    dyaw = wrap_angle(np.diff(s[..., State.YAW], axis=-1))
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = np.where(np.abs(dist) > 1e-9, dyaw / dist, 0.0)
    return np.stack([a, np.arctan(kappa * wheelbase_m)], axis=-1)


def inverse_bicycle_from_positions(positions_m: np.ndarray, dt_s: float, wheelbase_m: float) -> np.ndarray:
    """(..., T, 2) rear-axle positions -> (..., T - 2, 2) ``[a, delta]`` at the acceleration indices.

    Speed ``|c_k|`` and the longitudinal acceleration come from :mod:`kinprior.kinematics`; the
    steering from its curvature, ``delta = atan(kappa L)``.
    """
    k = K.trajectory_kinematics(np.asarray(positions_m, dtype=np.float64), dt_s, curvature_eps_mps=1e-6)
    return np.stack([k.longitudinal_acceleration_mps2, np.arctan(k.curvature_1pm * wheelbase_m)], axis=-1)
