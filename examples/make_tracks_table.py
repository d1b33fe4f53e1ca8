"""Write a synthetic tracker log: a CSV in a tracker's own format, for docs/own_data.md.

    python examples/make_tracks_table.py --out tracker_log.csv [--duration-s 120] [--seed 0]

A curved two-way street with a cycle lane and sidewalks, watched by a tracker at about 10 Hz
(its clock jitters by up to 15 ms; some detections are missed, sometimes several in a row; the
positions carry 0.15 m of noise): cars, trucks, cyclists and pedestrians come and go. The
columns are the tracker's, not kinprior's, so ``--columns`` maps them::

    object_id, stamp_ms, pos_x, pos_y, category, conf

``stamp_ms`` is Unix time in milliseconds; ``pos_x``, ``pos_y`` are metres in the site's frame;
``category`` is ``Car``, ``Truck``, ``Bicycle`` or ``Pedestrian``; ``conf`` is a detection score
(kinprior ignores columns it does not know).
"""

from __future__ import annotations

import argparse
import csv

import numpy as np

#: category -> (lateral offset from the centreline in m, positive = left of +s; speed m/s; spawns per minute)
LANES = {
    "Car": ((-1.8, 1.8), (9.0, 14.0), 14),
    "Truck": ((-1.8, 1.8), (7.0, 10.0), 3),
    "Bicycle": ((-4.2, 4.2), (3.5, 6.0), 5),
    "Pedestrian": ((-6.5, 6.5), (1.1, 1.6), 8),
}
STREET_M = 220.0
EPOCH_MS = 1_700_000_000_000


def centreline(s_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n,) arc parameter -> (n, 2) the street's centreline, (n, 2) unit tangents (a gentle S bend)."""
    x = s_m
    y = 18.0 * np.sin(s_m / 45.0)
    dy = 18.0 / 45.0 * np.cos(s_m / 45.0)
    t = np.stack([np.ones_like(dy), dy], -1)
    return np.stack([x, y], -1), t / np.linalg.norm(t, axis=-1, keepdims=True)


def one_track(rng, category: str, t_spawn_s: float, clock_s: np.ndarray) -> list[tuple]:
    """The detections (time s, x m, y m) of one road user entering the street at ``t_spawn_s``."""
    offsets, speeds, _ = LANES[category]
    direction = rng.choice([1, -1])
    offset = offsets[0] if direction > 0 else offsets[1]
    v0 = rng.uniform(*speeds)
    # speed varies smoothly (traffic): +-20 % over tens of seconds; s integrated on a 10 ms grid
    phase, period = rng.uniform(0, 2 * np.pi), rng.uniform(15, 40)
    fine = np.arange(t_spawn_s, clock_s[-1] + 0.01, 0.01)
    s_fine = np.cumsum(v0 * (1 + 0.2 * np.sin(2 * np.pi * (fine - t_spawn_s) / period + phase))) * 0.01
    t = clock_s[clock_s >= t_spawn_s]
    s = np.interp(t, fine, s_fine)
    s = s if direction > 0 else STREET_M - s
    inside = (s >= 0) & (s <= STREET_M)
    t, s = t[inside], s[inside]
    c, tangent = centreline(s)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], -1)
    xy = c + normal * (offset + 0.2 * np.sin(0.3 * (t - t_spawn_s)))[:, None]
    # the tracker: misses 8 % of detections, and short occlusions of 0.3-0.8 s now and then
    seen = rng.random(len(t)) > 0.08
    for _ in range(rng.poisson(len(t) / 150)):
        k = rng.integers(len(t))
        seen[k : k + rng.integers(3, 9)] = False
    return [(ti, x, y) for ti, (x, y), ok in zip(t, xy, seen) if ok]


def make_log(duration_s: float, seed: int) -> list[list]:
    """The log's rows, in time order."""
    rng = np.random.default_rng(seed)
    clock = np.arange(0.0, duration_s, 0.1) + rng.uniform(-0.015, 0.015, int(round(duration_s / 0.1)))
    rows, next_id = [], 100
    for category, (_, _, per_minute) in LANES.items():
        n = rng.poisson(per_minute * (duration_s + 30) / 60)
        for t_spawn in rng.uniform(-30.0, duration_s, n):  # some are already on the street at the start
            for ti, x, y in one_track(rng, category, t_spawn, clock):
                ms = EPOCH_MS + int(round(ti * 1000))
                x_m, y_m = x + rng.normal(0, 0.15), y + rng.normal(0, 0.15)
                rows.append([f"obj-{next_id}", ms, f"{x_m:.3f}", f"{y_m:.3f}", category, f"{rng.uniform(0.5, 1):.2f}"])
            next_id += 1
    rows.sort(key=lambda r: (r[1], r[0]))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--duration-s", type=float, default=120.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rows = make_log(args.duration_s, args.seed)
    with open(args.out, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["object_id", "stamp_ms", "pos_x", "pos_y", "category", "conf"])
        w.writerows(rows)
    print(f"{args.out}: {len(rows)} rows, {len({r[0] for r in rows})} tracks over {args.duration_s:g} s")


if __name__ == "__main__":
    main()
