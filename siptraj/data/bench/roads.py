"""Road layouts: arms meeting at a junction, lanes, and the routes a vehicle can take.

A layout is a set of arms (rays from the junction at angles ``phi``), each with ``n_lanes``
lanes per direction (right-hand traffic). A route enters on arm i's inbound lane l, crosses
the junction on a quadratic Bezier and leaves on arm j's outbound lane l' (nearest lane index).
Kinds: ``straight`` (2 arms, opposite), ``curve`` (2 arms at 180 - theta degrees, a wide junction
so the crossing is a gentle curve), ``t`` (3 arms), ``x`` (4 arms), ``merge`` (two inbound
arms at a small angle feeding one outbound). The layout is the hidden truth: the network sees
it only through the BEV.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ROAD_KINDS = ("straight", "curve", "t", "x", "merge")
ARM_LENGTH_M = 120.0


@dataclass
class Route:
    """One way through a layout: its centre line and the arms it enters and leaves by."""

    points_m: np.ndarray  # (M, 2) centre line, spaced 0.5 m
    entry_arm: int
    exit_arm: int
    lane: int
    turn: str  # "straight", "left", "right"


@dataclass
class Layout:
    """A synthetic road layout: the kind, its arms, lanes and routes."""

    kind: str
    arm_angles_rad: np.ndarray
    n_lanes: int
    lane_width_m: float
    junction_radius_m: float
    routes: list[Route]
    inbound: list[bool]  # per arm: carries traffic toward the junction
    outbound: list[bool]


def _resample(path: np.ndarray, spacing: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    si = np.arange(0.0, s[-1], spacing)
    return np.stack([np.interp(si, s, path[:, 0]), np.interp(si, s, path[:, 1])], -1)


def _turn(phi_in: float, phi_out: float) -> str:
    # travelling inbound along arm i means heading phi_in + pi; leaving along phi_out
    d = np.angle(np.exp(1j * (phi_out - (phi_in + np.pi))))
    if abs(d) < np.deg2rad(35):
        return "straight"
    return "left" if d > 0 else "right"


def make_layout(rng: np.random.Generator, kind: str | None = None) -> Layout:
    """A random layout of ``kind`` (a random one of :data:`ROAD_KINDS` when None)."""
    kind = kind or str(rng.choice(ROAD_KINDS))
    n_lanes = int(rng.integers(1, 4))
    w = float(rng.uniform(3.2, 3.8))
    r0 = n_lanes * w + float(rng.uniform(3.0, 7.0))
    rot = float(rng.uniform(-np.pi, np.pi))
    inbound = outbound = None
    if kind == "straight":
        angles = [0.0, np.pi]
    elif kind == "curve":
        theta = float(rng.uniform(np.deg2rad(30), np.deg2rad(90))) * rng.choice([-1, 1])
        angles = [np.pi, theta]
        r0 = float(rng.uniform(25.0, 60.0)) * np.tan(abs(theta) / 2)  # arc radius 25-60 m
        r0 = max(r0, n_lanes * w + 3.0)
    elif kind == "t":
        angles = [0.0, np.pi, np.pi / 2 + float(rng.uniform(-0.2, 0.2))]
    elif kind == "x":
        angles = [0.0, np.pi / 2, np.pi, 3 * np.pi / 2] + rng.uniform(-0.15, 0.15, 4)
    else:  # merge: arms 1 and 2 flow into arm 0
        a = float(rng.uniform(0.25, 0.45))
        angles = [0.0, np.pi, np.pi - a * rng.choice([-1, 1])]
        inbound, outbound = [False, True, True], [True, False, False]
        n_lanes = min(n_lanes, 2)
    angles = np.asarray(angles, float) + rot
    n = len(angles)
    inbound = inbound or [True] * n
    outbound = outbound or [True] * n
    routes: list[Route] = []
    for i in range(n):
        if not inbound[i]:
            continue
        for j in range(n):
            if j == i or not outbound[j]:
                continue
            for lane in range(n_lanes):
                routes.append(_route(angles[i], angles[j], lane, n_lanes, w, r0, i, j, kind))
    return Layout(kind, angles, n_lanes, w, r0, routes, inbound, outbound)


def _route(phi_in, phi_out, lane, n_lanes, w, r0, i, j, kind) -> Route:
    u_in, u_out = np.array([np.cos(phi_in), np.sin(phi_in)]), np.array([np.cos(phi_out), np.sin(phi_out)])
    # inbound lanes lie to the right of the inbound direction (-u_in): right normal of -u_in
    d_in = -u_in
    right_in = np.array([d_in[1], -d_in[0]])
    right_out = np.array([u_out[1], -u_out[0]])
    turn = _turn(phi_in, phi_out)
    lane_out = {"left": 0, "right": n_lanes - 1}.get(turn, lane) if kind not in ("merge",) else min(lane, n_lanes - 1)
    off_in = (lane + 0.5) * w
    off_out = (lane_out + 0.5) * w
    if kind == "merge":
        off_out = (0.5 + min(lane, n_lanes - 1)) * w
    start = u_in * ARM_LENGTH_M + right_in * off_in
    a = u_in * r0 + right_in * off_in
    b = u_out * r0 + right_out * off_out
    end = u_out * ARM_LENGTH_M + right_out * off_out
    # Bezier control: where the two lane lines meet (clipped to the junction)
    A = np.stack([d_in, -u_out], 1)
    try:
        t = np.linalg.solve(A, b - a)
        ctrl = a + d_in * np.clip(t[0], 0.0, 2 * r0)
    except np.linalg.LinAlgError:
        ctrl = 0.5 * (a + b)
    if turn == "straight" and kind != "curve":
        ctrl = 0.5 * (a + b)
    s = np.linspace(0, 1, 80)[:, None]
    bez = (1 - s) ** 2 * a + 2 * (1 - s) * s * ctrl + s**2 * b
    path = np.concatenate([np.linspace(start, a, 200, endpoint=False), bez, np.linspace(b, end, 200)], 0)
    return Route(_resample(path, 0.5), i, j, lane, turn)


def path_curvature(points_m: np.ndarray, spacing: float = 0.5) -> np.ndarray:
    """(M, 2) uniformly spaced -> (M,) |curvature| (1/m), smoothed over 9 points.

    kinprior's curvature definition applied to the points as positions one (fictitious) second
    apart: curvature does not depend on the time parametrisation (``spacing`` is implied by the
    points); no speed regulariser is needed because the "speed" is the spacing, never zero.
    """
    from kinprior import kinematics as K

    k = np.abs(K.trajectory_kinematics(np.asarray(points_m, np.float64), 1.0, curvature_eps_mps=1e-9).curvature_1pm)
    k = np.concatenate([k[:1], k, k[-1:]])  # curvature lives on the interior points
    return np.convolve(np.concatenate([[k[0]] * 4, k, [k[-1]] * 4]), np.ones(9) / 9, mode="valid")
