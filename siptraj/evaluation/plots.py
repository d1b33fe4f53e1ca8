"""Plots of scenes (BEV, history, ground truth, modes with probabilities, infeasible steps) and training curves."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_scene(
    path: str | Path,
    bev: np.ndarray,
    bev_from_target: np.ndarray,
    hist: np.ndarray,
    hist_mask: np.ndarray,
    gt: np.ndarray,
    pred: np.ndarray,
    prob: np.ndarray,
    infeasible: np.ndarray | None = None,
    res_m: float = 1.0,
    title: str = "",
) -> None:
    """One sample in the target frame: the BEV (road + curb + paint returns, occupancy) resampled
    under the target frame, agents' histories, the ground truth, the modes (line width by
    probability; red crosses on modes the audit calls infeasible)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    ext = 1.2 * max(np.abs(gt).max(), np.abs(pred).max(), 20.0)
    n = 160
    xs = np.linspace(-ext, ext, n)
    X, Y = np.meshgrid(xs, xs, indexing="xy")
    pts = np.stack([X, Y, np.ones_like(X)], -1) @ np.asarray(bev_from_target).T
    grid = torch.tensor(pts[None, :, :, :2], dtype=torch.float32)
    img = torch.nn.functional.grid_sample(torch.tensor(np.asarray(bev, np.float32))[None], grid, align_corners=False)[
        0
    ].numpy()
    static = np.clip(img[0] + img[1] + img[2], 0, 1)
    occ = np.clip(img[3] + 0.5 * img[4] + 0.25 * img[5], 0, 1)
    rgb = np.stack([occ, static, static], -1) * 0.8
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.imshow(rgb, origin="lower", extent=(-ext, ext, -ext, ext))
    for a in range(hist.shape[0]):
        m = hist_mask[a]
        if m.any():
            ax.plot(hist[a, m, 0], hist[a, m, 1], color="white" if a else "yellow", lw=1.5 if a == 0 else 0.8)
    order = np.argsort(prob)
    for k in order:
        ax.plot(pred[k, :, 0], pred[k, :, 1], color="tab:orange", lw=0.6 + 4 * prob[k], alpha=0.9)
        ax.text(pred[k, -1, 0], pred[k, -1, 1], f"{prob[k]:.2f}", color="white", fontsize=6)
        if infeasible is not None and infeasible[k]:
            ax.plot(pred[k, -1, 0], pred[k, -1, 1], "rx", ms=8)
    ax.plot(gt[:, 0], gt[:, 1], color="lime", lw=2, label="ground truth")
    ax.set_xlim(-ext, ext)
    ax.set_ylim(-ext, ext)
    ax.set_title(title, fontsize=8)
    ax.set_xlabel("x (m, target frame)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_training(path: str | Path, log_csv: str | Path) -> None:
    """Plot the training losses and validation metrics per epoch from the ``log_csv`` training log to ``path``."""
    import csv

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(open(log_csv)))
    ep = [int(r["epoch"]) for r in rows]
    fig, axs = plt.subplots(1, 2, figsize=(9, 3.5))
    for key in ("train_nll", "train_pcar", "train_dense"):
        if key in rows[0]:
            axs[0].plot(ep, [float(r[key]) for r in rows], label=key)
    axs[0].set_xlabel("epoch")
    axs[0].legend()
    for key in ("val_mADE10", "val_mFDE10", "val_mADE5"):
        if key in rows[0]:
            axs[1].plot(ep, [float(r[key]) for r in rows], label=key)
    axs[1].set_xlabel("epoch")
    axs[1].set_ylabel("m")
    axs[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
