"""State estimators on real tracks: which last state predicts best, and how close the velocities are.

Per data set and estimator:

* **rollout** from the last state of each history: constant velocity (CV) and constant turn rate
  and velocity (CTRV, from the state's speed, heading and yaw rate), ADE / FDE against the
  observed future. Argoverse 1: each AGENT's 20 history frames and 30 future frames (held-out
  split: every 5th scenario of the shared 3,000; ``--split``). AV2 and KITTI: windows of 20 + 30
  consecutive observed rows of every track, one every 10 rows. Two time bases: ``time`` rolls out
  to the future rows' timestamps; ``frames`` to ``k * 0.1 s`` (the k-th future frame), which is
  what a frame-indexed benchmark does (on AV1 the two differ: 31 % of its scenarios were logged
  at a mean rate below 9.5 Hz, so 30 frames span up to 6 s). Argoverse 1 also on a third, the
  ``frame clock``: the histories handed over with row k at ``k * 0.1 s`` instead of their real
  timestamps, CV to ``k * 0.1 s`` (:func:`frame_clock`).
* ``ratio``: CV ADE over the best naive estimator's CV ADE in the same run and time base.
* ``beyond``: share of the history states beyond the class's hard limits (speed, total
  acceleration, jerk; curvature and yaw rate above the gate speed). Naive estimators: the raw
  finite differences.
* ``ms/track``: smoothing time per track (this process, this machine).
* Argo velocity (AV2 scenario): |smoothed velocity - the velocity Argo's tracker reports|, all rows
  of the vehicle tracks with >= 10 observations (naive: central differences of the positions).
* Noisy truth (drone-like): four closed-form motions at 10 Hz with white position noise, velocity
  mean absolute error over all rows (a stand-in for a drone data set's published velocities,
  none of which is in ../shared).

Estimators: naive (last step; mean of the whole history; mean of the last 0.5 s = the last 5
steps' displacement over their duration), kinprior with the former vehicle default (0.1 m,
2 m/s^3, no stationary model), the white-noise maximum-likelihood fit (:func:`fit_noise` on the
training split / the data set itself), the current default without and with the stationary
model, and ``describe (CLI)``: the current default through ``kinprior describe --format json`` on
a generic track table (track_id, timestamp_s, x_m, y_m; the default class, vehicle).

Run: ``.venv/bin/python -m validation.smoothing_real [--split val|all] [--max-scenarios N]``;
``--tune`` adds the grid over the vehicle noise on the training split that chose the default;
``--only diagnostics`` the figures of "why" in docs/smoothing.md (end effects, heading-aligned
noise, Huber, IMM, innovation whiteness, time steps); ``--only siptraj`` what the default
changes on SIPTraj's synthetic benchmark; ``--only linear-bound`` the best linear estimator on
the frame clock (:func:`linear_bound`; also part of the default run).
"""

from __future__ import annotations

import argparse
import csv
import json
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from kinprior.core.limits import default_limits
from kinprior.core.tracks import Track
from kinprior.smoothing import DEFAULT_NOISE, SmootherNoise, fit_noise, smooth_tracks

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
FORMER_VEHICLE = SmootherNoise(0.1, 2.0, 15.0, 4.0)
HISTORY, FUTURE, NOMINAL_DT_S = 20, 30, 0.1


@dataclass
class LastStates:
    """Per history: the last state and the states of all history rows, for the rollouts and limits.

    Attributes:
        position_m, velocity_mps: (N, 2) at the last row.
        yaw_rate_radps: (N,) at the last row (0 for naive estimators).
        beyond: (N,) share of each history's states beyond the hard limits.
        seconds: wall time of the estimator over all N.
        velocity_all: list of (T_i, 2) velocities at every history row (for velocity errors).
    """

    position_m: np.ndarray
    velocity_mps: np.ndarray
    yaw_rate_radps: np.ndarray
    beyond: np.ndarray
    seconds: float
    velocity_all: list


def beyond_limits_smoothed(st) -> float:
    lim = default_limits(st.object_class)
    acc = np.linalg.norm(st.acceleration_mps2, axis=1)
    jerk = np.linalg.norm(st.jerk_mps3, axis=1)
    gated = st.speed_mps >= lim.min_speed_for_curvature_mps
    bad = (st.speed_mps > lim.max_speed_mps) | (acc > lim.max_total_acceleration_mps2) | (jerk > lim.max_jerk_mps3)
    bad |= gated & (
        (np.abs(st.curvature_1pm) > lim.max_curvature_1pm) | (np.abs(st.yaw_rate_radps) > lim.max_yaw_rate_radps)
    )
    return float(bad[st.observed].mean())


def beyond_limits_raw(t_s: np.ndarray, p_m: np.ndarray, cls: str) -> float:
    """Raw finite differences (section-1 definitions with the real time steps): speed and |a|."""
    lim = default_limits(cls)
    v = np.diff(p_m, axis=0) / np.diff(t_s)[:, None]
    a = np.diff(v, axis=0) / (0.5 * (t_s[2:] - t_s[:-2]))[:, None]
    bad = np.r_[
        np.linalg.norm(v, axis=1) > lim.max_speed_mps, np.linalg.norm(a, axis=1) > lim.max_total_acceleration_mps2
    ]
    return float(bad.mean())


def naive_estimator(kind: str) -> Callable[[list[Track]], LastStates]:
    """``kind``: "last step", "whole" or "last 0.5 s" (the last 5 steps); with " (frames)" the
    elapsed time is counted in nominal 0.1 s frames, as a frame-indexed benchmark does."""
    frames = kind.endswith(" (frames)")
    steps = {"last step": 1, "whole": None, "last 0.5 s": 5}[kind.replace(" (frames)", "")]

    def run(tracks: list[Track]) -> LastStates:
        t0 = time.perf_counter()
        pos, vel, vall = [], [], []
        for tr in tracks:
            t, p = tr.timestamps_s, tr.positions_m
            n = t.size - 1 if steps is None else steps
            elapsed = n * NOMINAL_DT_S if frames else t[-1] - t[-1 - n]
            pos.append(p[-1])
            vel.append((p[-1] - p[-1 - n]) / elapsed)
            vall.append(np.gradient(p, t, axis=0))
        sec = time.perf_counter() - t0
        beyond = np.array([beyond_limits_raw(tr.timestamps_s, tr.positions_m, tr.object_class) for tr in tracks])
        return LastStates(np.array(pos), np.array(vel), np.zeros(len(tracks)), beyond, sec, vall)

    return run


