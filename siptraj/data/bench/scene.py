"""One synthetic scene: layout, agents driven by kinprior's bicycle + LQR tracker, noisy gappy
tracks smoothed by kinprior, a sensor-like BEV around the ego, and target-centric samples.

Simulation runs at 10 Hz (``SIM_DT_S``); samples are taken every ``round(dt / SIM_DT_S)``
steps. Vehicles follow route centre lines with the LQR tracker saturated at the class's
*comfort* limits (so motion looks like driving), speeds from a curvature profile (lateral
acceleration <= 2.5 m/s^2, braking into curves at <= 2 m/s^2) and a car-following rule; every
target's ground truth is then audited against the *hard* limits and must pass.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kinprior.core.limits import comfort_limits, default_limits
from kinprior.core.tracks import Track
from kinprior.dynamics.lqr import LQRPathTracker
from kinprior.feasibility.audit import audit
from kinprior.smoothing import smooth_tracks
from siptraj.config import DataConfig
from siptraj.data.bench.bev import SIZES, render_bev
from siptraj.data.bench.roads import Layout, make_layout, path_curvature
from siptraj.data.bev_grid import bev_from_frame
from siptraj.data.sample import SceneAgents, se2, target_centric_sample

SIM_DT_S = 0.1
WARMUP_STEPS = 10
NOISE_M = {"vehicle": 0.10, "cyclist": 0.10, "pedestrian": 0.08}
MISS_PROB = 0.05

_TRACKERS: dict[str, LQRPathTracker] = {}


class GenerationError(RuntimeError):
    """A generated ground truth failed kinprior's audit (a bug in the generator, never silenced)."""


@dataclass
class SceneTruth:
    """The simulated ground truth of one scene: its layout and every agent's states over time."""

    layout: Layout
    classes: list[str]
    centre_m: np.ndarray  # (A, S, 2) box centres at sim rate (S = warm-up + history + future)
    yaw_rad: np.ndarray  # (A, S)
    turn: list[str]  # route turn per agent ("-" for pedestrians)
    ego: int = 0
    extra: dict = field(default_factory=dict)


def _tracker(cls: str) -> LQRPathTracker:
    if cls not in _TRACKERS:
        _TRACKERS[cls] = LQRPathTracker(comfort_limits(cls), dt_s=SIM_DT_S)
    return _TRACKERS[cls]


def _speed_profile(route_pts: np.ndarray, v_des: float, a_lat: float = 2.5, decel: float = 2.0) -> np.ndarray:
    k = path_curvature(route_pts)
    v = np.minimum(v_des, np.sqrt(a_lat / np.maximum(k, 1e-6)))
    for i in range(len(v) - 2, -1, -1):  # brake into curves in time
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * decel * 0.5))
    return v


