"""False positives on real vehicle motion and detection of injected faults.

Real ground-truth vehicle tracks (AV2 sensor logs, KITTI 0000-0010 and the ego vehicles) are
smoothed (kinprior's CA smoother, class defaults), cut into 6 s windows (60 steps at 10 Hz,
stride 3 s, no gaps), and audited with the default hard limits: strictly, and with the
``MEASURED`` position tolerance (2 cm). Then each window gets each fault injected and is audited
again (``MEASURED``); a fault counts as found by the right quantity when that quantity is among
the violated ones.

Faults: ``teleport`` (3 m sideways from the middle on), ``hard_brake`` (15 m/s^2 along the
heading for 1 s), ``kink`` (the second half turned by 90 degrees at the middle; windows above
5 m/s at the middle), ``lateral`` (15 m/s^2 to the left for 1 s), ``reversal`` (the second half
retraced backwards; windows above 2 m/s at the middle: from standstill a car may reverse).

Run: ``.venv/bin/python -m validation.feasibility_real``
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from kinprior.feasibility.audit import audit
from kinprior.feasibility.tolerance import MEASURED
from kinprior.io import read_av2_sensor_log, read_kitti_tracking
from kinprior.smoothing import smooth_tracks

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
WINDOW, STRIDE, DT = 60, 30, 0.1
EXPECTED = {
    "teleport": ("total_acceleration", "lateral_acceleration", "speed"),
    "hard_brake": ("longitudinal_acceleration", "total_acceleration"),
    "kink": ("lateral_acceleration", "total_acceleration", "curvature", "yaw_rate"),
    "lateral": ("lateral_acceleration", "total_acceleration"),
    "reversal": ("longitudinal_acceleration", "total_acceleration"),
}


def vehicle_tracks():
    tracks = []
    for log in sorted((SHARED / "av2" / "sensor").iterdir()):
        tracks += read_av2_sensor_log(log)
    for f in sorted((SHARED / "kitti_tracking" / "label_02").glob("*.txt")):
        tracks += [t for t in read_kitti_tracking(f)]
    return [t for t in tracks if t.object_class in ("vehicle", "large_vehicle")]


def windows(smoothed):
    out = []
    for st in smoothed:
        t = st.timestamps_s
        ok = np.abs(np.diff(t) - DT) < 0.01 * DT
        start = 0
        while start + WINDOW <= t.size:
            if ok[start : start + WINDOW - 1].all():
                # the speed at the middle, where the faults are injected
                out.append(
                    (st.object_class, st.position_m[start : start + WINDOW].copy(), st.speed_mps[start + WINDOW // 2])
                )
            start += STRIDE
    return out


def inject(p: np.ndarray, fault: str, dt: float = DT, at: int | None = None) -> np.ndarray:
    """(T, 2) -> (T, 2) with the fault injected at point ``at`` (default: the middle), along the
    direction of travel there (or +x for a vehicle standing still, which has none: a
    direction-free injection would add nothing). Shared with ``validation.feasibility_heldout``
    and ``validation.after_state_verdict``."""
    T = p.shape[0]
    q = p.copy()
    mid = T // 2 if at is None else int(at)
    d = p[min(mid + 1, T - 1)] - p[max(mid - 1, 0)]
    # a standing vehicle (the smoother holds it exactly still) has no heading: take +x
    u = d / np.linalg.norm(d) if np.linalg.norm(d) > 1e-6 else np.array([1.0, 0.0])
    n = np.array([-u[1], u[0]])
    tau = np.clip((np.arange(T) - mid) * dt, 0.0, None)
    one = np.minimum(tau, 1.0)
    ramp = 0.5 * one**2 + one * (tau - one)
    if fault == "teleport":
        q[mid:] += 3.0 * n
    elif fault == "hard_brake":
        q -= 15.0 * ramp[:, None] * u
    elif fault == "lateral":
        q += 15.0 * ramp[:, None] * n
    elif fault == "kink":
        R = np.array([[0.0, -1.0], [1.0, 0.0]])
        q[mid:] = p[mid] + (p[mid:] - p[mid]) @ R.T
    elif fault == "reversal":
        q[mid:] = p[mid] - (p[mid:] - p[mid])
    return q


def main() -> int:
    if not SHARED.is_dir():
        print(f"{SHARED} not found")
        return 0
    t0 = time.perf_counter()
    smoothed = smooth_tracks(vehicle_tracks())
    wins = windows(smoothed)
    print(f"{len(smoothed)} vehicle tracks, {len(wins)} windows of 6 s")
    by_class: dict[str, list] = {}
    for cls, p, v in wins:
        by_class.setdefault(cls, []).append((p, v))
    fp_strict = fp_tol = 0
    for cls, items in by_class.items():
        P = np.stack([p for p, _ in items])
        strict = audit(P, DT, cls)
        tol = audit(P, DT, cls, tolerance=MEASURED)
        fp_strict += int((~strict.strictly_feasible).sum())
        fp_tol += int((~tol.feasible).sum())
        print(
            f"  {cls:<14} {len(items):>5} windows: strict infeasible {int((~strict.strictly_feasible).sum())}, "
            f"with 2 cm tolerance {int((~tol.feasible).sum())}"
        )
        if (~tol.feasible).any():
            print(tol.summary_table())
    n = len(wins)
    print(
        f"false positives: strict {fp_strict}/{n} = {100 * fp_strict / n:.2f} %, "
        f"position tolerance {fp_tol}/{n} = {100 * fp_tol / n:.2f} %"
    )
    for fault, quantities in EXPECTED.items():
        found = right = total = 0
        for cls, items in by_class.items():
            chosen = [p for p, v in items if (fault != "kink" or v > 5.0) and (fault != "reversal" or v > 2.0)]
            if not chosen:
                continue
            Q = np.stack([inject(p, fault) for p in chosen])
            rep = audit(Q, DT, cls, tolerance=MEASURED)
            viol = np.stack([rep.violated(q) for q in quantities], -1).any(-1)
            found += int((~rep.feasible).sum())
            right += int((~rep.feasible & viol).sum())
            total += len(chosen)
        print(
            f"fault {fault:<10}: detected {found}/{total} = {100 * found / max(total, 1):.2f} %, "
            f"by the right quantity {100 * right / max(total, 1):.2f} %"
        )
    print(f"({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
