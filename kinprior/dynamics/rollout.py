"""A bounded kinematic rollout: unconstrained controls in, trajectories that pass the strict audit out.

Shapes: controls ``(..., T, 2)`` (any real numbers), an initial state with batch shape ``...``,
positions ``(..., T, 2)``. torch only (differentiable); ``import kinprior`` does not import
this module (``kinprior.bounded_rollout`` loads it on first use).

Everything is written in the audit's discrete definitions (:mod:`kinprior.kinematics`), with
the rollout's own velocity and acceleration being exactly the differences the audit takes:

    p_k = p_{k-1} + v_k dt,   v_k = v_{k-1} + a_k dt,   k = 0 .. T-1,

where ``p_{-1}`` is the state's position, ``v_{-1}`` its velocity and ``a_{-1}`` its
acceleration (the implied prefix :func:`rollout_prefix` is the three points with exactly those
differences). Then the audit's entries are, with that prefix: velocity ``v_k``, acceleration
``a_k`` with central velocity ``c_k = (v_{k-1} + v_k) / 2 = u + a_k dt / 2`` (``u = v_{k-1}``),
jerk ``j_k = (a_k - a_{k-1}) / dt``; without a prefix the audit judges a subset of these.

Step k. Frame of ``u``: ``e`` the unit vector of ``u`` (the last defined heading at standstill),
``n`` its left normal; ``s = |u|``; the previous acceleration ``a_{k-1} = alpha_p e + beta_p n``.
The new acceleration is ``a_k = alpha e + beta n``. With ``w = s + alpha dt / 2`` (the
component of ``c_k`` along ``e``) the exact identities are

    |c|^2 = w^2 + beta^2 dt^2 / 4 >= w^2,    cross(c, a) = cross(u, a) = s beta,
    a . c = alpha w + beta^2 dt / 2,         |v_k|^2 = (s + alpha dt)^2 + beta^2 dt^2.

Limits (each times ``safety`` = 0.98; ``r = safety * max_jerk * dt``):

1. ``alpha`` in ``[lo, hi]``, ``tanh``-squashed from the first control (``alpha = tanh(x) hi`` for
   ``x >= 0``, ``-tanh(x) lo`` below, so a zero control holds the velocity)::

       lo = max(-A_dec, -A_tot, -s / dt, -r, alpha_p - sqrt(r^2 - beta_p^2))
       hi = min( A_lon,  A_tot, (V - s) / dt, r, alpha_p + sqrt(r^2 - beta_p^2))

   ``alpha >= -s / dt`` is the stop: the speed along ``e`` reaches 0 and never reverses, so
   ``w >= s / 2 >= 0``. At standstill (``s <= STANDSTILL_MPS``) ``lo = 0``.
2. ``beta`` in ``[max(beta_p - h, -M), min(beta_p + h, M)]`` with ``h = sqrt(r^2 - (alpha -
   alpha_p)^2)``, ``tanh``-squashed from the second control, where ``M`` is the smallest of

       sqrt(A_tot^2 - alpha^2)                      total:     |a| <= A_tot
       sqrt(2 w (A_lon - alpha) / dt)              longitudinal: a.c/|c| <= (a.c)/w = alpha + beta^2 dt/(2w)
       sqrt(V^2 - (s + alpha dt)^2) / dt            speed:     |v_k| <= V
       sqrt(r^2 - alpha^2)                          the jerk invariant |a_k| <= r
       min(A_lat w, omega_max w^2, kappa_max w^3) / max(s, w / 2)
                                                    lateral s|beta|/|c|, yaw rate s|beta|/|c|^2 and
                                                    curvature s|beta|/|c|^3, each bounded with |c| >= w

   The deceleration side needs nothing more: for ``alpha < 0``, ``-a.c/|c| <= -alpha w/|c| <= -alpha``.
   The regularisers of the audit (``eps`` in the unit vector and the curvature denominator) only
   lower the judged values. Curvature and yaw rate are bounded at every speed, which is stricter
   than the audit's speed gate.

Why the sets are never empty (the jerk box meets the other sets). Invariant before step k:
``|u| <= V`` and ``|a_{k-1}| <= r``. Then ``a_k = 0`` satisfies every bound: all physical
quantities of a zero acceleration are 0 and the speed stays ``|u| <= V``; the jerk is
``|a_{k-1}| <= r``. So ``0`` lies in ``[lo, hi]`` (``|alpha_p| <= sqrt(r^2 - beta_p^2)`` because
``alpha_p^2 + beta_p^2 <= r^2``), and for any ``alpha`` in ``[lo, hi]`` the range of ``beta``
contains 0 (``|alpha - alpha_p| <= sqrt(r^2 - beta_p^2)`` gives ``h >= |beta_p|``, and every term of
``M`` is >= 0 there). The chosen ``a_k`` keeps the invariant: ``|v_k| <= V`` by the speed term and
``|a_k| <= r`` by the jerk-invariant term. The bounds are intervals that contain 0, so the squashed
values are inside by construction; nothing is clipped afterwards. The price of the invariant is
that accelerations stay within ``r = 0.98 max_jerk dt`` (vehicle: 9.8 m/s^2 at 0.2 s, 4.9 m/s^2 at
0.1 s); classes without a jerk limit (pedestrian) have no such cap.

The initial state is brought into the invariant first (:func:`rollout_prefix`): its velocity is
scaled to at most ``V`` and its acceleration to at most ``r``; a state already inside is kept as
it is, so a rollout after the observed (or smoothed) history is feasible after that history too.
A state outside (faster than the class's max speed, or accelerating harder than ``r``) changes
only the entries the audit judges with a history (``a_0``, ``j_0``, ``j_1``): without a history
the trajectory is feasible whatever the state.

Floating point: the 2 % margin covers the rounding of differencing positions again (float64:
~1e-10 relative; float32 positions within ~100 m: ~1e-2 m/s^3 of jerk at dt = 0.2 s). The square
roots' arguments are floored at ``SQRT_FLOOR`` (1e-8) so gradients stay finite where a bound is
exactly 0; a bound then admits 1e-4 more than 0, far inside the margin. Unbounded limits
(``inf``) enter the arithmetic as :data:`UNBOUNDED`, so that no ``inf * 0`` appears. A sequence
of classes, one per entry of the first batch axis, rolls a mixed batch out in one call.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from typing import Any, Mapping

import torch

from kinprior import kinematics as K
from kinprior.constraints.feasible_set import FEASIBLE_SET, FeasibleSet, guaranteed_limits
from kinprior.core.errors import KinpriorInputError
from kinprior.core.limits import AgentLimits, resolve_limits

__all__ = [
    "SAFETY_FACTOR",
    "SQRT_FLOOR",
    "STANDSTILL_MPS",
    "UNBOUNDED",
    "RolloutBounds",
    "bounded_rollout",
    "rollout_prefix",
    "track_rollout",
    "rollout_bounds",
]

#: Every limit is applied at this fraction of the class's value.
SAFETY_FACTOR = 0.98
#: Arguments of the bounds' square roots are floored here (units^2): a finite gradient at 0.
SQRT_FLOOR = 1e-8
#: Below this speed the direction ``e`` is the last defined heading.
STANDSTILL_MPS = 1e-9


@dataclass(frozen=True)
class RolloutBounds:
    """The class limits as the rollout applies them (times ``safety``); ``inf`` where not judged.

    Attributes:
        speed_mps: V. longitudinal_mps2, deceleration_mps2, lateral_mps2, total_mps2: A_lon,
        A_dec, A_lat, A_tot. curvature_1pm, yaw_rate_radps: kappa_max, omega_max.
        jerk_step_mps2: ``r = safety * max_jerk * dt``, the largest acceleration change per step.
    """

    speed_mps: float
    longitudinal_mps2: float
    deceleration_mps2: float
    lateral_mps2: float
    total_mps2: float
    curvature_1pm: float
    yaw_rate_radps: float
    jerk_step_mps2: float


def rollout_bounds(
    limits: AgentLimits | str,
    dt_s: float,
    safety: float = SAFETY_FACTOR,
    feasible_set: FeasibleSet = FEASIBLE_SET,
) -> RolloutBounds:
    """:class:`RolloutBounds` from a class's limits (or name) and the step, for the constraints
    of ``feasible_set`` (:func:`kinprior.constraints.feasible_set.guaranteed_limits`: a constraint
    the rollout cannot keep is refused; one the set lacks is not applied)."""
    lim = resolve_limits(limits)
    if not (isinstance(safety, (int, float)) and 0 < safety <= 1):
        raise KinpriorInputError(f"safety must be in (0, 1], got {safety!r}", "safety")
    g = guaranteed_limits(lim, feasible_set, "bounded_rollout")
    tot = min(g["total"], max(g["longitudinal"], g["deceleration"], g["lateral"]))
    if not math.isfinite(tot):
        raise KinpriorInputError(
            "bounded_rollout needs a finite total (or longitudinal and lateral) acceleration limit",
            "max_total_acceleration_mps2",
        )
    return RolloutBounds(
        speed_mps=safety * g["speed"],
        longitudinal_mps2=safety * min(g["longitudinal"], tot),
        deceleration_mps2=safety * min(g["deceleration"], tot),
        lateral_mps2=safety * min(g["lateral"], tot),
        total_mps2=safety * tot,
        curvature_1pm=safety * g["curvature"],
        yaw_rate_radps=safety * g["yaw_rate"],
        jerk_step_mps2=safety * g["jerk"] * dt_s,
    )


def _sqrt(x: torch.Tensor) -> torch.Tensor:
    return torch.sqrt(torch.clamp(x, min=SQRT_FLOOR))


def _check_dt(dt_s: Any) -> float:
    if isinstance(dt_s, bool) or not isinstance(dt_s, (int, float)) or not (math.isfinite(dt_s) and dt_s > 0):
        raise KinpriorInputError(f"dt_s must be a finite number > 0 s, got {dt_s!r}", "dt_s")
    return float(dt_s)


def _field(
    state: Mapping[str, Any], name: str, batch: tuple[int, ...], tail: tuple[int, ...], like: torch.Tensor
) -> torch.Tensor:
    value = state[name]
    try:
        t = torch.as_tensor(value, dtype=like.dtype, device=like.device)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise KinpriorInputError(f"state[{name!r}] must be numeric: {exc}", name) from None
    if tuple(t.shape[t.dim() - len(tail) :]) != tail or t.dim() < len(tail):
        raise KinpriorInputError(
            f"state[{name!r}] must have shape (...{', ' if tail else ''}"
            f"{', '.join(map(str, tail))}), got {tuple(t.shape)}",
            name,
        )
    if not torch.isfinite(t).all():
        raise KinpriorInputError(f"state[{name!r}] contains NaN or inf", name)
    try:
        return torch.broadcast_to(t, batch + t.shape[t.dim() - len(tail) :])
    except RuntimeError:
        raise KinpriorInputError(
            f"state[{name!r}] batch shape {tuple(t.shape[: t.dim() - len(tail)])} does not broadcast "
            f"to the controls' {batch}",
            name,
        ) from None


def _initial(
    state: Mapping[str, Any], batch: tuple[int, ...], like: torch.Tensor, dt_s: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Position, velocity, acceleration (..., 2) and a unit direction (..., 2) from the state."""
    if not isinstance(state, Mapping):
        raise KinpriorInputError(f"state must be a dict, got {type(state).__name__}", "state")
    if "history_m" in state:
        value = torch.as_tensor(state["history_m"], dtype=like.dtype, device=like.device)
        if value.dim() < 2 or value.shape[-1] != 2 or value.shape[-2] < 3:
            raise KinpriorInputError(
                f"state['history_m'] must have shape (..., H >= 3, 2), got {tuple(value.shape)}", "history_m"
            )
        if not torch.isfinite(value).all():
            raise KinpriorInputError("state['history_m'] contains NaN or inf", "history_m")
        try:
            h = torch.broadcast_to(value[..., -3:, :], batch + (3, 2))
        except RuntimeError:
            raise KinpriorInputError(
                f"state['history_m'] batch shape {tuple(value.shape[:-2])} does not broadcast to the controls' {batch}",
                "history_m",
            ) from None
        hx, hy = h[..., 0], h[..., 1]
        # the audit's differences of the last three points: v_{-1}, a_{-1}
        vx, vy = K.difference(hx, dt_s), K.difference(hy, dt_s)
        ax, ay = K.difference(vx, dt_s)[..., 0], K.difference(vy, dt_s)[..., 0]
        p = h[..., -1, :]
        v = torch.stack((vx[..., -1], vy[..., -1]), -1)
        a = torch.stack((ax, ay), -1)
        if "heading_rad" in state:
            psi = _field(state, "heading_rad", batch, (), like)
            e0 = torch.stack((torch.cos(psi), torch.sin(psi)), -1)
        else:
            e0 = torch.zeros_like(v)
            e0[..., 0] = 1.0
        return p, v, a, e0
    for name in ("position_m", "speed_mps", "heading_rad"):
        if name not in state:
            raise KinpriorInputError(f"state needs {name!r} (or a 'history_m' prefix of >= 3 points)", name)
    p = _field(state, "position_m", batch, (2,), like)
    speed = _field(state, "speed_mps", batch, (), like)
    if (speed < 0).any():
        raise KinpriorInputError("state['speed_mps'] must be >= 0 (the heading gives the direction)", "speed_mps")
    psi = _field(state, "heading_rad", batch, (), like)
    e0 = torch.stack((torch.cos(psi), torch.sin(psi)), -1)
    v = speed[..., None] * e0
    if "acceleration_mps2" in state:
        a = _field(state, "acceleration_mps2", batch, (2,), like)
    elif "curvature_1pm" in state:
        kappa = _field(state, "curvature_1pm", batch, (), like)
        a = (kappa * speed * speed)[..., None] * torch.stack((-e0[..., 1], e0[..., 0]), -1)
    else:
        a = torch.zeros_like(v)
    return p, v, a, e0


