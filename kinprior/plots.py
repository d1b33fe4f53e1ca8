"""Plots of an audit: trajectories coloured by feasibility, and per-quantity profiles."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kinprior.feasibility.audit import QUANTITIES

UNITS = {
    "speed": "m/s",
    "longitudinal_acceleration": "m/s²",
    "lateral_acceleration": "m/s²",
    "total_acceleration": "m/s²",
    "jerk": "m/s³",
    "curvature": "1/m",
    "yaw_rate": "rad/s",
}


def plot_audit(path: str | Path, trajectories_m: np.ndarray, reports: list, dt_s: float, max_lines: int = 200) -> None:
    """Write a PNG: left, the trajectories (green feasible, red infeasible, violating steps
    marked x); right, each quantity's |value| over time with its limit dashed.

    Args:
        trajectories_m: (M, T, 2).
        reports: ``(indices, AuditReport)`` pairs covering the M trajectories.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(14, 7), constrained_layout=True)
    grid = fig.add_gridspec(4, 3)
    ax_map = fig.add_subplot(grid[:, 0])
    axes = [fig.add_subplot(grid[i % 4, 1 + i // 4]) for i in range(len(QUANTITIES))]
    drawn = 0
    for idx, rep in reports:
        for j, m in enumerate(idx):
            if drawn >= max_lines:
                break
            drawn += 1
            p = trajectories_m[m]
            ok = bool(rep.feasible[j])
            ax_map.plot(p[:, 0], p[:, 1], "-", color="tab:green" if ok else "tab:red", lw=0.8, alpha=0.8)
            bad = np.zeros(p.shape[0], dtype=bool)
            for q in QUANTITIES:
                ex = rep.excess[q][j]
                n = ex.shape[-1]
                bad[p.shape[0] - n :] |= ex > 0
            if bad.any():
                ax_map.plot(p[bad, 0], p[bad, 1], "x", color="k", ms=4)
            for ax, q in zip(axes, QUANTITIES):
                v = np.abs(rep.values[q][j])
                t = np.arange(v.size) * dt_s
                ax.plot(t, v, color="tab:green" if ok else "tab:red", lw=0.6, alpha=0.6)
    for _, rep in reports[:1]:
        for ax, q in zip(axes, QUANTITIES):
            lim = rep.limit[q][0]
            top = np.nanmax(lim[np.isfinite(lim)]) if np.isfinite(lim).any() else None
            if top is not None:
                ax.axhline(top, ls="--", color="k", lw=1)
    for ax, q in zip(axes, QUANTITIES):
        ax.set_title(f"|{q}| ({UNITS[q]})", fontsize=9)
        ax.set_xlabel("t (s)", fontsize=8)
    ax_map.set_aspect("equal", adjustable="datalim")
    ax_map.set_title("trajectories: green feasible, red infeasible, x violating steps", fontsize=9)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
