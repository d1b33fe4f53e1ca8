"""How often ``kinprior.workflows.track_review.raw_jump`` flags real tracks, and how often it finds an
injected identity swap.

Real tracks: the KITTI tracking sequences, the AV2 sensor logs and the AV2 scenario under
``../shared/data`` (vehicles, pedestrians and cyclists), and the Argoverse 1 bundle (vehicles;
``--av1-scenarios`` of them). For each track with at least 4 observations: flagged as is (a false
alarm, or a real tracker fault), then with a swap injected: from the middle observation on, the
track is moved sideways by ``--swap-m`` (two pedestrians walking side by side exchanging ids).
Printed per class: tracks, share flagged as is, share of injected swaps found.

Run: ``.venv/bin/python -m validation.raw_jump_rates [--swap-m 3.2] [--av1-scenarios 500]``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from kinprior.core.limits import resolve_limits
from kinprior.io.detect import read_tracks
from kinprior.workflows.track_review import raw_jump

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def sources(av1_scenarios: int):
    """(name, tracks) of every real source present."""
    kitti = SHARED / "kitti_tracking" / "label_02"
    if kitti.is_dir():
        for f in sorted(kitti.glob("*.txt")):
            yield f"kitti/{f.stem}", read_tracks(f)
    sensor = SHARED / "av2" / "sensor"
    if sensor.is_dir():
        for log in sorted(p for p in sensor.iterdir() if p.is_dir()):
            yield f"av2-sensor/{log.name[:8]}", read_tracks(log)
    for f in sorted((SHARED / "av2" / "motion_forecasting").glob("*/scenario_*.parquet")):
        yield f"av2-scenario/{f.stem[9:17]}", read_tracks(f)
    bundle = SHARED / "argoverse1" / "forecasting_3000.parquet"
    if bundle.exists() and av1_scenarios:
        from kinprior.io.av1 import read_av1

        tracks = read_av1(bundle)
        scen = sorted({t.track_id.split("/")[0] for t in tracks})[:av1_scenarios] if "/" in tracks[0].track_id else None
        yield "argoverse1", [t for t in tracks if scen is None or t.track_id.split("/")[0] in scen]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--swap-m", type=float, default=3.2)
    ap.add_argument("--av1-scenarios", type=int, default=500)
    args = ap.parse_args(argv)
    rows: dict[str, list[int]] = {}
    for name, tracks in sources(args.av1_scenarios):
        for t in tracks:
            obs = ~np.isnan(t.positions_m[:, 0])
            if obs.sum() < 4:
                continue
            amax = resolve_limits(t.object_class).max_total_acceleration_mps2
            size, limit, _ = raw_jump(t.timestamps_s, t.positions_m, obs, amax)
            moved = t.positions_m.copy()
            idx = np.flatnonzero(obs)
            mid = idx[len(idx) // 2]
            d = np.nanmean(np.diff(t.positions_m[obs], axis=0), axis=0)
            n = np.array([-d[1], d[0]]) / (np.linalg.norm(d) + 1e-9) if np.linalg.norm(d) > 1e-6 else np.array([0, 1.0])
            moved[mid:] += args.swap_m * n
            s2, l2, _ = raw_jump(t.timestamps_s, moved, obs, amax)
            r = rows.setdefault(t.object_class, [0, 0, 0])
            r[0] += 1
            r[1] += size > limit
            r[2] += s2 > l2
        print(f"read {name}: {len(tracks)} tracks", flush=True)
    print(f"\n| class | tracks | flagged as is | injected {args.swap_m:g} m swap found |")
    print("|---|---|---|---|")
    for cls, (n, flagged, found) in sorted(rows.items()):
        print(f"| {cls} | {n} | {flagged} ({100 * flagged / n:.2f} %) | {found} ({100 * found / n:.1f} %) |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