#: Stands in for an unbounded limit (``inf``) inside the rollout's arithmetic, where ``inf * 0``
#: would be NaN; squares stay far below float32's range.
UNBOUNDED = 1e12


def _scale_to(vec: torch.Tensor, bound: torch.Tensor) -> torch.Tensor:
    """(..., 2) scaled to norm <= bound (...) (unchanged inside)."""
    n = K.speed_components(vec[..., 0], vec[..., 1])
    return vec * torch.clamp(bound / torch.clamp(n, min=1e-300), max=1.0)[..., None]


def _bound_tensors(
    limits: Any, batch: tuple[int, ...], like: torch.Tensor, dt: float, safety: float, fs: FeasibleSet = FEASIBLE_SET
) -> dict[str, torch.Tensor]:
    """The :class:`RolloutBounds` fields as tensors broadcastable to ``batch`` (``inf`` ->
    :data:`UNBOUNDED`). ``limits``: one class (name or :class:`AgentLimits`) or a sequence of
    them, one per entry of the first batch axis."""
    if isinstance(limits, (str, AgentLimits)):
        rows = [rollout_bounds(limits, dt, safety, fs)]
        shape: tuple[int, ...] = ()
    else:
        try:
            rows = [rollout_bounds(x, dt, safety, fs) for x in limits]
        except TypeError:
            raise KinpriorInputError(
                f"limits must be AgentLimits, a class name or a sequence of them, got {type(limits).__name__}", "limits"
            ) from None
        if not batch or len(rows) != batch[0]:
            raise KinpriorInputError(
                f"limits: {len(rows)} entries for a first batch axis of {batch[0] if batch else 'none'}", "limits"
            )
        shape = (len(rows),) + (1,) * (len(batch) - 1)
    out = {}
    for name in RolloutBounds.__dataclass_fields__:
        values = [min(getattr(r, name), UNBOUNDED) for r in rows]
        t = torch.tensor(values, dtype=like.dtype, device=like.device)
        out[name] = t.reshape(shape) if shape else t[0]
    return out


