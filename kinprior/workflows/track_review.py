"""Judge tracks themselves: smooth each track, audit its smoothed runs, and look for position jumps.

What ``kinprior audit --tracks`` does (:func:`audit_tracks`), as a pure function: a QA check of a
tracker's output. Each track is cut into runs at gaps (:func:`sampling_runs`), resampled onto a
uniform grid where its clock jitters (:func:`resample_smoothed`), and audited; the residuals of the
smoother (:func:`residual_jump`) and the raw points (:func:`raw_jump`) catch an ID switch that the
smoother spreads within every limit.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from kinprior.constraints import FEASIBLE_SET
from kinprior.core.limits import resolve_limits
from kinprior.core.tracks import Track
from kinprior.feasibility.audit import QUANTITIES, audit
from kinprior.feasibility.tolerance import MEASURED, TolerancePolicy
from kinprior.workflows.tolerances import check_finite_report, tolerance_name, tolerance_policy

__all__ = [
    "JUMP_LIMIT_M",
    "JUMP_WINDOW",
    "TrackReview",
    "audit_tracks",
    "raw_jump",
    "residual_jump",
    "resample_smoothed",
    "sampling_runs",
    "uniform_runs",
]

#: Relative spread of the sampling interval within one audited run of a track.
TRACK_DT_RTOL = 0.01
#: Quantities whose entry k lives at t_{k+1} (acceleration indices); speed lives at
#: (t_k + t_{k+1}) / 2 and jerk at (t_{k+1} + t_{k+2}) / 2 (docs/kinematics.md, index conventions).
ACCELERATION_INDEXED = (
    "longitudinal_acceleration",
    "lateral_acceleration",
    "total_acceleration",
    "curvature",
    "yaw_rate",
)


#: Window (observations) of the jump statistic of :func:`residual_jump`.
JUMP_WINDOW = 5
#: A track whose observations jump by more than this against its smoothed positions (the
#: statistic of :func:`residual_jump`) is infeasible (``position_jump``): the smoother spreads a
#: teleport (an ID switch) over ~2 s, within every limit, but its residuals step. Chosen on the
#: AV2 sensor logs and KITTI 0000-0010 (vehicles, a scratch check, not a script): max 1.36 m over
#: 450 real tracks, >= 1.29 m for a 3 m teleport. ``validation/feasibility_heldout.py --qa``
#: measures it on Argoverse 1 (docs/validation.md).
JUMP_LIMIT_M = 1.2


def residual_jump(
    observed_m: np.ndarray, smoothed_m: np.ndarray, observed: np.ndarray, window: int = JUMP_WINDOW
) -> tuple[float, int]:
    """(T, 2) observations, (T, 2) smoothed positions, (T,) observed mask -> (largest step of the
    residual ``observed - smoothed`` in metres, the row k where it steps), the step at k being
    ``|mean(r[k:k+w]) - mean(r[k-w:k])|`` over windows of ``w`` rows all observed; (0, -1)
    when the track is shorter than ``2 w``."""
    r = np.where(observed[:, None], observed_m - smoothed_m, 0.0)
    T = r.shape[0]
    if T < 2 * window:
        return 0.0, -1
    c = np.concatenate([np.zeros((1, 2)), np.cumsum(r, axis=0)])
    n = np.concatenate([[0], np.cumsum(observed.astype(np.int64))])
    k = np.arange(window, T - window + 1)
    before, after = (c[k] - c[k - window]) / window, (c[k + window] - c[k]) / window
    full = ((n[k] - n[k - window]) == window) & ((n[k + window] - n[k]) == window)
    step = np.where(full, np.linalg.norm(after - before, axis=-1), 0.0)
    i = int(np.argmax(step))
    return float(step[i]), int(k[i])


#: The measurement noise :func:`raw_jump` allows on top of the class's total acceleration: the
#: raw second difference of three tracked points carries about 2.5 times the position noise
#: (0.12-0.25 m for 5-10 cm), with heavier tails on real trackers.
RAW_JUMP_MARGIN_M = 1.0
#: The classes :func:`audit_tracks` applies :func:`raw_jump` to. Pedestrians: their smoother's
#: loose motion model follows an identity swap (a 3.2 m swap of two ETH walkers left a residual
#: step of 0.2 m), and no curvature limit catches it. Not vehicles: their raw points at 10 Hz
#: cross the threshold in 13 % of Argoverse 1's tracks (noise and tracker faults), where the
#: residual test (:func:`residual_jump`) already catches swaps (``validation/raw_jump_rates.py``).
RAW_JUMP_CLASSES = ("pedestrian",)


def raw_jump(
    timestamps_s: np.ndarray, positions_m: np.ndarray, observed: np.ndarray, max_acceleration_mps2: float
) -> tuple[float, float, int]:
    """A position jump in the raw observations, independent of the smoother and of any gate.

    For each three consecutive observations the second difference in metres, ``d_i = a_i h^2``
    with ``a_i = 2 ((p_{i+1} - p_i) / h_2 - (p_i - p_{i-1}) / h_1) / (h_1 + h_2)`` and ``h = (h_1 +
    h_2) / 2``. A jump of J metres between two observations shows as ``d_i ~ J`` followed by ``d_{i+1} ~ -J``:
    two consecutive second differences in opposite directions (``d_i . d_{i+1} < 0``), each
    larger than any motion within the class's total acceleration allows, ``A h^2``, plus
    :data:`RAW_JUMP_MARGIN_M` of measurement noise. Returns (the jump's size ``min(|d_i|,
    |d_{i+1}|)`` in metres, its threshold, the observation index after the jump) for the
    largest size over threshold ratio, or (0, threshold, -1) when no pair exists. ``timestamps_s``
    (T,), ``positions_m`` (T, 2), ``observed`` (T,) bool; missed observations are skipped.
    """
    idx = np.flatnonzero(observed)
    if idx.size < 4 or not np.isfinite(max_acceleration_mps2):
        return 0.0, np.inf, -1
    t, p = timestamps_s[idx], positions_m[idx]
    h1, h2 = np.diff(t)[:-1], np.diff(t)[1:]
    u1 = (p[1:-1] - p[:-2]) / h1[:, None]
    u2 = (p[2:] - p[1:-1]) / h2[:, None]
    h = 0.5 * (h1 + h2)
    d = (u2 - u1) / h[:, None] * (h * h)[:, None]  # (T - 2, 2) metres
    thr = max_acceleration_mps2 * h * h + RAW_JUMP_MARGIN_M
    opposite = (d[:-1] * d[1:]).sum(-1) < 0
    size = np.minimum(np.linalg.norm(d[:-1], axis=-1), np.linalg.norm(d[1:], axis=-1))
    pair_thr = np.maximum(thr[:-1], thr[1:])
    ratio = np.where(opposite, size / pair_thr, 0.0)
    if not ratio.size or ratio.max() <= 0:
        return 0.0, float(thr.max(initial=RAW_JUMP_MARGIN_M)), -1
    i = int(np.argmax(ratio))
    return float(size[i]), float(pair_thr[i]), int(idx[i + 2])


@dataclass
class TrackReview:
    """Per track (N rows) of :func:`audit_tracks`.

    Attributes:
        track_id, object_class: N strings.
        judged: (N,) bool, False where no run of >= 4 uniformly spaced points exists.
        feasible: (N,) bool, every run feasible after the tolerance (True where not judged).
        strictly_feasible: (N,) bool, every run free of any excess (True where not judged).
        worst: N dicts ``quantity, time_s, value, limit`` (``{}`` where not judged): the largest
            ``|value| / limit`` over the infeasible runs, or over all runs for a feasible track.
        violated: N lists of the quantities exceeded in the infeasible runs.
        projection_change_m: (N,) largest projection displacement over the runs where the
            tolerance ran a projection (NaN elsewhere).
        jump_m: (N,) the residual jump statistic (:func:`residual_jump`); above
            :data:`JUMP_LIMIT_M` the track is infeasible with quantity ``position_jump``.
        flags: N lists (``too_short``, ``split_runs:<n>`` where gaps cut the track, and the
            smoother's flags).
        summary: counts.
    """

    track_id: list[str]
    object_class: list[str]
    judged: np.ndarray
    feasible: np.ndarray
    strictly_feasible: np.ndarray
    worst: list[dict]
    violated: list[list[str]]
    projection_change_m: np.ndarray
    flags: list[list[str]]
    jump_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    summary: dict = field(default_factory=dict)


def uniform_runs(timestamps_s: np.ndarray, rtol: float = TRACK_DT_RTOL) -> list[tuple[int, int, float]]:
    """(T,) increasing times -> ``(start, stop, dt_s)`` of each maximal run of >= 4 points whose
    steps are within ``rtol`` of the run's first step (``stop`` exclusive)."""
    t = np.asarray(timestamps_s, dtype=np.float64)
    runs, start = [], 0
    d = np.diff(t)
    while start + 3 < t.size:
        ref = d[start]
        stop = start + 1
        while stop < d.size and abs(d[stop] - ref) <= rtol * ref:
            stop += 1
        # d[start:stop] are uniform: points start..stop
        if stop - start >= 3 and ref > 0:
            runs.append((start, stop + 1, float(d[start:stop].mean())))
        start = stop
    return runs


#: Steps longer than this many times a track's median step are gaps: the track is cut there.
GAP_FACTOR = 1.5


def sampling_runs(timestamps_s: np.ndarray, rtol: float = TRACK_DT_RTOL) -> list[tuple[int, int, float, bool]]:
    """(T,) increasing times -> ``(start, stop, dt_s, uniform)`` of each run of >= 4 points.

    A track is cut at gaps (a step over :data:`GAP_FACTOR` times its median step). A piece
    whose steps all lie within ``rtol`` of their mean is ``uniform``; otherwise (a jittering
    clock, e.g. Argoverse 1's +-6 % around 0.1 s) it is one run with ``uniform`` False and
    ``dt_s`` its median step, to be resampled (:func:`resample_smoothed`)."""
    t = np.asarray(timestamps_s, dtype=np.float64)
    if t.size < 4:
        return []
    d = np.diff(t)
    med = float(np.median(d))
    cuts = np.flatnonzero(d > GAP_FACTOR * med)
    bounds = np.concatenate([[0], cuts + 1, [t.size]])
    runs = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        if b - a < 4:
            continue
        seg = d[a : b - 1]
        mean = float(seg.mean())
        if np.all(np.abs(seg - mean) <= rtol * mean):
            runs.append((int(a), int(b), mean, True))
        else:
            sub = uniform_runs(t[a:b], rtol)
            if sub and sum(q - p for p, q, _ in sub) == b - a:  # uniform pieces with a step change between them
                runs += [(int(a + p), int(a + q), dt, True) for p, q, dt in sub]
            else:
                runs.append((int(a), int(b), float(np.round(np.median(seg), 4)), False))
    return runs


def resample_smoothed(
    timestamps_s: np.ndarray,
    position_m: np.ndarray,
    velocity_mps: np.ndarray,
    acceleration_mps2: np.ndarray,
    dt_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed states at (T,) increasing times, (T, 2) each -> (grid (n,), positions (n, 2)) on
    the uniform grid ``t_0 + k dt_s`` within ``[t_0, t_{T-1}]``, by quintic Hermite
    interpolation of position, velocity and acceleration on each interval (C2, exact for
    polynomials of degree <= 5, so a constant-acceleration segment stays one)."""
    t = np.asarray(timestamps_s, dtype=np.float64)
    n = int(np.floor((t[-1] - t[0]) / dt_s + 1e-9)) + 1
    grid = t[0] + np.arange(n) * dt_s
    i = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, t.size - 2)
    h = (t[i + 1] - t[i])[:, None]
    s = (grid - t[i])[:, None] / h
    s2, s3 = s * s, s * s * s
    s4, s5 = s3 * s, s3 * s2
    h0 = 1 - 10 * s3 + 15 * s4 - 6 * s5
    h1 = s - 6 * s3 + 8 * s4 - 3 * s5
    h2 = 0.5 * s2 - 1.5 * s3 + 1.5 * s4 - 0.5 * s5
    h3 = 0.5 * s3 - s4 + 0.5 * s5
    h4 = -4 * s3 + 7 * s4 - 3 * s5
    h5 = 10 * s3 - 15 * s4 + 6 * s5
    p, v, a = position_m, velocity_mps, acceleration_mps2
    out = h0 * p[i] + h1 * h * v[i] + h2 * h * h * a[i] + h3 * h * h * a[i + 1] + h4 * h * v[i + 1] + h5 * p[i + 1]
    return grid, out


def _track_runs(smoothed: list, flags: list[list[str]]) -> tuple[np.ndarray, dict]:
    """Each smoothed track's runs (:func:`sampling_runs`, resampled where not uniform) -> (N,) bool
    judged (some run keeps the 4 points jerk needs) and the runs grouped by (class, 3-digit dt,
    length): ``key -> [(track index, times (n,), positions (n, 2))]``. Appends the flags
    ``too_short``, ``split_runs:<n>`` and ``resampled``."""
    judged = np.zeros(len(smoothed), dtype=bool)
    groups: dict[tuple, list[tuple[int, np.ndarray, np.ndarray]]] = {}
    for n, st in enumerate(smoothed):
        runs = sampling_runs(st.timestamps_s)
        if not runs:
            flags[n].append("too_short")
            continue
        if len(runs) > 1:
            flags[n].append(f"split_runs:{len(runs)}")
        if not all(r[3] for r in runs):
            flags[n].append("resampled")
        for a, b, dt, uniform in runs:
            if uniform:
                t, p = st.timestamps_s[a:b], st.position_m[a:b]
            else:
                t, p = resample_smoothed(
                    st.timestamps_s[a:b], st.position_m[a:b], st.velocity_mps[a:b], st.acceleration_mps2[a:b], dt
                )
            if t.size >= 4:  # judged only where some run keeps the 4 points jerk needs
                judged[n] = True
                groups.setdefault((st.object_class, float(f"{dt:.3g}"), t.size), []).append((n, t, p))
        if not judged[n]:
            flags[n].append("too_short")
    return judged, groups


def _worst_time_s(q: str, k: int, t: np.ndarray) -> float:
    """The time of entry ``k`` of quantity ``q`` on the run's times ``t``: speed at ``(t_k +
    t_{k+1}) / 2``, acceleration-indexed quantities at ``t_{k+1}``, jerk at ``(t_{k+1} + t_{k+2}) / 2``."""
    return (
        (t[k] + t[k + 1]) / 2
        if q == "speed"
        else (t[k + 1] if q in ACCELERATION_INDEXED else (t[k + 1] + t[k + 2]) / 2)
    )


def _judge_runs(groups: dict, policy: TolerancePolicy, verdict: dict, violated: list, best: list) -> None:
    """Audit each group of runs as one batch; fold the results into each track's ``verdict`` arrays
    (``feasible``, ``strict`` (N,) bool, ``change`` (N,) m), its ``violated`` quantities and its
    ``best`` ``(ratio, from an infeasible run, worst dict)``, in place."""
    feasible, strict, change = verdict["feasible"], verdict["strict"], verdict["change"]
    for (cls, dt, _), members in groups.items():
        P = np.stack([p for _, _, p in members])
        rep = audit(P, dt, cls, tolerance=policy)
        check_finite_report(rep, "tracks")
        for j, (n, t, _) in enumerate(members):
            ok = bool(rep.feasible[j])
            feasible[n] &= ok
            strict[n] &= bool(rep.strictly_feasible[j])
            if rep.projection_change_m is not None and np.isfinite(rep.projection_change_m[j]):
                change[n] = np.fmax(change[n], rep.projection_change_m[j])
            if not ok:
                violated[n] += [q for q in QUANTITIES if rep.violated(q)[j] and q not in violated[n]]
            q = QUANTITIES[int(rep.worst_quantity[j])]
            time_s = _worst_time_s(q, int(rep.worst_step[j]), t)
            ratio = abs(float(rep.worst_value[j])) / float(rep.worst_limit[j])
            if (not ok, ratio) > (best[n][1], best[n][0]):
                best[n] = (
                    ratio,
                    not ok,
                    {
                        "quantity": q,
                        "time_s": float(time_s),
                        "value": float(rep.worst_value[j]),
                        "limit": float(rep.worst_limit[j]),
                    },
                )


def _check_jumps(usable: list, smoothed: list, judged: np.ndarray, verdict: dict, violated: list, best: list):
    """(N,) the residual jump statistic of each track; a track over :data:`JUMP_LIMIT_M`, or (the
    classes of :data:`RAW_JUMP_CLASSES`) whose raw points jump beyond the class's total acceleration
    (read through the feasible set), becomes infeasible with quantity ``position_jump`` (in place)."""
    feasible, strict = verdict["feasible"], verdict["strict"]
    jump = np.zeros(len(smoothed))
    for n, (tr, st) in enumerate(zip(usable, smoothed)):
        jump[n], k = residual_jump(tr.positions_m, st.position_m, st.observed)
        size, limit, k_raw = 0.0, np.inf, -1
        if st.object_class in RAW_JUMP_CLASSES:
            amax = FEASIBLE_SET["total_acceleration"].upper_limit(resolve_limits(st.object_class))
            size, limit, k_raw = raw_jump(st.timestamps_s, tr.positions_m, st.observed, amax)
        if judged[n] and jump[n] <= JUMP_LIMIT_M and size > limit:  # the smoother followed it; the raw points did not
            feasible[n] = strict[n] = False
            violated[n].insert(0, "position_jump")
            best[n] = (
                np.inf,
                True,
                {"quantity": "position_jump", "time_s": float(st.timestamps_s[k_raw]), "value": size, "limit": limit},
            )
            continue
        if judged[n] and jump[n] > JUMP_LIMIT_M:
            feasible[n] = strict[n] = False
            violated[n].insert(0, "position_jump")
            best[n] = (
                np.inf,
                True,
                {
                    "quantity": "position_jump",
                    "time_s": float(st.timestamps_s[k]),
                    "value": float(jump[n]),
                    "limit": JUMP_LIMIT_M,
                },
            )
    return jump


def audit_tracks(
    tracks: Sequence[Track], tolerance: str | TolerancePolicy = MEASURED, progress: bool = False, noise=None
) -> TrackReview:
    """Smooth every track (class defaults, or ``noise`` as :func:`smooth_tracks` takes it) and
    audit its smoothed positions against its class limits, each run (:func:`sampling_runs`:
    cut at gaps, resampled to a uniform grid where the clock jitters) on its own.

    A QA check of a tracker's output. The smoother spreads a teleport (an ID switch) over about
    2 s, often within every limit, so each track's residuals are checked too: a jump of the
    residual above :data:`JUMP_LIMIT_M` (:func:`residual_jump`), or a jump of the raw points
    beyond what the class's total acceleration allows (:func:`raw_jump`: pedestrians, whose
    loose motion model lets the smoother follow a swap), makes the track infeasible with
    quantity ``position_jump`` at the time of the jump. Runs of equal length, class and
    (3-digit) dt are audited as one batch.
    """
    from kinprior.smoothing.kalman import smooth_tracks

    policy = tolerance_policy(tolerance)
    usable = [t for t in tracks if t.num_observed >= 1]
    smoothed = smooth_tracks(usable, noise=noise, progress=progress)
    N = len(smoothed)
    verdict = {"feasible": np.ones(N, dtype=bool), "strict": np.ones(N, dtype=bool), "change": np.full(N, np.nan)}
    flags = [list(st.flags) for st in smoothed]
    violated: list[list[str]] = [[] for _ in range(N)]
    best: list[tuple] = [(-1.0, False, None)] * N  # (ratio, from an infeasible run, worst dict)
    judged, groups = _track_runs(smoothed, flags)
    _judge_runs(groups, policy, verdict, violated, best)
    jump = _check_jumps(usable, smoothed, judged, verdict, violated, best)
    feasible, strict = verdict["feasible"], verdict["strict"]
    worst = [b[2] or {} for b in best]
    summary = {
        "tracks": N,
        "judged": int(judged.sum()),
        "infeasible": int((~feasible).sum()),
        "strictly_infeasible": int((~strict).sum()),
        "tolerance": tolerance_name(policy),
        "violations_by_quantity": {q: sum(q in v for v in violated) for q in ("position_jump",) + QUANTITIES},
        "skipped_without_observations": len(tracks) - len(usable),
    }
    return TrackReview(
        [st.track_id for st in smoothed],
        [st.object_class for st in smoothed],
        judged,
        feasible,
        strict,
        worst,
        violated,
        verdict["change"],
        flags,
        jump,
        summary,
    )