def kinprior_estimator(
    noise: SmootherNoise | None, detect_stationary: bool = True
) -> Callable[[list[Track]], LastStates]:
    def run(tracks: list[Track]) -> LastStates:
        t0 = time.perf_counter()
        sm = smooth_tracks(tracks, noise=noise, detect_stationary=detect_stationary)
        sec = time.perf_counter() - t0
        return LastStates(
            np.array([s.position_m[-1] for s in sm]),
            np.array([s.velocity_mps[-1] for s in sm]),
            np.array([s.yaw_rate_radps[-1] for s in sm]),
            np.array([beyond_limits_smoothed(s) for s in sm]),
            sec,
            [s.velocity_mps for s in sm],
        )

    return run


def ctrv_estimator(tracks: list[Track], model: str = "ctrv") -> LastStates:
    """The filterpy UKF CTRV (or CTRA) smoother (kinprior.smoothing.ukf, its default noise), one track at a time."""
    from kinprior.smoothing.ukf import smooth_track_ctra, smooth_track_ctrv

    smooth = smooth_track_ctrv if model == "ctrv" else smooth_track_ctra
    t0 = time.perf_counter()
    sm = [smooth(tr) for tr in tracks]
    sec = time.perf_counter() - t0
    return LastStates(
        np.array([s.state[-1, :2] for s in sm]),
        np.array([s.velocity_mps[-1] for s in sm]),
        np.array([s.yaw_rate_radps[-1] for s in sm]),
        np.full(len(tracks), np.nan),
        sec,
        [s.velocity_mps for s in sm],
    )


def describe_cli(tracks: list[Track]) -> LastStates:
    """The current default end to end: a generic CSV table through ``kinprior describe``."""
    from kinprior.cli import main as cli_main

    with tempfile.TemporaryDirectory() as tmp:
        table, out = Path(tmp) / "tracks.csv", Path(tmp) / "described.json"
        with table.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["track_id", "timestamp_s", "x_m", "y_m"])
            for i, tr in enumerate(tracks):
                for t, (x, y) in zip(tr.timestamps_s, tr.positions_m):
                    w.writerow([i, repr(float(t)), repr(float(x)), repr(float(y))])
        t0 = time.perf_counter()
        code = cli_main(["describe", str(table), "--format", "json", "--out", str(out), "--no-progress"])
        sec = time.perf_counter() - t0
        if code != 0:
            raise RuntimeError(f"kinprior describe exited {code}")
        by_id = {e["track_id"]: e for e in json.loads(out.read_text())["tracks"]}
    entries = [by_id[str(i)] for i in range(len(tracks))]
    return LastStates(
        np.array([e["position_m"][-1] for e in entries]),
        np.array([e["velocity_mps"][-1] for e in entries]),
        np.array([e["yaw_rate_radps"][-1] for e in entries]),
        np.full(len(tracks), np.nan),
        sec,
        [np.array(e["velocity_mps"]) for e in entries],
    )


def rollout(ls: LastStates, tau_s: np.ndarray, turn: bool) -> np.ndarray:
    """(N, F) times after the last row -> (N, F, 2) positions. CV, or CTRV:
    ``p(t) = p0 + v/w [sin(psi + w t) - sin psi, cos psi - cos(psi + w t)]`` (``w -> 0``: CV)."""
    v = ls.velocity_mps[:, None, :]
    if not turn:
        return ls.position_m[:, None, :] + v * tau_s[..., None]
    speed = np.linalg.norm(ls.velocity_mps, axis=1)[:, None]
    psi = np.arctan2(ls.velocity_mps[:, 1], ls.velocity_mps[:, 0])[:, None]
    w = ls.yaw_rate_radps[:, None]
    small = np.abs(w) < 1e-6
    ws = np.where(small, 1.0, w)
    dx = np.where(small, speed * np.cos(psi) * tau_s, speed / ws * (np.sin(psi + ws * tau_s) - np.sin(psi)))
    dy = np.where(small, speed * np.sin(psi) * tau_s, speed / ws * (np.cos(psi) - np.cos(psi + ws * tau_s)))
    return ls.position_m[:, None, :] + np.stack([dx, dy], -1)


@dataclass
class Windows:
    """N histories (HISTORY rows) and their futures (FUTURE rows)."""

    history: list[Track]
    future_t_s: np.ndarray  # (N, FUTURE)
    future_m: np.ndarray  # (N, FUTURE, 2)


def windows_of(
    tracks: list[Track], classes: tuple[str, ...] = ("vehicle", "large_vehicle"), stride: int = 10
) -> Windows:
    hist, ft, fp = [], [], []
    for tr in tracks:
        if tr.object_class not in classes:
            continue
        ok = tr.observed
        n = tr.timestamps_s.size
        for s in range(0, n - HISTORY - FUTURE + 1, stride):
            sl = slice(s, s + HISTORY + FUTURE)
            if not ok[sl].all():
                continue
            t, p = tr.timestamps_s[sl], tr.positions_m[sl]
            hist.append(Track(f"{tr.track_id}@{s}", t[:HISTORY], p[:HISTORY], tr.object_class))
            ft.append(t[HISTORY:])
            fp.append(p[HISTORY:])
    return Windows(hist, np.array(ft).reshape(-1, FUTURE), np.array(fp).reshape(-1, FUTURE, 2))


