"""Calibrating the "after the state" verdict on real motion: Argoverse 1's AGENT tracks.

A prediction starts from the state the model was given (the smoothed position, velocity and
acceleration at the last observed frame). Judging it *after that state* means auditing it after
the three points whose differences are that velocity and acceleration
(:func:`kinprior.kinematics.state_prefix`). This script measures what the verdict says of real
futures that are feasible by any reasonable standard, and of the same futures with faults:

* each scenario's AGENT track, all 50 frames (history and future together), smoothed by kinprior
  on the frame clock (frame k at k x 0.1 s, the clock the predictions live on) with
  :data:`kinprior.smoothing.presets.AV1_NOISE`; the state at frame 19 and the smoothed future (frames
  20-49), judged after that state: strictly, and with the tolerance policy under test;
* faults injected into that smoothed future at its first point (the junction) and at 1 s and 2 s
  (:func:`fault`): a 3 m jump sideways, a brake at 15 m/s^2 from the speed there until standstill
  (above 6 m/s: a stop from below that, over less than 0.4 s, lies within the 5 cm tolerance of a
  feasible stop at 11.5 m/s^2, so no position tolerance can tell them apart), a 15 m/s^2 lateral
  kick for 1 s on the constant-velocity continuation, a 90 degree kink (above 5 m/s), a reversal
  (above 2 m/s). The brake and the kick replace the motion from that point, so the trajectory
  really brakes (turns) at 15 m/s^2 whatever the vehicle was doing (adding 15 m/s^2 to a vehicle
  that was accelerating at 4 m/s^2 gives a feasible 11 m/s^2);
* for contrast, the raw future after the same state, and the Argoverse constant velocity (mean
  velocity of the raw history, from the last raw position) after it.

Scenarios are split by number: even (calibration) and odd (held out); the policy is chosen on the
first and reported on both. Run (about a minute; exits 0 when the data is absent)::

    .venv/bin/python -m validation.after_state_verdict [--position-tolerance-m 0.05]
        [--curvature-gate-mps 1.5] [--scenarios 3000]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from kinprior.feasibility.audit import QUANTITIES, audit
from kinprior.feasibility.tolerance import AFTER_STATE, TolerancePolicy
from kinprior.kinematics import state_prefix
from validation.feasibility_real import inject

AV1 = Path(__file__).resolve().parents[2] / "shared" / "data" / "argoverse1" / "forecasting_3000.parquet"
DT = 0.1
HIST = 20
#: fault -> the speed (m/s) above which it is injected (a brake, kink or reversal needs motion)
FAULTS = {"teleport": 0.0, "hard_brake": 6.0, "lateral": 0.0, "kink": 5.0, "reversal": 2.0}
AT_STEPS = (0, 10, 20)


def smoothed_agents(scenarios) -> dict[str, np.ndarray]:
    """Per scenario with the AGENT in all 50 frames: the frame-clock smoothing of its whole track.

    Returns arrays: ``number`` (S,), ``state`` (S, 3, 2) the prefix implied by the smoothed state at
    frame 19, ``smoothed_future`` / ``raw_future`` (S, 30, 2), ``raw_history`` (S, 20, 2),
    ``speed`` (S,) the smoothed speed at frame 19 (city frame, metres).
    """
    from kinprior.core.tracks import Track
    from kinprior.smoothing import smooth_tracks
    from kinprior.smoothing.presets import AV1_NOISE

    tracks, keep = [], []
    for i, sc in enumerate(scenarios):
        p = sc.positions_m[sc.agent_index]
        if np.isnan(p).any():
            continue
        tracks.append(Track(f"{i}", np.arange(p.shape[0]) * DT, p, "vehicle"))
        keep.append(i)
    sm = smooth_tracks(tracks, noise=AV1_NOISE)
    state = np.stack(
        [state_prefix(s.position_m[HIST - 1], s.velocity_mps[HIST - 1], s.acceleration_mps2[HIST - 1], DT) for s in sm]
    )
    return {
        "number": np.array(keep),
        "state": state,
        "smoothed_future": np.stack([s.position_m[HIST:] for s in sm]),
        "raw_future": np.stack([t.positions_m[HIST:] for t in tracks]),
        "raw_history": np.stack([t.positions_m[:HIST] for t in tracks]),
        "speed": np.array([s.speed_mps[HIST - 1] for s in sm]),
    }


def fault(p: np.ndarray, kind: str, at: int, prefix: np.ndarray) -> np.ndarray:
    """(T, 2) future -> (T, 2) with the fault from point ``at`` on (see the module docstring);
    ``prefix`` (3, 2): the state's points, which give the velocity at the junction."""
    q = p.copy()
    full = np.concatenate([prefix, p])
    j = at + 3  # index of point ``at`` in ``full``
    v = (full[j - 1] - full[j - 2]) / DT  # the velocity arriving at point at - 1
    s = float(np.linalg.norm(v))
    u = v / s if s > 1e-6 else np.array([1.0, 0.0])
    n = np.array([-u[1], u[0]])
    if kind in ("teleport", "kink", "reversal"):
        return inject(p, kind, DT, at=at)
    k = np.arange(1, p.shape[0] - at + 1) * DT  # time from point at - 1
    start = full[j - 1]
    if kind == "hard_brake":
        t_stop = s / 15.0
        tk = np.minimum(k, t_stop)
        travel = s * tk - 0.5 * 15.0 * tk**2
        q[at:] = start + travel[:, None] * u
    elif kind == "lateral":
        push = 0.5 * 15.0 * np.minimum(k, 1.0) ** 2 + 15.0 * np.minimum(k, 1.0) * np.maximum(k - 1.0, 0.0)
        q[at:] = start + (s * k)[:, None] * u + push[:, None] * n
    else:
        raise ValueError(f"fault: unknown kind {kind!r}")
    return q


