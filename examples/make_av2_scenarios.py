"""Write synthetic Argoverse 2 motion-forecasting scenarios, for docs/own_data.md.

    python examples/make_av2_scenarios.py --out DIR [--n 40] [--seed 0]

AV2's layout and columns: ``DIR/<id>/scenario_<id>.parquet``, one row per track and timestep
(0-109 at 10 Hz), ``observed`` (timestep < 50), ``track_id``, ``object_type``,
``object_category`` (3 the focal track, 2 scored, 1 unscored), ``timestep``, ``position_x``,
``position_y`` (m, city frame), ``heading`` (rad), ``velocity_x``, ``velocity_y`` (m/s),
``scenario_id``, ``start_timestamp``, ``end_timestamp`` (ns), ``num_timestamps``,
``focal_track_id``, ``city``. Each scenario: the focal vehicle and the AV (track ``AV``),
observed at every timestep, and 10-20 others (vehicles, buses, cyclists, pedestrians, parked
cars) on smooth curved paths near the focal track, some entering or leaving the scene; the
positions carry 3 cm of noise. No map: ``siptraj import av2`` does not read one.
"""

from __future__ import annotations

import argparse
import uuid
from pathlib import Path

import numpy as np

FRAMES = 110
DT_S = 0.1
#: object_type -> (speed range m/s, share of the other tracks)
TYPES = {
    "vehicle": ((6.0, 14.0), 0.45),
    "bus": ((5.0, 10.0), 0.05),
    "cyclist": ((3.0, 6.0), 0.1),
    "pedestrian": ((0.8, 1.6), 0.25),
    "static": ((0.0, 0.0), 0.15),
}
MOTION = ("position_x", "position_y", "heading", "velocity_x", "velocity_y")
CITIES = ("austin", "dearborn", "miami", "palo-alto", "pittsburgh", "washington-dc")


def track_path(rng, speed_range: tuple[float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(110, 2) positions m relative to the position at frame 49, (110,) heading rad, (110, 2)
    velocity m/s of a smooth path: the heading and the speed drift sinusoidally."""
    t = np.arange(-490, 601) * 0.01  # 10 ms steps from frame 0 to frame 109, frame 49 at t = 0
    v0 = rng.uniform(*speed_range)
    head = rng.uniform(-np.pi, np.pi) + rng.uniform(0.1, 0.6) * np.sin(rng.uniform(0.1, 0.4) * t + rng.uniform(0, 6))
    speed = v0 * (1 + 0.3 * np.sin(rng.uniform(0.1, 0.3) * t + rng.uniform(0, 6)))
    vel = np.stack([speed * np.cos(head), speed * np.sin(head)], -1)
    xy = np.cumsum(vel, 0) * 0.01
    xy -= xy[490]
    return xy[::10], head[::10], vel[::10]


def scenario_rows(rng, scenario_id: str) -> dict[str, list]:
    """The columns of one scenario (module docstring)."""
    city = CITIES[int(rng.integers(len(CITIES)))]
    centre = rng.uniform(-2000, 2000, 2)
    focal = str(int(rng.integers(100_000, 999_999)))
    names = list(TYPES)
    share = np.array([TYPES[n][1] for n in names])
    specs = [(focal, "vehicle", range(FRAMES), (7.0, 13.0)), ("AV", "vehicle", range(FRAMES), (6.0, 12.0))]
    for k in range(int(rng.integers(10, 21))):
        kind = names[int(rng.choice(len(names), p=share))]
        a = 0 if rng.random() < 0.6 else int(rng.integers(0, FRAMES - 10))
        b = FRAMES if a == 0 and rng.random() < 0.8 else int(rng.integers(a + 10, FRAMES + 1))
        specs.append((str(int(focal) + k + 1), kind, range(a, b), TYPES[kind][0]))
    cols: dict[str, list] = {c: [] for c in ("track_id", "object_type", "object_category", "timestep")}
    cols.update({c: [] for c in MOTION})
    for tid, kind, steps, speeds in specs:
        xy, head, vel = track_path(rng, speeds)
        at49 = centre + (0.0 if tid == focal else rng.uniform([-20, -25], [55, 25]))
        steps = np.array(list(steps))
        pos = xy[steps] + at49 + rng.normal(0, 0.03, (len(steps), 2))
        category = 3 if tid == focal else (2 if len(steps) == FRAMES and kind != "static" else 1)
        for j, s in enumerate(steps):
            cols["track_id"].append(tid)
            cols["object_type"].append(kind)
            cols["object_category"].append(category)
            cols["timestep"].append(int(s))
            for c, v in zip(MOTION, (*pos[j], head[s], *vel[s])):
                cols[c].append(float(v))
    n = len(cols["track_id"])
    start_ns = int(rng.integers(315_966_000, 315_999_000)) * 10**9
    cols["observed"] = [s < 50 for s in cols["timestep"]]
    extra = {"scenario_id": scenario_id, "start_timestamp": float(start_ns), "focal_track_id": focal, "city": city}
    extra.update(end_timestamp=float(start_ns + (FRAMES - 1) * 10**8), num_timestamps=FRAMES)
    cols.update({k: [v] * n for k, v in extra.items()})
    return cols


def main() -> None:
    """Write ``--n`` scenarios under ``--out``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    rows = 0
    for _ in range(args.n):
        sid = str(uuid.UUID(bytes=rng.bytes(16), version=4))
        cols = scenario_rows(rng, sid)
        path = Path(args.out) / sid / f"scenario_{sid}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(cols), path)
        rows += len(cols["track_id"])
    print(f"{args.out}: {args.n} scenarios, {rows} rows")


if __name__ == "__main__":
    main()
