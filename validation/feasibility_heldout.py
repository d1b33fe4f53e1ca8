"""The measured tolerance on real vehicle tracks the project never tuned on: Argoverse 1.

``../shared/data/argoverse1/forecasting_3000.parquet`` (3,000 scenarios of 5 s; read with
:func:`kinprior.io.av1.read_av1`): the ``AGENT`` and ``AV`` tracks (vehicles) are smoothed
(``--noise default``: kinprior's class defaults, what ``kinprior audit --tracks`` uses;
``--noise av1``: :data:`kinprior.smoothing.presets.AV1_NOISE`, fitted on these tracks by the Argoverse 1
reader's author), resampled from Argoverse 1's jittering clock (+-6 % around 0.1 s) to a uniform
0.1 s grid (:func:`kinprior.workflows.track_review.resample_smoothed`, quintic Hermite on the
smoothed position, velocity and acceleration), and each whole track (a window of about 5 s) is
audited with the vehicle limits: strictly, and with the ``MEASURED`` tolerance. The scenarios
are split in two by number (even: ``calibration``, odd: ``held-out``): a tolerance change may be
chosen on the first half and is checked on the second.

Faults, as in ``validation/feasibility_real.py`` (injected at the middle of each window): a 3 m
teleport sideways, a 15 m/s^2 hard brake for 1 s, a 90 degree kink (windows above 5 m/s at the
middle), a 15 m/s^2 lateral push for 1 s, a reversal (above 2 m/s). A fault is found when the
window is infeasible with the ``MEASURED`` tolerance.

With ``--qa``, instead: what ``kinprior audit --tracks`` reports on the raw tracks
(:func:`kinprior.workflows.track_review.audit_tracks`, default noise, ``MEASURED``): the share of
real vehicle tracks called infeasible, and of the same tracks with an ID switch (every
observation from the middle on moved 3 m sideways, before smoothing) called infeasible.

Run: ``nice -n 10 .venv/bin/python -m validation.feasibility_heldout [--noise default|av1]
[--position-tolerance-m 0.02] [--qa]`` (exits 0 when the data is absent).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from kinprior.feasibility.audit import QUANTITIES, audit
from kinprior.feasibility.tolerance import MEASURED, TolerancePolicy
from kinprior.workflows.track_review import resample_smoothed, sampling_runs
from validation.feasibility_real import inject

AV1 = Path(__file__).resolve().parents[2] / "shared" / "data" / "argoverse1" / "forecasting_3000.parquet"
DT = 0.1
FAULTS = ("teleport", "hard_brake", "kink", "lateral", "reversal")


def windows(tracks, noise):
    """Smoothed, resampled vehicle windows: list of (scenario number, (T, 2), speed at the middle)."""
    from kinprior.smoothing import smooth_tracks

    smoothed = smooth_tracks(tracks, noise=noise)
    out = []
    for tr, st in zip(tracks, smoothed):
        scenario = int(str(tr.track_id).split("/")[0]) if "/" in str(tr.track_id) else -1
        for a, b, _, _ in sampling_runs(st.timestamps_s):
            t, p = resample_smoothed(
                st.timestamps_s[a:b], st.position_m[a:b], st.velocity_mps[a:b], st.acceleration_mps2[a:b], DT
            )
            if t.size >= 20:
                k = np.searchsorted(st.timestamps_s, t[t.size // 2])
                out.append((scenario, p, float(st.speed_mps[min(k, st.speed_mps.size - 1)])))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--noise", choices=("default", "av1"), default="default")
    parser.add_argument("--position-tolerance-m", type=float, default=MEASURED.position_tolerance_m)
    parser.add_argument(
        "--curvature-gate-mps",
        type=float,
        default=MEASURED.gate_speed_mps,
        help="the policy's curvature / yaw-rate gate speed (0: the class's)",
    )
    parser.add_argument("--scenarios", type=int, default=3000, help="read only the first N scenarios")
    parser.add_argument("--qa", action="store_true", help="measure audit_tracks (the --tracks path) on raw tracks")
    args = parser.parse_args()
    if not AV1.exists():
        print(f"{AV1} not found")
        return 0
    from kinprior.io.av1 import read_av1_scenarios, scenario_tracks
    from kinprior.smoothing.presets import AV1_NOISE

    t0 = time.perf_counter()
    scenarios = read_av1_scenarios(AV1)[: args.scenarios]
    tracks = []
    for sc in scenarios:
        for tr in scenario_tracks(sc):
            if tr.object_class == "vehicle":  # AGENT and AV; ids "<scenario>/<TRACK_ID>"
                tracks.append(tr)
    noise = AV1_NOISE if args.noise == "av1" else None
    if args.qa:
        return qa(tracks, noise, t0)
    wins = windows(tracks, noise)
    policy = TolerancePolicy("position", args.position_tolerance_m, args.curvature_gate_mps)
    print(
        f"{len(scenarios)} scenarios, {len(tracks)} vehicle tracks (AGENT, AV), {len(wins)} windows, "
        f"noise {args.noise}, "
        f"position tolerance {policy.position_tolerance_m} m, curvature gate {policy.gate_speed_mps} m/s "
        f"({time.perf_counter() - t0:.0f} s)",
        flush=True,
    )
    for half, name in ((0, "calibration (even scenarios)"), (1, "held-out (odd scenarios)")):
        items = [(p, v) for s, p, v in wins if s % 2 == half]
        by_len: dict[int, list] = {}
        for p, v in items:
            by_len.setdefault(p.shape[0], []).append((p, v))
        fp_strict = fp_tol = 0
        worst = {q: 0 for q in QUANTITIES}
        found = {f: [0, 0] for f in FAULTS}
        for group in by_len.values():
            P = np.stack([p for p, _ in group])
            V = np.array([v for _, v in group])
            rep = audit(P, DT, "vehicle", tolerance=policy)
            fp_strict += int((~rep.strictly_feasible).sum())
            fp_tol += int((~rep.feasible).sum())
            for j in np.flatnonzero(~rep.feasible):
                for q in QUANTITIES:
                    worst[q] += int(rep.violated(q)[j])
            for f in FAULTS:
                keep = np.ones(len(group), bool)
                if f == "kink":
                    keep = V > 5.0
                elif f == "reversal":
                    keep = V > 2.0
                if not keep.any():
                    continue
                Q = np.stack([inject(p, f) for p, k in zip(P, keep) if k])
                r = audit(Q, DT, "vehicle", tolerance=policy)
                found[f][0] += int((~r.feasible).sum())
                found[f][1] += int(keep.sum())
        n = len(items)
        print(
            f"{name}: {n} windows; false positives strict {fp_strict} = {100 * fp_strict / n:.2f} %, "
            f"measured {fp_tol} = {100 * fp_tol / n:.2f} % (quantities of those: "
            + ", ".join(f"{q} {c}" for q, c in worst.items() if c)
            + ")"
        )
        all_found = sum(v[0] for v in found.values())
        all_total = sum(v[1] for v in found.values())
        print(
            "  faults found: "
            + ", ".join(f"{f} {a}/{b} = {100 * a / max(b, 1):.2f} %" for f, (a, b) in found.items())
            + f"; all {all_found}/{all_total} = {100 * all_found / max(all_total, 1):.2f} %",
            flush=True,
        )
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


def qa(tracks, noise, t0: float) -> int:
    """audit_tracks on the raw vehicle tracks, and on them with a 3 m ID switch at the middle."""
    import dataclasses

    from kinprior.workflows.track_review import audit_tracks

    switched = []
    for tr in tracks:
        p = tr.positions_m.copy()
        mid = p.shape[0] // 2
        d = p[min(mid + 1, p.shape[0] - 1)] - p[mid - 1]
        nrm = np.linalg.norm(d)
        n = np.array([-d[1], d[0]]) / nrm if nrm > 1e-6 else np.array([0.0, 1.0])
        p[mid:] += 3.0 * n
        switched.append(dataclasses.replace(tr, positions_m=p))
    for name, items in (("real", tracks), ("3 m ID switch", switched)):
        for half, hname in ((0, "calibration"), (1, "held-out")):
            sel = [t for t in items if int(str(t.track_id).split("/")[0]) % 2 == half]
            r = audit_tracks(sel, "measured", noise=noise)
            judged = r.judged
            bad = ~r.feasible & judged
            jump = np.array(["position_jump" in v for v in r.violated]) & judged
            print(
                f"{name:<14} {hname:<11}: {int(judged.sum())} tracks judged, infeasible {int(bad.sum())} = "
                f"{100 * bad.sum() / max(judged.sum(), 1):.2f} % (position_jump {int(jump.sum())}, kinematic limits "
                f"{int((bad & ~jump).sum())}); jump statistic median {np.median(r.jump_m[judged]):.3f} m, "
                f"max {r.jump_m[judged].max():.3f} m",
                flush=True,
            )
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
