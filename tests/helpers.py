"""Shared test helpers: trajectories of known geometry."""

from __future__ import annotations

import numpy as np


def circle(radius_m: float = 25.0, speed_mps: float = 12.0, dt_s: float = 0.1, n: int = 60) -> np.ndarray:
    """(n, 2) positions on a circle of the given radius, counter-clockwise."""
    t = np.arange(n) * dt_s
    w = speed_mps / radius_m
    return np.stack([radius_m * np.sin(w * t), radius_m - radius_m * np.cos(w * t)], -1)


def av1_scenario_rows(
    seed: int = 0, n_others: int = 4, n_frames: int = 50, agent: bool = True, t0_s: float = 315971499.0
) -> list[tuple]:
    """Rows (TIMESTAMP, TRACK_ID, OBJECT_TYPE, X, Y, CITY_NAME) of a tiny Argoverse 1 scenario:
    frames about 0.1 s apart with jitter, an AGENT driving along x at 10 m/s with a gentle curve,
    the AV behind it, OTHERS that move or stand, with gaps."""
    rng = np.random.default_rng(seed)
    t = t0_s + np.cumsum(np.r_[0.0, 0.1 + rng.uniform(-0.007, 0.007, n_frames - 1)])
    rows = []
    tt = t - t[0]
    if agent:
        for k in range(n_frames):
            rows.append(
                (t[k], "agent-0", "AGENT", 100 + 10 * tt[k] + rng.normal(0, 0.05), 50 + 0.3 * tt[k] ** 2, "PIT")
            )
    for k in range(n_frames):
        rows.append((t[k], "av-0", "AV", 88 + 9 * tt[k], 48.0, "PIT"))
    for j in range(n_others):
        speed = 8.0 * (j % 2)
        lo, hi = (0, n_frames) if j < 2 else (5 * j, min(n_frames, 5 * j + 25))
        for k in range(lo, hi):
            if j >= 2 and k % 7 == 3:
                continue  # a gap
            rows.append((t[k], f"other-{j}", "OTHERS", 90 + 12 * j + speed * tt[k], 55 - 3 * j, "PIT"))
    rows.sort(key=lambda r: r[0])
    return rows


def av1_csv_text(rows: list[tuple], header: str = "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME") -> str:
    return (
        header
        + "\n"
        + "".join(",".join(f"{v:.7f}" if isinstance(v, float) else str(v) for v in r) + "\n" for r in rows)
    )
