"""The bounded rollout's inputs: the step checked, and the initial state read from the caller's dict.

A state is either ``position_m`` (..., 2), ``speed_mps`` (...) >= 0, ``heading_rad`` (...) and
optionally ``acceleration_mps2`` (..., 2) or ``curvature_1pm`` (...); or ``history_m``
(..., H >= 3, 2), whose last three points give position, velocity and acceleration as the audit's
differences (:func:`initial_state`). torch only.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import torch

from kinprior import kinematics as K
from kinprior.core.errors import KinpriorInputError

__all__ = ["check_dt", "initial_state", "scale_to"]


def check_dt(dt_s: Any) -> float:
    """``dt_s`` as a float, or :class:`KinpriorInputError` unless it is a finite number > 0 (s)."""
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


def _from_history(
    state: Mapping[str, Any], batch: tuple[int, ...], like: torch.Tensor, dt_s: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`initial_state` of a state with ``history_m``: the audit's differences of its last three points."""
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


def initial_state(
    state: Mapping[str, Any], batch: tuple[int, ...], like: torch.Tensor, dt_s: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Position, velocity, acceleration (..., 2) and a unit direction (..., 2) from the state, in
    the dtype and device of ``like``, broadcast to the controls' ``batch`` shape (module doc);
    :class:`KinpriorInputError` naming the field otherwise."""
    if not isinstance(state, Mapping):
        raise KinpriorInputError(f"state must be a dict, got {type(state).__name__}", "state")
    if "history_m" in state:
        return _from_history(state, batch, like, dt_s)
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


def scale_to(vec: torch.Tensor, bound: torch.Tensor) -> torch.Tensor:
    """(..., 2) scaled to norm <= bound (...) (unchanged inside)."""
    n = K.speed_components(vec[..., 0], vec[..., 1])
    return vec * torch.clamp(bound / torch.clamp(n, min=torch.finfo(n.dtype).tiny), max=1.0)[..., None]
