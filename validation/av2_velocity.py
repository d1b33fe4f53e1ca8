"""Smoothed velocity vs the velocity Argo's tracker reports, on the real AV2 scenario.

The AV2 motion-forecasting scenario carries positions *and* velocities from Argo's tracker. We
smooth the positions only and compare. For scale, the same comparison is made for plain central
differences of Argo's positions (``np.gradient``), i.e. how consistent Argo's velocity is with its
own positions.

Run: ``.venv/bin/python -m validation.av2_velocity [--scenario PATH]`` (default: ../shared/data).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from kinprior.io import read_av2_scenario
from kinprior.smoothing import smooth_tracks

DEFAULT = Path(__file__).resolve().parents[2] / "shared" / "data" / "av2" / "motion_forecasting"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", type=Path, default=None)
    parser.add_argument("--min-observations", type=int, default=10)
    args = parser.parse_args(argv)
    path = args.scenario or next(DEFAULT.glob("*/scenario_*.parquet"), None)
    if path is None or not Path(path).exists():
        print(f"no AV2 scenario found (looked in {DEFAULT}); pass --scenario")
        return 0
    tracks = read_av2_scenario(path)
    smoothed = smooth_tracks(tracks)
    print(f"scenario {Path(path).name}: {len(tracks)} tracks")
    print(
        f"{'class':<12} {'tracks':>6} {'rows':>6} | {'smoothed - Argo |dv| (m/s)':^30} | "
        f"{'central diff - Argo |dv|':^26}"
    )
    print(f"{'':<12} {'':>6} {'':>6} | {'median':>8} {'p90':>8} {'rmse':>8}   | {'median':>8} {'p90':>8} {'rmse':>6}")
    for cls in ("vehicle", "large_vehicle", "cyclist", "pedestrian", "other"):
        pairs = [
            (s, t)
            for s, t in zip(smoothed, tracks)
            if t.object_class == cls and t.num_observed >= args.min_observations
        ]
        if not pairs:
            continue
        ds, dd = [], []
        for s, t in pairs:
            rep = t.extras["reported_velocity_mps"]
            ds.append(np.linalg.norm(s.velocity_mps - rep, axis=1))
            dd.append(np.linalg.norm(np.gradient(t.positions_m, t.timestamps_s, axis=0) - rep, axis=1))
        ds, dd = np.concatenate(ds), np.concatenate(dd)
        print(
            f"{cls:<12} {len(pairs):>6} {ds.size:>6} | {np.median(ds):8.3f} {np.percentile(ds, 90):8.3f} "
            f"{np.sqrt(np.mean(ds**2)):8.3f}   | {np.median(dd):8.3f} {np.percentile(dd, 90):8.3f} "
            f"{np.sqrt(np.mean(dd**2)):6.3f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
