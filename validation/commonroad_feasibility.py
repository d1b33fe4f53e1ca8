"""kinprior's audit against CommonRoad's ``trajectory_feasibility`` (kinematic single-track, KS).

CommonRoad reconstructs, for every pair of consecutive states, inputs within the KS input bounds
(steering rate +-0.4 rad/s, acceleration +-11.5 m/s^2, with its speed-dependent acceleration
limit above v_switch) that reach the next position and orientation within 2 cm / 0.03 rad.
CommonRoad gets the states with the centre of gravity as position (its convention; it moves
to the rear axle itself); kinprior's audit sees the rear-axle positions only, with its limits set to the same vehicle
(Ford Escort: wheelbase 2.39 m, |delta| <= 0.91 rad -> |kappa| <= tan(0.91) / 2.39 1/m,
|a_lon| <= 11.5 m/s^2, the friction circle |a| <= 11.5 m/s^2 that CommonRoad checks, v <= 45.8 m/s;
no jerk or yaw-rate limit, which KS does not have).

Cases (3 s at 10 Hz, rear-axle bicycle rollouts by kinprior):
* ``feasible``: accelerations within 50 % of CommonRoad's speed-dependent limit, steering within
  80 % of its range and lateral acceleration within 50 % of the friction circle, steering rate
  <= 0.3 rad/s;
* ``acceleration``: 4 steps at 1.8-2.5 x 11.5 m/s^2 (speeding up, or braking where the car is
  fast enough to brake that hard for all 4 steps);
* ``curvature``: steering ramped at 0.3 rad/s from 80 % to 1.15-1.25 x its limit at 2.5-3.5 m/s
  (slow, so the friction circle mostly holds and curvature alone decides; the state handed to
  CommonRoad has the steering clipped to its range: the wheel cannot turn further).
Violations are chosen clearly beyond CommonRoad's tolerance (2 cm, 0.03 rad per step): within
it CommonRoad accepts what a strict position audit rejects, so near-limit cases measure the
tolerance, not the definitions.

Needs (this script only): ``pip install "commonroad-io<2026" commonroad-drivability-checker``.
Run: ``PYTHONPATH=. python validation/commonroad_feasibility.py [--cases 300]``
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from kinprior.core.limits import AgentLimits
from kinprior.dynamics.models import rollout_bicycle
from kinprior.feasibility.audit import audit

DT, T = 0.1, 30
B_M = 1.50876  # centre of gravity to rear axle (Ford Escort)
WB = 0.88392 + B_M
DELTA_MAX, DDELTA_MAX, A_MAX, V_SWITCH, V_MAX = 0.91, 0.4, 11.5, 4.755, 45.8


def limits() -> AgentLimits:
    inf = math.inf
    return AgentLimits(
        max_speed_mps=V_MAX,
        max_longitudinal_acceleration_mps2=A_MAX,
        max_longitudinal_deceleration_mps2=A_MAX,
        max_lateral_acceleration_mps2=A_MAX,
        max_total_acceleration_mps2=A_MAX,
        max_jerk_mps3=inf,
        max_curvature_1pm=math.tan(DELTA_MAX) / WB,
        max_yaw_rate_radps=inf,
        min_speed_for_curvature_mps=0.6,
        wheelbase_m=WB,
        rear_axle_offset_m=0.0,
    )


def make_case(kind: str, rng: np.random.Generator):
    v = rng.uniform(2.5, 3.5) if kind == "curvature" else rng.uniform(2.0, 15.0)
    a_cmd, d_cmd = np.zeros(T), np.zeros(T)
    start = rng.integers(5, T - 8)
    side = rng.choice([-1, 1])
    if kind == "curvature":  # from 80 % of the range, ramp at 0.3 rad/s to 1.2-1.6 x the range
        delta, target = side * 0.8 * DELTA_MAX, side * rng.uniform(1.15, 1.25) * DELTA_MAX
    else:  # steering within 80 % of the range and lateral acceleration within 50 % of the friction circle
        cap = min(0.8 * DELTA_MAX, math.atan(0.5 * A_MAX * WB / v**2))
        delta, target = rng.uniform(-0.6, 0.6) * cap, rng.uniform(-1.0, 1.0) * cap
    sign = rng.choice([-1.0, 1.0])
    vv = v
    # a violation must last its 4 steps: braking that would stop the car early is turned into
    # speeding up (a one-step impulse shows in 10 Hz positions spread over two steps at half its
    # size, which measures the sampling, not the definitions)
    for k in range(T):
        lim_pos = A_MAX * min(1.0, V_SWITCH / max(vv, 1e-3))
        a = rng.uniform(-0.5 * A_MAX, 0.5 * lim_pos)
        if kind == "acceleration" and start <= k < start + 4:
            if k == start and vv - 4 * DT * 2.5 * A_MAX < 1.0:
                sign = 1.0
            a = sign * rng.uniform(1.8, 2.5) * A_MAX
        a = max(a, -(vv - 1.0) / DT)  # never below 1 m/s
        step = 0.3 * DT
        delta = delta + np.clip(target - delta, -step, step)
        a_cmd[k], d_cmd[k] = a, delta
        vv = vv + a * DT
    state0 = np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi), v])
    states = rollout_bicycle(state0, np.stack([a_cmd, d_cmd], -1), DT, WB)  # (T + 1, 4) x, y, yaw, v
    steer = np.concatenate([[d_cmd[0]], d_cmd])
    return states, np.clip(steer, -DELTA_MAX, DELTA_MAX)


def commonroad_verdict(states: np.ndarray, steer: np.ndarray) -> bool:
    from commonroad.scenario.state import KSState
    from commonroad.scenario.trajectory import Trajectory
    from commonroad_dc.feasibility.feasibility_checker import trajectory_feasibility
    from commonroad_dc.feasibility.vehicle_dynamics import VehicleDynamics, VehicleType

    vd = VehicleDynamics.KS(VehicleType.FORD_ESCORT)
    # CommonRoad's states hold the centre of gravity; its KS reference point is the rear axle, B_M behind
    cg = states[:, :2] + B_M * np.stack([np.cos(states[:, 2]), np.sin(states[:, 2])], -1)
    st = [
        KSState(
            time_step=i,
            position=cg[i].copy(),
            steering_angle=float(steer[i]),
            velocity=float(states[i, 3]),
            orientation=float(states[i, 2]),
        )
        for i in range(len(states))
    ]
    feasible, _ = trajectory_feasibility(Trajectory(0, st), vd, DT)
    return bool(feasible)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    lim = limits()
    kinds = ["feasible", "acceleration", "curvature"]
    counts = {k: [0, 0, 0] for k in kinds}  # cases, agree, commonroad says feasible
    disagreements = []
    for i in range(args.cases):
        kind = kinds[i % 3]
        states, steer = make_case(kind, rng)
        ours = bool(audit(states[:, :2], DT, lim).strictly_feasible)
        theirs = commonroad_verdict(states, steer)
        c = counts[kind]
        c[0] += 1
        c[1] += ours == theirs
        c[2] += theirs
        if ours != theirs:
            disagreements.append((i, kind, ours, theirs))
    total = sum(c[0] for c in counts.values())
    agree = sum(c[1] for c in counts.values())
    for k, (n, a, f) in counts.items():
        print(f"{k:13s} {n:4d} cases: agreement {100 * a / n:5.1f} %, CommonRoad feasible {f}/{n}")
    print(f"all           {total:4d} cases: agreement {100 * agree / total:.1f} %")
    for d in disagreements[:10]:
        print("disagreement (case, kind, kinprior, commonroad):", d)


if __name__ == "__main__":
    main()
