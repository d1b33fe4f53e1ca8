"""Audit speed: trajectories of 60 steps judged per second, on one core.

Compares, in one process on the same batch: the strict check :func:`kinprior.feasibility.audit.is_feasible`
(float32 and float64 arithmetic, on float64 input and on float32 input, the dtype a network
emits), a plain float64 numpy version (the same definitions on the whole ``(N, T)`` batch at
once, each constraint's value then its bound: what one writes first), and the full per-step
report :func:`kinprior.feasibility.audit.audit`.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python -m validation.bench_audit [--n 200000]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from kinprior import kinematics as K
from kinprior.constraints import FEASIBLE_SET, gate_of
from kinprior.core.limits import default_limits
from kinprior.feasibility.audit import audit, is_feasible


def make(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(60) * 0.1
    v = rng.uniform(2, 20, (n, 1))
    th = rng.uniform(-3, 3, (n, 1))
    p = np.stack([v * t * np.cos(th), v * t * np.sin(th)], -1) + rng.uniform(-1e4, 1e4, (n, 1, 2))
    return p + rng.normal(0, 0.002, p.shape)


def plain(p: np.ndarray, dt_s: float, agent_class: str = "vehicle") -> np.ndarray:
    """(N, T, 2) -> (N,) bool: the strict check written plainly, in float64 over the whole batch:
    each constraint's value (the audit's definitions), then its bound."""
    lim = default_limits(agent_class)
    q = p - p[:, :1]
    d = K.differences(q[..., 0], q[..., 1], dt_s, q.shape[1], K.backend_of(q))
    gate = gate_of(d, lim)
    ok = np.ones(q.shape[0], dtype=bool)
    for c in FEASIBLE_SET:
        holds = c.holds(c.value(d), lim)
        ok &= ((~gate | holds) if c.gated else holds).all(axis=-1)
    return ok


def former(p: np.ndarray, dt_s: float, agent_class: str = "vehicle", chunk: int = 2048) -> np.ndarray:
    """The strict check as it was before the end-to-end layout: :func:`plain` on float32 chunks
    of (n, T) rows (for the same-run comparison)."""
    out = np.empty(p.shape[0], dtype=bool)
    for s in range(0, p.shape[0], chunk):
        part = p[s : s + chunk]
        out[s : s + chunk] = plain((part - part[:, :1]).astype(np.float32), dt_s, agent_class)
    return out


def rate(fn, n: int, repeats: int = 3) -> float:
    best = min(_timed(fn) for _ in range(repeats))
    return n / best


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=200_000)
    args = parser.parse_args(argv)
    p = make(args.n)
    p32 = (p - p[:, :1]).astype(np.float32)  # a network's output: float32, in its own frame
    verdict = is_feasible(p, 0.1)
    assert (verdict == is_feasible(p, 0.1, dtype=np.float64)).all()
    assert (verdict == plain(p, 0.1)).all() and (verdict == former(p, 0.1)).all()
    print(f"{args.n} trajectories x 60 steps, {100 * verdict.mean():.1f} % feasible, best of 3")
    base = rate(lambda: plain(p, 0.1), args.n)
    rows = [
        ("strict check, float32, chunked", rate(lambda: is_feasible(p, 0.1), args.n)),
        ("  same, float32 input", rate(lambda: is_feasible(p32, 0.1), args.n)),
        ("strict check, float64, chunked", rate(lambda: is_feasible(p, 0.1, dtype=np.float64), args.n)),
        ("former layout, float32 (n, T) rows", rate(lambda: former(p, 0.1), args.n)),
        ("plain float64 numpy (one pass)", base),
    ]
    m = min(args.n, 20_000)
    rows.append(("full report audit() (20k)", rate(lambda: audit(p[:m], 0.1), m, 1)))
    for name, r in rows:
        print(f"{name:<34} {r:>12,.0f} trajectories/s   ({r / base:.1f}x plain)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
