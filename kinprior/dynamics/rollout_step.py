"""The bounded rollout's step and loops: the feasible intervals of ``alpha`` and ``beta``, the squash,
the integration, and ``torch.compile`` of the step (:func:`compile_rollout`).

The equations are those of :mod:`kinprior.dynamics.rollout`'s module docstring (step k in the
frame of ``u = v_{k-1}``, bounds 1. and 2.); ``c`` is the tuple of the step's constants
(:func:`step_constants`) from the bounds of :func:`kinprior.dynamics.rollout.rollout_bounds` as
tensors. torch only.
"""

from __future__ import annotations

import contextlib

import torch

from kinprior import kinematics as K

__all__ = [
    "SQRT_FLOOR",
    "STANDSTILL_MPS",
    "bounded_rollout_is_compiled",
    "compile_rollout",
    "compiled_rollout",
    "integrate",
    "integrate_squash",
    "step_constants",
]

#: Arguments of the bounds' square roots are floored here (units^2): a finite gradient at 0.
SQRT_FLOOR = 1e-8
#: Below this speed the direction ``e`` is the last defined heading.
STANDSTILL_MPS = 1e-9


def _sqrt(x: torch.Tensor) -> torch.Tensor:
    return torch.sqrt(torch.clamp(x, min=SQRT_FLOOR))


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
    standstill). ``c``: the constants of :func:`step_constants`."""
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


def step_constants(b: dict) -> tuple:
    """The step's constants from the bounds (the fields of
    :class:`kinprior.dynamics.rollout.RolloutBounds` as tensors): ``(V, V^2, r, r^2, A_tot^2,
    -min(A_dec, A_tot), min(A_lon, A_tot), A_lat, omega, kappa)``."""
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
    """One step of :func:`kinprior.dynamics.rollout.bounded_rollout` (controls ``u_alpha``,
    ``u_beta`` (...)): the next ``(px, py, vx, vy, ax, ay, ex, ey)``. The unit
    :func:`compile_rollout` compiles."""
    s, moving, ex, ey, alpha_p, beta_p = _frame(vx, vy, ax, ay, ex, ey)
    lo, hi = _alpha_interval(s, moving, alpha_p, beta_p, dt, c)
    alpha = _squash(u_alpha, lo, hi)
    blo, bhi = _beta_interval(s, alpha, alpha_p, beta_p, dt, c)
    beta = _squash(u_beta, blo, bhi)
    px, py, vx, vy, ax, ay = _advance(px, py, vx, vy, ex, ey, alpha, beta, dt)
    return px, py, vx, vy, ax, ay, ex, ey


#: The compiled :func:`_squash_step` (made on the first :func:`compile_rollout`, kept) and
#: whether :func:`kinprior.dynamics.rollout.bounded_rollout` uses it.
_COMPILED_STEP = None
_USE_COMPILED = False


def compile_rollout(enabled: bool = True) -> bool:
    """Run :func:`kinprior.dynamics.rollout.bounded_rollout`'s step through ``torch.compile``
    (inductor) while gradients are recorded (training); inference keeps the eager step. Returns
    whether it is on.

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


def integrate_squash(u: torch.Tensor, dt: float, b: dict, p, v, a, e) -> torch.Tensor:
    """:func:`kinprior.dynamics.rollout.bounded_rollout`'s loop over the controls ``u`` (..., T, 2)
    from the state ``p``, ``v``, ``a``, ``e`` (..., 2) under the bounds ``b``: :func:`_squash_step`
    per step (compiled while :func:`compile_rollout` is on and gradients are recorded) ->
    (..., T, 2) positions."""
    c = step_constants(b)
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
                step, c = _squash_step, step_constants(b)
                nxt = step(u[..., k, 0], u[..., k, 1], *st, dt, c)
            st = nxt
        else:
            st = step(u[..., k, 0], u[..., k, 1], *st, dt, c)
        out.append(torch.stack(st[:2], -1))
    return torch.stack(out, -2)


def integrate(T: int, dt: float, b: dict, p, v, a, e, pick) -> torch.Tensor:
    """The rollout's loop (:mod:`kinprior.dynamics.rollout`'s docstring) over ``T`` steps: per step
    the interval of ``alpha``, ``pick(k, 0, lo, hi, (px, py, vx, vy, ex, ey))`` inside it, then the
    interval of ``beta`` that leaves and ``pick(k, 1, blo, bhi, None)``; both intervals contain 0
    and ``pick`` must stay inside them. -> (..., T, 2) positions."""
    c = step_constants(b)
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