def av1_windows(split: str, max_scenarios: int | None) -> tuple[Windows, list[Track]]:
    """AGENT tracks of the shared AV1 bundle: (held-out windows, training histories)."""
    import pyarrow.parquet as pq

    path = SHARED / "argoverse1" / "forecasting_3000.parquet"
    tab = pq.read_table(
        path, columns=["TIMESTAMP", "OBJECT_TYPE", "X", "Y", "SCENARIO"], filters=[("OBJECT_TYPE", "==", "AGENT")]
    )
    ts, x, y, sc = (tab[c].to_numpy() for c in ("TIMESTAMP", "X", "Y", "SCENARIO"))
    order = np.lexsort((ts, sc))
    ts, x, y, sc = ts[order], x[order], y[order], sc[order]
    ids, start, count = np.unique(sc, return_index=True, return_counts=True)
    keep = count == HISTORY + FUTURE
    ids, start = ids[keep], start[keep]
    rows = start[:, None] + np.arange(HISTORY + FUTURE)
    T, P = ts[rows], np.stack([x[rows], y[rows]], -1)
    held_out = np.arange(ids.size) % 5 == 0
    test = np.flatnonzero(held_out) if split == "val" else np.arange(ids.size)
    train = np.flatnonzero(~held_out)
    if max_scenarios:
        test, train = test[:max_scenarios], train[: 4 * max_scenarios]

    def mk(i):
        return Track(f"av1-{ids[i]}", T[i, :HISTORY], P[i, :HISTORY], "vehicle")

    win = Windows([mk(i) for i in test], T[test, HISTORY:], P[test, HISTORY:])
    return win, [mk(i) for i in train]


def av1_training_windows(train: list[Track]) -> Windows:
    """The AGENT windows, futures included, of the training histories ``train`` (from
    :func:`av1_windows`)."""
    everything, _ = av1_windows("all", None)
    train_ids = {tr.track_id for tr in train}
    idx = [i for i, tr in enumerate(everything.history) if tr.track_id in train_ids]
    return Windows([everything.history[i] for i in idx], everything.future_t_s[idx], everything.future_m[idx])


def evaluate(win: Windows, estimators: dict[str, Callable]) -> dict[str, dict]:
    res = {}
    last_t = np.array([tr.timestamps_s[-1] for tr in win.history])
    tau = {
        "time": win.future_t_s - last_t[:, None],
        "frames": np.broadcast_to(NOMINAL_DT_S * np.arange(1, FUTURE + 1), win.future_t_s.shape),
    }
    for name, est in estimators.items():
        ls = est(win.history)
        row = {"ms/track": 1e3 * ls.seconds / max(len(win.history), 1), "beyond": float(np.mean(ls.beyond))}
        for base, ta in tau.items():
            for model, turn in (("CV", False), ("CTRV", True)):
                err = np.linalg.norm(rollout(ls, ta, turn) - win.future_m, axis=-1)
                row[f"{model} ADE {base}"], row[f"{model} FDE {base}"] = float(err.mean()), float(err[:, -1].mean())
        res[name] = row
    for base in ("time", "frames"):
        naive = [res[n][f"CV ADE {base}"] for n in res if n.startswith("naive")]
        best = min(naive) if naive else np.nan
        for n in res:
            res[n][f"ratio {base}"] = res[n][f"CV ADE {base}"] / best
    return res


def print_table(title: str, res: dict[str, dict]) -> None:
    print(f"\n{title}")
    head = (
        "| estimator | CV ADE / FDE (time) | ratio (time) | CTRV ADE / FDE (time) | CV ADE / FDE (frames) | "
        "ratio (frames) | beyond limits | ms/track |"
    )
    print(head)
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for n, r in res.items():
        beyond = "-" if np.isnan(r["beyond"]) else f"{100 * r['beyond']:.1f} %"
        print(
            f"| {n} | {r['CV ADE time']:.3f} / {r['CV FDE time']:.3f} | {r['ratio time']:.3f} | "
            f"{r['CTRV ADE time']:.3f} / {r['CTRV FDE time']:.3f} | "
            f"{r['CV ADE frames']:.3f} / {r['CV FDE frames']:.3f} | "
            f"{r['ratio frames']:.3f} | {beyond} | {r['ms/track']:.3f} |"
        )


def estimators_for(fitted: SmootherNoise | None, with_cli: bool) -> dict[str, Callable]:
    out: dict[str, Callable] = {f"naive {k}": naive_estimator(k) for k in ("last step", "whole", "last 0.5 s")}
    out.update({f"naive {k} (frames)": naive_estimator(f"{k} (frames)") for k in ("whole", "last 0.5 s")})
    out["kinprior former default (0.1 m, 2 m/s^3)"] = kinprior_estimator(
        {"vehicle": FORMER_VEHICLE}, detect_stationary=False
    )
    if fitted is not None:
        out[f"kinprior fit_noise ({fitted.sigma_position_m:.2f} m, {fitted.sigma_jerk_mps3:.2f} m/s^3)"] = (
            kinprior_estimator({"vehicle": fitted}, detect_stationary=False)
        )
    out["kinprior default, CA only"] = kinprior_estimator(None, detect_stationary=False)
    out["kinprior default (CA + stationary)"] = kinprior_estimator(None)
    if with_cli:
        out["CTRV UKF + RTS (filterpy; 0.3 m, 2 m/s^2, 0.5 rad/s^2)"] = ctrv_estimator
        out["CTRA UKF + RTS (filterpy; 0.3 m, 2 m/s^3, 0.5 rad/s^2)"] = lambda tr: ctrv_estimator(tr, "ctra")
        out["IMM over CA, jerk 1 / 6 m/s^3 (filterpy IMMEstimator; 0.3 m)"] = imm_estimator(0.3, (1.0, 6.0))
        out["describe (CLI, generic table)"] = describe_cli
    return out