def _prepare(
    controls: Any, state: Mapping[str, Any], dt_s: Any, limits: Any, safety: float, fs: FeasibleSet = FEASIBLE_SET
):
    if not isinstance(controls, torch.Tensor):
        raise KinpriorInputError(
            f"controls must be a torch tensor (..., T, 2), got {type(controls).__name__}", "controls"
        )
    if not controls.is_floating_point():
        raise KinpriorInputError(f"controls must be floating point, got {controls.dtype}", "controls")
    if controls.dim() < 2 or controls.shape[-1] != 2 or controls.shape[-2] < 1:
        raise KinpriorInputError(f"controls must have shape (..., T >= 1, 2), got {tuple(controls.shape)}", "controls")
    if not torch.isfinite(controls).all():
        raise KinpriorInputError("controls contain NaN or inf", "controls")
    dt = _check_dt(dt_s)
    batch = tuple(controls.shape[:-2])
    b = _bound_tensors(limits, batch, controls, dt, safety, fs)
    p, v, a, e0 = _initial(state, batch, controls, dt)
    v = _scale_to(v, b["speed_mps"])
    a = _scale_to(a, b["jerk_step_mps2"])
    return dt, b, p, v, a, e0


def rollout_prefix(
    state: Mapping[str, Any],
    dt_s: float,
    limits: Any = "vehicle",
    *,
    batch_shape: tuple[int, ...] = (),
    dtype: torch.dtype = torch.float64,
    safety: float = SAFETY_FACTOR,
    feasible_set: FeasibleSet = FEASIBLE_SET,
) -> torch.Tensor:
    """The rollout's implied history (..., 3, 2): three points whose audit differences are the
    (invariant) initial velocity ``v_{-1}`` and acceleration ``a_{-1}`` the rollout starts from::

        [p - v dt - (v - a dt) dt,  p - v dt,  p]

    Equal to the last three points of ``state['history_m']`` when that state is inside the
    invariant (speed <= V, acceleration <= r). ``batch_shape``: the controls' batch shape.
    """
    like = torch.zeros(batch_shape + (1, 2), dtype=dtype)
    dt, _, p, v, a, _ = _prepare(like, state, dt_s, limits, safety, feasible_set)
    p2 = p - v * dt
    p3 = p2 - (v - a * dt) * dt
    return torch.stack((p3, p2, p), -2)


