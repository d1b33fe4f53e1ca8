"""Smooth trajectory residuals: projection onto a cubic B-spline space over the future steps."""

from __future__ import annotations

import numpy as np
import torch


def spline_projection(n_steps: int, n_basis: int) -> torch.Tensor:
    """(T, T) matrix ``S = B (B^T B)^-1 B^T`` projecting per-step values onto the span of
    ``n_basis`` clamped cubic B-splines on uniform knots over steps 1..T.

    Applied to a per-step residual (``S @ r`` along the time axis) it keeps the part a smooth
    curve can express and drops the step-to-step wiggle that per-step regression produces (at
    5 Hz a 5 cm alternating error is a jerk of 50 m/s^3). ``n_basis >= n_steps`` gives the identity.
    """
    if n_basis >= n_steps:
        return torch.eye(n_steps)
    if n_basis < 4:
        raise ValueError(f"n_basis: a cubic B-spline needs >= 4 control points, got {n_basis}")
    from scipy.interpolate import BSpline

    k = 3
    inner = np.linspace(0.0, 1.0, n_basis - k + 1)
    knots = np.concatenate([[0.0] * k, inner, [1.0] * k])
    x = np.linspace(0.0, 1.0, n_steps)
    Bm = BSpline.design_matrix(x, knots, k).toarray()  # (T, n_basis)
    S = Bm @ np.linalg.solve(Bm.T @ Bm, Bm.T)
    return torch.tensor(S, dtype=torch.float32)
