"""Fit kinprior's smoother noise to Argoverse 1 tracks by maximum likelihood (the AV1_NOISE defaults).

    .venv/bin/python validation/av1_noise.py [--n 600]

Reads ``../shared/data/argoverse1/forecasting_3000.parquet``, takes the observed 2 s (frames 0-19)
of the AGENT of ``n`` scenarios (every 5th) and of the OTHERS tracks present in all 20 of those
frames, and prints the fitted ``sigma_position_m`` and ``sigma_jerk_mps3`` per group (the
real, jittering frame times are used).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from kinprior.core.tracks import Track
from kinprior.io.av1 import AV1_HISTORY_FRAMES, read_av1_scenarios
from kinprior.smoothing.fitting import fit_noise

SRC = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "argoverse1" / "forecasting_3000.parquet"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=600)
    ap.add_argument("--src", default=str(SRC))
    args = ap.parse_args()
    scenarios = read_av1_scenarios(args.src)[::5][: args.n]
    F = AV1_HISTORY_FRAMES
    groups = {"AGENT": [], "OTHERS": []}
    for sc in scenarios:
        for a, kind in enumerate(sc.object_types):
            if kind in groups and sc.present[a, :F].all():
                groups[kind].append(Track(f"{sc.scenario_id}/{a}", sc.frame_times_s[:F], sc.positions_m[a, :F]))
    for kind, tracks in groups.items():
        nz = fit_noise(tracks[:1500])
        print(
            f"{kind}: {len(tracks[:1500])} tracks of {F} frames: sigma_position_m = {nz.sigma_position_m:.3f}, "
            f"sigma_jerk_mps3 = {nz.sigma_jerk_mps3:.3f}"
        )


if __name__ == "__main__":
    main()
