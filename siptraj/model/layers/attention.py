"""Multi-head attention with per-head relation bias, key masks and per-query key sets.

One implementation serves every attention in the model:

* dense keys ``(B, L_k, D)`` shared by all queries (self- and cross-attention), or
* gathered keys ``(B, L_q, L_k, D)``, a key set per query (top-k neighbours, the A2S
  relation-conditioned keys, each mode's own trajectory tokens).

Scores ``e_qk^h = <W_Q^h x_q, W_K^h y_k> / sqrt(D_h) + bias_qk^h`` over valid keys, softmax over
``k``, output ``W_O concat_h(sum_k a_qk^h W_V^h v_k)``. A query with no valid key gets a zero
update (never NaN), so padded agents and empty neighbourhoods are harmless.

Gathered keys are never projected (``fold_gathered``, the default). A gathered key serves one
query only, so the query is taken into the keys' input space instead, once per head, and the
value projection is applied after the weighted sum (the same sums in another order)::

    e_qk^h = <W_K^h^T W_Q^h x_q, y_k> / sqrt(D_h) + <W_Q^h x_q, b_K^h> / sqrt(D_h) + bias_qk^h
    out_q^h = W_V^h (sum_k a_qk^h v_k) + b_V^h sum_k a_qk^h

That costs ``L_q (D + h L_k) C_in`` multiply-adds per projection instead of ``L_q L_k C_in D``
(about 0.1-0.2 of the work at the presets' key sets of 8-60). ``kv_in``, a linear layer that
precedes both projections, is folded in the same way (``W_K W_in``): the decoder's PCAR tokens
reach the physics attention through it without being lifted to width D.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

#: Dense attention over at most this many keys is computed as explicit batched products,
#: ``softmax(q k^T + mask) v`` (``torch.matmul``), over more by the fused
#: ``scaled_dot_product_attention``. At the sizes of the cpu and av1 presets' per-step attentions
#: (tens of keys, head size 8-16, up to hundreds of sequences) the CPU flash kernel's forward and
#: backward took up to 1.7x the explicit products' time (about equal at the smallest); from
#: about 128 keys it is the faster one (``validation/attention_paths.py`` times both at every
#: attention of a preset's step, and with ``--sweep`` at 16 to 256 keys).
EXPLICIT_MAX_KEYS = 64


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
        kv_in: None, or a linear layer (C_in -> D) applied to key and value before their
            projections; key and value then have C_in channels.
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
        #: dense keys up to this many: explicit batched products; more: the fused kernel
        self.explicit_max_keys = EXPLICIT_MAX_KEYS
        #: gathered keys: the query taken to the keys' input space (module docstring); off: the
        #: keys and values projected one by one (the same values up to float rounding)
        self.fold_gathered = True

    def forward(
        self,
        query: torch.Tensor,
        key: torch.Tensor,
        value: torch.Tensor,
        valid: torch.Tensor | None = None,
        bias: torch.Tensor | None = None,
        kv_in: nn.Linear | None = None,
    ) -> torch.Tensor:
        """(B, L_q, D) queries over dense or gathered keys/values -> (B, L_q, D) (see the class doc)."""
        B, Lq, _ = query.shape
        h, dh = self.n_heads, self.head_dim
        q = self.q_proj(query).view(B, Lq, h, dh) / math.sqrt(dh)
        if key.dim() == 4 and self.fold_gathered:
            return self._gathered_folded(q, key, value, valid, bias, kv_in)
        if kv_in is not None:  # once when key and value are the same tensor (the decoder's tokens)
            key, value = (kv_in(key),) * 2 if value is key else (kv_in(key), kv_in(value))
        k = self.k_proj(key)
        v = self.v_proj(value)
        if k.dim() == 4:  # gathered keys: logits (B, L_q, h, L_k), softmax over the last axis
            Lk = k.shape[2]
            k = k.view(B, Lq, Lk, h, dh)
            v = v.view(B, Lq, Lk, h, dh)
            logits = torch.einsum("bqhd,bqkhd->bqhk", q, k)
            if bias is not None:
                logits = logits + bias.transpose(2, 3)
            mask = None
            if valid is not None:
                mask = (valid[:, None, :] if valid.dim() == 2 else valid)[:, :, None, :].expand(B, Lq, h, Lk)
            attn = self.dropout(masked_softmax(logits, mask, dim=-1))
            out = torch.einsum("bqhk,bqkhd->bqhd", attn, v)
            return self.out_proj(out.reshape(B, Lq, h * dh))
        # dense keys: explicit products or the fused kernel, with an additive mask (B, h, L_q, L_k)
        Lk = k.shape[1]
        qh = q.transpose(1, 2)  # already scaled by 1 / sqrt(dh)
        kh = k.view(B, Lk, h, dh).transpose(1, 2)
        vh = v.view(B, Lk, h, dh).transpose(1, 2)
        add = None if bias is None else bias.permute(0, 3, 1, 2)
        empty = None
        if valid is not None:
            vm = (valid[:, None, :] if valid.dim() == 2 else valid)[:, None]  # (B, 1, L_q|1, L_k)
            empty = ~vm.any(-1, keepdim=True)  # queries with no valid key
            vm = vm | empty  # let them attend to everything, then zero their update
            neg = torch.zeros(vm.shape, dtype=q.dtype, device=q.device).masked_fill(~vm, float("-inf"))
            add = neg if add is None else add + neg
        if Lk <= self.explicit_max_keys:  # softmax(q k^T + add) v as batched products (faster at these sizes)
            logits = qh @ kh.transpose(-1, -2)
            attn = torch.softmax(logits if add is None else logits + add, dim=-1)
            out = self.dropout(attn) @ vh
        else:
            out = F.scaled_dot_product_attention(
                qh, kh, vh, attn_mask=add, dropout_p=self.dropout.p if self.training else 0.0, scale=1.0
            )
        if empty is not None:
            out = out.masked_fill(empty.expand(B, 1, out.shape[2], 1), 0.0)
        out = out.transpose(1, 2)
        return self.out_proj(out.reshape(B, Lq, h * dh))

    def _gathered_folded(
        self,
        q: torch.Tensor,
        key: torch.Tensor,
        value: torch.Tensor,
        valid: torch.Tensor | None,
        bias: torch.Tensor | None,
        kv_in: nn.Linear | None,
    ) -> torch.Tensor:
        """Gathered keys, never projected (module docstring): q (B, L_q, h, D_h) scaled, key and
        value (B, L_q, L_k, C_in) -> (B, L_q, D)."""
        B, Lq, h, dh = q.shape
        Lk = key.shape[2]
        w_k, b_k = self.k_proj.weight, self.k_proj.bias  # (D, C), (D,)
        w_v, b_v = self.v_proj.weight, self.v_proj.bias
        # with kv_in, W (W_in y + b_in) + b = (W W_in) y + (W b_in + b); the product W W_in
        # (D^2 C multiply-adds) is formed when that is cheaper than taking each of the N = B L_q
        # queries through both layers (D C <= N (D + (h - 1) C)); else each query goes through them
        through = kv_in is not None and fold_through(w_k.shape[0], kv_in.in_features, B * Lq, h)
        if kv_in is not None:
            if kv_in.bias is not None:
                b_k, b_v = torch.addmv(b_k, w_k, kv_in.bias), torch.addmv(b_v, w_v, kv_in.bias)
            if not through:
                w_k, w_v = w_k @ kv_in.weight, w_v @ kv_in.weight
        w_k, w_v = w_k.view(h, dh, -1), w_v.view(h, dh, -1)
        q_in = torch.einsum("bqhd,hdc->bqhc", q, w_k)  # the query in the keys' input space
        if through:
            q_in = q_in @ kv_in.weight  # (B, L_q, h, C_in)
        logits = torch.einsum("bqhc,bqkc->bqhk", q_in, key) + (q * b_k.view(h, dh)).sum(-1, keepdim=True)
        if bias is not None:
            logits = logits + bias.transpose(2, 3)
        mask = None
        if valid is not None:
            mask = (valid[:, None, :] if valid.dim() == 2 else valid)[:, :, None, :].expand(B, Lq, h, Lk)
        attn = self.dropout(masked_softmax(logits, mask, dim=-1))  # (B, L_q, h, L_k)
        pooled = torch.einsum("bqhk,bqkc->bqhc", attn, value)  # sum_k a v_k, (B, L_q, h, C_in)
        if through:
            pooled = pooled @ kv_in.weight.T  # (B, L_q, h, D)
        out = torch.einsum("bqhc,hdc->bqhd", pooled, w_v) + attn.sum(-1, keepdim=True) * b_v.view(h, dh)
        return self.out_proj(out.reshape(B, Lq, h * dh))


def fold_through(dim: int, in_dim: int, n_queries: int, n_heads: int) -> bool:
    """Whether a layer before the key and value projections (``kv_in``, ``in_dim`` -> ``dim``) is
    folded in by taking each of the ``n_queries`` queries through both layers rather than by the
    product of the weights: the product costs ``dim^2 in_dim + N dim in_dim`` multiply-adds, the
    queries ``N (dim^2 + n_heads dim in_dim)``, so it is the queries when ``dim in_dim > N (dim +
    (n_heads - 1) in_dim)``."""
    return dim * in_dim > n_queries * (dim + (n_heads - 1) * in_dim)


def gather_neighbours(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """(B, L, C) gathered at (B, L_q, k) indices -> (B, L_q, k, C)."""
    B, Lq, k = index.shape
    flat = index.reshape(B, Lq * k, 1).expand(B, Lq * k, x.shape[-1])
    return torch.gather(x, 1, flat).view(B, Lq, k, x.shape[-1])


def nearest(
    query_pos: torch.Tensor, key_pos: torch.Tensor, k: int, key_valid: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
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

    def forward(
        self,
        x: torch.Tensor,
        kv: torch.Tensor,
        valid: torch.Tensor | None = None,
        pos_q: torch.Tensor | None = None,
        pos_k: torch.Tensor | None = None,
        bias: torch.Tensor | None = None,
        kv_in: nn.Linear | None = None,
    ) -> torch.Tensor:
        """(B, L_q, D) queries, keys/values ``kv`` -> (B, L_q, D) after the residual and LayerNorm.
        With ``kv_in`` (a linear layer, C_in -> D) ``kv`` has C_in channels and the attention
        reads ``kv_in(kv)`` (folded into its projections; ``pos_k`` must then be None)."""
        if kv_in is not None and pos_k is not None:
            raise ValueError("AttentionBlock: pos_k must be None with kv_in (the keys are kv_in(kv))")
        q = x if pos_q is None else x + pos_q
        k = kv if pos_k is None else kv + pos_k
        return self.norm(x + self.attn(q, k, kv, valid=valid, bias=bias, kv_in=kv_in))


class RelationCrossAttention(nn.Module):
    """``CrossAttn(x_q, y_k + phi(r_qk), y_k + phi(r_qk))`` for a relation ``r_qk`` per (query, key) pair.

    With ``phi(r) = L_2 relu(L_1 r)`` the key of head h is ``W_K^h y_k + A_K^h u_qk`` where
    ``u = relu(L_1 r)`` (R-dimensional) and ``A_K = W_K L_2`` (one matrix, learned directly);
    likewise the value. The relation terms are never materialised at width D::

        logit_qkh = <q_qh, W_K^h y_k> / sqrt(D_h) + <A_K^h^T q_qh, u_qk> / sqrt(D_h)
        out_qh    = sum_k a_qkh W_V^h y_k + A_V^h (sum_k a_qkh u_qk)

    Shapes: query (B, L_q, D), memory (B, L_k, D), relation (B, L_q, L_k, C_r), valid (B, L_k)
    -> (B, L_q, D).
    """

    def __init__(self, dim: int, n_heads: int, relation_dim: int, hidden: int) -> None:
        super().__init__()
        self.n_heads, self.head_dim = n_heads, dim // n_heads
        self.q_proj, self.k_proj, self.v_proj = nn.Linear(dim, dim), nn.Linear(dim, dim), nn.Linear(dim, dim)
        self.out_proj = nn.Linear(dim, dim)
        self.rel_in = nn.Linear(relation_dim, hidden)
        self.rel_key = nn.Parameter(torch.randn(n_heads, self.head_dim, hidden) / math.sqrt(hidden))
        self.rel_value = nn.Parameter(torch.randn(n_heads, self.head_dim, hidden) / math.sqrt(hidden))

    def forward(
        self, query: torch.Tensor, memory: torch.Tensor, relation: torch.Tensor, valid: torch.Tensor | None = None
    ) -> torch.Tensor:
        """(B, L_q, D) queries attend to (B, L_k, D) memory with (B, L_q, L_k, C_r) relations -> (B, L_q, D)."""
        B, Lq, _ = query.shape
        Lk = memory.shape[1]
        h, dh = self.n_heads, self.head_dim
        q = self.q_proj(query).view(B, Lq, h, dh) / math.sqrt(dh)
        k = self.k_proj(memory).view(B, Lk, h, dh)
        v = self.v_proj(memory).view(B, Lk, h, dh)
        u = torch.relu(self.rel_in(relation))  # (B, Lq, Lk, R)
        qr = torch.einsum("bqhd,hdr->bqhr", q, self.rel_key)
        logits = torch.einsum("bqhd,bkhd->bqhk", q, k) + torch.einsum("bqhr,bqkr->bqhk", qr, u)
        mask = None if valid is None else valid[:, None, None, :].expand(B, Lq, h, Lk)
        a = masked_softmax(logits, mask, dim=-1)
        out = torch.einsum("bqhk,bkhd->bqhd", a, v) + torch.einsum(
            "hdr,bqhr->bqhd", self.rel_value, torch.einsum("bqhk,bqkr->bqhr", a, u)
        )
        return self.out_proj(out.reshape(B, Lq, h * dh))