def argo_velocity(path: Path, fitted: SmootherNoise) -> None:
    from kinprior.io import read_av2_scenario

    tracks = [t for t in read_av2_scenario(path) if t.object_class == "vehicle" and t.num_observed >= 10]
    print(f"\nAV2 scenario {path.name}: vehicle velocity against Argo's tracker, {len(tracks)} tracks, all rows")
    print("| estimator | median abs error (m/s) | mean abs error (m/s) | p90 (m/s) |")
    print("| --- | ---: | ---: | ---: |")
    rep = [t.extras["reported_velocity_mps"] for t in tracks]
    for name, est in (
        ("central differences", naive_estimator("whole")),
        ("kinprior former default", kinprior_estimator({"vehicle": FORMER_VEHICLE}, False)),
        (
            f"kinprior fit_noise ({fitted.sigma_position_m:.2f} m, {fitted.sigma_jerk_mps3:.2f} m/s^3)",
            kinprior_estimator({"vehicle": fitted}, False),
        ),
        ("kinprior default, CA only", kinprior_estimator(None, False)),
        ("kinprior default (CA + stationary)", kinprior_estimator(None)),
    ):
        ls = est(tracks)
        d = np.concatenate([np.linalg.norm(v - r, axis=1) for v, r in zip(ls.velocity_all, rep)])
        print(f"| {name} | {np.median(d):.3f} | {d.mean():.3f} | {np.percentile(d, 90):.3f} |")


def noisy_truth(sigma_m: float, seed: int = 0) -> None:
    """Closed-form motions, 10 Hz, 15 s, white noise: velocity MAE over all rows."""
    rng = np.random.default_rng(seed)
    t = np.arange(150) * 0.1
    motions = {}
    w = 12.0 / 25.0
    motions["circle r25 v12"] = (
        np.c_[25 * np.sin(w * t), 25 * (1 - np.cos(w * t))],
        np.c_[12 * np.cos(w * t), 12 * np.sin(w * t)],
    )
    motions["straight accel"] = (np.c_[5 * t + 0.5 * 1.5 * t**2, 0 * t], np.c_[5 + 1.5 * t, 0 * t])
    motions["lane change"] = (
        np.c_[15 * t, 1.75 * (1 - np.cos(2 * np.pi * t / 6))],
        np.c_[15 + 0 * t, 1.75 * 2 * np.pi / 6 * np.sin(2 * np.pi * t / 6)],
    )
    sp = 6 + 4 * np.sin(2 * np.pi * t / 10)  # speed profile 2..10 m/s
    motions["stop and go"] = (np.c_[np.cumsum(sp) * 0.1 - sp[0] * 0.1, 0 * t], np.c_[sp, 0 * t])
    motions["parked"] = (np.zeros((t.size, 2)), np.zeros((t.size, 2)))
    print(
        f"\nNoisy truth: 10 Hz, 15 s, white position noise {sigma_m} m, "
        "velocity MAE |dv| (m/s) over all rows / at the last row (20 draws)"
    )
    ests = {
        "kinprior former default": kinprior_estimator({"vehicle": FORMER_VEHICLE}, False),
        "kinprior default, CA only": kinprior_estimator(None, False),
        "kinprior default (CA + stationary)": kinprior_estimator(None),
    }
    print("| motion | " + " | ".join(ests) + " |")
    print("| --- |" + " ---: |" * len(ests))
    for mname, (p, v) in motions.items():
        tracks = [Track(f"{mname}-{k}", t, p + rng.normal(0, sigma_m, p.shape)) for k in range(20)]
        cells = []
        for est in ests.values():
            ls = est(tracks)
            all_rows = np.mean([np.linalg.norm(va - v, axis=1).mean() for va in ls.velocity_all])
            last = np.mean([np.linalg.norm(va[-1] - v[-1]) for va in ls.velocity_all])
            cells.append(f"{all_rows:.3f} / {last:.3f}")
        print(f"| {mname} | " + " | ".join(cells) + " |")


def tune(futures: Windows) -> None:
    print("\nTuning on the training split (CV ADE ratio to the best naive, time base), CA only:")
    grid_p, grid_ratio = (0.1, 0.2, 0.3, 0.5), (4.0, 5.0, 6.0, 6.67, 8.0, 10.0, 20.0)
    naive = evaluate(futures, {f"naive {k}": naive_estimator(k) for k in ("whole", "last 0.5 s")})
    best = min(r["CV ADE time"] for r in naive.values())
    print(
        "| sigma_position_m \\ sigma_jerk / sigma_position (1/s^2) | " + " | ".join(f"{r:g}" for r in grid_ratio) + " |"
    )
    print("| --- |" + " ---: |" * len(grid_ratio))
    for sp in grid_p:
        cells = []
        for ratio in grid_ratio:
            nz = SmootherNoise(sp, sp * ratio, 15.0, 2.0)
            r = evaluate(futures, {"k": kinprior_estimator({"vehicle": nz}, False)})["k"]
            cells.append(f"{r['CV ADE time'] / best:.4f}")
        print(f"| {sp} | " + " | ".join(cells) + " |", flush=True)


