"""Random control sequences for the bounded rollout, judged by kinprior's strict audit (shared by
``tests/kinprior/dynamics/test_rollout.py`` and ``validation/bounded_rollout.py``).

Case family (:func:`random_cases`): classes vehicle, cyclist, pedestrian; control scales
log-uniform in [0.1, 1000] (Gaussian controls times the scale); initial speeds uniform in
[0, 30] m/s with every eighth exactly 0 (above the pedestrian's and the cyclist's max speed for
many); initial accelerations Gaussian with 6 m/s^2 per axis (often beyond the class's limits);
steps of 0.1 s (50 steps) and 0.2 s (30 steps). Every trajectory is judged by
:func:`kinprior.is_feasible` in float64 without history and after the rollout's implied prefix
(:func:`kinprior.dynamics.rollout.rollout_prefix`); the gradient of a random linear function of
the positions with respect to the controls and the state must be finite. float32 rollouts are
judged the same way (in float64 on the float32 positions).
"""

from __future__ import annotations

import numpy as np
import torch

CLASSES = ("vehicle", "cyclist", "pedestrian")


def random_cases(n: int, seed: int, agent_class: str, dt_s: float, steps: int, dtype=torch.float64):
    """``n`` cases of one class and step: controls (n, steps, 2) and a state dict (batch n)."""
    g = torch.Generator().manual_seed(seed)
    scale = 10.0 ** (torch.rand(n, 1, 1, generator=g, dtype=torch.float64) * 4.0 - 1.0)
    controls = torch.randn(n, steps, 2, generator=g, dtype=torch.float64) * scale
    speed = torch.rand(n, generator=g, dtype=torch.float64) * 30.0
    speed[::8] = 0.0
    state = {
        "position_m": torch.randn(n, 2, generator=g, dtype=torch.float64) * 20.0,
        "speed_mps": speed,
        "heading_rad": (torch.rand(n, generator=g, dtype=torch.float64) * 2 - 1) * np.pi,
        "acceleration_mps2": torch.randn(n, 2, generator=g, dtype=torch.float64) * 6.0,
    }
    return controls.to(dtype), {k: v.to(dtype) for k, v in state.items()}


def check_cases(n: int, seed: int, agent_class: str, dt_s: float, steps: int, dtype=torch.float64) -> dict:
    """Roll out ``n`` cases; counts of infeasible trajectories (alone / after the implied prefix)
    and of non-finite gradients."""
    from kinprior.dynamics.rollout import bounded_rollout, rollout_prefix
    from kinprior.feasibility.audit import is_feasible

    controls, state = random_cases(n, seed, agent_class, dt_s, steps, dtype)
    controls.requires_grad_(True)
    for v in state.values():
        v.requires_grad_(True)
    p = bounded_rollout(controls, state, dt_s, agent_class)
    w = torch.randn(p.shape, generator=torch.Generator().manual_seed(seed + 1), dtype=torch.float64).to(dtype)
    (p * w).sum().backward()
    # (a pedestrian's initial acceleration enters nothing: no jerk limit, so its gradient is None)
    grads = [controls.grad] + [v.grad for v in state.values() if v.grad is not None]
    finite = torch.stack([torch.isfinite(gr).reshape(n, -1).all(-1) for gr in grads]).all(0)
    pos = p.detach().double().numpy()
    prefix = rollout_prefix({k: v.detach() for k, v in state.items()}, dt_s, agent_class, batch_shape=(n,)).numpy()
    alone = is_feasible(pos, dt_s, agent_class, dtype=np.float64)
    after = is_feasible(pos, dt_s, agent_class, history_m=prefix, dtype=np.float64)
    return {
        "n": n,
        "infeasible": int((~alone).sum()),
        "infeasible_after_prefix": int((~after).sum()),
        "nonfinite_grad": int((~finite).sum()),
    }