def bounded_rollout(
    controls: torch.Tensor,
    state: Mapping[str, Any],
    dt_s: float,
    limits: Any = "vehicle",
    *,
    safety: float = SAFETY_FACTOR,
    feasible_set: FeasibleSet = FEASIBLE_SET,
) -> torch.Tensor:
    """Integrate unconstrained controls into a trajectory inside the class's limits.

    Args:
        controls: (..., T, 2) any real numbers: ``[longitudinal, lateral]`` demands, squashed by
            ``tanh`` into the step's feasible intervals (module docstring); 0 holds the velocity.
        state: the initial state, batch shape broadcastable to ``...``: either ``position_m``
            (..., 2), ``speed_mps`` (...) >= 0, ``heading_rad`` (...), and optionally
            ``acceleration_mps2`` (..., 2) (or ``curvature_1pm`` (...): ``a = kappa v^2`` to the
            left); or ``history_m`` (..., H >= 3, 2): position, velocity and acceleration are the
            audit's differences of its last three points (``heading_rad`` then only names the
            direction at standstill).
        dt_s: step, > 0.
        limits: :class:`AgentLimits` or a class name; or a sequence of them, one per entry of
            the first batch axis (a batch of mixed classes in one call).
        safety: fraction of every limit applied.
        feasible_set: the constraints kept (default :data:`FEASIBLE_SET`); one the rollout cannot
            guarantee is refused (:func:`kinprior.constraints.feasible_set.guaranteed_limits`), one
            it lacks is not applied.

    Returns:
        (..., T, 2) positions ``p_0 .. p_{T-1}`` (one step after the state onwards), in the
        controls' dtype and device, differentiable in the controls and the state.

    Raises:
        KinpriorInputError: wrong shapes, NaN / inf, ``dt_s <= 0``, a negative speed, unknown class.
    """
    dt, b, p, v, a, e = _prepare(controls, state, dt_s, limits, safety, feasible_set)
    return _integrate_squash(controls, dt, b, p, v, a, e)