def experimental_ca(
    history: list[Track],
    sigma_position_m: float,
    sigma_along_mps3: float,
    sigma_cross_mps3: float,
    huber: float | None = None,
) -> LastStates:
    """Causal CA filter with heading-aligned jerk noise (and optionally a Huber-weighted update),
    6 states ``[x, vx, ax, y, vy, ay]``, for the diagnostics only (not in kinprior): the jerk
    covariance ``R(psi) diag(q_along, q_cross) R(psi)^T`` (x) the 1-D CA ``Q(dt)``, with ``psi``
    the heading of the predicted velocity (isotropic below 1 m/s). Huber: ``R`` is inflated by
    ``m / c`` where the Mahalanobis norm of the innovation ``m > c``."""
    t0 = time.perf_counter()
    t = np.stack([tr.timestamps_s for tr in history])
    p = np.stack([tr.positions_m for tr in history])
    N, T = t.shape
    z = p - p[:, :1]
    x = np.zeros((N, 6))
    P = np.zeros((N, 6, 6))
    for b in (0, 3):
        P[:, b, b], P[:, b + 1, b + 1], P[:, b + 2, b + 2] = sigma_position_m**2, 15.0**2, 2.0**2
    H = np.zeros((2, 6))
    H[0, 0] = H[1, 3] = 1.0
    R = np.eye(2) * sigma_position_m**2

    def update(x, P, zk):
        S = H @ P @ H.T + R
        y = zk - x[:, [0, 3]]
        if huber is not None:
            m = np.sqrt(np.einsum("ni,nij,nj->n", y, np.linalg.inv(S), y))
            S = H @ P @ H.T + R * np.maximum(m / huber, 1.0)[:, None, None]
        K = P @ H.T @ np.linalg.inv(S)
        x = x + np.einsum("nij,nj->ni", K, y)
        P = P - K @ H @ P
        return x, 0.5 * (P + P.transpose(0, 2, 1))

    x, P = update(x, P, z[:, 0])
    for k in range(1, T):
        d = t[:, k] - t[:, k - 1]
        F1 = np.zeros((N, 3, 3))
        F1[:, 0, 0] = F1[:, 1, 1] = F1[:, 2, 2] = 1.0
        F1[:, 0, 1] = F1[:, 1, 2] = d
        F1[:, 0, 2] = d * d / 2
        Q1 = np.stack(
            [
                np.stack([d**5 / 20, d**4 / 8, d**3 / 6], -1),
                np.stack([d**4 / 8, d**3 / 3, d**2 / 2], -1),
                np.stack([d**3 / 6, d**2 / 2, d], -1),
            ],
            -2,
        )
        F = np.zeros((N, 6, 6))
        F[:, :3, :3] = F[:, 3:, 3:] = F1
        x = np.einsum("nij,nj->ni", F, x)
        speed = np.hypot(x[:, 1], x[:, 4])
        moving = speed > 1.0
        c = np.where(moving, x[:, 1] / np.maximum(speed, 1e-9), 1.0)
        s = np.where(moving, x[:, 4] / np.maximum(speed, 1e-9), 0.0)
        qa, qc = sigma_along_mps3**2, np.where(moving, sigma_cross_mps3**2, sigma_along_mps3**2)
        Qxy = np.stack(
            [
                np.stack([qa * c * c + qc * s * s, (qa - qc) * c * s], -1),
                np.stack([(qa - qc) * c * s, qa * s * s + qc * c * c], -1),
            ],
            -2,
        )
        Q = np.einsum("nab,nij->naibj", Qxy, Q1).reshape(N, 6, 6)
        P = F @ P @ F.transpose(0, 2, 1) + Q
        x, P = update(x, P, z[:, k])
    sec = time.perf_counter() - t0
    return LastStates(x[:, [0, 3]] + p[:, 0], x[:, [1, 4]], np.zeros(N), np.full(N, np.nan), sec, [])


def imm_estimator(sigma_position_m: float, sigma_jerks_mps3: tuple[float, ...]) -> Callable:
    """kinprior.smoothing.imm: filterpy's IMMEstimator over CA modes, one track at a time."""
    from kinprior.smoothing.imm import IMMNoise, filter_track_imm

    def run(tracks: list[Track]) -> LastStates:
        t0 = time.perf_counter()
        sm = [filter_track_imm(tr, IMMNoise(sigma_position_m, sigma_jerks_mps3)) for tr in tracks]
        sec = time.perf_counter() - t0
        return LastStates(
            np.array([s.position_m[-1] for s in sm]),
            np.array([s.velocity_mps[-1] for s in sm]),
            np.zeros(len(tracks)),
            np.full(len(tracks), np.nan),
            sec,
            [s.velocity_mps for s in sm],
        )

    return run


def descriptor_change(history: list[Track]) -> None:
    """The SIPTraj physics descriptor (normalised, world frame) of each history's last state:
    former default vs the current default."""
    from kinprior.smoothing.descriptor import DESCRIPTOR_CLIP, DESCRIPTOR_FIELDS, describe_smoothed

    old = describe_smoothed(
        smooth_tracks(history, noise={"vehicle": FORMER_VEHICLE}, detect_stationary=False)
    ).normalised
    new = describe_smoothed(smooth_tracks(history)).normalised
    print(
        f"\nDescriptor of the last state, {len(history)} histories: mean |new - former| per entry "
        f"(normalised) and share at the clip (former -> new)"
    )
    for j, name in enumerate(DESCRIPTOR_FIELDS):

        def at_clip(d, j=j):
            return 100 * np.mean(np.abs(d[:, j]) >= DESCRIPTOR_CLIP)

        print(
            f"  {name:<10} {np.abs(new[:, j] - old[:, j]).mean():.4f}   "
            f"clip {at_clip(old):.1f} % -> {at_clip(new):.1f} %   "
            f"mean |entry| {np.abs(old[:, j]).mean():.4f} -> {np.abs(new[:, j]).mean():.4f}"
        )


