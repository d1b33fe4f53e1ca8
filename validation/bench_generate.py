"""Generation speed of the synthetic benchmark: N samples with W workers, timed in this run.

python -m validation.bench_generate --n 20000 --workers 2
python -m validation.bench_generate --compare-step 60    # the LQR tracker's step, former vs new

``--compare-step K`` generates scenes 0..K-1 in this process twice each, in turn (A, B, B, A, ...):
with the tracker's step as it was (``rollout_bicycle`` on a one-step control sequence, with its
checks and set-up per call) and as it is (``kinprior.dynamics.models.bicycle_step``); it prints the
milliseconds per sample of each (median, mean, p90, max over the scenes), their ratio, and whether
every array of every sample and BEV came out equal to the bit.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time

import numpy as np

from kinprior.dynamics.lqr import LQRPathTracker
from kinprior.dynamics.models import bicycle_step, rollout_bicycle
from siptraj.config import SIPTrajConfig
from siptraj.data.bench.generate import generate_split
from siptraj.data.bench.scene import generate_scene


def former_step(state, accel, steer, dt_s, wheelbase_m):
    """The tracker's step before ``bicycle_step``: a one-step ``rollout_bicycle``."""
    return rollout_bicycle(state, np.stack([accel, steer], -1)[:, None], dt_s, wheelbase_m)[:, -1]


def compare_step(cfg, n_scenes: int) -> None:
    """Scenes generated with either step, in turn, timed per sample; equal to the bit?"""
    for seed in range(4):  # the trackers' LQR design (once per process) outside the timing
        generate_scene(np.random.SeedSequence([1, 0, seed]), cfg.data, 4)
    per = {"former": [], "new": []}
    steps = (("former", former_step), ("new", bicycle_step))
    equal = True
    try:
        for k in range(n_scenes):
            outs = {}
            for name, step in steps if k % 2 == 0 else steps[::-1]:  # either goes first in turn
                LQRPathTracker.step = staticmethod(step)
                t = time.perf_counter()
                samples, bev, _ = generate_scene(np.random.SeedSequence([0, 0, k]), cfg.data, 4)
                per[name].append((time.perf_counter() - t) / max(len(samples), 1))
                outs[name] = (samples, bev)
            (s0, b0), (s1, b1) = outs["former"], outs["new"]
            equal &= np.array_equal(b0, b1) and len(s0) == len(s1)
            equal &= all(np.array_equal(np.asarray(a[key]), np.asarray(b[key])) for a, b in zip(s0, s1) for key in a)
    finally:
        LQRPathTracker.step = staticmethod(bicycle_step)
    for name, t in per.items():
        a = 1e3 * np.asarray(t)
        print(
            f"  {name:6s} ms per sample: median {np.median(a):.1f}, mean {a.mean():.1f}, "
            f"p90 {np.percentile(a, 90):.1f}, max {a.max():.1f}"
        )
    f, n = np.asarray(per["former"]), np.asarray(per["new"])
    print(f"  new / former: median {np.median(n) / np.median(f):.2f}, mean {n.mean() / f.mean():.2f}")
    print(f"  every sample and BEV equal to the bit: {bool(equal)}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--compare-step", type=int, default=0, metavar="K", help="time the tracker's step on K scenes")
    args = ap.parse_args(argv)
    cfg = SIPTrajConfig.preset(args.preset)
    if args.compare_step:
        print(f"{args.compare_step} scenes ({cfg.name} preset), one process, each with either step in turn")
        compare_step(cfg, args.compare_step)
        return
    root = tempfile.mkdtemp()
    try:
        t = time.perf_counter()
        generate_split(root, "train", args.n, cfg.data, seed=0, workers=args.workers, progress=False)
        dt = time.perf_counter() - t
    finally:
        shutil.rmtree(root)
    print(
        f"{args.n} samples ({cfg.name} preset) with {args.workers} workers: {dt:.1f} s "
        f"({args.n / dt:.0f} samples/s), including worker start-up and writing the cache"
    )


if __name__ == "__main__":
    main()