def track_rollout(
    targets_m: torch.Tensor,
    state: Mapping[str, Any],
    dt_s: float,
    limits: Any = "vehicle",
    *,
    pole: float = 0.0,
    safety: float = SAFETY_FACTOR,
    feasible_set: FeasibleSet = FEASIBLE_SET,
) -> torch.Tensor:
    """The trajectory inside the class's limits that follows given positions step by step.

    A saturated tracker on the rollout of :func:`bounded_rollout`: at step k the target's own
    acceleration plus a correction of the position and velocity errors,

        a*_k = yddot_k + k_p (y_{k-1} - p_{k-1}) / dt^2 + k_d (ydot_{k-1} - v_{k-1}) / dt,

    with ``k_p = (1 - pole)^2``, ``k_d = 1 - pole^2`` (both error modes decay as ``pole^k``;
    ``pole = 0`` is dead-beat: ``a*_k = (y_k - p_{k-1} - v_{k-1} dt) / dt^2`` lands on each target
    point), is taken in the frame of ``v_{k-1}`` (``alpha* = a*.e``, ``beta* = cross(e, a*)``) and
    clamped into the same intervals the controls of :func:`bounded_rollout` are squashed into
    (``alpha`` first, then ``beta`` in the interval that ``alpha`` leaves). So the result passes the
    strict audit for the same reasons, alone and after the state's prefix. ``ydot``, ``yddot``: the
    differences of the targets, extended one point back by quadratic extrapolation (``y_{-1} =
    3 y_0 - 3 y_1 + y_2``), so a mismatch between the targets' start and the state is corrected
    gently too. With ``pole = 0``, targets inside those intervals after the state are reproduced
    exactly (up to rounding); with ``pole > 0`` only once the state's mismatch with the
    extrapolated start has decayed (as ``pole^k``). Differentiable in the targets wherever no clamp
    is active.

    Args:
        targets_m: (..., T >= 3, 2) positions to follow (e.g. a positions head's modes), any values.
        state, dt_s, limits, safety, feasible_set: as for :func:`bounded_rollout`.
        pole: in [0, 1): the closed loop's double pole (0: dead-beat; larger: gentler, slower).

    Returns:
        (..., T, 2) positions ``p_0 .. p_{T-1}``, in the targets' dtype and device.
    """
    if not isinstance(targets_m, torch.Tensor):
        raise KinpriorInputError(
            f"targets_m must be a torch tensor (..., T, 2), got {type(targets_m).__name__}", "targets_m"
        )
    if targets_m.is_floating_point() and targets_m.dim() >= 2 and targets_m.shape[-1] == 2:
        if not torch.isfinite(targets_m).all():
            raise KinpriorInputError("targets_m contains NaN or inf", "targets_m")
        if targets_m.shape[-2] < 3:
            raise KinpriorInputError(f"targets_m must have T >= 3 points, got {targets_m.shape[-2]}", "targets_m")
    if isinstance(pole, bool) or not isinstance(pole, (int, float)) or not 0.0 <= pole < 1.0:
        raise KinpriorInputError(f"pole must be in [0, 1), got {pole!r}", "pole")
    try:
        dt, b, p, v, a, e = _prepare(targets_m, state, dt_s, limits, safety, feasible_set)
    except KinpriorInputError as exc:
        if exc.field == "controls":
            raise KinpriorInputError(str(exc).replace("controls", "targets_m"), "targets_m") from None
        raise
    kp, kd = (1.0 - pole) ** 2, 1.0 - pole * pole
    y = targets_m
    back = 3.0 * y[..., 0, :] - 3.0 * y[..., 1, :] + y[..., 2, :]  # y_{-1}
    ext = torch.cat([back[..., None, :], y], -2)  # y_{-1} .. y_{T-1}
    # the kinematics module's differences, per component: ydot entry k is the step into y_k
    # (k = 0 .. T-1), yddot entry k >= 1 the acceleration ending at y_k (entry 0 unused)
    vx, vy = K.difference(ext[..., 0], dt), K.difference(ext[..., 1], dt)
    ydot = torch.stack((vx, vy), -1)
    acc = torch.stack((K.difference(vx, dt), K.difference(vy, dt)), -1)
    yddot = torch.cat([torch.zeros_like(ydot[..., :1, :]), acc], -2)
    want: dict[str, torch.Tensor] = {}

    def clamp(k: int, which: int, lo: torch.Tensor, hi: torch.Tensor, ctx) -> torch.Tensor:
        if which == 0:
            px, py, vx, vy, ex, ey = ctx
            # errors at k - 1: position against y_{k-1}, velocity against the step into y_{k-1}
            if k == 0:
                ey_p, ey_v, ff = back, ydot[..., 0, :] - yddot[..., 1, :] * dt, yddot[..., 1, :]
            else:
                ey_p, ey_v, ff = y[..., k - 1, :], ydot[..., k - 1, :], yddot[..., k, :]
            gx = ff[..., 0] + kp * (ey_p[..., 0] - px) / (dt * dt) + kd * (ey_v[..., 0] - vx) / dt
            gy = ff[..., 1] + kp * (ey_p[..., 1] - py) / (dt * dt) + kd * (ey_v[..., 1] - vy) / dt
            alpha, beta = K.longitudinal_lateral_components(ex, ey, gx, gy, eps_mps=0.0)
            want["beta"] = beta
            return torch.minimum(torch.maximum(alpha, lo), hi)
        return torch.minimum(torch.maximum(want["beta"], lo), hi)

    return _integrate(targets_m.shape[-2], dt, b, p, v, a, e, clamp)


