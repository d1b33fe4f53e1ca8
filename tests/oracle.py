"""A deliberately plain feasibility oracle, for tests only.

Loops over points in Python floats, straight from the definitions in ``docs/kinematics.md`` and the
limits table in ``docs/limits.md`` (written out here, not read from kinprior), sharing no code with
``kinprior.kinematics``, ``kinprior.feasibility`` or ``kinprior.losses``. Slow and obvious on
purpose: the library's audit, strict check, loss hinges and rollout are compared against it.

Definitions (points ``q_0 .. q_{N-1}`` = history then prediction, step ``dt``):

* ``v_k = (q_{k+1} - q_k) / dt``, ``a_k = (v_{k+1} - v_k) / dt``, ``j_k = (a_{k+1} - a_k) / dt``;
* ``c_k = (v_k + v_{k+1}) / 2`` (the velocity aligned with ``a_k``);
* longitudinal ``a.c / sqrt(|c|^2 + 1e-12)``, lateral ``cross(c, a) / sqrt(|c|^2 + 1e-12)``;
* curvature ``cross(c, a) / (|c|^2 + 1e-6)^(3/2)``, yaw rate ``curvature * |c|``, both judged only
  where ``|c| >= 0.6 m/s``;
* an entry is kept when it touches at least one predicted point.
"""

from __future__ import annotations

import math

INF = math.inf

#: class -> limits (m/s, m/s^2, m/s^3, 1/m, rad/s), as docs/limits.md lists them
LIMITS = {
    "vehicle": dict(speed=50.0, acc=11.5, dec=11.5, lat=11.5, tot=11.5, jerk=50.0, kappa=0.3, yaw=1.857417562100671),
    "large_vehicle": dict(
        speed=36.0, acc=6.0, dec=9.0, lat=7.0, tot=9.0, jerk=40.0, kappa=0.17, yaw=1.0908712114635715
    ),
    "cyclist": dict(speed=16.7, acc=5.0, dec=8.0, lat=8.0, tot=8.0, jerk=40.0, kappa=0.5, yaw=2.0),
    "pedestrian": dict(speed=12.5, acc=9.0, dec=9.0, lat=9.0, tot=9.0, jerk=INF, kappa=INF, yaw=INF),
    "other": dict(speed=50.0, acc=11.5, dec=11.5, lat=11.5, tot=11.5, jerk=INF, kappa=INF, yaw=INF),
}
GATE_MPS = 0.6
QUANTITIES = (
    "speed",
    "longitudinal_acceleration",
    "lateral_acceleration",
    "total_acceleration",
    "jerk",
    "curvature",
    "yaw_rate",
)


def _over(value: float, limit: float) -> float:
    return 0.0 if limit == INF else max(value - limit, 0.0)


def _differences(points, dt: float):
    """Velocities, accelerations and jerks (lists of (x, y)) of the points, in order."""
    q = [(float(x), float(y)) for x, y in points]
    v = [((q[k + 1][0] - q[k][0]) / dt, (q[k + 1][1] - q[k][1]) / dt) for k in range(len(q) - 1)]
    a = [((v[k + 1][0] - v[k][0]) / dt, (v[k + 1][1] - v[k][1]) / dt) for k in range(len(v) - 1)]
    j = [((a[k + 1][0] - a[k][0]) / dt, (a[k + 1][1] - a[k][1]) / dt) for k in range(len(a) - 1)]
    return v, a, j


def entries(points, dt: float, cls: str, history=()) -> dict[str, list[tuple[float, float, bool]]]:
    """Per quantity, every kept entry as (value, the limit that applies to it, judged?): the
    magnitude for norms and ``abs`` quantities, the longitudinal acceleration's magnitude with
    its side's limit."""
    lim = LIMITS[cls]
    H = len(history)
    v, a, j = _differences(list(history) + list(points), dt)
    out = {name: [] for name in QUANTITIES}
    for k, (vx, vy) in enumerate(v):
        if k + 1 >= H:  # touches predicted point k + 1 - H
            out["speed"].append((math.hypot(vx, vy), lim["speed"], True))
    for k, (ax, ay) in enumerate(a):
        if k + 2 < H:
            continue
        cx, cy = (v[k][0] + v[k + 1][0]) / 2, (v[k][1] + v[k + 1][1]) / 2
        c2 = cx * cx + cy * cy
        dot, cross = ax * cx + ay * cy, cx * ay - cy * ax
        lon, lat = dot / math.sqrt(c2 + 1e-12), cross / math.sqrt(c2 + 1e-12)
        out["longitudinal_acceleration"].append((abs(lon), lim["acc"] if lon >= 0 else lim["dec"], True))
        out["lateral_acceleration"].append((abs(lat), lim["lat"], True))
        out["total_acceleration"].append((math.hypot(ax, ay), lim["tot"], True))
        judged = math.sqrt(c2) >= GATE_MPS
        kappa = abs(cross) / (c2 + 1e-6) ** 1.5
        out["curvature"].append((kappa, lim["kappa"], judged))
        out["yaw_rate"].append((kappa * math.sqrt(c2), lim["yaw"], judged))
    for k, (jx, jy) in enumerate(j):
        if k + 3 >= H:
            out["jerk"].append((math.hypot(jx, jy), lim["jerk"], True))
    return out


def excess(points, dt: float, cls: str, history=()) -> dict[str, list[float]]:
    """Per quantity, the excess of every kept entry over the class's limit (0 where within or not
    judged). ``points``, ``history``: sequences of (x, y)."""
    return {
        q: [_over(value, limit) if judged else 0.0 for value, limit, judged in rows]
        for q, rows in entries(points, dt, cls, history).items()
    }


def feasible(points, dt: float, cls: str, history=()) -> bool:
    """No excess anywhere."""
    return all(e == 0.0 for values in excess(points, dt, cls, history).values() for e in values)


def margin(points, dt: float, cls: str, history=()) -> float:
    """The smallest distance of any value from its limit (and of the central speed from the
    curvature gate), relative to it: a comparison of verdicts skips what rounding could flip."""
    rows = entries(points, dt, cls, history)
    gaps = [abs(value - limit) / limit for r in rows.values() for value, limit, _ in r if limit != INF]
    v, _, _ = _differences(list(history) + list(points), dt)
    for k in range(len(v) - 1):
        c = math.hypot((v[k][0] + v[k + 1][0]) / 2, (v[k][1] + v[k + 1][1]) / 2)
        gaps.append(abs(c - GATE_MPS) / GATE_MPS)
    return min(gaps) if gaps else INF