def verdict(traj: np.ndarray, prefix: np.ndarray, policy: TolerancePolicy) -> tuple[np.ndarray, np.ndarray, dict]:
    """(S, T, 2), (S, 3, 2) -> strictly infeasible (S,), infeasible under the policy (S,), and
    per quantity the count of strict violations."""
    rep = audit(traj, DT, "vehicle", history_m=prefix, tolerance=policy)
    by_q = {q: int((rep.violated(q) & ~rep.feasible).sum()) for q in QUANTITIES}
    return ~rep.strictly_feasible, ~rep.feasible, by_q


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--position-tolerance-m", type=float, default=AFTER_STATE.position_tolerance_m)
    ap.add_argument("--curvature-gate-mps", type=float, default=AFTER_STATE.gate_speed_mps)
    ap.add_argument("--scenarios", type=int, default=3000)
    args = ap.parse_args(argv)
    if not AV1.exists():
        print(f"{AV1} not found")
        return 0
    from kinprior.io.av1 import read_av1_scenarios

    t0 = time.perf_counter()
    data = smoothed_agents(read_av1_scenarios(AV1)[: args.scenarios])
    policy = TolerancePolicy("position", args.position_tolerance_m, args.curvature_gate_mps)
    print(
        f"{len(data['number'])} AGENT tracks present in all 50 frames; policy: {policy.position_tolerance_m} m, "
        f"curvature gate {policy.gate_speed_mps} m/s ({time.perf_counter() - t0:.0f} s)",
        flush=True,
    )
    h = data["raw_history"]
    cv = h[:, -1:] + np.arange(1, 31)[None, :, None] * ((h[:, -1] - h[:, 0]) / (HIST - 1))[:, None]
    for half, name in ((0, "calibration (even)"), (1, "held out (odd)")):
        sel = data["number"] % 2 == half
        n = int(sel.sum())
        pre = data["state"][sel]
        print(f"\n{name}: {n} tracks")
        for label, traj in (
            ("smoothed future", data["smoothed_future"][sel]),
            ("raw future", data["raw_future"][sel]),
            ("Argoverse constant velocity", cv[sel]),
        ):
            strict, tol, by_q = verdict(traj, pre, policy)
            print(
                f"  {label:<28} strict {100 * strict.mean():6.2f} %  policy {100 * tol.mean():6.2f} %  "
                f"(violated by the flagged: {', '.join(f'{q} {c}' for q, c in by_q.items() if c)})",
                flush=True,
            )
            if label == "smoothed future" and tol.any():
                # what the flagged real futures are: the raw track's largest frame-to-frame speed and
                # the smoothed future's largest acceleration (a tracker's jump shows in both)
                raw = np.concatenate([data["raw_history"][sel][tol][:, -1:], data["raw_future"][sel][tol]], 1)
                v_raw = np.linalg.norm(np.diff(raw, axis=1), axis=-1).max(-1) / DT
                a_s = audit(traj[tol], DT, "vehicle", history_m=pre[tol]).values["total_acceleration"].max(-1)
                print(
                    f"    the {int(tol.sum())} flagged: largest raw frame-to-frame speed median "
                    f"{np.median(v_raw):.1f} m/s "
                    f"(max {v_raw.max():.1f}); largest smoothed |a| median {np.median(a_s):.1f} m/s^2; "
                    f"{int((a_s > 11.5).sum())} above the vehicle limit 11.5 m/s^2"
                )
        fut = data["smoothed_future"][sel]
        full = np.concatenate([pre, fut], 1)
        total_found = total = 0
        for kind, min_speed in FAULTS.items():
            cells = []
            for at in AT_STEPS:
                speed = np.linalg.norm(full[:, at + 2] - full[:, at + 1], axis=-1) / DT
                keep = speed > min_speed
                Q = np.stack([fault(p, kind, at, h) for p, h in zip(fut[keep], pre[keep])])
                _, tol, _ = verdict(Q, pre[keep], policy)
                cells.append(f"at {at}: {int(tol.sum())}/{int(keep.sum())}")
                total_found += int(tol.sum())
                total += int(keep.sum())
            print(f"  fault {kind:<11} found " + ", ".join(cells), flush=True)
        print(f"  all faults found {total_found}/{total} = {100 * total_found / max(total, 1):.2f} %")
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