def diagnostics(split: str, max_scenarios: int | None) -> None:
    """Why the former default was hardly better than a naive estimate on AV1 (docs/smoothing.md)."""
    win, _ = av1_windows(split, max_scenarios)
    hist = win.history
    full = [
        Track(tr.track_id, np.r_[tr.timestamps_s, ft], np.r_[tr.positions_m, fp], "vehicle")
        for tr, ft, fp in zip(hist, win.future_t_s, win.future_m)
    ]
    est: dict[str, Callable] = {
        "naive last 0.5 s": naive_estimator("last 0.5 s"),
        "kinprior former default (0.1 m, 2 m/s^3)": kinprior_estimator({"vehicle": FORMER_VEHICLE}, False),
        "kinprior default, CA only": kinprior_estimator(None, False),
    }

    def oracle(noise):
        def run(tracks):
            sm = smooth_tracks(full, noise={"vehicle": noise}, detect_stationary=False)
            return LastStates(
                np.array([s.position_m[HISTORY - 1] for s in sm]),
                np.array([s.velocity_mps[HISTORY - 1] for s in sm]),
                np.zeros(len(sm)),
                np.full(len(sm), np.nan),
                0.0,
                [],
            )

        return run

    est["end effect: RTS state at the last history row using the future too (not causal), default noise"] = oracle(
        DEFAULT_NOISE["vehicle"]
    )
    for sa, sc in ((2.0, 2.0), (2.0, 1.0), (3.0, 0.5)):
        est[f"heading-aligned jerk noise, along {sa} / cross {sc} m/s^3 (0.3 m)"] = lambda tr, sa=sa, sc=sc: (
            experimental_ca(tr, 0.3, sa, sc)
        )
    est["Huber update c = 2 (0.3 m, 2 m/s^3)"] = lambda tr: experimental_ca(tr, 0.3, 2.0, 2.0, huber=2.0)
    for sj in ((0.3, 3.0), (1.0, 6.0)):
        sp = 0.3 if sj[0] < 1 else 0.5
        est[f"IMM over CA, jerk {sj} m/s^3 ({sp} m)"] = imm_estimator(sp, sj)
    print_table(f"Diagnostics, Argoverse 1 AGENT, {len(hist)} scenarios", evaluate(win, est))
    # measurement noise: whiteness and tails of the innovations of the default CA filter over 5 s
    from kinprior.smoothing.batched import pack_tracks, smooth_batch

    packed = pack_tracks(full, [DEFAULT_NOISE["vehicle"]] * len(full))
    packed.pop("origins")
    res = smooth_batch(**packed)
    nu = res.innovation[:, 5:] / np.sqrt(res.innovation_var[:, 5:, None])  # after the filter settles
    a = nu - nu.mean(axis=1, keepdims=True)
    rho = [
        float((a[:, :-lag] * a[:, lag:]).sum() / np.sqrt((a[:, :-lag] ** 2).sum() * (a[:, lag:] ** 2).sum()))
        for lag in (1, 2, 3)
    ]
    print(
        f"\nnormalised innovations of the default CA filter over all 50 frames (rows 5-49): std {nu.std():.2f}, "
        f"lag-1/2/3 autocorrelation {rho[0]:.2f} / {rho[1]:.2f} / {rho[2]:.2f} (white: 0), "
        f"share beyond 3 sigma {100 * (np.abs(nu) > 3).mean():.2f} % (Gaussian: 0.27 %)"
    )
    steps = np.diff(np.stack([tr.timestamps_s for tr in full]), axis=1)
    print(
        f"time steps: median {np.median(steps):.3f} s, p99 {np.percentile(steps, 99):.3f} s, max {steps.max():.3f} s; "
        f"scenarios with a step > 0.15 s: {100 * (steps > 0.15).any(axis=1).mean():.1f} %; "
        f"mean history step > 0.105 s: {100 * (steps[:, : HISTORY - 1].mean(axis=1) > 0.105).mean():.1f} %"
    )


def on_frame_clock(history: list[Track]) -> list[Track]:
    """The histories with row k at ``k * 0.1 s`` instead of their real timestamps."""
    return [
        Track(tr.track_id, np.arange(tr.timestamps_s.size) * NOMINAL_DT_S, tr.positions_m, tr.object_class)
        for tr in history
    ]


def frame_clock(win: Windows, noises: dict[str, SmootherNoise | None]) -> None:
    """A third protocol: the histories handed over *without* their real timestamps, on a frame
    clock (row k at ``k * 0.1 s``), and CV rolled out at ``k * 0.1 s``: every estimate is then in
    metres per nominal frame time, as a benchmark that indexes frames sees it. (The issue's own
    figures match this protocol: raw last step 4.49 m, mean of the last 0.5 s 2.70 m.)"""
    clocked = on_frame_clock(win.history)
    tau = np.broadcast_to(NOMINAL_DT_S * np.arange(1, FUTURE + 1), win.future_t_s.shape)
    ests: dict[str, Callable] = {f"naive {k}": naive_estimator(k) for k in ("last step", "whole", "last 0.5 s")}
    for name, noise in noises.items():
        ests[name] = kinprior_estimator(None if noise is None else {"vehicle": noise})
    ests["describe (CLI, generic table)"] = describe_cli
    ade = {}
    for name, est in ests.items():
        ls = est(clocked)
        ade[name] = float(np.linalg.norm(rollout(ls, tau, False) - win.future_m, axis=-1).mean())
    best = min(v for k, v in ade.items() if k.startswith("naive"))
    print(f"\nArgoverse 1 AGENT, {len(clocked)} scenarios on a frame clock (rows at k * 0.1 s, CV to k * 0.1 s)")
    print("| estimator | CV ADE (m) | ratio to the best naive |")
    print("| --- | ---: | ---: |")
    for name, v in ade.items():
        print(f"| {name} | {v:.3f} | {v / best:.3f} |")


