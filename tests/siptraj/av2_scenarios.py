"""Argoverse 2-like motion-forecasting scenario parquets of known motion, for the ``siptraj import
av2`` and ``siptraj predict --format av2`` tests: the columns of a real AV2 scenario (those of
``../shared/data/av2/motion_forecasting``), curvy paths, several classes, a focal track, the AV."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from siptraj.data.sample import rotate

FINE_S = 0.001
DT_S = 0.1
FRAMES = 110
START_NS = 315_986_559_459_579_000
#: (AV2 object_type, kinprior class, speed m/s) of the tracks after the focal track and the AV, in turn
KINDS = (
    ("vehicle", "vehicle", 10.0),
    ("pedestrian", "pedestrian", 1.4),
    ("cyclist", "cyclist", 5.0),
    ("bus", "large_vehicle", 8.0),
    ("static", "other", 0.0),
)


def path_of(rng, speed_mps: float):
    """(fine times (n,) s, positions (n, 2) m, headings (n,) rad, velocities (n, 2) m/s) of a
    curvy path over the 11 s (heading and speed varying sinusoidally), at 1 ms."""
    t = np.arange(-0.1, FRAMES * DT_S + 0.1, FINE_S)
    head = rng.uniform(-np.pi, np.pi) + rng.uniform(0.3, 0.7) * np.sin(rng.uniform(0.15, 0.4) * t + rng.uniform(0, 6))
    speed = speed_mps * (1 + 0.25 * np.sin(rng.uniform(0.2, 0.5) * t + rng.uniform(0, 6)))
    vel = np.stack([speed * np.cos(head), speed * np.sin(head)], -1)
    xy = np.cumsum(vel * FINE_S, 0)
    return t, xy, head, vel


def at(track, t_s):
    """(n, 2) the true position of ``track`` (a :func:`write_scenario` truth entry) at the times (n,) s."""
    fine, xy = track["t"], track["xy"]
    return np.stack([np.interp(t_s, fine, xy[:, 0]), np.interp(t_s, fine, xy[:, 1])], -1)


def write_scenario(
    path,
    scenario_id: str,
    seed: int,
    city: str = "austin",
    n_others: int = 8,
    noise_m: float = 0.02,
    focal_steps=range(FRAMES),
    focal_id: str | None = None,
    columns: dict | None = None,
    object_type: str | None = None,
) -> dict:
    """Write one scenario parquet at ``path`` and return its truth ``{track_id: {"t", "xy",
    "class", "steps"}}`` (times relative to timestep 0) plus ``"_focal"`` (the focal track's id).

    The focal track (id ``focal_id`` or ``"f<seed>"``, a vehicle, observed at ``focal_steps``) and
    the AV (``"AV"``, all 110 frames) move on curvy paths; ``n_others`` tracks of the classes of
    :data:`KINDS` in turn sit, at frame 49, within 30 m of the focal track; every third of them is
    observed over part of the scenario only (one ends in the history, one starts in the future).
    Positions carry Gaussian noise ``noise_m``. ``columns`` overrides or (value None) drops a
    column; ``object_type`` replaces the last track's type.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    rng = np.random.default_rng(seed)
    fid = focal_id or f"f{seed}"
    centre = rng.uniform(-500, 500, 2)
    truth, rows = {}, []
    specs = [(fid, ("vehicle", "vehicle", 10.0), list(focal_steps)), ("AV", ("vehicle", "vehicle", 9.0), range(FRAMES))]
    for k in range(n_others):
        kind = KINDS[k % len(KINDS)]
        steps = range(FRAMES)
        if k % 3 == 1:
            steps = [range(0, 30), range(60, FRAMES), range(15, 85)][(k // 3) % 3]
        specs.append((f"{1000 * seed + k}", kind, steps))
    for n, (tid, (otype, cls, speed), steps) in enumerate(specs):
        t, xy, head, vel = path_of(rng, speed * rng.uniform(0.8, 1.2))
        at49 = centre + (0 if n == 0 else rng.uniform(-30, 30, 2))
        xy = xy - at({"t": t, "xy": xy}, np.array([4.9]))[0] + at49
        steps = np.array(list(steps), np.int64)
        truth[tid] = {"t": t, "xy": xy, "class": cls, "steps": steps}
        pos = at(truth[tid], steps * DT_S) + rng.normal(0, noise_m, (len(steps), 2))
        h = np.interp(steps * DT_S, t, head)
        v = np.stack([np.interp(steps * DT_S, t, vel[:, 0]), np.interp(steps * DT_S, t, vel[:, 1])], -1)
        category = 3 if tid == fid else (2 if len(steps) == FRAMES else 1)
        otype = object_type if (object_type and n == len(specs) - 1) else otype
        rows += [(tid, otype, category, int(s), *p, hh, *vv) for s, p, hh, vv in zip(steps, pos, h, v)]
    truth["_focal"] = fid
    names = ["track_id", "object_type", "object_category", "timestep", "position_x", "position_y", "heading"]
    names += ["velocity_x", "velocity_y"]
    cols = {name: [r[i] for r in rows] for i, name in enumerate(names)}
    cols["observed"] = [r[3] < 50 for r in rows]
    n_rows = len(rows)
    cols.update(
        scenario_id=[scenario_id] * n_rows,
        start_timestamp=[float(START_NS)] * n_rows,
        end_timestamp=[float(START_NS + 10_900_000_000)] * n_rows,
        num_timestamps=[FRAMES] * n_rows,
        focal_track_id=[fid] * n_rows,
        city=[city] * n_rows,
    )
    for name, value in (columns or {}).items():
        if value is None:
            cols.pop(name, None)
        else:
            cols[name] = [value] * n_rows
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(cols), path)
    return truth


def write_folder(root, n: int = 6, seed: int = 0, **kwargs) -> dict:
    """``n`` scenarios, one folder each (AV2's layout ``<id>/scenario_<id>.parquet``), ids
    ``sc-<seed + i>``, cities in turn; returns ``{scenario_id: truth}``."""
    cities = ("austin", "miami", "pittsburgh", "dearborn", "washington-dc", "palo-alto")
    out = {}
    for i in range(n):
        sid = f"sc-{seed + i:04d}"
        out[sid] = write_scenario(Path(root) / sid / f"scenario_{sid}.parquet", sid, seed + i, cities[i % 6], **kwargs)
    return out


def target_frame(points_m, info):
    """(..., 2) city-frame points -> the sample's target frame (``world_from_target`` of its info)."""
    x, y, yaw = info["world_from_target"]
    return rotate(np.asarray(points_m) - np.array([x, y]), -yaw)
