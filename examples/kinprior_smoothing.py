"""A self-contained kinprior example: smoothing noisy tracks of known motion.

Generates noisy, gappy tracks of known motion (a circle, constant acceleration, a lane change,
a stop-and-go), writes them as a tracker table, runs ``kinprior describe`` on it, and measures
what smoothing buys over raw finite differences against the exact kinematics. Writes
``report.md``, ``tracks.csv``, ``describe.json`` and ``smoothing.png`` to ``--out``.

Run: ``python examples/kinprior_smoothing.py --out out/example``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kinprior import kinematics as K

__all__ = ["SyntheticTrack", "synthetic_tracks", "main"]


@dataclass
class SyntheticTrack:
    """Exact motion sampled at ``t_s`` (T,): positions (T, 2), velocity (T, 2), acceleration (T, 2)."""

    name: str
    t_s: np.ndarray
    position_m: np.ndarray
    velocity_mps: np.ndarray
    acceleration_mps2: np.ndarray


def synthetic_tracks(dt_s: float = 0.1, duration_s: float = 8.0) -> list[SyntheticTrack]:
    """Four closed-form motions, exact states included."""
    t = np.arange(0.0, duration_s + 1e-9, dt_s)
    out = []
    # circle, R = 25 m at 12 m/s: kappa 0.04 1/m, a_lat 5.76 m/s^2
    R, v = 25.0, 12.0
    w = v / R
    out.append(
        SyntheticTrack(
            "circle_r25_v12",
            t,
            np.stack([R * np.sin(w * t), R - R * np.cos(w * t)], -1),
            np.stack([v * np.cos(w * t), v * np.sin(w * t)], -1),
            np.stack([-v * w * np.sin(w * t), v * w * np.cos(w * t)], -1),
        )
    )
    # straight line, constant acceleration 1.5 m/s^2 from 5 m/s, heading 30 deg
    a, v0, th = 1.5, 5.0, math.radians(30)
    u = np.array([math.cos(th), math.sin(th)])
    s, sd = v0 * t + 0.5 * a * t**2, v0 + a * t
    out.append(
        SyntheticTrack("straight_accel", t, s[:, None] * u + 1000.0, sd[:, None] * u, np.full((t.size, 2), a) * u)
    )
    # lane change: x at 15 m/s, y = 3.5 m smoothstep over 4 s
    T = 4.0
    tau = np.clip((t - 2.0) / T, 0, 1)
    inside = (t > 2.0) & (t < 6.0)
    y = 3.5 * (3 * tau**2 - 2 * tau**3)
    yd = np.where(inside, 3.5 * (6 * tau - 6 * tau**2) / T, 0.0)
    ydd = np.where(inside, 3.5 * (6 - 12 * tau) / T**2, 0.0)
    out.append(
        SyntheticTrack(
            "lane_change",
            t,
            np.stack([15.0 * t, y], -1),
            np.stack([np.full_like(t, 15.0), yd], -1),
            np.stack([np.zeros_like(t), ydd], -1),
        )
    )
    # stop and go: speed 8 + 4 sin(0.8 t) along x
    sp = 8 + 4 * np.sin(0.8 * t)
    out.append(
        SyntheticTrack(
            "stop_and_go",
            t,
            np.stack([8 * t + 5 * (1 - np.cos(0.8 * t)), np.zeros_like(t)], -1),
            np.stack([sp, np.zeros_like(t)], -1),
            np.stack([3.2 * np.cos(0.8 * t), np.zeros_like(t)], -1),
        )
    )
    return out


def _rmse(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python examples/kinprior_smoothing.py", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/example"))
    parser.add_argument("--noise-m", type=float, default=0.1, help="position noise std (m)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    truth = synthetic_tracks()
    noisy = {}
    with open(args.out / "tracks.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["track_id", "timestamp_s", "x_m", "y_m", "object_class"])
        for tr in truth:
            z = tr.position_m + rng.normal(0.0, args.noise_m, tr.position_m.shape)
            missed = rng.random(tr.t_s.size) < 0.05
            missed[[0, -1]] = False
            noisy[tr.name] = (z, missed)
            for k in range(tr.t_s.size):
                x, y = ("", "") if missed[k] else (f"{z[k, 0]:.4f}", f"{z[k, 1]:.4f}")
                w.writerow([tr.name, f"{tr.t_s[k]:.3f}", x, y, "vehicle"])

    from kinprior.cli import main as cli_main

    code = cli_main(
        ["describe", str(args.out / "tracks.csv"), "--format", "json", "--out", str(args.out / "describe.json")]
    )
    if code != 0:
        return code
    described = {d["track_id"]: d for d in json.loads((args.out / "describe.json").read_text())["tracks"]}

    rows = []
    for tr in truth:
        d = described[tr.name]
        z, missed = noisy[tr.name]
        # raw: the section-1 definitions on the noisy positions (gaps filled by the noisy truth
        # sample, which favours the raw estimate)
        raw = K.trajectory_kinematics(z, 0.1)
        v_true_mid = K.central_average(tr.velocity_mps.T).T  # velocity at t_k + dt/2 ~ mean
        sm_speed = np.asarray(d["speed_mps"])
        sm_acc = np.asarray(d["acceleration_mps2"])
        sm_kappa = np.asarray(d["curvature_1pm"])
        inner = slice(5, -5)  # away from the track ends, where both estimators have less data
        true_speed = np.linalg.norm(tr.velocity_mps, axis=-1)
        true_kappa = K.curvature(tr.velocity_mps, tr.acceleration_mps2)
        rows.append(
            {
                "track": tr.name,
                "speed_rmse_raw_mps": _rmse((raw.speed_mps - np.linalg.norm(v_true_mid, axis=-1))[inner]),
                "speed_rmse_smoothed_mps": _rmse((sm_speed - true_speed)[inner]),
                "accel_rmse_raw_mps2": _rmse((raw.acceleration_mps2 - tr.acceleration_mps2[1:-1])[inner]),
                "accel_rmse_smoothed_mps2": _rmse((sm_acc - tr.acceleration_mps2)[inner]),
                "curvature_rmse_raw_1pm": _rmse((raw.curvature_1pm - true_kappa[1:-1])[inner]),
                "curvature_rmse_smoothed_1pm": _rmse((sm_kappa - true_kappa)[inner]),
            }
        )

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(truth), 3, figsize=(13, 2.6 * len(truth)), constrained_layout=True)
    for row, tr in zip(axes, truth):
        d = described[tr.name]
        z, missed = noisy[tr.name]
        raw = K.trajectory_kinematics(z, 0.1)
        row[0].plot(z[~missed, 0], z[~missed, 1], ".", ms=3, label="measured")
        row[0].plot(*np.asarray(d["position_m"]).T, "-", label="smoothed")
        row[0].set_title(tr.name)
        row[0].axis("equal")
        row[0].legend(fontsize=7)
        row[1].plot(tr.t_s[:-1] + 0.05, raw.speed_mps, color="0.7", label="raw differences")
        row[1].plot(tr.t_s, d["speed_mps"], label="smoothed")
        row[1].plot(tr.t_s, np.linalg.norm(tr.velocity_mps, axis=-1), "k--", label="truth")
        row[1].set_ylabel("speed (m/s)")
        row[1].legend(fontsize=7)
        row[2].plot(tr.t_s[1:-1], raw.lateral_acceleration_mps2, color="0.7", label="raw differences")
        sm = np.asarray(d["acceleration_mps2"])
        v = np.asarray(d["velocity_mps"])
        row[2].plot(tr.t_s, K.longitudinal_lateral(v, sm)[1], label="smoothed")
        row[2].plot(tr.t_s, K.longitudinal_lateral(tr.velocity_mps, tr.acceleration_mps2)[1], "k--", label="truth")
        row[2].set_ylabel("lateral accel (m/s^2)")
        row[2].set_ylim(-12, 12)
    fig.savefig(args.out / "smoothing.png", dpi=90)
    plt.close(fig)

    lines = [
        "# kinprior example: smoothing noisy tracks",
        "",
        f"Four closed-form motions at 10 Hz, position noise {args.noise_m} m, 5 % missed observations, "
        f"seed {args.seed}. Made by `python examples/kinprior_smoothing.py --out {args.out}`.",
        "",
        "RMSE against the exact kinematics, away from the track ends (raw = finite differences of the "
        "noisy positions through `kinprior.kinematics`; smoothed = `kinprior describe`):",
        "",
        "| track | speed raw | speed smoothed | accel raw | accel smoothed | curvature raw | curvature smoothed |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        lines.append(
            f"| {r['track']} | {r['speed_rmse_raw_mps']:.3f} m/s | {r['speed_rmse_smoothed_mps']:.3f} m/s | "
            f"{r['accel_rmse_raw_mps2']:.2f} m/s² | {r['accel_rmse_smoothed_mps2']:.2f} m/s² | "
            f"{r['curvature_rmse_raw_1pm']:.4f} 1/m | {r['curvature_rmse_smoothed_1pm']:.4f} 1/m |"
        )
    lines += ["", "![smoothing](smoothing.png)", ""]
    (args.out / "report.md").write_text("\n".join(lines))
    (args.out / "metrics.json").write_text(json.dumps(rows, indent=1))
    print("\n".join(lines))
    print(f"wrote {args.out / 'report.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
