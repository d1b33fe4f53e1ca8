"""Multi-head attention with per-head relation bias, key masks and per-query key sets.

One implementation serves every attention in the model:

* dense keys ``(B, L_k, D)`` shared by all queries (self- and cross-attention), or
* gathered keys ``(B, L_q, L_k, D)``, a key set per query (top-k neighbours, the A2S
  relation-conditioned keys, each mode's own trajectory tokens).

Scores ``e_qk^h = <W_Q^h x_q, W_K^h y_k> / sqrt(D_h) + bias_qk^h`` over valid keys, softmax over
``k``, output ``W_O concat_h(sum_k a_qk^h W_V^h v_k)``. A query with no valid key gets a zero
update (never NaN), so padded agents and empty neighbourhoods are harmless.
"""

from __future__ import annotations

import math

import torch
from torch import nn


def masked_softmax(logits: torch.Tensor, valid: torch.Tensor | None, dim: int) -> torch.Tensor:
    """Softmax over ``dim`` with invalid entries at exactly 0; all-invalid slices give all zeros."""
    if valid is None:
        return torch.softmax(logits, dim=dim)
    logits = logits.masked_fill(~valid, float("-inf"))
    any_valid = valid.any(dim=dim, keepdim=True)
    logits = torch.where(any_valid, logits, torch.zeros_like(logits))
    return torch.softmax(logits, dim=dim) * any_valid


class MultiHeadAttention(nn.Module):
    """Attention with optional per-head additive bias.

    Shapes:
        query: (B, L_q, D).
        key, value: (B, L_k, D) dense, or (B, L_q, L_k, D) gathered (both the same form).
        valid: (B, L_k) or (B, L_q, L_k) bool, True where the key may be attended.
        bias: (B, L_q, L_k, n_heads) added to the logits.
        returns: (B, L_q, D) (the attended values after the output projection; no residual).
    """

    def __init__(self, dim: int, n_heads: int, dropout: float = 0.0) -> None:
        super().__init__()
        if dim % n_heads:
            raise ValueError(f"hidden size {dim} is not divisible by n_heads {n_heads}")
        self.dim, self.n_heads, self.head_dim = dim, n_heads, dim // n_heads
        self.q_proj = nn.Linear(dim, dim)
        self.k_proj = nn.Linear(dim, dim)
        self.v_proj = nn.Linear(dim, dim)
        self.out_proj = nn.Linear(dim, dim)
        self.dropout = nn.Dropout(dropout)

    def forward(self, query: torch.Tensor, key: torch.Tensor, value: torch.Tensor,
                valid: torch.Tensor | None = None, bias: torch.Tensor | None = None,
                key_offset: torch.Tensor | None = None, value_offset: torch.Tensor | None = None) -> torch.Tensor:
        """``key_offset`` / ``value_offset`` (B, L_q, L_k, D) are added after the projections: a
        per-query relation term ``W_K phi(r_qk)`` with ``phi``'s output layer folded into ``W_K``
        (the keys then become gathered even when ``key`` is dense)."""
        B, Lq, _ = query.shape
        h, dh = self.n_heads, self.head_dim
        q = self.q_proj(query).view(B, Lq, h, dh) / math.sqrt(dh)
        k = self.k_proj(key)
        v = self.v_proj(value)
        if key_offset is not None:
            k = (k[:, None] if k.dim() == 3 else k) + key_offset
        if value_offset is not None:
            v = (v[:, None] if v.dim() == 3 else v) + value_offset
        if k.dim() == 4 and v.dim() == 3:
            v = v[:, None].expand(B, Lq, *v.shape[1:])
        gathered = k.dim() == 4
        if gathered:
            Lk = k.shape[2]
            k = k.view(B, Lq, Lk, h, dh)
            v = v.view(B, Lq, Lk, h, dh)
            logits = torch.einsum("bqhd,bqkhd->bqkh", q, k)
        else:
            Lk = k.shape[1]
            k = k.view(B, Lk, h, dh)
            v = v.view(B, Lk, h, dh)
            logits = torch.einsum("bqhd,bkhd->bqkh", q, k)
        if bias is not None:
            logits = logits + bias
        mask = None
        if valid is not None:
            mask = (valid[:, None, :] if valid.dim() == 2 else valid)[..., None].expand(B, Lq, Lk, h)
        attn = self.dropout(masked_softmax(logits, mask, dim=2))
        if gathered:
            out = torch.einsum("bqkh,bqkhd->bqhd", attn, v)
        else:
            out = torch.einsum("bqkh,bkhd->bqhd", attn, v)
        return self.out_proj(out.reshape(B, Lq, h * dh))


def gather_neighbours(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """(B, L, C) gathered at (B, L_q, k) indices -> (B, L_q, k, C)."""
    B, Lq, k = index.shape
    flat = index.reshape(B, Lq * k, 1).expand(B, Lq * k, x.shape[-1])
    return torch.gather(x, 1, flat).view(B, Lq, k, x.shape[-1])


def nearest(query_pos: torch.Tensor, key_pos: torch.Tensor, k: int,
            key_valid: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Indices of the ``k`` nearest valid keys of every query (dense top-k, no CUDA kNN op).

    Shapes: query_pos (B, L_q, 2), key_pos (B, L_k, 2), key_valid (B, L_k) ->
    index (B, L_q, k'), distance_m (B, L_q, k'), valid (B, L_q, k') with ``k' = min(k, L_k)``.
    Invalid keys sort last and come back with ``valid`` False.
    """
    d = torch.cdist(query_pos, key_pos)  # (B, Lq, Lk)
    if key_valid is not None:
        d = d.masked_fill(~key_valid[:, None, :], float("inf"))
    k = min(k, key_pos.shape[1])
    dist, index = torch.topk(d, k, dim=-1, largest=False, sorted=True)
    valid = torch.isfinite(dist)
    return index, torch.where(valid, dist, torch.zeros_like(dist)), valid


class AttentionBlock(nn.Module):
    """Post-norm residual attention: ``LN(x + Attn(x + pos_q, kv + pos_k, kv))``.

    Shapes as :class:`MultiHeadAttention`; ``pos_q`` (B, L_q, D), ``pos_k`` like ``kv``.
    """

    def __init__(self, dim: int, n_heads: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.attn = MultiHeadAttention(dim, n_heads, dropout)
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor, kv: torch.Tensor, valid: torch.Tensor | None = None,
                pos_q: torch.Tensor | None = None, pos_k: torch.Tensor | None = None,
                bias: torch.Tensor | None = None) -> torch.Tensor:
        q = x if pos_q is None else x + pos_q
        k = kv if pos_k is None else kv + pos_k
        return self.norm(x + self.attn(q, k, kv, valid=valid, bias=bias))
