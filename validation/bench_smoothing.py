"""Benchmark: batched smoother vs the filterpy reference, side by side in one process.

Both paths take the same Track objects and return SmoothedTrack objects (derived quantities
included), so the ratio is end to end. Also reports the agreement of the two.

Run: ``.venv/bin/python -m validation.bench_smoothing [--tracks 300 --steps 50 --repeats 5]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from kinprior.core.tracks import Track
from kinprior.smoothing import smooth_tracks


def make_tracks(n_tracks: int, n_steps: int, seed: int = 0) -> list[Track]:
    rng = np.random.default_rng(seed)
    tracks = []
    for i in range(n_tracks):
        t = np.cumsum(rng.uniform(0.08, 0.12, n_steps))
        heading, speed = rng.uniform(-np.pi, np.pi), rng.uniform(0, 20)
        s = speed * t + 0.5 * rng.normal() * t**2
        p = (
            s[:, None] * [np.cos(heading), np.sin(heading)]
            + rng.uniform(-1e5, 1e5, 2)
            + rng.normal(0, 0.1, (n_steps, 2))
        )
        missed = rng.random(n_steps) < 0.05
        missed[0] = False
        p[missed] = np.nan
        tracks.append(Track(str(i), t, p, "vehicle"))
    return tracks


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tracks", type=int, default=300)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=5, help="best of this many runs for each path")
    args = parser.parse_args(argv)
    tracks = make_tracks(args.tracks, args.steps)
    # a quarter of the tracks parked (the stationary model's branch is exercised too)
    rng = np.random.default_rng(1)
    for i in range(0, len(tracks), 4):
        tr = tracks[i]
        p = np.where(np.isnan(tr.positions_m), np.nan, tr.positions_m[0] + rng.normal(0, 0.1, tr.positions_m.shape))
        tracks[i] = Track(tr.track_id, tr.timestamps_s, p, "vehicle")
    smooth_tracks(tracks[:5], method="filterpy")  # imports and warm-up
    smooth_tracks(tracks[:5])
    print(f"{args.tracks} tracks x {args.steps} steps, best of {args.repeats}")
    for label, stationary in (("default (CA + stationary model)", True), ("CA only (detect_stationary=False)", False)):
        times = {"filterpy": [], "batched": []}
        for _ in range(args.repeats):
            for method in ("filterpy", "batched"):
                t0 = time.perf_counter()
                result = smooth_tracks(tracks, method=method, detect_stationary=stationary)
                times[method].append(time.perf_counter() - t0)
                if method == "filterpy":
                    ref = result
                else:
                    fast = result
        worst_state = max(
            max(
                np.abs(getattr(a, f) - getattr(b, f)).max() for f in ("position_m", "velocity_mps", "acceleration_mps2")
            )
            for a, b in zip(ref, fast)
        )
        same_flags = all(a.flags == b.flags for a, b in zip(ref, fast))
        n_stat = sum("stationary" in st.flags for st in fast)
        tf, tb = min(times["filterpy"]), min(times["batched"])
        print(f"\n{label}: {n_stat} tracks stationary, flags identical: {same_flags}")
        print(f"filterpy (reference): {tf * 1e3:9.1f} ms")
        print(f"batched  (numpy):     {tb * 1e3:9.1f} ms")
        print(f"speed-up:             {tf / tb:9.1f} x")
        print(f"max |state difference| (position, velocity, acceleration): {worst_state:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
