"""Shared test helpers: trajectories of known geometry."""

from __future__ import annotations

import numpy as np


def circle(radius_m: float = 25.0, speed_mps: float = 12.0, dt_s: float = 0.1, n: int = 60) -> np.ndarray:
    """(n, 2) positions on a circle of the given radius, counter-clockwise."""
    t = np.arange(n) * dt_s
    w = speed_mps / radius_m
    return np.stack([radius_m * np.sin(w * t), radius_m - radius_m * np.cos(w * t)], -1)
