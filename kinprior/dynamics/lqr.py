"""An LQR path tracker for the kinematic bicycle, built with python-control.

Lateral error dynamics of the rear-axle bicycle about a reference path (curvature
``kappa_ref``), with the path curvature ``kappa`` as a state and its rate ``u`` as the input (so
the regulator knows steering cannot jump, and the lateral-jerk bound rarely binds)::

    e_y'     = v sin(e_yaw) ~ v e_yaw
    e_yaw'   = v (kappa - kappa_ref) = v e_kappa
    e_kappa' = u                        =>  A(v) = [[0, v, 0], [0, 0, v], [0, 0, 0]], B = [[0], [0], [1]]

discretised by ``control.c2d`` (zero-order hold) and solved by ``control.dlqr`` for a schedule
of speeds once (each call costs ~1-3 ms), then interpolated in the loop. Speed follows the
reference with a proportional law. All commands are saturated so the closed loop is feasible
by construction: ``|kappa| <= min(kappa_max, a_lat_max / v^2, omega_max / v)``, the curvature
rate by the lateral jerk ``|d kappa| <= j_max dt / v^2``, the acceleration by ``[-decel, accel]``,
its rate by ``j_max dt`` and the friction circle ``a_lon^2 + (v^2 kappa)^2 <= a_max^2``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinprior.constraints import FEASIBLE_SET, FeasibleSet, guaranteed_limits
from kinprior.core.geometry import wrap_angle
from kinprior.core.limits import AgentLimits
from kinprior.dynamics.models import State, bicycle_step

__all__ = [
    "LQRPathTracker",
    "SATURATION_MARGIN",
    "TrackingResult",
    "path_heading_curvature",
    "resample_path",
    "saturate_acceleration",
    "saturate_curvature",
    "speed_room",
]

#: The tracker saturates at this fraction of each limit, so that the combination of separately
#: bounded parts (longitudinal and lateral jerk, say) stays inside the limit on the whole.
SATURATION_MARGIN = 0.9


def resample_path(path_m: np.ndarray, spacing_m: float) -> np.ndarray:
    """(M, 2) polyline -> (M', 2) points every ``spacing_m`` along its arc length."""
    path = np.asarray(path_m, dtype=np.float64)
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        raise ValueError("path has zero length")
    si = np.arange(0.0, s[-1] + 1e-9, spacing_m)
    return np.stack([np.interp(si, s, path[:, 0]), np.interp(si, s, path[:, 1])], -1)


@dataclass
class TrackingResult:
    """Attributes:
    states: (N, T + 1, 4) ``[x, y, yaw, v]`` at the rear axle.
    controls: (N, T, 2) ``[a, delta]`` applied.
    lateral_error_m: (N, T) signed distance to the path (left positive) before each step.
    """

    states: np.ndarray
    controls: np.ndarray
    lateral_error_m: np.ndarray


class LQRPathTracker:
    """Bicycle + LQR lateral control + P speed control, vectorised over agents.

    Args:
        limits: the agent class's limits (wheelbase, saturations).
        dt_s: control step.
        speeds_mps: speed grid of the gain schedule.
        q_lateral, q_heading, q_curvature, r_curvature_rate: LQR weights on ``e_y`` (1/m^2),
            ``e_yaw`` (1/rad^2), ``e_kappa`` (m^2) and the curvature rate (m^2 s^2).
        speed_gain_1ps: proportional speed gain (1/s).
        feasible_set: the constraints the commands are saturated by (default
            :data:`kinprior.constraints.feasible_set.FEASIBLE_SET`; one the tracker cannot keep is
            refused here, one the set lacks is not applied).
    """

    #: one simulated step: (N, 4) states, (N,) accelerations and steering angles, dt, wheelbase
    #: -> (N, 4); :func:`kinprior.dynamics.models.bicycle_step` (rollout_bicycle's step, value
    #: for value, without its per-call set-up)
    step = staticmethod(bicycle_step)

    def __init__(
        self,
        limits: AgentLimits,
        dt_s: float = 0.1,
        speeds_mps: np.ndarray | None = None,
        q_lateral: float = 1.0,
        q_heading: float = 1.0,
        q_curvature: float = 1.0,
        r_curvature_rate: float = 30.0,
        speed_gain_1ps: float = 0.8,
        feasible_set: FeasibleSet = FEASIBLE_SET,
    ) -> None:
        import control

        guaranteed_limits(limits, feasible_set, "LQRPathTracker")  # refuse what it cannot keep, now
        self.feasible_set = feasible_set
        if not dt_s > 0:
            raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
        self.limits, self.dt_s, self.speed_gain_1ps = limits, float(dt_s), float(speed_gain_1ps)
        self.speeds_mps = np.linspace(0.5, 40.0, 80) if speeds_mps is None else np.asarray(speeds_mps, float)
        Q = np.diag([q_lateral, q_heading, q_curvature])
        R = np.array([[r_curvature_rate]])
        gains = []
        for v in self.speeds_mps:
            A = np.array([[0.0, v, 0.0], [0.0, 0.0, v], [0.0, 0.0, 0.0]])
            sys_c = control.ss(A, np.array([[0.0], [0.0], [1.0]]), np.eye(3), np.zeros((3, 1)))
            sys_d = control.c2d(sys_c, self.dt_s, method="zoh")
            K, _, _ = control.dlqr(sys_d.A, sys_d.B, Q, R)
            gains.append(np.asarray(K).ravel())
        self.gains = np.array(gains)  # (n_speeds, 3)

    def gain(self, speed_mps: np.ndarray) -> np.ndarray:
        """(N,) -> (N, 3) gains interpolated in the schedule (clamped at its ends)."""
        v = np.clip(speed_mps, self.speeds_mps[0], self.speeds_mps[-1])
        return np.stack([np.interp(v, self.speeds_mps, self.gains[:, j]) for j in range(3)], -1)

    def track(
        self,
        paths_m: np.ndarray,
        speed_ref_mps: np.ndarray,
        state0: np.ndarray,
        n_steps: int,
        spacing_m: float = 0.5,
        kappa0_1pm: np.ndarray | None = None,
    ) -> TrackingResult:
        """Drive N bicycles along their paths.

        Args:
            paths_m: (N, M, 2) reference paths, uniformly spaced by ``spacing_m`` (see
                :func:`resample_path`); paths shorter than the drive are extended straight.
            speed_ref_mps: (N,) or (N, M) reference speed (per path point).
            state0: (N, 4) initial ``[x, y, yaw, v]``.
            n_steps: steps to simulate.
            spacing_m: spacing of the path points.
            kappa0_1pm: (N,) initial path curvature (default 0: wheels straight).

        Returns:
            A :class:`TrackingResult`.
        """
        # the limits of the feasible set, each at SATURATION_MARGIN (inf: not in the set)
        g = guaranteed_limits(self.limits, self.feasible_set, "LQRPathTracker")
        g = {key: SATURATION_MARGIN * value for key, value in g.items()}
        dt = self.dt_s
        paths = np.asarray(paths_m, dtype=np.float64)
        N, M = paths.shape[:2]
        heading, kappa_ref = path_heading_curvature(paths, spacing_m)
        v_ref = np.broadcast_to(np.asarray(speed_ref_mps, dtype=np.float64).reshape(N, -1), (N, M))
        states = np.empty((N, n_steps + 1, 4))
        states[:, 0] = s = np.asarray(state0, dtype=np.float64)
        controls = np.empty((N, n_steps, 2))
        lat_err = np.empty((N, n_steps))
        a_prev = np.zeros(N)
        kappa_prev = np.zeros(N) if kappa0_1pm is None else np.asarray(kappa0_1pm, dtype=np.float64)
        rows = np.arange(N)
        L = self.limits.wheelbase_m
        # nearest path point: a full search at the start, then a window ahead of the last one
        # (progress along the path is monotone; the window covers 40 m/s for one step)
        i = np.argmin(((paths - s[:, None, :2]) ** 2).sum(-1), axis=1)
        window = np.arange(-4, int(np.ceil(40.0 * dt / spacing_m)) + 5)
        for k in range(n_steps):
            pos, yaw, v = s[:, :2], s[:, State.YAW], s[:, State.V]
            if k:
                idx = np.clip(i[:, None] + window[None, :], 0, M - 1)
                d2 = ((paths[rows[:, None], idx] - pos[:, None, :]) ** 2).sum(-1)
                i = idx[rows, np.argmin(d2, axis=1)]
            t_hat = np.stack([np.cos(heading[rows, i]), np.sin(heading[rows, i])], -1)
            rel = pos - paths[rows, i]
            e_y = t_hat[:, 0] * rel[:, 1] - t_hat[:, 1] * rel[:, 0]
            e_yaw = wrap_angle(yaw - heading[rows, i])
            lat_err[:, k] = e_y
            ahead = np.minimum(i + np.round(np.maximum(v, 0.0) * dt / spacing_m).astype(int), M - 1)
            K = self.gain(v)
            e_kappa = kappa_prev - kappa_ref[rows, ahead]
            rate = -(K[:, 0] * e_y + K[:, 1] * e_yaw + K[:, 2] * e_kappa)
            kappa = saturate_curvature(kappa_prev + rate * dt, kappa_prev, v, g, dt)
            a = saturate_acceleration(self.speed_gain_1ps * (v_ref[rows, ahead] - v), a_prev, v, kappa, g, dt)
            controls[:, k] = np.stack([a, np.arctan(kappa * L)], -1)
            s = self.step(s, a, controls[:, k, 1], dt, L)
            states[:, k + 1] = s
            a_prev, kappa_prev = a, kappa
        return TrackingResult(states, controls, lat_err)


def path_heading_curvature(paths: np.ndarray, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(N, M, 2) paths spaced by ``spacing_m`` -> (N, M) heading of each point's segment (the last
    one repeated) and (N, M) curvature ``kappa_ref`` (the heading change over the spacing; 0 at the
    ends)."""
    N, M = paths.shape[:2]
    d = np.diff(paths, axis=1)
    heading = np.arctan2(d[..., 1], d[..., 0])  # (N, M-1) segment headings
    heading = np.concatenate([heading, heading[:, -1:]], axis=1)
    kappa_ref = np.zeros((N, M))
    kappa_ref[:, 1:-1] = wrap_angle(np.diff(heading, axis=1))[:, :-1] / spacing_m
    return heading, kappa_ref


def saturate_curvature(
    kappa: np.ndarray, kappa_prev: np.ndarray, v: np.ndarray, g: dict[str, float], dt: float
) -> np.ndarray:
    """(N,) commanded path curvature -> saturated: its change by the lateral jerk, ``|d kappa| <=
    j dt / max(v^2, 1)``, then ``|kappa| <= min(kappa_max, a_lat / v^2, omega_max / v)`` (``g``: the
    guaranteed limits at the saturation margin)."""
    N = kappa.shape[0]
    v_sq = np.maximum(v * v, 1e-6)
    kmax = np.minimum.reduce(
        [
            np.full(N, g["curvature"]),
            g["lateral"] / v_sq,
            g["yaw_rate"] / np.maximum(v, 1e-3),
        ]
    )
    dk = g["jerk"] * dt / np.maximum(v_sq, 1.0)
    return np.clip(np.clip(kappa, kappa_prev - dk, kappa_prev + dk), -kmax, kmax)


def speed_room(v: np.ndarray, g: dict[str, float], dt: float) -> np.ndarray:
    """The largest acceleration from which a ramp back to 0 at the jerk limit stays below
    the speed limit: ``a dt + a^2 / (2 j) <= V - v`` (a ramp from ``a`` adds at most
    ``a^2 / (2 j)``). If the previous step kept it, ``a_prev - j dt`` keeps it too, so the
    jerk clip after it never has to break it."""
    room = np.maximum(g["speed"] - v, 0.0)
    if not np.isfinite(g["jerk"]):
        return room / dt
    j = g["jerk"]
    return j * (np.sqrt(dt * dt + 2.0 * room / j) - dt)


def saturate_acceleration(
    a: np.ndarray, a_prev: np.ndarray, v: np.ndarray, kappa: np.ndarray, g: dict[str, float], dt: float
) -> np.ndarray:
    """(N,) commanded acceleration -> saturated, in this order: the speed limit (:func:`speed_room`),
    the jerk ``|a - a_prev| <= j dt``, ``[-decel, accel]``, the friction circle ``a^2 + (v^2
    kappa)^2 <= a_max^2``, and never reversing (``a >= -v / dt``)."""
    v_sq = np.maximum(v * v, 1e-6)
    a = np.minimum(a, speed_room(v, g, dt))  # the speed limit, before the jerk clip (which wins)
    a = np.clip(a, a_prev - g["jerk"] * dt, a_prev + g["jerk"] * dt)
    a = np.clip(a, -g["deceleration"], g["longitudinal"])
    a_lat = v_sq * np.abs(kappa)
    a_room = np.sqrt(np.maximum(g["total"] ** 2 - a_lat**2, 0.0))
    a = np.clip(a, -a_room, a_room)
    return np.maximum(a, -v / dt)  # never reverse