def _frame(vx, vy, ax, ay, ex, ey):
    """Step k's frame: speed ``s = |u|``, moving (``s > STANDSTILL_MPS``), the unit vector ``e``
    (the last one at standstill) and the previous acceleration in it: ``alpha_p = a.e``,
    ``beta_p = cross(e, a)`` (|e| = 1, no regulariser)."""
    s = K.speed_components(vx, vy)
    moving = s > STANDSTILL_MPS
    inv = 1.0 / torch.clamp(s, min=STANDSTILL_MPS)
    ex, ey = torch.where(moving, vx * inv, ex), torch.where(moving, vy * inv, ey)
    alpha_p, beta_p = K.longitudinal_lateral_components(ex, ey, ax, ay, eps_mps=0.0)
    return s, moving, ex, ey, alpha_p, beta_p


def _alpha_interval(s, moving, alpha_p, beta_p, dt: float, c: tuple):
    """1. ``alpha`` in ``[lo, hi]``, both containing 0; stop: ``s + alpha dt >= 0`` (no braking at
    standstill). ``c``: the constants of :func:`_constants`."""
    V, V2, r, r2, a_tot2, dec, acc = c[:7]
    q = _sqrt(r2 - beta_p * beta_p)
    lo = torch.where(moving, torch.maximum(dec, -s / dt), torch.zeros_like(s))
    lo = torch.clamp(torch.maximum(torch.maximum(lo, alpha_p - q), -r), max=0.0)
    hi = torch.minimum(torch.minimum(acc, (V - s) / dt), alpha_p + q)
    hi = torch.clamp(torch.minimum(hi, r), min=0.0)
    return lo, hi


