"""Goal anchors: k-means on training endpoints, per target class, stored with the model."""

from __future__ import annotations

import numpy as np

from kinprior.core.limits import AGENT_CLASSES

__all__ = ["fit_anchors", "fit_class_anchors", "kmeans"]


def kmeans(points: np.ndarray, k: int, seed: int = 0, iterations: int = 50) -> np.ndarray:
    """k-means++ seeding then Lloyd iterations. (n, 2) -> (k, 2); needs n >= k distinct-ish points.

    Empty clusters are re-seeded at the point farthest from its centre, so exactly k centres come back.
    """
    pts = np.asarray(points, np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or not np.isfinite(pts).all():
        raise ValueError(f"endpoints: expected finite (n, 2), got shape {pts.shape}")
    if pts.shape[0] < k:
        raise ValueError(f"endpoints: need at least {k} points for {k} anchors, got {pts.shape[0]}")
    rng = np.random.default_rng(seed)
    centres = [pts[rng.integers(pts.shape[0])]]
    d2 = ((pts - centres[0]) ** 2).sum(-1)
    for _ in range(1, k):
        p = d2 / d2.sum() if d2.sum() > 0 else np.full(len(pts), 1.0 / len(pts))
        centres.append(pts[rng.choice(len(pts), p=p)])
        d2 = np.minimum(d2, ((pts - centres[-1]) ** 2).sum(-1))
    c = np.array(centres)
    for _ in range(iterations):
        dist = ((pts[:, None] - c[None]) ** 2).sum(-1)
        lab = dist.argmin(1)
        new = c.copy()
        for j in range(k):
            sel = pts[lab == j]
            if len(sel):
                new[j] = sel.mean(0)
            else:
                new[j] = pts[dist[np.arange(len(pts)), lab].argmax()]
        if np.allclose(new, c):
            break
        c = new
    return c


def fit_anchors(endpoints_m: np.ndarray, n_anchors: int, seed: int = 0) -> np.ndarray:
    """(n, 2) target-frame endpoints -> (P, 2) anchors, sorted by distance (stable order)."""
    c = kmeans(endpoints_m, n_anchors, seed)
    return c[np.lexsort((np.arctan2(c[:, 1], c[:, 0]), np.linalg.norm(c, axis=1)))]


def fit_class_anchors(
    endpoints_m: np.ndarray, classes: list[str], n_anchors: int, seed: int = 0, fallback: np.ndarray | None = None
) -> np.ndarray:
    """Anchors per kinprior class: (len(AGENT_CLASSES), P, 2).

    A class with fewer than ``4 * n_anchors`` endpoints gets the anchors of all endpoints (or
    ``fallback`` where even those are too few).
    """
    endpoints_m = np.asarray(endpoints_m, np.float64)
    classes = np.asarray(classes)
    pooled = fit_anchors(endpoints_m, n_anchors, seed) if len(endpoints_m) >= n_anchors else fallback
    if pooled is None:
        raise ValueError(f"endpoints: need at least {n_anchors} endpoints, got {len(endpoints_m)}")
    out = np.empty((len(AGENT_CLASSES), n_anchors, 2))
    for i, cls in enumerate(AGENT_CLASSES):
        sel = endpoints_m[classes == cls]
        out[i] = fit_anchors(sel, n_anchors, seed) if len(sel) >= 4 * n_anchors else pooled
    return out
