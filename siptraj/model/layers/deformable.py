"""Deformable attention on a BEV feature map, in pure PyTorch (``grid_sample``, or a gather of
channels-last rows, :func:`sample_and_pool`).

For query ``q`` with reference point ``p_q`` (metres, target frame) and head ``h``::

    out_q = W_O concat_h( sum_s a_qhs W_V^h B(g(p_q + dp_qhs)) ),   a_qh. = softmax_s(W_A q)_h

where ``dp_qhs = offset_scale_m * tanh(W_P q)`` are learned offsets in metres, ``g`` maps
target-frame metres to the BEV's normalised grid (``bev_from_target``), and ``B(.)`` samples
the shared BEV value map bilinearly (zeros outside the map). Because bilinear sampling is
linear, projecting after sampling equals projecting the map first: the map is projected to
``D`` channels once per forward (:class:`~siptraj.model.modules.bev.BEVAdapter`), every deformable
attention samples that shared map, and its per-head ``W_V^h`` acts on the samples. The map is
never resampled per target.

**Two ways to sample and pool.** ``grid_sample`` reads the map channel by channel: every corner
of every point touches one cache line per channel, which on a many-channel map (the paper
preset's 256 x 128 x 128 BEV, the cpu preset's 64-channel adapter output) costs far more than
the arithmetic. :func:`sample_and_pool` reads the map channels-last instead: the bilinear
corner weights of the ``s`` points of a head, times the head's attention weights, are the
``per_sample_weights`` of one ``embedding_bag`` over the ``4 s`` corner rows (each a contiguous
run of ``C`` channels), so sampling and pooling are one pass and the ``(B, C, L_q, h, s)``
samples are never formed. It is the same sum (zeros outside the map, ``align_corners=False``),
in another order: equal to ``grid_sample`` then pooling within float rounding (tested, values
and gradients). It is used from :data:`GATHER_MIN_CHANNELS` channels up, on a map laid out
channels-last (the BEV adapter returns it so, once per forward); below that, or on a map in
another layout (whose copy per call would cost more than it saves), ``grid_sample``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from siptraj.config import GATHER_MIN_CHANNELS


@dataclass
class DeferredBEV:
    """A BEV value map whose last, pointwise (1x1) layer is applied after sampling.

    ``value = W x + b`` per cell, with ``x`` the map held here. Bilinear sampling with zero
    padding is linear, so sampling ``value`` at a point equals ``W B(x) + b B(1)``, where
    ``B(1)`` (the in-map share of the point's four bilinear weights) is 1 inside the map and
    less near and beyond its edge. :class:`DeformableBEVAttention`
    samples ``x`` and applies ``W``, ``b`` to its pooled samples, so the full-resolution
    ``D``-channel product is never formed (on the cpu preset's 64 x 64 map with D = 64 it was
    over half the adapter's multiply-adds, forward and backward).

    Shapes: x (B, C_x, H, W), weight (C_v, C_x), bias (C_v,).
    """

    x: torch.Tensor
    weight: torch.Tensor
    bias: torch.Tensor
    #: x's channels-last rows with one gradient buffer for every attention that gathers them
    #: (:class:`SharedRows`; None: each gather forms its own gradient)
    shared: SharedRows | None = None

    @property
    def channels(self) -> int:
        """C_v, the channels of the value the samples represent."""
        return self.weight.shape[0]

    def materialise(self) -> torch.Tensor:
        """(B, C_v, H, W) the full value map ``W x + b`` (for inspection and tests)."""
        return torch.einsum("vc,bchw->bvhw", self.weight, self.x) + self.bias[None, :, None, None]


# From GATHER_MIN_CHANNELS channels (siptraj.config, with the data contract: the loader lays such
# maps out channels-last) the deformable attention samples by sample_and_pool (module docstring);
# below it, by grid_sample.


def corner_rows(grid: torch.Tensor, H: int, W: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The bilinear corners of normalised grid points (``align_corners=False``, zeros outside):
    (B, P, 2) -> flat row indices (B, P, 4) into the (B H W) rows of a channels-last map (clamped
    into the map; their weight is 0 outside it) and the corner weights (B, P, 4).

    With ``x = ((g_x + 1) W - 1) / 2``, ``x_0 = floor(x)``, ``f_x = x - x_0`` (and so in y), the
    corners ``(x_0, y_0), (x_0 + 1, y_0), (x_0, y_0 + 1), (x_0 + 1, y_0 + 1)`` weigh
    ``(1 - f_x)(1 - f_y), f_x (1 - f_y), (1 - f_x) f_y, f_x f_y``.
    """
    B = grid.shape[0]
    x = ((grid[..., 0] + 1.0) * W - 1.0) * 0.5
    y = ((grid[..., 1] + 1.0) * H - 1.0) * 0.5
    x0, y0 = torch.floor(x), torch.floor(y)
    fx, fy = x - x0, y - y0
    x0, y0 = x0.long(), y0.long()
    xs = torch.stack((x0, x0 + 1, x0, x0 + 1), -1)
    ys = torch.stack((y0, y0, y0 + 1, y0 + 1), -1)
    gx, gy = 1.0 - fx, 1.0 - fy
    w = torch.stack((gx * gy, fx * gy, gx * fy, fx * fy), -1)
    inside = (xs >= 0) & (xs < W) & (ys >= 0) & (ys < H)
    rows = ys.clamp(0, H - 1) * W + xs.clamp(0, W - 1)
    rows = rows + (torch.arange(B, device=grid.device) * (H * W)).view(B, *([1] * (rows.dim() - 1)))
    return rows, w * inside


class _RowGradient:
    """The one gradient buffer of a :class:`SharedRows` (None until a gather's backward adds to it)."""

    __slots__ = ("rows",)

    def __init__(self) -> None:
        self.rows: torch.Tensor | None = None


class SharedRows:
    """The channels-last rows of one value map, gathered by several deformable attentions in one
    forward, with one gradient buffer for all of them.

    ``embedding_bag``'s backward forms a dense (B H W, C) gradient of its table per call, and
    autograd sums those: on the cpu preset's 32 x 64 x 64 x 64 map, four gathers per step made four
    zero fills of that size and three sums. Here each gather's backward (:class:`_GatherRows`)
    adds its rows into one buffer, zeroed once, and :attr:`token`'s backward, which autograd
    runs only after every gather that read the token, hands that sum to the map. The sum is the
    same one in another order (tested against the gathers' own gradients).

    Limits: no double backward (``create_graph``); a gather adds to the buffer only when the
    token's backward will run in the same pass (so ``torch.autograd.grad`` with respect to
    parameters upstream of the gathers' weights alone leaves nothing behind), and the map must not
    be modified in place after the forward (its rows are read in the backward). The autograd nodes
    hold the buffer and the rows, never this object, so no reference cycle keeps the map alive.

    Shapes: x (B, C, H, W), channels-last in memory (the rows are then a view of it).
    """

    def __init__(self, x: torch.Tensor) -> None:
        B, C, H, W = x.shape
        self.table = x.detach().permute(0, 2, 3, 1).reshape(B * H * W, C)
        self.gradient = _RowGradient()
        #: (), a tensor every gather takes as input, so that its backward waits for theirs
        self.token = _RowsToken.apply(x, self.gradient)


class _RowsToken(torch.autograd.Function):
    """x -> a 0-d zero; backward: the gathers' summed row gradient, as x's gradient."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, gradient: _RowGradient) -> torch.Tensor:
        ctx.gradient, ctx.shape = gradient, x.shape
        return x.new_zeros(())

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, _grad: torch.Tensor):
        rows, ctx.gradient.rows = ctx.gradient.rows, None
        if rows is None:  # no gather reached the loss
            return None, None
        B, C, H, W = ctx.shape
        return rows.view(B, H, W, C).permute(0, 3, 1, 2), None


def _token_runs(token_node) -> bool:
    """Will the autograd pass under way run the token's backward? (True where torch cannot say.)"""
    will_execute = getattr(torch._C, "_will_engine_execute_node", None)
    if will_execute is None or token_node is None:
        return True
    try:
        return bool(will_execute(token_node))
    except RuntimeError:  # not called from inside a backward pass
        return True


class _GatherRows(torch.autograd.Function):
    """``embedding_bag`` (sum, per-sample weights) over the shared rows; backward: the weights'
    gradient as ``embedding_bag``'s own, the rows' added into the shared buffer."""

    @staticmethod
    def forward(ctx, token: torch.Tensor, w: torch.Tensor, rows: torch.Tensor, shared: SharedRows) -> torch.Tensor:
        n_bags, per_bag = rows.shape
        flat = rows.reshape(-1)
        offsets = torch.arange(0, n_bags * per_bag, per_bag, device=rows.device)
        out, offset2bag, _, _ = torch.ops.aten._embedding_bag(
            shared.table, flat, offsets, False, 0, False, w.reshape(-1), False, -1
        )
        ctx.save_for_backward(w, flat, offsets, offset2bag)
        ctx.table, ctx.gradient, ctx.token_node = shared.table, shared.gradient, token.grad_fn
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad: torch.Tensor):
        w, flat, offsets, offset2bag = ctx.saved_tensors
        grad_w = None
        if ctx.needs_input_grad[1]:  # d out_b / d w_bs = table[rows_bs] . grad_b
            grad_w = torch.ops.aten._embedding_bag_per_sample_weights_backward(
                grad, ctx.table, flat, offsets, offset2bag, 0, -1
            ).view_as(w)
        if _token_runs(ctx.token_node):
            gradient = ctx.gradient
            if gradient.rows is None:
                gradient.rows = torch.zeros_like(ctx.table)
            gradient.rows.index_add_(0, flat, (grad[:, None, :] * w[:, :, None]).reshape(flat.shape[0], -1))
        return grad.new_zeros(()), grad_w, None, None


def sample_and_pool(
    x: torch.Tensor, grid: torch.Tensor, a: torch.Tensor, shared: SharedRows | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """``sum_s a_qhs B(x)(g_qhs)``, bilinear with zeros outside, as one ``embedding_bag`` over
    channels-last rows (module docstring), and the pooled in-map share ``sum_s a_qhs B(1)(g_qhs)``.
    With ``shared`` (x's :class:`SharedRows`) the rows' gradient goes into its one buffer.

    Shapes: x (B, C, H, W) (channels-last in memory for speed; any layout works), grid
    (B, L_q, h s, 2), a (B, L_q, h, s) -> pooled (B, L_q, h, C), share (B, L_q, h, 1).
    """
    B, C, H, W = x.shape
    _, Lq, h, s = a.shape
    rows, w = corner_rows(grid.reshape(B, Lq * h * s, 2), H, W)
    w = (w * a.reshape(B, Lq * h * s, 1)).reshape(B * Lq * h, s * 4)
    rows = rows.reshape(B * Lq * h, s * 4)
    if shared is not None and torch.is_grad_enabled():
        pooled = _GatherRows.apply(shared.token, w, rows, shared)
    else:
        table = x.permute(0, 2, 3, 1).reshape(B * H * W, C)  # a view when x is channels-last
        pooled = F.embedding_bag(rows, table, per_sample_weights=w, mode="sum")
    return pooled.view(B, Lq, h, C), w.sum(-1).view(B, Lq, h, 1)


def target_to_grid(points_m: torch.Tensor, bev_from_target: torch.Tensor) -> torch.Tensor:
    """Apply the (B, 3, 3) homogeneous maps to (B, ..., 2) points -> (B, ..., 2) grid coordinates."""
    B = points_m.shape[0]
    flat = points_m.reshape(B, -1, 2)
    A, t = bev_from_target[:, :2, :2], bev_from_target[:, :2, 2]
    return (flat @ A.transpose(1, 2) + t[:, None, :]).reshape(points_m.shape)


class DeformableBEVAttention(nn.Module):
    """Multi-head, multi-point deformable attention into the BEV value map.

    Shapes:
        query: (B, L_q, D).
        reference_m: (B, L_q, 2) reference points in target-frame metres.
        bev_value: (B, C_v, H, W) the shared value map (``value_channels`` channels), or a
            :class:`DeferredBEV` whose pointwise layer is applied here.
        bev_from_target: (B, 3, 3).
        returns: (B, L_q, D) (no residual).
    """

    def __init__(
        self, dim: int, n_heads: int, n_points: int = 4, offset_scale_m: float = 4.0, value_channels: int | None = None
    ) -> None:
        super().__init__()
        if dim % n_heads:
            raise ValueError(f"hidden size {dim} is not divisible by n_heads {n_heads}")
        self.dim, self.n_heads, self.n_points, self.offset_scale_m = dim, n_heads, n_points, offset_scale_m
        self.head_dim = dim // n_heads
        #: sample by :func:`sample_and_pool` from this many channels up (``grid_sample`` below)
        self.gather_min_channels = GATHER_MIN_CHANNELS
        self.value_channels = dim if value_channels is None else value_channels
        self.offsets = nn.Linear(dim, n_heads * n_points * 2)
        self.weights = nn.Linear(dim, n_heads * n_points)
        # per-head value projection applied after sampling: (h, D, D_h)
        self.value = nn.Parameter(torch.empty(n_heads, self.value_channels, self.head_dim))
        self.out_proj = nn.Linear(dim, dim)
        nn.init.zeros_(self.offsets.weight)
        with torch.no_grad():  # initial offsets on a ring around the reference, one direction per head
            ang = torch.arange(n_heads * n_points, dtype=torch.float32) * (2 * torch.pi / (n_heads * n_points))
            self.offsets.bias.copy_(0.5 * torch.stack([ang.cos(), ang.sin()], -1).flatten())
        nn.init.xavier_uniform_(self.value.view(n_heads * self.value_channels, self.head_dim))

    def forward(
        self,
        query: torch.Tensor,
        reference_m: torch.Tensor,
        bev_value: torch.Tensor | DeferredBEV,
        bev_from_target: torch.Tensor,
    ) -> torch.Tensor:
        """(B, L_q, D) queries sample the (B, C_v, H, W) BEV map around their reference points -> (B, L_q, D)."""
        B, Lq, D = query.shape
        h, s = self.n_heads, self.n_points
        dp = self.offset_scale_m * torch.tanh(self.offsets(query)).view(B, Lq, h, s, 2)
        points = reference_m[:, :, None, None, :] + dp  # (B, Lq, h, s, 2)
        grid = target_to_grid(points, bev_from_target).view(B, Lq, h * s, 2)
        a = torch.softmax(self.weights(query).view(B, Lq, h, s), dim=-1)
        x = bev_value.x if isinstance(bev_value, DeferredBEV) else bev_value
        gather = x.shape[1] >= self.gather_min_channels and x.is_contiguous(memory_format=torch.channels_last)
        if gather:  # one gather of channels-last rows (module docstring); a copy per call would not pay
            shared = bev_value.shared if isinstance(bev_value, DeferredBEV) else None
            pooled, share = sample_and_pool(x, grid, a, shared)
            if isinstance(bev_value, DeferredBEV):  # W pooled + b B(1)
                pooled = pooled @ bev_value.weight.t() + share * bev_value.bias
        elif isinstance(bev_value, DeferredBEV):  # sample x, then W pooled + b B(1)
            sampled = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
            share = F.grid_sample(x.new_ones(B, 1, *x.shape[2:]), grid, padding_mode="zeros", align_corners=False)
            pooled = torch.einsum("bdqhs,bqhs->bqhd", sampled.view(B, x.shape[1], Lq, h, s), a)
            share = torch.einsum("bqhs,bqhs->bqh", share.view(B, Lq, h, s), a)[..., None]  # B(1) pooled
            pooled = pooled @ bev_value.weight.t() + share * bev_value.bias  # (B, Lq, h, C_v)
        else:
            sampled = F.grid_sample(bev_value, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
            sampled = sampled.view(B, bev_value.shape[1], Lq, h, s)  # (B, C_v, Lq, h, s)
            pooled = torch.einsum("bdqhs,bqhs->bqhd", sampled, a)  # (B, Lq, h, D)
        out = torch.einsum("bqhd,hde->bqhe", pooled, self.value)  # (B, Lq, h, D_h)
        return self.out_proj(out.reshape(B, Lq, D))