def _beta_interval(s, alpha, alpha_p, beta_p, dt: float, c: tuple):
    """2. ``beta`` in ``[blo, bhi]``, both containing 0, given ``alpha``."""
    V, V2, r, r2, a_tot2, dec, acc, a_lat, omega, kappa = c
    w = s + alpha * (0.5 * dt)
    vs = s + alpha * dt
    turn = torch.minimum(torch.minimum(a_lat * w, omega * w * w), kappa * w * w * w)
    M = torch.minimum(_sqrt(a_tot2 - alpha * alpha), _sqrt(2.0 * w * (acc - alpha) / dt))
    M = torch.minimum(M, _sqrt(V2 - vs * vs) / dt)
    M = torch.minimum(M, _sqrt(r2 - alpha * alpha))
    M = torch.minimum(M, turn / torch.clamp(torch.maximum(s, 0.5 * w), min=STANDSTILL_MPS))
    h = _sqrt(r2 - (alpha - alpha_p) ** 2)
    blo = torch.clamp(torch.maximum(beta_p - h, -M), max=0.0)
    bhi = torch.clamp(torch.minimum(beta_p + h, M), min=0.0)
    return blo, bhi


def _advance(px, py, vx, vy, ex, ey, alpha, beta, dt: float):
    """``a_k = alpha e + beta n`` (``n = (-e_y, e_x)``); ``v_k = v_{k-1} + a_k dt``; ``p_k = p_{k-1} + v_k dt``."""
    ax, ay = alpha * ex - beta * ey, alpha * ey + beta * ex
    vx, vy = vx + ax * dt, vy + ay * dt
    return px + vx * dt, py + vy * dt, vx, vy, ax, ay


def _constants(b: dict) -> tuple:
    """The step's constants from the bounds: ``(V, V^2, r, r^2, A_tot^2, -min(A_dec, A_tot),
    min(A_lon, A_tot), A_lat, omega, kappa)``."""
    V, r = b["speed_mps"], b["jerk_step_mps2"]
    return (
        V,
        V * V,
        r,
        r * r,
        b["total_mps2"] ** 2,
        -torch.minimum(b["deceleration_mps2"], b["total_mps2"]),
        torch.minimum(b["longitudinal_mps2"], b["total_mps2"]),
        b["lateral_mps2"],
        b["yaw_rate_radps"],
        b["curvature_1pm"],
    )


