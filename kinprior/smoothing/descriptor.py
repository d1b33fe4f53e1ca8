"""The SIPTraj physics descriptor ``m = [v, a_x, a_y, vhat_x, vhat_y, kappa]``.

For an agent at its last valid observation (paper, eq. "phys_descriptor"): speed ``v``, the
acceleration vector ``(a_x, a_y)``, the heading unit vector ``(vhat_x, vhat_y)`` and the curvature
proxy ``kappa`` from the acceleration component orthogonal to the heading, which is
:func:`kinprior.kinematics.curvature` (``cross(v, a) / (|v|^2 + eps^2)^(3/2)``). Vectors are
expressed in a frame the caller names (the world, or a target agent's frame: x along its heading).

Normalisation divides by the agent class's own limits (:func:`descriptor_scales`) so that the
numbers mean the same on every dataset, and clips to ``[-DESCRIPTOR_CLIP, DESCRIPTOR_CLIP]``::

    m_bar = clip([v / v_max, a_x / a_max, a_y / a_max, vhat_x, vhat_y, kappa / kappa_max])

The state is the smoother's at the last observed row, which equals the causal filter's there,
so no future leaks into the descriptor.

Curvature where it means nothing: below the class's gate speed
(:func:`kinprior.constraints.gate_speed_mps`, 0.6 m/s for vehicles, the audit's gate) a heading
barely exists and ``kappa`` is noise divided by ``v^2``. :func:`describe_smoothed` takes the
smoother's curvature, already shrunk towards 0 by its uncertainty there
(:func:`kinprior.smoothing.gating.gate_curvature`); :func:`physics_descriptor` called without a
curvature sets ``kappa = 0`` below the gate, as the audit does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from kinprior import kinematics as K
from kinprior.constraints import FEASIBLE_SET, gate_speed_mps
from kinprior.core.errors import KinpriorInputError
from kinprior.core.limits import default_limits

__all__ = [
    "DESCRIPTOR_CLIP",
    "DESCRIPTOR_FIELDS",
    "CURVATURE_SCALE_FALLBACK_1PM",
    "DescriptorScales",
    "PhysicsDescriptor",
    "descriptor_scales",
    "physics_descriptor",
    "describe_smoothed",
]

#: Names of the six entries, in order.
DESCRIPTOR_FIELDS: tuple[str, ...] = ("speed", "accel_x", "accel_y", "heading_x", "heading_y", "curvature")

#: Normalised entries are clipped to +- this (a measurement outlier cannot dominate a network input).
DESCRIPTOR_CLIP = 2.0

#: Curvature scale for classes whose curvature is not bounded (pedestrians: 1/m, a 1 m radius).
CURVATURE_SCALE_FALLBACK_1PM = 1.0


@dataclass(frozen=True)
class DescriptorScales:
    """Divisors of the normalised descriptor.

    Attributes:
        speed_mps: divides v.
        acceleration_mps2: divides a_x and a_y.
        curvature_1pm: divides kappa.
        gate_speed_mps: below this speed kappa is gated (see the module doc).
    """

    speed_mps: float
    acceleration_mps2: float
    curvature_1pm: float
    gate_speed_mps: float = 0.6

    def __post_init__(self) -> None:
        for name in ("speed_mps", "acceleration_mps2", "curvature_1pm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise KinpriorInputError(f"descriptor scale {name} must be finite and > 0, got {value!r}", name)


def descriptor_scales(agent_class: str) -> DescriptorScales:
    """The class's hard limits: max speed, max total acceleration, max curvature (or
    :data:`CURVATURE_SCALE_FALLBACK_1PM` where curvature is unbounded)."""
    lim = default_limits(agent_class)
    kappa_max = FEASIBLE_SET["curvature"].upper_limit(lim)
    kappa = kappa_max if math.isfinite(kappa_max) else CURVATURE_SCALE_FALLBACK_1PM
    return DescriptorScales(
        FEASIBLE_SET["speed"].upper_limit(lim),
        FEASIBLE_SET["total_acceleration"].upper_limit(lim),
        kappa,
        gate_speed_mps(lim),
    )


@dataclass(frozen=True)
class PhysicsDescriptor:
    """Descriptors of N agents.

    Attributes:
        raw: (N, 6) in physical units (m/s, m/s^2, m/s^2, -, -, 1/m).
        normalised: (N, 6) divided by the scales and clipped.
    """

    raw: np.ndarray
    normalised: np.ndarray


def physics_descriptor(
    velocity_mps: np.ndarray,
    acceleration_mps2: np.ndarray,
    heading_rad: np.ndarray,
    scales: Sequence[DescriptorScales] | DescriptorScales,
    frame_heading_rad: np.ndarray | float = 0.0,
    curvature_1pm: np.ndarray | None = None,
) -> PhysicsDescriptor:
    """Descriptor from states.

    Args:
        velocity_mps: (N, 2) world-frame velocity.
        acceleration_mps2: (N, 2) world-frame acceleration.
        heading_rad: (N,) world-frame heading (held where the speed is too low).
        scales: one per agent, or one for all.
        frame_heading_rad: (N,) or scalar, heading of the frame the vectors are expressed in
            (0: world; an agent's heading: that agent's frame).
        curvature_1pm: optional (N,) curvature to use (e.g. the smoother's, gated by its
            uncertainty); None: ``kinematics.curvature(v, a)``, set to 0 where the speed is below
            the scales' ``gate_speed_mps``.

    Returns:
        A :class:`PhysicsDescriptor`.
    """
    v = np.asarray(velocity_mps, dtype=np.float64)
    a = np.asarray(acceleration_mps2, dtype=np.float64)
    psi = np.asarray(heading_rad, dtype=np.float64)
    N = v.shape[0]
    if v.shape != (N, 2) or a.shape != (N, 2) or psi.shape != (N,):
        raise KinpriorInputError(
            f"expected velocity (N, 2), acceleration (N, 2), heading (N,); got {v.shape}, {a.shape}, {psi.shape}",
            "velocity_mps",
        )
    if isinstance(scales, DescriptorScales):
        scales = [scales] * N
    theta = np.broadcast_to(np.asarray(frame_heading_rad, dtype=np.float64), (N,))
    speed = K.speed(v)
    if curvature_1pm is None:
        gate = np.array([sc.gate_speed_mps for sc in scales], dtype=np.float64).reshape(N)
        kappa = np.where(speed >= gate, K.curvature(v, a), 0.0)
    else:
        kappa = np.asarray(curvature_1pm, dtype=np.float64)
        if kappa.shape != (N,):
            raise KinpriorInputError(f"expected curvature_1pm (N,) = ({N},), got {kappa.shape}", "curvature_1pm")
    c, s = np.cos(theta), np.sin(theta)
    # world -> frame: rotate by -theta
    a_frame = np.stack([c * a[:, 0] + s * a[:, 1], -s * a[:, 0] + c * a[:, 1]], -1)
    raw = np.stack(
        [
            speed,
            a_frame[:, 0],
            a_frame[:, 1],
            np.cos(psi - theta),
            np.sin(psi - theta),
            kappa,
        ],
        axis=-1,
    )
    div = np.array(
        [[sc.speed_mps, sc.acceleration_mps2, sc.acceleration_mps2, 1.0, 1.0, sc.curvature_1pm] for sc in scales]
    ).reshape(N, 6)
    normalised = np.clip(raw / div, -DESCRIPTOR_CLIP, DESCRIPTOR_CLIP)
    return PhysicsDescriptor(raw=raw, normalised=normalised)


def describe_smoothed(
    smoothed: Sequence, frame: str = "world", frame_heading_rad: float | None = None
) -> PhysicsDescriptor:
    """Descriptor of every smoothed track at its last observed row.

    Args:
        smoothed: :class:`kinprior.smoothing.SmoothedTrack` objects.
        frame: ``"world"`` or ``"agent"`` (each agent's own frame at its last observation).
        frame_heading_rad: overrides ``frame``: one frame heading for all (e.g. a target's).

    Returns:
        A :class:`PhysicsDescriptor` with one row per track.
    """
    if frame not in ("world", "agent"):
        raise KinpriorInputError(f"frame must be 'world' or 'agent', got {frame!r}", "frame")
    if not smoothed:
        return PhysicsDescriptor(np.zeros((0, 6)), np.zeros((0, 6)))
    last = [int(np.flatnonzero(st.observed)[-1]) for st in smoothed]
    v = np.stack([st.velocity_mps[k] for st, k in zip(smoothed, last)])
    a = np.stack([st.acceleration_mps2[k] for st, k in zip(smoothed, last)])
    psi = np.array([st.heading_rad[k] for st, k in zip(smoothed, last)])
    kappa = np.array([st.curvature_1pm[k] for st, k in zip(smoothed, last)])
    if frame_heading_rad is not None:
        theta: np.ndarray | float = float(frame_heading_rad)
    else:
        theta = psi if frame == "agent" else 0.0
    return physics_descriptor(v, a, psi, [descriptor_scales(st.object_class) for st in smoothed], theta, kappa)