def simulate(rng: np.random.Generator, n_steps: int, kind: str | None = None) -> SceneTruth:
    """Simulate ``n_steps`` of a random scene: vehicles on routes tracked by the LQR tracker,
    cyclists and pedestrians."""
    layout = make_layout(rng, kind)
    n_veh = int(rng.integers(4, 13))
    spawn: list[tuple[int, float, float]] = []  # (route, s0 index, v_des)
    for _ in range(n_veh * 3):
        if len(spawn) >= n_veh:
            break
        r = int(rng.integers(len(layout.routes)))
        route = layout.routes[r]
        s0 = int(rng.integers(40, 200 + 40 * (len(spawn) == 0)))  # index (0.5 m), mostly before the junction
        if len(spawn) == 0:
            s0 = int(rng.integers(120, 200))  # the ego approaches the junction
        key = (route.entry_arm, route.lane)
        clash = False
        for r2, s2, _ in spawn:
            o = layout.routes[r2]
            if (o.entry_arm, o.lane) == key and abs(s2 - s0) < 30:  # 15 m spacing on a shared lane
                clash = True
        if clash:
            continue
        spawn.append((r, s0, float(rng.uniform(6.0, 15.0))))
    # car following: a follower on the same inbound lane does not cruise faster than its leader
    for a, (ra, sa, va) in enumerate(spawn):
        la = layout.routes[ra]
        for rb, sb, vb in spawn:
            lb = layout.routes[rb]
            if (la.entry_arm, la.lane) == (lb.entry_arm, lb.lane) and sb > sa:
                va = min(va, vb)
        spawn[a] = (ra, sa, va)

    classes, centres, yaws, turns = [], [], [], []
    groups: dict[str, list] = {"vehicle": [], "cyclist": []}
    for r, s0, v_des in spawn:
        groups["vehicle"].append((layout.routes[r].points_m[s0:], v_des, layout.routes[r].turn))
    for _ in range(int(rng.integers(0, 3))):
        route = layout.routes[int(rng.integers(len(layout.routes)))]
        pts = route.points_m
        d = np.diff(pts, axis=0, append=pts[-1:] + (pts[-1:] - pts[-2:-1]))
        nrm = np.stack([d[:, 1], -d[:, 0]], -1) / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        off = pts + nrm * (0.5 * layout.lane_width_m - 0.6) if route.lane == layout.n_lanes - 1 else pts
        s0 = int(rng.integers(60, 220))
        groups["cyclist"].append((off[s0:], float(rng.uniform(3.0, 6.0)), route.turn))
    for cls, items in groups.items():
        if not items:
            continue
        lim = default_limits(cls)
        M = min(len(p) for p, _, _ in items)
        paths = np.stack([p[:M] for p, _, _ in items])
        vref = np.stack([_speed_profile(p[:M], v) for p, v, _ in items])
        head0 = np.arctan2(paths[:, 1, 1] - paths[:, 0, 1], paths[:, 1, 0] - paths[:, 0, 0])
        state0 = np.stack([paths[:, 0, 0], paths[:, 0, 1], head0, vref[:, 0]], -1)
        res = _tracker(cls).track(paths, vref, state0, n_steps - 1, spacing_m=0.5)
        st = res.states  # (n, S, 4) rear axle
        c = st[..., :2] + lim.rear_axle_offset_m * np.stack([np.cos(st[..., 2]), np.sin(st[..., 2])], -1)
        for i in range(len(items)):
            classes.append(cls)
            centres.append(c[i])
            yaws.append(st[i, :, 2])
            turns.append(items[i][2])
    for _ in range(int(rng.integers(0, 4))):  # pedestrians on the sidewalk, walking straight
        arm = int(rng.integers(len(layout.arm_angles_rad)))
        phi = layout.arm_angles_rad[arm]
        u = np.array([np.cos(phi), np.sin(phi)])
        side = rng.choice([-1, 1]) * (layout.n_lanes * layout.lane_width_m + 2.0)
        p0 = u * rng.uniform(layout.junction_radius_m + 2, 60) + np.array([-u[1], u[0]]) * side
        direction = rng.choice([-1, 1])
        v = rng.uniform(0.9, 1.6)
        t = np.arange(n_steps) * SIM_DT_S
        classes.append("pedestrian")
        centres.append(p0 + direction * u * v * t[:, None])
        yaws.append(np.full(n_steps, phi if direction > 0 else phi + np.pi))
        turns.append("-")
    return SceneTruth(layout, classes, np.stack(centres), np.stack(yaws), turns)


