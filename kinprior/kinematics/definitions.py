"""The one set of kinematic definitions of a sampled 2-D trajectory.

Every derived quantity that kinprior's smoother, descriptor, audit, projection and torch losses
use is defined here exactly once. Each function body runs unchanged on numpy arrays, torch
tensors (differentiable) and CasADi symbols, through the shim in :mod:`kinprior.kinematics.backend`.

Notation:
    T: number of positions ``p_0 .. p_{T-1}``, sampled every ``dt_s`` seconds.
    H: number of history points prepended before differencing (0 when no history is given).
    ``...``: any batch shape (numpy / torch). CasADi inputs are a single ``(T, 2)`` matrix.

Index conventions (``docs/kinematics.md`` has the figure and the derivations):

* velocity     ``v_k = (p_{k+1} - p_k) / dt``,  k = 0..T-2, lives at ``t_k + dt/2``;
* acceleration ``a_k = (v_{k+1} - v_k) / dt``,  k = 0..T-3, lives at ``t_{k+1}``;
* jerk         ``j_k = (a_{k+1} - a_k) / dt``,  k = 0..T-4, lives at ``t_{k+1} + dt/2``;
* the velocity aligned with ``a_k`` is the central one ``c_k = (v_k + v_{k+1}) / 2``;
* longitudinal / lateral acceleration: ``a_k . c_k / |c_k|`` and ``cross(c_k, a_k) / |c_k|``
  (lateral positive to the left);
* curvature ``kappa_k = cross(c_k, a_k) / (|c_k|^2 + eps^2)^(3/2)`` and yaw rate
  ``omega_k = kappa_k |c_k|``;
* heading ``atan2(v_y, v_x)``.

With a history prefix of H points the differences run over ``[history, p]`` and each quantity
keeps the entries that touch at least one predicted point, so ``v_0`` is the step from the last
history point into ``p_0`` and a jump at the start of a prediction shows at index 0. With H >= 3
velocity, acceleration and jerk all have T entries, and entry k ends at predicted point k.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any, Callable

from kinprior.kinematics.backend import Backend, backend_of, prepend_history

__all__ = [
    "CURVATURE_EPS_MPS",
    "DIRECTION_EPS_MPS",
    "TrajectoryKinematics",
    "difference",
    "central_average",
    "speed",
    "speed_components",
    "state_prefix",
    "curvature_components",
    "cross_components",
    "dot_components",
    "curvature_terms",
    "longitudinal_lateral_components",
    "heading",
    "longitudinal_lateral",
    "curvature",
    "yaw_rate",
    "trajectory_kinematics",
]

#: Speed regularising the curvature denominator ``(|c|^2 + eps^2)^(3/2)``. At 0.5 m/s the
#: curvature gradient of a torch loss stays near 10 at standstill instead of 1e4-1e7 with a raw
#: ``|c|^3``, and the value is within 0.3 % of ``1/R`` above 12 m/s. The audit passes a smaller
#: value and only judges curvature where ``|c| >= v_min``.
CURVATURE_EPS_MPS = 0.5

#: Speed regularising the unit vector ``c / sqrt(|c|^2 + eps^2)`` used for the longitudinal /
#: lateral split. Tiny: the split is exact above 1e-3 m/s and both parts are 0 at standstill.
DIRECTION_EPS_MPS = 1e-6


def _split(xp: Backend, vec: Any) -> tuple[Any, Any]:
    return xp.components(vec)


def difference(series: Any, dt_s: float, xp: Backend | None = None) -> Any:
    """Forward difference along time: (..., n) -> (..., n-1), ``(x_{k+1} - x_k) / dt``.

    ``dt_s = 1`` (a number) gives the plain difference with no division: the per-step units in
    which :func:`kinprior.constraints.verdict.strict_check` judges."""
    xp = xp or backend_of(series)
    step = xp.tslice(series, 1, None) - xp.tslice(series, None, -1)
    return step if isinstance(dt_s, (int, float)) and dt_s == 1 else step / dt_s


def central_average(series: Any, xp: Backend | None = None) -> Any:
    """Mean of neighbours: (..., n) -> (..., n-1), ``(x_k + x_{k+1}) / 2``."""
    xp = xp or backend_of(series)
    return (xp.tslice(series, 1, None) + xp.tslice(series, None, -1)) * 0.5


def speed_components(vx: Any, vy: Any, xp: Backend | None = None) -> Any:
    """``|v| = sqrt(v_x^2 + v_y^2)`` from components (..., n)."""
    xp = xp or backend_of(vx)
    return xp.sqrt(vx * vx + vy * vy)


def cross_components(cx: Any, cy: Any, ax: Any, ay: Any) -> Any:
    """``cross(c, a) = c_x a_y - c_y a_x`` from components (..., n): ``|c|`` times the part of
    ``a`` to the left of ``c``."""
    return cx * ay - cy * ax


def dot_components(cx: Any, cy: Any, ax: Any, ay: Any) -> Any:
    """``a . c = a_x c_x + a_y c_y`` from components (..., n): ``|c|`` times the part of ``a``
    along ``c``."""
    return ax * cx + ay * cy


def longitudinal_lateral_components(
    cx: Any, cy: Any, ax: Any, ay: Any, eps_mps: float = DIRECTION_EPS_MPS, xp: Backend | None = None
) -> tuple[Any, Any]:
    """``a . c / sqrt(|c|^2 + eps^2)`` and ``cross(c, a) / sqrt(|c|^2 + eps^2)`` from components."""
    xp = xp or backend_of(cx)
    norm = xp.sqrt(cx * cx + cy * cy + eps_mps * eps_mps)
    return dot_components(cx, cy, ax, ay) / norm, cross_components(cx, cy, ax, ay) / norm


def curvature_terms(cx: Any, cy: Any, ax: Any, ay: Any, eps_mps: float = CURVATURE_EPS_MPS) -> tuple[Any, Any]:
    """The curvature's numerator and denominator base from components (..., n):
    ``cross(c, a)`` and ``D = |c|^2 + eps^2``, so that ``kappa = cross / D^(3/2)``. For bounds
    written without the division (the projection's ``cross^2 <= kappa_max^2 D^3``), which stay
    polynomial where ``|c|`` goes to 0."""
    return cross_components(cx, cy, ax, ay), cx * cx + cy * cy + eps_mps * eps_mps


def curvature_components(
    cx: Any, cy: Any, ax: Any, ay: Any, eps_mps: float = CURVATURE_EPS_MPS, xp: Backend | None = None
) -> Any:
    """``kappa = cross(c, a) / (|c|^2 + eps^2)^(3/2)`` from components (..., n)."""
    xp = xp or backend_of(cx)
    cross, denom = curvature_terms(cx, cy, ax, ay, eps_mps)
    return cross / (denom * xp.sqrt(denom))


def state_prefix(position_m: Any, velocity_mps: Any, acceleration_mps2: Any, dt_s: float) -> Any:
    """(..., 3, 2) the three points whose differences (the conventions above) are a state's
    velocity and acceleration, ending at its position: with ``p, v, a`` (..., 2)::

        [p - v dt - (v - a dt) dt,  p - v dt,  p]

    so ``v_{-1} = (p - (p - v dt)) / dt = v`` and ``a_{-1} = (v - (v - a dt)) / dt = a``. The
    prefix a prediction is judged after when it starts from that state ("after the state"), and
    the start of :func:`kinprior.bounded_rollout`. numpy or torch.
    """
    xp = backend_of(position_m)
    p, v, a = position_m, velocity_mps, acceleration_mps2
    p1 = p - v * dt_s
    return xp.stack_points([p1 - (v - a * dt_s) * dt_s, p1, p])


def speed(velocity_mps: Any) -> Any:
    """(..., n, 2) -> (..., n): ``|v| = sqrt(v_x^2 + v_y^2)``."""
    xp = backend_of(velocity_mps)
    return speed_components(*_split(xp, velocity_mps), xp=xp)


def heading(velocity_mps: Any) -> Any:
    """(..., n, 2) -> (..., n): ``atan2(v_y, v_x)`` in rad. Undefined (returns atan2's value) at
    standstill; :func:`kinprior.smoothing.hold_heading` holds the last defined value."""
    xp = backend_of(velocity_mps)
    vx, vy = _split(xp, velocity_mps)
    return xp.atan2(vy, vx)


def longitudinal_lateral(
    velocity_mps: Any, acceleration_mps2: Any, eps_mps: float = DIRECTION_EPS_MPS
) -> tuple[Any, Any]:
    """Split acceleration along and across the velocity.

    Args:
        velocity_mps: (..., n, 2) velocity aligned with the acceleration (``c_k``).
        acceleration_mps2: (..., n, 2).
        eps_mps: regulariser of the unit vector, see :data:`DIRECTION_EPS_MPS`.

    Returns:
        longitudinal (..., n) ``a . c / sqrt(|c|^2 + eps^2)`` and lateral (..., n)
        ``cross(c, a) / sqrt(|c|^2 + eps^2)`` (positive to the left), in m/s^2.
    """
    xp = backend_of(velocity_mps)
    return longitudinal_lateral_components(*_split(xp, velocity_mps), *_split(xp, acceleration_mps2), eps_mps, xp)


def curvature(velocity_mps: Any, acceleration_mps2: Any, eps_mps: float = CURVATURE_EPS_MPS) -> Any:
    """(..., n, 2), (..., n, 2) -> (..., n) curvature in 1/m.

    ``kappa = cross(c, a) / (|c|^2 + eps^2)^(3/2)``: signed, positive for a left turn. It equals
    the acceleration component orthogonal to the heading divided by ``|c|^2`` (the paper's
    curvature proxy) up to the regulariser ``eps``.
    """
    xp = backend_of(velocity_mps)
    return curvature_components(*_split(xp, velocity_mps), *_split(xp, acceleration_mps2), eps_mps, xp)


def yaw_rate(velocity_mps: Any, acceleration_mps2: Any, eps_mps: float = CURVATURE_EPS_MPS) -> Any:
    """(..., n, 2), (..., n, 2) -> (..., n) yaw rate in rad/s: ``omega = kappa |c|``."""
    return curvature(velocity_mps, acceleration_mps2, eps_mps) * speed(velocity_mps)


def _tail(xp: Backend, series: Any, n_keep: int) -> Any:
    n = xp.tlen(series)
    return series if n_keep >= n else xp.tslice(series, n - n_keep, None)


@dataclass(frozen=True)
class Differences:
    """The finite differences of a trajectory, component-wise, in the kinematics index convention.

    Attributes (each (..., n) in the input's array type, CasADi ``(n, 1)``):
        vx, vy: velocity ``v_k = (p_{k+1} - p_k) / dt`` (n_v entries).
        ax, ay: acceleration ``a_k = (v_{k+1} - v_k) / dt`` (n_a entries).
        cx, cy: central velocity ``c_k = (v_k + v_{k+1}) / 2``, aligned with ``a_k`` (n_a).
        jx, jy: jerk ``j_k = (a_{k+1} - a_k) / dt`` (n_j entries).
        xp: the array backend they live on (resolved once by the caller).

    The terms several constraints share are computed once, on first use (same backend):
    :attr:`central_speed_sq` ``|c_k|^2``, :attr:`central_speed` ``|c_k|``, :attr:`cross`
    ``cross(c_k, a_k)`` and :attr:`dot` ``a_k . c_k`` (each n_a entries).
    """

    vx: Any
    vy: Any
    ax: Any
    ay: Any
    cx: Any
    cy: Any
    jx: Any
    jy: Any
    xp: Backend

    def shared(self, key: Any, compute: Callable[[], Any]) -> Any:
        """A derived term computed once per differences: ``compute()`` on the first call with
        ``key``, the stored value after (for terms that depend on a constant, e.g. a regulariser)."""
        memo = self.__dict__.setdefault("_shared", {})
        if key not in memo:
            memo[key] = compute()
        return memo[key]

    @cached_property
    def central_speed_sq(self) -> Any:
        """``|c_k|^2 = c_x^2 + c_y^2`` (n_a)."""
        return self.cx * self.cx + self.cy * self.cy

    @cached_property
    def central_speed(self) -> Any:
        """``|c_k|`` (n_a), the speed the gate and the yaw rate read."""
        return self.xp.sqrt(self.central_speed_sq)

    @cached_property
    def cross(self) -> Any:
        """``cross(c_k, a_k) = c_x a_y - c_y a_x`` (n_a): lateral acceleration times ``|c_k|``."""
        return cross_components(self.cx, self.cy, self.ax, self.ay)

    @cached_property
    def dot(self) -> Any:
        """``a_k . c_k = a_x c_x + a_y c_y`` (n_a): longitudinal acceleration times ``|c_k|``."""
        return dot_components(self.cx, self.cy, self.ax, self.ay)


def differences(px: Any, py: Any, dt_s: float, n_keep: int, xp: Backend) -> Differences:
    """Component-wise differences of (..., N) position series (history included), keeping the
    last ``n_keep`` entries of each (those that touch a predicted point)."""
    # v_k = (p_{k+1} - p_k)/dt ; a_k = (v_{k+1} - v_k)/dt ; j_k = (a_{k+1} - a_k)/dt
    vx, vy = difference(px, dt_s, xp), difference(py, dt_s, xp)
    ax, ay = difference(vx, dt_s, xp), difference(vy, dt_s, xp)
    jx, jy = difference(ax, dt_s, xp), difference(ay, dt_s, xp)
    # c_k = (v_k + v_{k+1})/2, aligned with a_k
    cx, cy = central_average(vx, xp), central_average(vy, xp)
    vx, vy, ax, ay, cx, cy, jx, jy = (_tail(xp, s, n_keep) for s in (vx, vy, ax, ay, cx, cy, jx, jy))
    return Differences(vx, vy, ax, ay, cx, cy, jx, jy, xp)


@dataclass(frozen=True)
class TrajectoryKinematics:
    """Every derived quantity of a sampled trajectory (see the module docstring for indices).

    With ``n_v = T - 1``, ``n_a = T - 2``, ``n_j = T - 3`` (no history), or each ``min(T, .. + H)``
    with a history of H points. CasADi results are ``(n, 2)`` / ``(n, 1)`` matrices.

    Attributes:
        velocity_mps: (..., n_v, 2).
        speed_mps: (..., n_v).
        heading_rad: (..., n_v).
        acceleration_mps2: (..., n_a, 2).
        central_velocity_mps: (..., n_a, 2) ``c_k``, the velocity aligned with ``a_k``.
        longitudinal_acceleration_mps2: (..., n_a).
        lateral_acceleration_mps2: (..., n_a), positive to the left.
        curvature_1pm: (..., n_a).
        yaw_rate_radps: (..., n_a).
        jerk_mps3: (..., n_j, 2).
    """

    velocity_mps: Any
    speed_mps: Any
    heading_rad: Any
    acceleration_mps2: Any
    central_velocity_mps: Any
    longitudinal_acceleration_mps2: Any
    lateral_acceleration_mps2: Any
    curvature_1pm: Any
    yaw_rate_radps: Any
    jerk_mps3: Any


def trajectory_differences(positions_m: Any, dt_s: float, history_m: Any = None) -> Differences:
    """The component-wise :class:`Differences` of a uniformly sampled trajectory.

    Args:
        positions_m: (..., T, 2) positions (numpy, torch) or a ``(T, 2)`` CasADi matrix.
        dt_s: sampling interval, > 0.
        history_m: optional (..., H, 2) or (H, 2) observed points before ``positions_m``
            (broadcast over the batch); for CasADi a numpy (H, 2) array or a CasADi matrix.
            Differences run over ``[history, positions]`` and keep the entries that touch a
            predicted point.

    Raises:
        ValueError: ``dt_s <= 0`` or fewer than two points in all.
    """
    if isinstance(dt_s, (int, float)) and not dt_s > 0:
        raise ValueError(f"dt_s must be > 0 s, got {dt_s!r}")
    xp = backend_of(positions_m)  # resolved once, passed down
    px, py = xp.components(positions_m)
    n_pred = xp.tlen(px)
    if history_m is not None:
        hx, hy = backend_of(history_m).components(history_m)
        px, py = prepend_history(xp, hx, px), prepend_history(xp, hy, py)
    n_all = xp.tlen(px)
    if n_all < 2:
        raise ValueError(f"a trajectory needs at least 2 points (history included), got {n_all}")
    return differences(px, py, dt_s, n_pred, xp)


def trajectory_kinematics(
    positions_m: Any,
    dt_s: float,
    history_m: Any = None,
    curvature_eps_mps: float = CURVATURE_EPS_MPS,
) -> TrajectoryKinematics:
    """All quantities of a uniformly sampled trajectory.

    Args:
        positions_m: (..., T, 2) positions (numpy, torch) or a ``(T, 2)`` CasADi matrix.
        dt_s: sampling interval, > 0.
        history_m: optional (..., H, 2) or (H, 2) observed points before ``positions_m``
            (broadcast over the batch); for CasADi a numpy (H, 2) array. Differences run over
            ``[history, positions]`` and keep the entries that touch a predicted point.
        curvature_eps_mps: regulariser of the curvature denominator.

    Returns:
        A :class:`TrajectoryKinematics` in the input's array type.

    Raises:
        ValueError: ``dt_s <= 0`` or fewer than two points in all.
    """
    return kinematics_of(trajectory_differences(positions_m, dt_s, history_m), curvature_eps_mps)


def kinematics_of(d: Differences, curvature_eps_mps: float = CURVATURE_EPS_MPS) -> TrajectoryKinematics:
    """The :class:`TrajectoryKinematics` of already computed :class:`Differences` (what
    :func:`trajectory_kinematics` returns for the trajectory they were taken from): for a caller
    that needs both, so the differences are taken once."""
    xp = d.xp
    velocity = xp.stack2(d.vx, d.vy)
    acceleration = xp.stack2(d.ax, d.ay)
    central = xp.stack2(d.cx, d.cy)
    lon, lat = longitudinal_lateral_components(d.cx, d.cy, d.ax, d.ay, xp=xp)
    v_c = speed_components(d.cx, d.cy, xp)
    kappa = curvature_components(d.cx, d.cy, d.ax, d.ay, curvature_eps_mps, xp)
    return TrajectoryKinematics(
        velocity_mps=velocity,
        speed_mps=speed_components(d.vx, d.vy, xp),
        heading_rad=xp.atan2(d.vy, d.vx),
        acceleration_mps2=acceleration,
        central_velocity_mps=central,
        longitudinal_acceleration_mps2=lon,
        lateral_acceleration_mps2=lat,
        curvature_1pm=kappa,
        yaw_rate_radps=kappa * v_c,
        jerk_mps3=xp.stack2(d.jx, d.jy),
    )
