"""Kinematic feasibility audit of trajectories (predictions, or smoothed tracks).

Notation:
    ``...``: any batch shape (e.g. agents x modes), T: steps, H: history points.

Each quantity is computed with :mod:`kinprior.kinematics` (the definitions the torch losses and
the CasADi projection use) and compared with the class's :class:`kinprior.limits.AgentLimits`:

| quantity | value | limit | indices |
| --- | --- | --- | --- |
| ``speed`` | ``|v_k|`` | ``max_speed_mps`` | velocity |
| ``longitudinal_acceleration`` | ``a_k . c_k / |c_k|`` | ``+max_longitudinal_acceleration``, ``-max_longitudinal_deceleration`` | acceleration |
| ``lateral_acceleration`` | ``|cross(c_k, a_k)| / |c_k|`` | ``max_lateral_acceleration`` | acceleration |
| ``total_acceleration`` | ``|a_k|`` | ``max_total_acceleration`` | acceleration |
| ``jerk`` | ``|j_k|`` | ``max_jerk`` | jerk |
| ``curvature`` | ``|kappa_k|`` where ``|c_k| >= v_min`` | ``max_curvature`` | acceleration |
| ``yaw_rate`` | ``|omega_k|`` where ``|c_k| >= v_min`` | ``max_yaw_rate`` | acceleration |

The excess is ``max(|value| - limit, 0)`` (for the longitudinal acceleration, on whichever side
is exceeded). Step indices follow the kinematics module: with a history prefix of >= 3 points,
entry k of every quantity is the difference ending at predicted point k.

Tolerance: measured motion carries noise, and a derivative-space margin behaves badly on short
horizons, so the tolerance is in position space (:class:`TolerancePolicy`): a trajectory that
fails the strict check but whose nearest feasible trajectory (the projection) is within
``position_tolerance_m`` of it at every step is *feasible within tolerance*.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kinprior import kinematics as K
from kinprior.errors import KinpriorInputError
from kinprior.limits import AgentLimits, default_limits

__all__ = [
    "AUDIT_CURVATURE_EPS_MPS",
    "QUANTITIES",
    "AuditReport",
    "TolerancePolicy",
    "STRICT",
    "MEASURED",
    "audit",
    "audit_quantities",
    "is_feasible",
    "resolve_limits",
]

#: Quantities judged, in report order.
QUANTITIES: tuple[str, ...] = ("speed", "longitudinal_acceleration", "lateral_acceleration", "total_acceleration",
                               "jerk", "curvature", "yaw_rate")

#: Curvature regulariser of the audit. Curvature is judged only above ``v_min`` (>= 0.5 m/s by
#: default), where 1e-3 m/s changes it by < 1e-5 relative; it only keeps 0/0 out at standstill.
AUDIT_CURVATURE_EPS_MPS = 1e-3


@dataclass(frozen=True)
class TolerancePolicy:
    """How much deviation from the limits is forgiven.

    Attributes:
        name: ``"strict"`` (no tolerance) or ``"position"``.
        position_tolerance_m: with ``"position"``, a strictly infeasible trajectory whose
            projection onto the feasible set moves no point farther than this is feasible within
            tolerance (CommonRoad's drivability checker uses 2 cm per step).
    """

    name: str = "strict"
    position_tolerance_m: float = 0.0

    def __post_init__(self) -> None:
        if self.name not in ("strict", "position"):
            raise KinpriorInputError(f"tolerance policy must be 'strict' or 'position', got {self.name!r}", "tolerance")
        if not (self.position_tolerance_m >= 0 and math.isfinite(self.position_tolerance_m)):
            raise KinpriorInputError(f"position_tolerance_m must be >= 0, got {self.position_tolerance_m}", "tolerance")


#: No tolerance: what predictions (exact, uniformly sampled) are judged with.
STRICT = TolerancePolicy("strict", 0.0)
#: For smoothed measured tracks: 2 cm in position.
MEASURED = TolerancePolicy("position", 0.02)


def resolve_limits(limits: AgentLimits | str) -> AgentLimits:
    """An :class:`AgentLimits` or a (dataset or canonical) class name."""
    if isinstance(limits, AgentLimits):
        return limits
    if isinstance(limits, str):
        from kinprior.limits import canonical_class

        return default_limits(canonical_class(limits))
    raise KinpriorInputError(f"limits must be AgentLimits or a class name, got {type(limits).__name__}", "limits")


def check_trajectory_inputs(trajectories_m: Any, dt_s: float, history_m: Any) -> tuple[np.ndarray, np.ndarray | None]:
    """Validate (..., T, 2) trajectories, a positive ``dt_s`` and an optional (..., H, 2) history;
    return them as float arrays or raise :class:`KinpriorInputError` naming the field."""
    p = np.asarray(trajectories_m)
    if p.dtype.kind not in "fiu":
        raise KinpriorInputError(f"trajectories must be numeric, got dtype {p.dtype}", "trajectories")
    if p.ndim < 2 or p.shape[-1] != 2:
        raise KinpriorInputError(f"trajectories must have shape (..., T, 2), got {p.shape}", "trajectories")
    if not isinstance(dt_s, (int, float)) or isinstance(dt_s, bool) or not (dt_s > 0 and math.isfinite(dt_s)):
        raise KinpriorInputError(f"dt_s must be a finite number > 0 s, got {dt_s!r}", "dt_s")
    if not np.all(np.isfinite(p)):
        raise KinpriorInputError("trajectories contain NaN or inf; mask or drop those steps first", "trajectories")
    h = None
    if history_m is not None:
        h = np.asarray(history_m, dtype=np.float64)
        if h.ndim < 2 or h.shape[-1] != 2:
            raise KinpriorInputError(f"history must have shape (..., H, 2), got {h.shape}", "history")
        if not np.all(np.isfinite(h)):
            raise KinpriorInputError("history contains NaN or inf", "history")
        try:
            np.broadcast_shapes(h.shape[:-2], p.shape[:-2])
        except ValueError:
            raise KinpriorInputError(f"history batch shape {h.shape[:-2]} does not broadcast to {p.shape[:-2]}", "history") from None
    n_all = p.shape[-2] + (0 if h is None else h.shape[-2])
    if n_all < 4:
        raise KinpriorInputError(f"need at least 4 points (history included) to judge jerk, got {n_all}", "trajectories")
    return p, h


def audit_quantities(p: np.ndarray, dt_s: float, history_m: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Signed per-step values of every judged quantity, plus the speed aligned with the
    acceleration (``central_speed``, for the gates). Shapes (..., n_q)."""
    k = K.trajectory_kinematics(p, dt_s, history_m=history_m, curvature_eps_mps=AUDIT_CURVATURE_EPS_MPS)
    return {
        "speed": k.speed_mps,
        "longitudinal_acceleration": k.longitudinal_acceleration_mps2,
        "lateral_acceleration": k.lateral_acceleration_mps2,
        "total_acceleration": K.speed(k.acceleration_mps2),
        "jerk": K.speed(k.jerk_mps3),
        "curvature": k.curvature_1pm,
        "yaw_rate": k.yaw_rate_radps,
        "central_speed": K.speed(k.central_velocity_mps),
    }


def _excess(q: dict[str, np.ndarray], lim: AgentLimits) -> dict[str, np.ndarray]:
    """Per-step excess over the limit, >= 0 (0 where not judged)."""
    gate = q["central_speed"] >= lim.min_speed_for_curvature_mps
    lon = q["longitudinal_acceleration"]
    return {
        "speed": np.maximum(q["speed"] - lim.max_speed_mps, 0.0),
        "longitudinal_acceleration": np.maximum(np.maximum(lon - lim.max_longitudinal_acceleration_mps2,
                                                           -lon - lim.max_longitudinal_deceleration_mps2), 0.0),
        "lateral_acceleration": np.maximum(np.abs(q["lateral_acceleration"]) - lim.max_lateral_acceleration_mps2, 0.0),
        "total_acceleration": np.maximum(q["total_acceleration"] - lim.max_total_acceleration_mps2, 0.0),
        "jerk": np.maximum(q["jerk"] - lim.max_jerk_mps3, 0.0),
        "curvature": np.where(gate, np.maximum(np.abs(q["curvature"]) - lim.max_curvature_1pm, 0.0), 0.0),
        "yaw_rate": np.where(gate, np.maximum(np.abs(q["yaw_rate"]) - lim.max_yaw_rate_radps, 0.0), 0.0),
    }


def _limit_of(name: str, lim: AgentLimits, value: np.ndarray) -> np.ndarray:
    """The limit that applies to each value (sided for the longitudinal acceleration)."""
    if name == "longitudinal_acceleration":
        return np.where(value >= 0, lim.max_longitudinal_acceleration_mps2, lim.max_longitudinal_deceleration_mps2)
    single = {"speed": lim.max_speed_mps, "lateral_acceleration": lim.max_lateral_acceleration_mps2,
              "total_acceleration": lim.max_total_acceleration_mps2, "jerk": lim.max_jerk_mps3,
              "curvature": lim.max_curvature_1pm, "yaw_rate": lim.max_yaw_rate_radps}[name]
    return np.full(value.shape, single)


@dataclass
class AuditReport:
    """Result of :func:`audit` for a batch of shape ``...``.

    Attributes:
        values: quantity -> (..., n_q) signed values (see the module table).
        limit: quantity -> (..., n_q) the limit that applies at each step.
        excess: quantity -> (..., n_q) excess over the limit (0 where within or not judged).
        strictly_feasible: (...) bool, no excess anywhere.
        feasible: (...) bool, after the tolerance policy.
        worst_quantity: (...) index into :data:`QUANTITIES` of the largest ``|value| / limit``.
        worst_step: (...) its step index (in that quantity's indices).
        worst_value, worst_limit: (...) its value and limit.
        tolerance: the policy applied.
        projection_change_m: (...) max displacement of the projection where it was run (NaN
            elsewhere), with the ``"position"`` policy.
    """

    values: dict[str, np.ndarray]
    limit: dict[str, np.ndarray]
    excess: dict[str, np.ndarray]
    strictly_feasible: np.ndarray
    feasible: np.ndarray
    worst_quantity: np.ndarray
    worst_step: np.ndarray
    worst_value: np.ndarray
    worst_limit: np.ndarray
    tolerance: TolerancePolicy = STRICT
    projection_change_m: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    def violated(self, quantity: str) -> np.ndarray:
        """(...) bool: the quantity is exceeded at some step."""
        return (self.excess[quantity] > 0).any(axis=-1)

    def summary(self) -> dict[str, dict[str, float]]:
        """Per quantity: share of trajectories exceeding it, violating steps, mean and max excess."""
        out = {}
        n = max(int(np.prod(self.feasible.shape)), 1)
        for q in QUANTITIES:
            ex = self.excess[q]
            viol = ex > 0
            out[q] = {
                "trajectories_violating": float(viol.any(axis=-1).sum()) / n,
                "violating_steps": int(viol.sum()),
                "mean_excess": float(ex[viol].mean()) if viol.any() else 0.0,
                "max_excess": float(ex.max()) if ex.size else 0.0,
            }
        out["all"] = {"trajectories": n, "strictly_infeasible_rate": 1.0 - float(self.strictly_feasible.mean()),
                      "infeasible_rate": 1.0 - float(self.feasible.mean())}
        return out

    def summary_table(self) -> str:
        """:meth:`summary` as fixed-width text."""
        s = self.summary()
        lines = [f"{'quantity':<26} {'traj. violating':>15} {'steps':>8} {'mean excess':>12} {'max excess':>11}"]
        for q in QUANTITIES:
            r = s[q]
            lines.append(f"{q:<26} {100 * r['trajectories_violating']:>14.2f}% {r['violating_steps']:>8d} "
                         f"{r['mean_excess']:>12.3f} {r['max_excess']:>11.3f}")
        a = s["all"]
        lines.append(f"{a['trajectories']} trajectories, infeasible {100 * a['infeasible_rate']:.2f}% "
                     f"(strict {100 * a['strictly_infeasible_rate']:.2f}%, tolerance {self.tolerance.name})")
        return "\n".join(lines)


def audit(
    trajectories_m: Any,
    dt_s: float,
    limits: AgentLimits | str = "vehicle",
    history_m: Any = None,
    tolerance: TolerancePolicy = STRICT,
) -> AuditReport:
    """Judge every step of every trajectory against the limits.

    Args:
        trajectories_m: (..., T, 2) positions.
        dt_s: sampling interval, > 0.
        limits: :class:`AgentLimits` or a class name.
        history_m: optional (..., H, 2) observed points before the trajectories (broadcast).
        tolerance: :data:`STRICT` (predictions) or a position policy such as :data:`MEASURED`.

    Returns:
        An :class:`AuditReport`.

    Raises:
        KinpriorInputError: NaN, wrong shapes, ``dt_s <= 0``, fewer than 4 points in all.
    """
    lim = resolve_limits(limits)
    p, h = check_trajectory_inputs(trajectories_m, dt_s, history_m)
    p = p.astype(np.float64)
    q = audit_quantities(p, dt_s, h)
    ex = _excess(q, lim)
    values = {name: q[name] for name in QUANTITIES}
    limit = {name: _limit_of(name, lim, values[name]) for name in QUANTITIES}
    strict = ~np.stack([(ex[name] > 0).any(axis=-1) for name in QUANTITIES], axis=-1).any(axis=-1)

    # worst: largest |value| / limit over quantities and steps (gated quantities excluded below v_min)
    batch = p.shape[:-2]
    best_ratio = np.full(batch, -np.inf)
    worst_q = np.zeros(batch, dtype=np.int64)
    worst_k = np.zeros(batch, dtype=np.int64)
    worst_v = np.zeros(batch)
    worst_l = np.zeros(batch)
    gate = q["central_speed"] >= lim.min_speed_for_curvature_mps
    for i, name in enumerate(QUANTITIES):
        v, lv = values[name], limit[name]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(np.isfinite(lv), np.abs(v) / lv, 0.0)
        if name in ("curvature", "yaw_rate"):
            ratio = np.where(gate, ratio, 0.0)
        k = np.argmax(ratio, axis=-1)
        r = np.take_along_axis(ratio, k[..., None], -1)[..., 0]
        better = r > best_ratio
        best_ratio = np.where(better, r, best_ratio)
        worst_q = np.where(better, i, worst_q)
        worst_k = np.where(better, k, worst_k)
        worst_v = np.where(better, np.take_along_axis(v, k[..., None], -1)[..., 0], worst_v)
        worst_l = np.where(better, np.take_along_axis(lv, k[..., None], -1)[..., 0], worst_l)

    feasible = strict.copy()
    change = None
    if tolerance.name == "position" and not strict.all():
        from kinprior.feasibility.projection import project

        flat = p.reshape(-1, p.shape[-2], 2)
        hist_flat = None if h is None else np.broadcast_to(h, batch + h.shape[-2:]).reshape(-1, h.shape[-2], 2)
        # The excess of a norm of a linear difference bounds the displacement any fix needs: moving
        # points by at most d changes |v| by <= 2d/dt, |a| by <= 4d/dt^2 and |j| by <= 8d/dt^3.
        # Where that bound already exceeds the tolerance the trajectory is infeasible, no solve.
        need = np.zeros(batch)
        for name, scale in (("speed", dt_s / 2), ("total_acceleration", dt_s**2 / 4), ("jerk", dt_s**3 / 8)):
            need = np.maximum(need, ex[name].max(axis=-1) * scale)
        hopeless = need > tolerance.position_tolerance_m
        idx = np.flatnonzero((~strict & ~hopeless).reshape(-1))
        change = np.full(flat.shape[0], np.nan)
        feasible_flat = feasible.reshape(-1)
        if idx.size:
            result = project(flat[idx], dt_s, lim, None if hist_flat is None else hist_flat[idx])
            change[idx] = result.max_change_m
            feasible_flat[idx] = result.success & (result.max_change_m <= tolerance.position_tolerance_m)
        feasible = feasible_flat.reshape(batch)
        change = change.reshape(batch)
    return AuditReport(values, limit, ex, strict, feasible, worst_q, worst_k, worst_v, worst_l, tolerance, change)


def is_feasible(
    trajectories_m: Any,
    dt_s: float,
    limits: AgentLimits | str = "vehicle",
    history_m: Any = None,
    dtype: Any = np.float32,
    chunk: int = 2048,
) -> np.ndarray:
    """The strict check alone: (...) bool, no limit exceeded at any step.

    The fast path for large batches: the same definitions as :func:`audit`, without the per-step
    report, in chunks that stay in cache. Positions are taken relative to each trajectory's
    first point (history included) in float64 and then cast to ``dtype``: in float32 that keeps
    ~1e-5 m resolution over a few hundred metres, i.e. ~1e-3 m/s^2 in acceleration. Use
    ``dtype=np.float64`` (or :func:`audit`) for decisions closer to the limits than that.
    """
    lim = resolve_limits(limits)
    p, h = check_trajectory_inputs(trajectories_m, dt_s, history_m)
    batch, T = p.shape[:-2], p.shape[-2]
    flat = p.reshape(-1, T, 2)
    hflat = None
    if h is not None:
        hflat = np.broadcast_to(h, batch + h.shape[-2:]).reshape(-1, h.shape[-2], 2)
    out = np.empty(flat.shape[0], dtype=bool)
    for start in range(0, flat.shape[0], chunk):
        part = flat[start:start + chunk]
        hpart = None if hflat is None else hflat[start:start + chunk]
        origin = (part if hpart is None else hpart)[:, :1, :].astype(np.float64)
        part = (part - origin).astype(dtype)
        if hpart is not None:
            part = np.concatenate([(hpart - origin).astype(dtype), part], axis=1)
        out[start:start + chunk] = _strict_check(part, float(dt_s), lim, T)
    return out.reshape(batch)


def _strict_check(p: np.ndarray, dt_s: float, lim: AgentLimits, n_keep: int) -> np.ndarray:
    """(N, T_all, 2) -> (N,) bool; the last ``n_keep`` entries of each quantity are judged."""
    px, py = p[..., 0], p[..., 1]
    # the section-1 definitions, component-wise (no stacking, no heading)
    vx, vy = K.difference(px, dt_s), K.difference(py, dt_s)
    ax, ay = K.difference(vx, dt_s), K.difference(vy, dt_s)
    jx, jy = K.difference(ax, dt_s), K.difference(ay, dt_s)
    cx, cy = K.central_average(vx), K.central_average(vy)
    vx, vy, ax, ay, jx, jy, cx, cy = (s[..., -n_keep:] for s in (vx, vy, ax, ay, jx, jy, cx, cy))
    ok = (K.speed_components(vx, vy) <= lim.max_speed_mps).all(axis=-1)
    ok &= (K.speed_components(jx, jy) <= lim.max_jerk_mps3).all(axis=-1)
    ok &= (K.speed_components(ax, ay) <= lim.max_total_acceleration_mps2).all(axis=-1)
    lon, lat = K.longitudinal_lateral_components(cx, cy, ax, ay)
    ok &= ((lon <= lim.max_longitudinal_acceleration_mps2) & (-lon <= lim.max_longitudinal_deceleration_mps2)).all(axis=-1)
    ok &= (np.abs(lat) <= lim.max_lateral_acceleration_mps2).all(axis=-1)
    c = K.speed_components(cx, cy)
    gate = c >= lim.min_speed_for_curvature_mps
    kappa = np.abs(K.curvature_components(cx, cy, ax, ay, AUDIT_CURVATURE_EPS_MPS))
    ok &= (~gate | (kappa <= lim.max_curvature_1pm)).all(axis=-1)
    ok &= (~gate | (kappa * c <= lim.max_yaw_rate_radps)).all(axis=-1)
    return ok
