"""Trajectory families the projection was not tuned on, for benchmarks and robustness runs.

Each family is a function ``(rng, n, T, dt_s) -> (n, T, 2)`` positions in metres, at 10 Hz by
default, most of them beyond the vehicle limits somewhere. They are drawn to look like what
predictors and trackers produce in the hard corners of real traffic:

| family | what |
| --- | --- |
| ``brake_to_stop`` | 5-25 m/s braking at 4-15 m/s^2 to a standstill, then standing (with jitter) |
| ``low_speed_uturn`` | a U-turn at 1-4 m/s with a 2-6 m radius (curvature beyond a car's) |
| ``parked_jitter`` | a parked car: position noise of 2-15 cm around a fixed point |
| ``weave`` | 8-20 m/s with a lateral sinusoid of 0.5-3 m at 0.3-1.2 Hz |
| ``sharp_turn`` | a 90 degree corner at 5-15 m/s with a 3-10 m radius |
| ``teleport`` | a straight drive with one jump of 1-8 m (an ID switch) |
| ``reverse_low_speed`` | forward at 1-3 m/s, stop, and back up at 0.5-2 m/s |
| ``long_input`` | any of the above stretched to ``T`` = 200-300 steps (passed as ``T``) |

Shared by the tests and the validation scripts. ``python -m validation.families`` prints, per
family, the share beyond the vehicle limits.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

Family = Callable[[np.random.Generator, int, int, float], np.ndarray]


def _integrate(speed_mps: np.ndarray, yaw_rad: np.ndarray, dt_s: float) -> np.ndarray:
    """(n, T) speed and heading -> (n, T, 2) positions from the origin (explicit Euler)."""
    step = np.stack([speed_mps * np.cos(yaw_rad), speed_mps * np.sin(yaw_rad)], -1) * dt_s
    return np.concatenate([np.zeros_like(step[:, :1]), np.cumsum(step[:, :-1], axis=1)], axis=1)


def _place(rng: np.random.Generator, p: np.ndarray) -> np.ndarray:
    """Random rotation and offset of each trajectory (the solvers must not care)."""
    th = rng.uniform(-np.pi, np.pi, (p.shape[0], 1))
    c, s = np.cos(th), np.sin(th)
    rot = np.stack([c * p[..., 0] - s * p[..., 1], s * p[..., 0] + c * p[..., 1]], -1)
    return rot + rng.uniform(-500, 500, (p.shape[0], 1, 2))


def brake_to_stop(rng, n, T, dt_s):
    t = np.arange(T) * dt_s
    v0 = rng.uniform(5, 25, (n, 1))
    decel = rng.uniform(4, 15, (n, 1))
    start = rng.uniform(0, 0.3 * T * dt_s, (n, 1))
    v = np.clip(v0 - decel * np.clip(t - start, 0, None), 0, None)
    p = _integrate(v, np.zeros_like(v), dt_s)
    return _place(rng, p + rng.normal(0, rng.uniform(0, 0.03, (n, 1, 1)), p.shape))


def low_speed_uturn(rng, n, T, dt_s):
    v = rng.uniform(1, 4, (n, 1)) * np.ones((1, T))
    radius = rng.uniform(2, 6, (n, 1))
    yaw = np.clip(np.cumsum(v / radius * dt_s, axis=1), 0, np.pi)
    return _place(rng, _integrate(v, yaw, dt_s))


def parked_jitter(rng, n, T, dt_s):
    sigma = rng.uniform(0.02, 0.15, (n, 1, 1))
    return _place(rng, rng.normal(0, 1, (n, T, 2)) * sigma)


def weave(rng, n, T, dt_s):
    t = np.arange(T) * dt_s
    v = rng.uniform(8, 20, (n, 1))
    amp, f = rng.uniform(0.5, 3, (n, 1)), rng.uniform(0.3, 1.2, (n, 1))
    p = np.stack([v * t, amp * np.sin(2 * np.pi * f * t)], -1)
    return _place(rng, p)


def sharp_turn(rng, n, T, dt_s):
    v = rng.uniform(5, 15, (n, 1)) * np.ones((1, T))
    radius = rng.uniform(3, 10, (n, 1))
    start = rng.integers(0, T // 2, (n, 1))
    k = np.arange(T)[None]
    yaw = np.clip(np.cumsum(np.where(k >= start, v / radius, 0.0) * dt_s, axis=1), 0, np.pi / 2)
    return _place(rng, _integrate(v, yaw, dt_s))


def teleport(rng, n, T, dt_s):
    v = rng.uniform(3, 20, (n, 1)) * np.ones((1, T))
    p = _integrate(v, np.zeros_like(v), dt_s)
    at = rng.integers(3, T - 3, n)
    jump = rng.uniform(1, 8, n)[:, None] * np.stack([np.cos(th := rng.uniform(-np.pi, np.pi, n)), np.sin(th)], -1)
    p = p + (np.arange(T)[None, :, None] >= at[:, None, None]) * jump[:, None, :]
    return _place(rng, p)


def reverse_low_speed(rng, n, T, dt_s):
    t = np.arange(T) * dt_s
    v_fwd, v_back = rng.uniform(1, 3, (n, 1)), rng.uniform(0.5, 2, (n, 1))
    t_stop = rng.uniform(0.2, 0.5, (n, 1)) * T * dt_s
    v = np.where(t < t_stop, v_fwd * (1 - t / t_stop), -v_back * np.clip((t - t_stop) / 1.0, 0, 1))
    return _place(rng, _integrate(v, np.zeros_like(v), dt_s) + rng.normal(0, 0.01, (n, T, 2)))


FAMILIES: dict[str, Family] = {
    "brake_to_stop": brake_to_stop,
    "low_speed_uturn": low_speed_uturn,
    "parked_jitter": parked_jitter,
    "weave": weave,
    "sharp_turn": sharp_turn,
    "teleport": teleport,
    "reverse_low_speed": reverse_low_speed,
}


def make_families(
    n_per_family: int, T: int = 60, dt_s: float = 0.1, seed: int = 0, long_T: int = 250
) -> dict[str, np.ndarray]:
    """``{family: (n, T, 2)}`` for every family, plus ``long_input``: a mix of the families at
    ``long_T`` steps (n each)."""
    rng = np.random.default_rng(seed)
    out = {name: fn(rng, n_per_family, T, dt_s) for name, fn in FAMILIES.items()}
    names = list(FAMILIES)
    picks = rng.integers(0, len(names), n_per_family)
    out["long_input"] = np.concatenate([FAMILIES[names[i]](rng, 1, long_T, dt_s) for i in picks])
    return out
