"""The deformable attention's two ways to sample and pool: the gather of channels-last rows
(``sample_and_pool``) against ``grid_sample`` and pooling, values and gradients, inside, across
and beyond the map's edge; the corners by hand; the layer on both paths; the adapter's layout."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from siptraj.config import GATHER_MIN_CHANNELS
from siptraj.model.layers.deformable import (
    DeferredBEV,
    DeformableBEVAttention,
    SharedRows,
    corner_rows,
    sample_and_pool,
)


def _oracle(x, grid, a):
    """``grid_sample`` (torch's kernel, zeros outside, align_corners=False), then the pooling."""
    B, C = x.shape[:2]
    _, Lq, h, s = a.shape
    sampled = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    pooled = torch.einsum("bdqhs,bqhs->bqhd", sampled.view(B, C, Lq, h, s), a)
    ones = torch.ones(B, 1, *x.shape[2:], dtype=x.dtype)
    share = F.grid_sample(ones, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return pooled, torch.einsum("bqhs,bqhs->bqh", share.view(B, Lq, h, s), a)[..., None]


def _inputs(channels_last: bool, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    B, C, H, W, Lq, h, s = 2, 20, 5, 7, 6, 2, 3
    x = torch.randn(B, C, H, W, generator=g, dtype=torch.float64)
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    # points inside, across the edge and far outside (|g| up to 1.6), plus exact cell centres
    grid = torch.rand(B, Lq, h * s, 2, generator=g, dtype=torch.float64) * 3.2 - 1.6
    grid[0, 0, 0] = torch.tensor([(2 * 3 + 1) / 7 - 1, (2 * 1 + 1) / 5 - 1])  # the centre of cell (1, 3)
    grid[0, 0, 1] = torch.tensor([-1.0, -1.0])  # the map's corner
    a = torch.softmax(torch.randn(B, Lq, h, s, generator=g, dtype=torch.float64), -1)
    return x.requires_grad_(), grid.requires_grad_(), a.requires_grad_()


@pytest.mark.parametrize("channels_last", [True, False], ids=["channels_last", "nchw"])
def test_sample_and_pool_equals_grid_sample_then_pooling(channels_last):
    x, grid, a = _inputs(channels_last)
    pooled, share = sample_and_pool(x, grid, a)
    ref_pooled, ref_share = _oracle(x, grid, a)
    torch.testing.assert_close(pooled, ref_pooled, rtol=0, atol=1e-12)
    torch.testing.assert_close(share, ref_share, rtol=0, atol=1e-12)
    assert ref_share.min() < 0.05 and ref_share.max() > 0.8  # heads inside, across and beyond the edge
    w = torch.randn_like(pooled)
    ws = torch.randn_like(share)
    got = torch.autograd.grad((pooled * w).sum() + (share * ws).sum(), (x, grid, a))
    want = torch.autograd.grad((ref_pooled * w).sum() + (ref_share * ws).sum(), (x, grid, a))
    for name, g1, g2 in zip(("map", "grid", "weights"), got, want):
        torch.testing.assert_close(g1, g2, rtol=1e-9, atol=1e-10, msg=name)


def test_shared_rows_give_every_gathers_gradient_summed():
    """Three gathers of one channels-last map through SharedRows (one gradient buffer) against
    grid_sample and pooling: values, and the gradients of the map, the points and the weights;
    one more gather that never reaches the loss adds nothing."""
    x, _, _ = _inputs(channels_last=True)
    cases = [_inputs(channels_last=True, seed=k)[1:] for k in (1, 2, 3)]
    shared = SharedRows(x)
    got_out = [sample_and_pool(x, grid, a, shared) for grid, a in cases]
    sample_and_pool(x, *cases[0], shared)  # unused: its backward never runs
    want_out = [_oracle(x, grid, a) for grid, a in cases]
    g = torch.Generator().manual_seed(9)
    weights = [
        (torch.randn(p.shape, generator=g, dtype=p.dtype), torch.randn(s.shape, generator=g, dtype=s.dtype))
        for p, s in want_out
    ]
    inputs = [x] + [t for case in cases for t in case]

    def loss(outs):
        return sum((p * wp).sum() + (s * ws).sum() for (p, s), (wp, ws) in zip(outs, weights))

    for (p1, s1), (p2, s2) in zip(got_out, want_out):
        torch.testing.assert_close(p1, p2, rtol=0, atol=1e-12)
        torch.testing.assert_close(s1, s2, rtol=0, atol=1e-12)
    got = torch.autograd.grad(loss(got_out), inputs)
    want = torch.autograd.grad(loss(want_out), inputs)
    assert got[0].abs().max() > 0
    for k, (g1, g2) in enumerate(zip(got, want)):
        torch.testing.assert_close(g1, g2, rtol=1e-9, atol=1e-10, msg=f"input {k}")
    assert shared.gradient.rows is None  # handed to the map and released


def test_shared_rows_leave_nothing_behind_when_the_map_is_not_differentiated():
    """A pass that asks only for the points' and weights' gradients never runs the token's
    backward: the gathers must not fill the buffer, or a later pass over the same graph would
    hand the map those rows twice."""
    x, grid, a = _inputs(channels_last=True)
    shared = SharedRows(x)
    pooled, share = sample_and_pool(x, grid, a, shared)
    ref_pooled, ref_share = _oracle(x, grid, a)
    loss = (pooled**2).sum() + share.sum()
    torch.autograd.grad(loss, (grid, a), retain_graph=True)
    assert shared.gradient.rows is None
    got = torch.autograd.grad(loss, x)[0]
    want = torch.autograd.grad((ref_pooled**2).sum() + ref_share.sum(), x)[0]
    torch.testing.assert_close(got, want, rtol=1e-9, atol=1e-10)


def test_shared_rows_hold_no_reference_cycle():
    """The map's activations are freed by reference counting alone (no cycle through the graph):
    with the cycle collector off, the SharedRows of a finished step is gone once its outputs are."""
    import gc
    import weakref

    gc.disable()
    try:
        x, grid, a = _inputs(channels_last=True)
        shared = SharedRows(x)
        pooled, _ = sample_and_pool(x, grid, a, shared)
        pooled.sum().backward()
        ref = weakref.ref(shared)
        del shared, pooled
        assert ref() is None
    finally:
        gc.enable()


def test_corners_by_hand():
    """A 2 x 3 map (H = 2, W = 3): the point x = 0.25, y = 0.5 in pixel units (normalised
    ``g = ((x + 0.5) 2 / W - 1, (y + 0.5) 2 / H - 1)``) has corners (0, 0), (1, 0), (0, 1), (1, 1)
    with weights 0.375, 0.125, 0.375, 0.125; one at x = -0.75 has its left corners outside."""
    H, W = 2, 3
    pts = torch.tensor([[[(0.25 + 0.5) * 2 / W - 1, (0.5 + 0.5) * 2 / H - 1], [(-0.75 + 0.5) * 2 / W - 1, 0.0]]])
    rows, w = corner_rows(pts, H, W)
    assert rows[0, 0].tolist() == [0, 1, 3, 4]
    torch.testing.assert_close(w[0, 0], torch.tensor([0.375, 0.125, 0.375, 0.125]))
    # x = -0.75, y = 0.5: x0 = -1 is outside (weight 0); x0 + 1 = 0 keeps f_x = 0.25 of the point
    assert w[0, 1, 0] == 0 and w[0, 1, 2] == 0 and w[0, 1, 1] > 0 and w[0, 1, 3] > 0
    torch.testing.assert_close(w[0, 1].sum(), torch.tensor(0.25))


@pytest.mark.parametrize("deferred", [False, True], ids=["map", "deferred_pointwise"])
def test_the_layer_is_the_same_on_both_paths(deferred):
    """The attention with a 20-channel map (the gather path) against the same layer forced onto
    ``grid_sample`` (its threshold raised): outputs and every gradient."""
    g = torch.Generator().manual_seed(5)
    x, _, _ = _inputs(channels_last=True, seed=1)
    x = x.detach()
    layer = DeformableBEVAttention(8, 2, 3, offset_scale_m=6.0, value_channels=12 if deferred else 20).double()
    with torch.no_grad():
        layer.offsets.weight.normal_(0.0, 1.0, generator=g)
    value = (
        DeferredBEV(x, torch.randn(12, 20, generator=g, dtype=torch.float64), torch.randn(12, dtype=torch.float64))
        if deferred
        else x
    )
    query = torch.randn(2, 5, 8, generator=g, dtype=torch.float64, requires_grad=True)
    ref = torch.randn(2, 5, 2, generator=g, dtype=torch.float64) * 3.0
    bev_from_target = torch.eye(3, dtype=torch.float64).expand(2, 3, 3).clone()
    bev_from_target[:, 0, 0] = bev_from_target[:, 1, 1] = 1.0 / 3.5
    out = layer(query, ref, value, bev_from_target)
    grads = torch.autograd.grad(out.square().sum(), [query, *layer.parameters()])
    layer.gather_min_channels = 10**6
    ref_out = layer(query, ref, value, bev_from_target)
    ref_grads = torch.autograd.grad(ref_out.square().sum(), [query, *layer.parameters()])
    torch.testing.assert_close(out, ref_out, rtol=0, atol=1e-12)
    for a, b in zip(grads, ref_grads):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-10)


def test_the_cpu_preset_takes_the_gather_and_matches_grid_sample():
    """The cpu preset's conv adapter hands out a channels-last map, so its attentions gather; the
    whole model's loss and gradients match the same weights sampling by ``grid_sample`` (the
    adapter's ``channels_last`` off), within float32 rounding."""
    import siptraj
    from siptraj.training.losses import siptraj_loss

    cfg = siptraj.SIPTrajConfig.preset("cpu")
    batch = siptraj.example_batch(cfg, 2, seed=3)
    torch.manual_seed(0)
    model = siptraj.SIPTraj(cfg)
    value = model.bev_adapter(batch.bev)
    x = value.x if isinstance(value, DeferredBEV) else value
    assert x.shape[1] >= GATHER_MIN_CHANNELS and x.is_contiguous(memory_format=torch.channels_last)
    params = [p for p in model.parameters() if p.requires_grad]
    results = []
    for channels_last in (True, False):
        model.bev_adapter.channels_last = channels_last
        loss = siptraj_loss(model(batch), batch, cfg).total
        results.append((loss.detach(), torch.autograd.grad(loss, params, allow_unused=True)))
    (l1, g1), (l2, g2) = results
    torch.testing.assert_close(l1, l2, rtol=1e-5, atol=1e-6)
    scale = max(float(a.abs().max()) for a in g2 if a is not None)
    for a, b in zip(g1, g2):
        assert (a is None) == (b is None)
        if a is not None:
            assert float((a - b).abs().max()) <= 1e-4 * scale
