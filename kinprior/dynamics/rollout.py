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

import math
from dataclasses import dataclass
from typing import Any, Mapping

import torch

from kinprior import kinematics as K
from kinprior.constraints import FEASIBLE_SET, FeasibleSet, guaranteed_limits
from kinprior.core.errors import KinpriorInputError
from kinprior.core.limits import AgentLimits, resolve_limits
from kinprior.dynamics.rollout_state import check_dt, initial_state, scale_to
from kinprior.dynamics.rollout_step import (
    SQRT_FLOOR,
    STANDSTILL_MPS,
    bounded_rollout_is_compiled,
    compile_rollout,
    compiled_rollout,
    integrate,
    integrate_squash,
)

__all__ = [
    "SAFETY_FACTOR",
    "SQRT_FLOOR",
    "STANDSTILL_MPS",
    "UNBOUNDED",
    "RolloutBounds",
    "bounded_rollout",
    "bounded_rollout_is_compiled",
    "compile_rollout",
    "compiled_rollout",
    "rollout_prefix",
    "track_rollout",
    "rollout_bounds",
]

#: Every limit is applied at this fraction of the class's value.
SAFETY_FACTOR = 0.98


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
            FEASIBLE_SET["total_acceleration"].upper,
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


#: Stands in for an unbounded limit (``inf``) inside the rollout's arithmetic, where ``inf * 0``
#: would be NaN; squares stay far below float32's range.
UNBOUNDED = 1e12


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
    dt = check_dt(dt_s)
    batch = tuple(controls.shape[:-2])
    b = _bound_tensors(limits, batch, controls, dt, safety, fs)
    p, v, a, e0 = initial_state(state, batch, controls, dt)
    v = scale_to(v, b["speed_mps"])
    a = scale_to(a, b["jerk_step_mps2"])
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
    return integrate_squash(controls, dt, b, p, v, a, e)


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
    _check_targets(targets_m, pole)
    try:
        dt, b, p, v, a, e = _prepare(targets_m, state, dt_s, limits, safety, feasible_set)
    except KinpriorInputError as exc:
        if exc.field == "controls":
            raise KinpriorInputError(str(exc).replace("controls", "targets_m"), "targets_m") from None
        raise
    kp, kd = (1.0 - pole) ** 2, 1.0 - pole * pole
    pick = _tracking_pick(targets_m, *_target_derivatives(targets_m, dt), dt, kp, kd)
    return integrate(targets_m.shape[-2], dt, b, p, v, a, e, pick)


def _check_targets(targets_m: Any, pole: Any) -> None:
    """:class:`KinpriorInputError` for targets that are not a tensor, hold NaN / inf or fewer than 3
    points, or a ``pole`` outside [0, 1) (the rest of the shape is checked as controls)."""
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


def _target_derivatives(y: torch.Tensor, dt: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(..., T, 2) targets -> ``y_{-1}`` (..., 2), ``ydot`` (..., T, 2) and ``yddot`` (..., T, 2):
    the targets extended one point back by quadratic extrapolation, ``y_{-1} = 3 y_0 - 3 y_1 + y_2``,
    and their differences."""
    back = 3.0 * y[..., 0, :] - 3.0 * y[..., 1, :] + y[..., 2, :]  # y_{-1}
    ext = torch.cat([back[..., None, :], y], -2)  # y_{-1} .. y_{T-1}
    # the kinematics module's differences, per component: ydot entry k is the step into y_k
    # (k = 0 .. T-1), yddot entry k >= 1 the acceleration ending at y_k (entry 0 unused)
    vx, vy = K.difference(ext[..., 0], dt), K.difference(ext[..., 1], dt)
    ydot = torch.stack((vx, vy), -1)
    acc = torch.stack((K.difference(vx, dt), K.difference(vy, dt)), -1)
    yddot = torch.cat([torch.zeros_like(ydot[..., :1, :]), acc], -2)
    return back, ydot, yddot


def _tracking_pick(y, back, ydot, yddot, dt: float, kp: float, kd: float):
    """The ``pick`` of :func:`kinprior.dynamics.rollout_step.integrate` for :func:`track_rollout`:
    the tracker's demand ``a*_k`` in the frame of ``v_{k-1}``, clamped into each interval
    (``alpha`` first; the ``beta`` of the same demand then)."""
    want: dict[str, torch.Tensor] = {}

    def clamp(k: int, which: int, lo: torch.Tensor, hi: torch.Tensor, ctx) -> torch.Tensor:
        if which == 0:
            px, py, vx, vy, ex, ey = ctx
            # errors at k - 1: position against y_{k-1}, velocity against the step into y_{k-1}
            if k == 0:
                ey_p, ey_v, ff = back, ydot[..., 0, :] - yddot[..., 1, :] * dt, yddot[..., 1, :]
            else:
                ey_p, ey_v, ff = y[..., k - 1, :], ydot[..., k - 1, :], yddot[..., k, :]
            # a*_k = yddot_k + k_p (y_{k-1} - p_{k-1}) / dt^2 + k_d (ydot_{k-1} - v_{k-1}) / dt
            gx = ff[..., 0] + kp * (ey_p[..., 0] - px) / (dt * dt) + kd * (ey_v[..., 0] - vx) / dt
            gy = ff[..., 1] + kp * (ey_p[..., 1] - py) / (dt * dt) + kd * (ey_v[..., 1] - vy) / dt
            alpha, beta = K.longitudinal_lateral_components(ex, ey, gx, gy, eps_mps=0.0)
            want["beta"] = beta
            return torch.minimum(torch.maximum(alpha, lo), hi)
        return torch.minimum(torch.maximum(want["beta"], lo), hi)

    return clamp
