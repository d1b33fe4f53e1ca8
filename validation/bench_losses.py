"""kinprior's physics losses, forward and backward: ``physics_losses`` (the kinematics taken once
for every term) against the four standalone losses it used to call one after another (each
taking the kinematics of the prediction and the target again), interleaved in one process.

    .venv/bin/python -m validation.bench_losses --threads 1

At the shapes a ``siptraj`` training step gives them (``--preset av1``: every mode (B, K, T_f, 2)
with the target's last observed points, and the positive mode (B, T_f, 2) against the ground
truth); prints median, mean, p90 and max milliseconds of each and the ratios.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from kinprior.core.limits import resolve_limits
from kinprior.losses import (
    PhysicsLosses,
    acceleration_loss,
    curvature_loss,
    feasibility_hinge,
    jerk_loss,
    physics_losses,
)


def former(pred, target, dt_s, cls, mask, history):
    """The former ``physics_losses``: the three standalone losses and the velocity hinge, each
    on its own kinematics; the same seven terms."""
    a = acceleration_loss(pred, target, dt_s, cls, mask, history)
    j = jerk_loss(pred, target, dt_s, cls, mask, history)
    c = curvature_loss(pred, target, dt_s, cls, mask, history)
    m = torch.ones(pred.shape[:-1], dtype=torch.bool) if mask is None else mask
    if history is not None:
        m = torch.cat([torch.ones(*m.shape[:-1], history.shape[-2], dtype=torch.bool), m], -1)
    valid = (m[..., 1:] & m[..., :-1])[..., -pred.shape[-2] :]
    v = feasibility_hinge("velocity", pred, dt_s, resolve_limits(cls), valid, history)
    return [a[0], a[1], j[0], j[1], c[0], c[1], v.sum() / valid.sum().clamp(min=1)]


def former_physics_losses(pred, target, dt_s, agent_class, mask=None, history=None) -> PhysicsLosses:
    """The former composition with :func:`kinprior.losses.physics_losses`'s signature and result
    (the ``today`` step of ``validation.step_time`` trains with it)."""
    return PhysicsLosses(*former(pred, target, dt_s, agent_class, mask, history))


def current(pred, target, dt_s, cls, mask, history):
    return physics_losses(pred, target, dt_s, cls, mask, history).terms()


def summary(t) -> str:
    a = 1e3 * np.asarray(t)
    return f"median {np.median(a):.2f} ms, mean {a.mean():.2f}, p90 {np.percentile(a, 90):.2f}, max {a.max():.2f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--modes", type=int, default=6)
    ap.add_argument("--steps", type=int, default=30, help="future steps T_f")
    ap.add_argument("--dt", type=float, default=0.1)
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    g = torch.Generator().manual_seed(0)
    B, K, T = args.batch, args.modes, args.steps
    # fast noisy paths: most hinges active
    speed = 5.0 + 20.0 * torch.rand(B, K, 1, 1, generator=g)
    t = torch.arange(T, dtype=torch.float32)[None, None, :, None] * args.dt
    modes = torch.cat([speed * t, 0.02 * (speed * t) ** 2 / 10.0], -1) + 0.1 * torch.randn(B, K, T, 2, generator=g)
    hist = torch.stack([-2 * args.dt * speed[..., 0], -args.dt * speed[..., 0], 0 * speed[..., 0]], -2)
    hist = torch.cat([hist, torch.zeros_like(hist)], -1)  # (B, K, 3, 2), straight behind the start
    gt = modes[:, 0] + 0.3 * torch.randn(B, T, 2, generator=g)
    mask = torch.ones(B, T, dtype=torch.bool)
    mask[: B // 4, T // 2 :] = False
    cases = {
        "every mode": lambda fn, x: fn(x, None, args.dt, "vehicle", None, hist),
        "positive mode": lambda fn, x: fn(x[:, 0], gt, args.dt, "vehicle", mask, hist[:, 0]),
    }
    for label, call in cases.items():
        times = {"former": [], "current": []}
        for _ in range(3):
            for fn in (former, current):
                x = modes.clone().requires_grad_(True)
                torch.stack([v for v in call(fn, x)]).sum().backward()
        for _ in range(args.repeats):
            for name, fn in (("former", former), ("current", current)):
                x = modes.clone().requires_grad_(True)
                t0 = time.perf_counter()
                torch.stack([v for v in call(fn, x)]).sum().backward()
                times[name].append(time.perf_counter() - t0)
        shape = f"{B} x {K} x {T}" if label == "every mode" else f"{B} x {T}"
        print(f"{label} ({shape} points, forward + backward, {args.threads} thread(s), {args.repeats} each):")
        for name, tt in times.items():
            print(f"  {name:7s} {summary(tt)}")
        f, c = np.asarray(times["former"]), np.asarray(times["current"])
        print(f"  current / former: median {np.median(c) / np.median(f):.2f}, mean {c.mean() / f.mean():.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
