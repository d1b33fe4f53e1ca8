"""Audit speed: trajectories of 60 steps judged per second, on one core.

Compares, in one process on the same batch: the strict check :func:`kinprior.feasibility.audit.is_feasible`
(float32, cache-sized chunks), the same in float64, a plain float64 numpy version (the same
check on the whole batch at once, no chunks), and the full per-step report
:func:`kinprior.feasibility.audit.audit`.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python -m validation.bench_audit [--n 200000]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from kinprior.feasibility.audit import audit, is_feasible


def make(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(60) * 0.1
    v = rng.uniform(2, 20, (n, 1))
    th = rng.uniform(-3, 3, (n, 1))
    p = np.stack([v * t * np.cos(th), v * t * np.sin(th)], -1) + rng.uniform(-1e4, 1e4, (n, 1, 2))
    return p + rng.normal(0, 0.002, p.shape)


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
    verdict = is_feasible(p, 0.1)
    assert (verdict == is_feasible(p, 0.1, dtype=np.float64)).all()
    print(f"{args.n} trajectories x 60 steps, {100 * verdict.mean():.1f} % feasible, best of 3")
    base = rate(lambda: is_feasible(p, 0.1, dtype=np.float64, chunk=args.n), args.n)
    rows = [
        ("strict check, float32, chunked", rate(lambda: is_feasible(p, 0.1), args.n)),
        ("strict check, float64, chunked", rate(lambda: is_feasible(p, 0.1, dtype=np.float64), args.n)),
        ("plain float64 numpy (one pass)", base),
    ]
    m = min(args.n, 20_000)
    rows.append(("full report audit() (20k)", rate(lambda: audit(p[:m], 0.1), m, 1)))
    for name, r in rows:
        print(f"{name:<34} {r:>12,.0f} trajectories/s   ({r / base:.1f}x plain)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