def linear_bound(held: Windows, train: Windows) -> None:
    """The best any *linear* estimator can do on the frame clock. With every step 0.1 s, a Kalman
    filter with any constant model, noise and prior (CA, Singer, CV, any sigma) ends at a fixed
    linear function of the 20 positions: with ``z_i = p_i - p_19``,
    ``p = p_19 + sum_i (a_i z_i + c_i J z_i)``, ``v = sum_i (b_i z_i + d_i J z_i)`` (``J`` the
    90-degree rotation; 80 weights, equivariant to rotations and translations). The weights
    minimising the CV ADE itself are fitted on the training scenarios (L-BFGS, float64, from 0)
    and evaluated on the held-out ones; the fit's training ADE is a lower bound for the
    training split, its held-out ADE what the best linear estimator reaches unseen."""
    import torch

    tau = torch.tensor(NOMINAL_DT_S * np.arange(1, FUTURE + 1))

    def tensors(win: Windows) -> tuple[torch.Tensor, torch.Tensor]:
        """-> [z, J z] (N, 20, 2, 2) and the future relative to p_19 (N, 30, 2)."""
        p = np.stack([tr.positions_m for tr in win.history])  # (N, 20, 2)
        z = torch.tensor(p - p[:, -1:])
        return torch.stack([z, torch.stack([-z[..., 1], z[..., 0]], -1)], 2), torch.tensor(win.future_m - p[:, -1:])

    def ade(zz, fut, w) -> torch.Tensor:  # zz (N, 20, 2 [z, Jz], 2); w (2 [pos, vel], 20, 2)
        pos, vel = torch.einsum("nirc,kir->knc", zz, w)
        return torch.linalg.norm(pos[:, None] + tau[None, :, None] * vel[:, None] - fut, dim=-1).mean()

    zz_tr, fut_tr = tensors(train)
    zz_te, fut_te = tensors(held)
    w = torch.zeros(2, HISTORY, 2, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([w], max_iter=400, line_search_fn="strong_wolfe", tolerance_grad=1e-10)

    def closure():
        opt.zero_grad()
        loss = ade(zz_tr, fut_tr, w)
        loss.backward()
        return loss

    for _ in range(4):
        opt.step(closure)
    clock = on_frame_clock(held.history + train.history)
    n_held = len(held.history)
    print(
        f"\nThe best linear estimator on the frame clock ({len(train.history)} training scenarios fit, "
        f"{n_held} held out)"
    )
    print("| estimator | CV ADE training (m) | ratio | CV ADE held out (m) | ratio |")
    print("| --- | ---: | ---: | ---: | ---: |")
    futs = np.concatenate([held.future_m, train.future_m])
    taus = np.broadcast_to(NOMINAL_DT_S * np.arange(1, FUTURE + 1), futs.shape[:2])
    rows = {}
    for name, est in (
        ("naive last 0.5 s", naive_estimator("last 0.5 s")),
        ("kinprior default", kinprior_estimator(None)),
    ):
        err = np.linalg.norm(rollout(est(clock), taus, False) - futs, axis=-1).mean(1)
        rows[name] = (float(err[n_held:].mean()), float(err[:n_held].mean()))
    with torch.no_grad():
        rows["best linear (80 weights fitted to the training ADE)"] = (
            float(ade(zz_tr, fut_tr, w)),
            float(ade(zz_te, fut_te, w)),
        )
    base = rows["naive last 0.5 s"]
    for name, (a, b) in rows.items():
        print(f"| {name} | {a:.3f} | {a / base[0]:.3f} | {b:.3f} | {b / base[1]:.3f} |")


def siptraj_bench(n_scenes: int, seed: int = 0) -> None:
    """What the new default changes for SIPTraj's synthetic benchmark (the demo): its observation
    model (siptraj.data.bench.scene.observe: white noise 0.10 m for vehicles, 5 % missed rows, the cpu
    preset's 0.2 s steps) smoothed with each estimator; the last history state of every vehicle
    against the simulated truth, and the descriptor entries that change."""
    from kinprior.smoothing.descriptor import describe_smoothed
    from siptraj.config import SIPTrajConfig
    from siptraj.data.bench.scene import MISS_PROB, NOISE_M, SIM_DT_S, WARMUP_STEPS, simulate

    cfg = SIPTrajConfig.preset("cpu")
    rng = np.random.default_rng(seed)
    f = int(round(cfg.data.dt_s / SIM_DT_S))
    now = WARMUP_STEPS + (cfg.data.history_steps - 1) * f
    idx_h = now - f * np.arange(cfg.data.history_steps - 1, -1, -1)
    idx_f = now + f * np.arange(1, cfg.data.future_steps + 1)
    tracks, v_true, fut = [], [], []
    for _ in range(n_scenes):
        truth = simulate(rng, now + cfg.data.future_steps * f + 2, None)
        for a, cls in enumerate(truth.classes):
            if cls != "vehicle":
                continue
            obs = truth.centre_m[a, idx_h] + rng.normal(0.0, NOISE_M[cls], (idx_h.size, 2))
            keep = rng.random(idx_h.size) > MISS_PROB
            keep[-1] = True
            obs[~keep] = np.nan
            tracks.append(Track(f"{len(tracks)}", idx_h * SIM_DT_S, obs, cls))
            v_true.append((truth.centre_m[a, now + 1] - truth.centre_m[a, now - 1]) / (2 * SIM_DT_S))
            fut.append(truth.centre_m[a, idx_f])
    v_true, fut = np.array(v_true), np.array(fut)
    tau = (idx_f - now) * SIM_DT_S
    print(
        f"\nSIPTraj synthetic benchmark (cpu preset: {cfg.data.history_steps} steps of {cfg.data.dt_s} s, "
        f"vehicle noise {NOISE_M['vehicle']} m), {len(tracks)} vehicles of {n_scenes} scenes, "
        "last history state vs truth"
    )
    print(
        "| estimator | velocity error (m/s) mean / p90 | CV ADE (m) | "
        "descriptor mean abs change vs former default [v, ax, ay, hx, hy, kappa] (normalised) | stationary |"
    )
    print("| --- | ---: | ---: | --- | ---: |")
    ref = None
    for name, noise, stat in (
        ("kinprior former default", {"vehicle": FORMER_VEHICLE}, False),
        ("kinprior default, CA only", None, False),
        ("kinprior default (CA + stationary)", None, True),
    ):
        sm = smooth_tracks(tracks, noise=noise, detect_stationary=stat)
        v = np.array([st.velocity_mps[-1] for st in sm])
        p = np.array([st.position_m[-1] for st in sm])
        err = np.linalg.norm(v - v_true, axis=1)
        ade = np.linalg.norm(p[:, None] + v[:, None] * tau[None, :, None] - fut, axis=-1).mean()
        d = describe_smoothed(sm).normalised
        ref = d if ref is None else ref
        change = " ".join(f"{x:.3f}" for x in np.abs(d - ref).mean(axis=0))
        n_stat = sum("stationary" in st.flags for st in sm)
        print(f"| {name} | {err.mean():.3f} / {np.percentile(err, 90):.3f} | {ade:.3f} | {change} | {n_stat} |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--split", choices=("val", "all"), default="val", help="AV1 scenarios to evaluate (default: held out)"
    )
    parser.add_argument("--max-scenarios", type=int, default=None, help="subsample AV1 (quick runs)")
    parser.add_argument("--tune", action="store_true", help="also print the noise grid on the AV1 training split")
    parser.add_argument(
        "--only", choices=("av1", "av2", "kitti", "synthetic", "diagnostics", "siptraj", "linear-bound"), default=None
    )
    parser.add_argument("--scenes", type=int, default=60, help="synthetic SIPTraj scenes for --only siptraj")
    args = parser.parse_args(argv)
    if not SHARED.is_dir():
        print(f"{SHARED} not found: nothing to validate")
        return 0
    print(f"vehicle default: {DEFAULT_NOISE['vehicle']}")
    if args.only == "diagnostics":
        diagnostics(args.split, args.max_scenarios)
        return 0
    if args.only == "siptraj":
        siptraj_bench(args.scenes)
        return 0
    if args.only == "linear-bound":
        held, train = av1_windows("val", None)
        linear_bound(held, av1_training_windows(train))
        return 0
    if args.only in (None, "av1"):
        win, train = av1_windows(args.split, args.max_scenarios)
        fitted = fit_noise(train)
        print_table(
            f"Argoverse 1 AGENT, {len(win.history)} {'held-out' if args.split == 'val' else ''} scenarios "
            f"(fit_noise on {len(train)} training histories)",
            evaluate(win, estimators_for(fitted, True)),
        )
        descriptor_change(win.history)
        frame_clock(
            win,
            {
                "kinprior default (CA + stationary)": None,
                "kinprior 0.3 m, 3 m/s^3": SmootherNoise(0.3, 3.0),
                "kinprior 0.4 m, 4 m/s^3": SmootherNoise(0.4, 4.0),
                "kinprior 0.2 m, 2 m/s^3": SmootherNoise(0.2, 2.0),
            },
        )
        if args.split == "val" and not args.max_scenarios:
            linear_bound(win, av1_training_windows(train))
        # frame rate: a history whose mean step is > 0.105 s was logged below 9.5 Hz (dropped sweeps)
        mean_dt = np.array([np.diff(tr.timestamps_s).mean() for tr in win.history])
        for name, sel in (
            ("regular rate (mean step <= 0.105 s)", mean_dt <= 0.105),
            ("below 9.5 Hz (mean step > 0.105 s)", mean_dt > 0.105),
        ):
            idx = np.flatnonzero(sel)
            sub = Windows([win.history[i] for i in idx], win.future_t_s[idx], win.future_m[idx])
            span = (sub.future_t_s[:, -1] - np.array([tr.timestamps_s[-1] for tr in sub.history])).mean()
            print_table(
                f"Argoverse 1 AGENT, {name}: {idx.size} scenarios, 30 future frames span {span:.2f} s on average",
                evaluate(sub, estimators_for(fitted, False)),
            )
        if args.tune:
            tune(av1_training_windows(train))
    if args.only in (None, "av2"):
        scen = next((SHARED / "av2" / "motion_forecasting").glob("*/scenario_*.parquet"), None)
        from kinprior.io import read_av2_scenario, read_av2_sensor_log

        if scen is not None:
            tracks = read_av2_scenario(scen)
            fitted = fit_noise([t for t in tracks if t.object_class == "vehicle"])
            argo_velocity(scen, fitted)
            win = windows_of(tracks)
            print_table(
                f"AV2 scenario, {len(win.history)} vehicle windows", evaluate(win, estimators_for(fitted, False))
            )
        for log in sorted(p for p in (SHARED / "av2" / "sensor").iterdir() if p.is_dir()):
            tracks = read_av2_sensor_log(log)
            win = windows_of(tracks)
            fitted = fit_noise([t for t in tracks if t.object_class == "vehicle"])
            print_table(
                f"AV2 sensor log {log.name[:8]}, {len(win.history)} vehicle windows",
                evaluate(win, estimators_for(fitted, False)),
            )
    if args.only in (None, "kitti"):
        from kinprior.io.kitti import read_kitti_tracking

        tracks = []
        for lab in sorted((SHARED / "kitti_tracking" / "label_02").glob("*.txt")):
            tracks += [
                Track(f"{lab.stem}/{t.track_id}", t.timestamps_s, t.positions_m, t.object_class)
                for t in read_kitti_tracking(lab)
            ]
        win = windows_of(tracks)
        fitted = fit_noise([t for t in tracks if t.object_class == "vehicle"])
        print_table(
            f"KITTI 0000-0010, {len(win.history)} vehicle windows", evaluate(win, estimators_for(fitted, False))
        )
        (k3,) = [
            t for t in read_kitti_tracking(SHARED / "kitti_tracking" / "label_02" / "0003.txt") if t.track_id == "3"
        ]
        print(
            "\nKITTI 0003 track 3 (parked): last state speed; curvature and its descriptor entry without the gate "
            "(kinematics.curvature of the smoothed v, a; normalised and clipped) and with it"
        )
        from kinprior import kinematics as K
        from kinprior.smoothing.descriptor import DESCRIPTOR_CLIP, describe_smoothed, descriptor_scales

        scale = descriptor_scales("vehicle").curvature_1pm
        for name, noise, stat in (
            ("former default", {"vehicle": FORMER_VEHICLE}, False),
            ("default, CA only", None, False),
            ("default (CA + stationary)", None, True),
        ):
            (st,) = smooth_tracks([k3], noise=noise, detect_stationary=stat)
            d = describe_smoothed([st])
            raw = float(K.curvature(st.velocity_mps[-1:], st.acceleration_mps2[-1:])[0])
            print(
                f"  {name:<28} {st.speed_mps[-1]:.3f} m/s | ungated {raw:+.4f} 1/m, "
                f"entry {np.clip(raw / scale, -DESCRIPTOR_CLIP, DESCRIPTOR_CLIP):+.3f} "
                f"| gated {st.curvature_1pm[-1]:+.4f} 1/m, entry {d.normalised[0, 5]:+.3f} | {st.flags}"
            )
    if args.only in (None, "synthetic"):
        for sigma in (0.05, 0.1):
            noisy_truth(sigma)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