def observe(truth: SceneTruth, rng: np.random.Generator, cfg: DataConfig) -> SceneAgents:
    """Noisy, gappy history observations smoothed by kinprior; clean futures (annotation-like)."""
    f = int(round(cfg.dt_s / SIM_DT_S))
    T_h, T_f = cfg.history_steps, cfg.future_steps
    now = WARMUP_STEPS + (T_h - 1) * f
    idx_h = now - f * np.arange(T_h - 1, -1, -1)
    idx_f = now + f * np.arange(1, T_f + 1)
    A = len(truth.classes)
    tracks, observed = [], np.zeros((A, T_h), bool)
    for a, cls in enumerate(truth.classes):
        obs = truth.centre_m[a, idx_h] + rng.normal(0.0, NOISE_M[cls], (T_h, 2))
        keep = rng.random(T_h) > MISS_PROB
        keep[-1] |= a == truth.ego
        keep[:2] |= ~keep.any()
        obs[~keep] = np.nan
        observed[a] = keep
        yaw = truth.yaw_rad[a, idx_h] + rng.normal(0.0, 0.02, T_h)
        tracks.append(
            Track(str(a), idx_h * SIM_DT_S, obs, cls, yaw_rad=yaw, length_m=SIZES[cls][0], width_m=SIZES[cls][1])
        )
    sm = smooth_tracks(tracks)
    return SceneAgents(
        position_m=np.stack([s.position_m for s in sm]),
        velocity_mps=np.stack([s.velocity_mps for s in sm]),
        acceleration_mps2=np.stack([s.acceleration_mps2 for s in sm]),
        heading_rad=np.stack([s.heading_rad for s in sm]),
        valid=observed,
        length_m=np.array([SIZES[c][0] for c in truth.classes]),
        width_m=np.array([SIZES[c][1] for c in truth.classes]),
        agent_class=list(truth.classes),
        ego_index=truth.ego,
        future_m=truth.centre_m[:, idx_f],
        future_valid=np.ones((A, T_f), bool),
    )


def generate_scene(
    seed_seq: np.random.SeedSequence, cfg: DataConfig, targets_per_scene: int, kind: str | None = None
) -> tuple[list[dict], np.ndarray, list[dict]]:
    """Samples of one scene: (samples without their BEV, the scene's BEV (C, H, W) float32, per-sample info)."""
    rng = np.random.default_rng(seed_seq)
    f = int(round(cfg.dt_s / SIM_DT_S))
    n_steps = WARMUP_STEPS + (cfg.history_steps - 1 + cfg.future_steps) * f + 1
    truth = simulate(rng, n_steps, kind)
    agents = observe(truth, rng, cfg)
    now = WARMUP_STEPS + (cfg.history_steps - 1) * f
    ego_pose = se2(*truth.centre_m[truth.ego, now], truth.yaw_rad[truth.ego, now])
    bev_from_world = bev_from_frame(cfg, ego_pose)
    past = [now - int(round(s / SIM_DT_S)) for s in (0.0, 0.5, 1.0)]
    bev = render_bev(truth, cfg, ego_pose, past, rng)
    hx, hy = cfg.bev_half_extent_m
    local = (np.linalg.inv(ego_pose) @ np.c_[truth.centre_m[:, now], np.ones(len(truth.classes))].T)[:2].T
    inside = (np.abs(local[:, 0]) < 0.8 * hx) & (np.abs(local[:, 1]) < 0.8 * hy)
    cand = [
        a
        for a in range(len(truth.classes))
        if inside[a] and agents.valid[a, -1] and agents.valid[a].sum() >= 3 and truth.classes[a] != "pedestrian"
    ]
    rng.shuffle(cand)
    samples, info = [], []
    for a in sorted(cand[:targets_per_scene]):
        s = target_centric_sample(agents, a, cfg.dt_s, cfg.max_agents, bev, bev_from_world)
        cls = truth.classes[a]
        hist = truth.centre_m[a, now - f * np.arange(2, -1, -1)]
        rep = audit(truth.centre_m[a, now + f * np.arange(1, cfg.future_steps + 1)], cfg.dt_s, cls, history_m=hist)
        if not bool(rep.strictly_feasible):
            raise GenerationError(
                f"scene {seed_seq.entropy}/{seed_seq.spawn_key}: ground truth of agent {a} ({cls}) "
                f"fails the audit: {rep.summary() if hasattr(rep, 'summary') else rep}"
            )
        s.pop("bev")
        samples.append(s)
        info.append({"agent_class": cls, "scenario": f"{truth.layout.kind}/{truth.turn[a]}", "is_ego": a == truth.ego})
    return samples, bev, info
