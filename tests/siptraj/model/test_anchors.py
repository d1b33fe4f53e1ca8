"""The goal anchors (k-means per class) and the B-spline projection of the residuals."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import siptraj
from siptraj.model.anchors import fit_class_anchors, kmeans


def test_kmeans_recovers_clusters_and_class_anchors():
    rng = np.random.default_rng(0)
    centres = np.array([[30.0, 0.0], [10.0, 10.0], [0.0, -20.0]])
    pts = np.concatenate([c + rng.normal(0, 0.3, (100, 2)) for c in centres])
    got = kmeans(pts, 3, seed=1)
    assert np.sort(np.linalg.norm(got[:, None] - centres[None], axis=-1).min(0)).max() < 0.2
    per_class = fit_class_anchors(pts, ["vehicle"] * 300, 3)
    assert per_class.shape == (5, 3, 2)
    assert np.allclose(per_class[0], per_class[3])  # pedestrians fall back to the pooled anchors
    with pytest.raises(ValueError, match="endpoints"):
        kmeans(pts[:2], 3)


def test_spline_projection_keeps_smooth_curves_and_drops_wiggle():
    from siptraj.model.layers.basis import spline_projection

    S = spline_projection(20, 8)
    assert torch.allclose(S @ S, S, atol=1e-5) and torch.allclose(S, S.T, atol=1e-6)
    t = torch.linspace(0, 1, 20)
    cubic = 3 * t**3 - 2 * t**2 + t
    assert torch.allclose(S @ cubic, cubic, atol=1e-5)
    wiggle = torch.tensor([(-1.0) ** k for k in range(20)]) * 0.05
    assert (S @ wiggle)[2:-2].abs().max() < 0.3 * 0.05 and (S @ wiggle).abs().max() < 0.8 * 0.05
    assert torch.equal(spline_projection(20, 20), torch.eye(20))
    with pytest.raises(siptraj.ConfigError, match="trajectory_basis"):
        siptraj.SIPTrajConfig().replace(trajectory_basis=3)