def _squash(x: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    """``tanh(x) hi`` for ``x >= 0``, ``-tanh(x) lo`` below: onto ``[lo, hi]``, 0 at 0."""
    t = torch.tanh(x)
    return t * torch.where(t >= 0, hi, -lo)


def _squash_step(u_alpha, u_beta, px, py, vx, vy, ax, ay, ex, ey, dt: float, c: tuple):
    """One step of :func:`bounded_rollout` (controls ``u_alpha``, ``u_beta`` (...)): the next
    ``(px, py, vx, vy, ax, ay, ex, ey)``. The unit :func:`compile_rollout` compiles."""
    s, moving, ex, ey, alpha_p, beta_p = _frame(vx, vy, ax, ay, ex, ey)
    lo, hi = _alpha_interval(s, moving, alpha_p, beta_p, dt, c)
    alpha = _squash(u_alpha, lo, hi)
    blo, bhi = _beta_interval(s, alpha, alpha_p, beta_p, dt, c)
    beta = _squash(u_beta, blo, bhi)
    px, py, vx, vy, ax, ay = _advance(px, py, vx, vy, ex, ey, alpha, beta, dt)
    return px, py, vx, vy, ax, ay, ex, ey


#: The compiled :func:`_squash_step` (made on the first :func:`compile_rollout`, kept) and
#: whether :func:`bounded_rollout` uses it.
_COMPILED_STEP = None
_USE_COMPILED = False


def compile_rollout(enabled: bool = True) -> bool:
    """Run :func:`bounded_rollout`'s step through ``torch.compile`` (inductor) while gradients
    are recorded (training); inference keeps the eager step. Returns whether it is on.

    One step, not the whole loop, is the compiled unit: on 2 CPU cores the 20-step loop took
    about 7 minutes to compile and one step under a minute, once per process (and per
    shape and dtype), for about a quarter of the eager time per training step's rollouts
    (``validation/step_time.py``). The values equal the eager step's up to float rounding (the
    compiled kernel fuses and reorders the same operations; tested). Off by default: the
    first call pays the compilation.
    """
    global _COMPILED_STEP, _USE_COMPILED
    if enabled and _COMPILED_STEP is None:
        _COMPILED_STEP = torch.compile(_squash_step, dynamic=False)
    _USE_COMPILED = bool(enabled)
    return _USE_COMPILED


def bounded_rollout_is_compiled() -> bool:
    """Whether :func:`compile_rollout` is on."""
    return _USE_COMPILED


@contextlib.contextmanager
def compiled_rollout(enabled: bool = True):
    """:func:`compile_rollout` for a ``with`` block (on if ``enabled`` or already on), restored after it."""
    was = _USE_COMPILED
    compile_rollout(enabled or was)
    try:
        yield
    finally:
        compile_rollout(was)


def _integrate_squash(u: torch.Tensor, dt: float, b: dict, p, v, a, e) -> torch.Tensor:
    """:func:`bounded_rollout`'s loop: :func:`_squash_step` per step (compiled while
    :func:`compile_rollout` is on and gradients are recorded)."""
    c = _constants(b)
    step = _COMPILED_STEP if (_USE_COMPILED and torch.is_grad_enabled()) else _squash_step
    batch = u.shape[:-2]
    st = tuple(x.expand(batch) for x in (p[..., 0], p[..., 1], v[..., 0], v[..., 1], a[..., 0], a[..., 1]))
    st = st + tuple(x.expand(batch) for x in (e[..., 0], e[..., 1]))
    if step is not _squash_step:
        c = tuple(x.expand(batch).contiguous() if isinstance(x, torch.Tensor) else x for x in c)
    out = []
    for k in range(u.shape[-2]):
        if k == 0 and step is not _squash_step:
            try:  # the first call compiles; where that fails (no C++ compiler, ...) the eager step runs
                nxt = step(u[..., k, 0], u[..., k, 1], *st, dt, c)
            except Exception as exc:  # noqa: BLE001 - any compiler failure is handled the same way
                import warnings

                warnings.warn(
                    f"compile_rollout: compiling the rollout step failed ({type(exc).__name__}: {exc}); "
                    "using the eager step",
                    stacklevel=2,
                )
                compile_rollout(False)
                step, c = _squash_step, _constants(b)
                nxt = step(u[..., k, 0], u[..., k, 1], *st, dt, c)
            st = nxt
        else:
            st = step(u[..., k, 0], u[..., k, 1], *st, dt, c)
        out.append(torch.stack(st[:2], -1))
    return torch.stack(out, -2)


def _integrate(T: int, dt: float, b: dict, p, v, a, e, pick) -> torch.Tensor:
    """The rollout's loop (module docstring): per step the interval of ``alpha``, ``pick(k, 0,
    lo, hi, (px, py, vx, vy, ex, ey))`` inside it, then the interval of ``beta`` that leaves and
    ``pick(k, 1, blo, bhi, None)``; both intervals contain 0 and ``pick`` must stay inside them."""
    c = _constants(b)
    px, py = p[..., 0], p[..., 1]
    vx, vy = v[..., 0], v[..., 1]
    ax, ay = a[..., 0], a[..., 1]
    ex, ey = e[..., 0], e[..., 1]
    out = []
    for k in range(T):
        s, moving, ex, ey, alpha_p, beta_p = _frame(vx, vy, ax, ay, ex, ey)
        lo, hi = _alpha_interval(s, moving, alpha_p, beta_p, dt, c)
        alpha = pick(k, 0, lo, hi, (px, py, vx, vy, ex, ey))
        blo, bhi = _beta_interval(s, alpha, alpha_p, beta_p, dt, c)
        beta = pick(k, 1, blo, bhi, None)
        px, py, vx, vy, ax, ay = _advance(px, py, vx, vy, ex, ey, alpha, beta, dt)
        out.append(torch.stack((px, py), -1))
    return torch.stack(out, -2)
