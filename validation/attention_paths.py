"""The dense attentions of a preset's training step, each timed both ways in one process: the fused
``scaled_dot_product_attention`` against explicit batched products (``softmax(q k^T + mask) v``),
forward and backward, at the shapes and masks that step gives them.

One training step of the preset on an example batch (or ``--data``'s training split) records the
(B, h, L_q, L_k, d_h) and mask shape of every dense :class:`siptraj.model.layers.MultiHeadAttention`
call; then each distinct shape is timed with random inputs, the two ways in turn (A, B, A, B, ...),
so a change of the machine's speed hits both alike. Printed per shape: the calls per step, median,
mean and p90 milliseconds of each way, the ratio of medians, and the largest difference of the
outputs; then the sums per step over the calls. This is what
:data:`siptraj.model.layers.attention.EXPLICIT_MAX_KEYS` was chosen from.

Run::

    .venv/bin/python -m validation.attention_paths --preset av1 --data runs/select/data --threads 1
    .venv/bin/python -m validation.attention_paths --preset cpu --threads 1
    .venv/bin/python -m validation.attention_paths --sweep --threads 1    # 16 to 256 keys

With ``--sweep`` the shapes are self-attentions of batch 32, 4 heads of 16 channels over 16, 32,
64, 128 and 256 keys, with and without a mask, once each ("per step" then sums them).
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import numpy as np
import torch
import torch.nn.functional as F

import siptraj
from siptraj.model.layers.attention import EXPLICIT_MAX_KEYS, MultiHeadAttention
from siptraj.training.losses import siptraj_loss
from siptraj.training.train import retain_freed_memory


def fused(q, k, v, mask):
    return F.scaled_dot_product_attention(q, k, v, attn_mask=mask, scale=1.0)


def explicit(q, k, v, mask):
    logits = q @ k.transpose(-1, -2)
    return torch.softmax(logits if mask is None else logits + mask, dim=-1) @ v


def record_shapes(preset: str, data: str | None, batch_size: int) -> Counter:
    """(B, h, L_q, L_k, d_h, masked) of every dense attention call of one training step -> calls."""
    cfg = siptraj.SIPTrajConfig.preset(preset)
    torch.manual_seed(0)
    model = siptraj.SIPTraj(cfg)
    if data:
        from siptraj.data.dataset import load_split

        split = load_split(data, "train", cfg.data, verify=False)
        batch = split.batch(np.arange(min(batch_size, len(split))))
    else:
        batch = siptraj.example_batch(cfg, batch_size, seed=0)
    seen: Counter = Counter()

    def hook(module, args, kwargs):
        query, key = args[0], args[1]
        if key.dim() == 3:  # dense keys
            B, Lq, _ = query.shape
            masked = kwargs.get("valid") is not None or kwargs.get("bias") is not None
            seen[(B, module.n_heads, Lq, key.shape[1], module.head_dim, masked)] += 1

    attentions = [m for m in model.modules() if isinstance(m, MultiHeadAttention)]
    handles = [m.register_forward_pre_hook(hook, with_kwargs=True) for m in attentions]
    siptraj_loss(model(batch), batch, cfg).total.backward()
    for h in handles:
        h.remove()
    return seen


def time_shape(B, h, Lq, Lk, d, masked, repeats, warmup=3) -> dict:
    g = torch.Generator().manual_seed(0)
    q0, k0, v0 = (torch.randn(B, h, L, d, generator=g) for L in (Lq, Lk, Lk))
    mask = None
    if masked:  # a third of the keys masked, never all of a row's
        mask = torch.zeros(B, 1, Lq, Lk).masked_fill(torch.rand(B, 1, 1, Lk, generator=g) < 0.3, float("-inf"))
        mask[..., 0] = 0.0
    grad = torch.randn(B, h, Lq, d, generator=g)
    times = {"fused": [], "explicit": []}
    for i in range(warmup + repeats):
        for name, fn in (("fused", fused), ("explicit", explicit)):
            q, k, v = (t.clone().requires_grad_(True) for t in (q0, k0, v0))
            t0 = time.perf_counter()
            fn(q, k, v, mask).backward(grad)
            dt = time.perf_counter() - t0
            if i >= warmup:
                times[name].append(dt)
    diff = float((explicit(q0, k0, v0, mask) - fused(q0, k0, v0, mask)).abs().max())
    return {"times": times, "diff": diff}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", choices=("cpu", "av1", "paper"), default="av1")
    ap.add_argument("--data", default=None, help="a folder with a train split for the preset (default: example batch)")
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--sweep", action="store_true", help="time 16 to 256 keys instead of a preset's shapes")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    retain_freed_memory()  # as siptraj.training.train
    torch.utils.deterministic.fill_uninitialized_memory = False
    if args.sweep:  # where the crossover lies: batch 32, 4 heads of 16, self-attention over L keys
        shapes = Counter({(32, 4, L, L, 16, masked): 1 for L in (16, 32, 64, 128, 256) for masked in (False, True)})
    else:
        shapes = record_shapes(args.preset, args.data, args.batch_size)
    print(
        f"{'sweep' if args.sweep else 'preset ' + args.preset}, batch {args.batch_size}, {args.threads} thread(s); "
        f"forward + backward, "
        f"{args.repeats} each, interleaved; explicit products are used up to {EXPLICIT_MAX_KEYS} keys"
    )
    total = {"fused": 0.0, "explicit": 0.0}
    for (B, h, Lq, Lk, d, masked), calls in sorted(shapes.items()):
        r = time_shape(B, h, Lq, Lk, d, masked, args.repeats)
        f, e = (1e3 * np.asarray(r["times"][k]) for k in ("fused", "explicit"))
        total["fused"] += calls * float(np.median(f))
        total["explicit"] += calls * float(np.median(e))
        print(
            f"  B {B:4d} h {h} Lq {Lq:3d} Lk {Lk:3d} dh {d:2d} {'mask' if masked else '    '} x{calls}: "
            f"fused median {np.median(f):.2f} ms (mean {f.mean():.2f}, p90 {np.percentile(f, 90):.2f}), "
            f"explicit median {np.median(e):.2f} ms (mean {e.mean():.2f}, p90 {np.percentile(e, 90):.2f}); "
            f"explicit / fused {np.median(e) / np.median(f):.2f}; outputs within {r['diff']:.1e}"
        )
    print(
        f"  per step (calls x medians): fused {total['fused']:.1f} ms, explicit {total['explicit']:.1f} ms, "
        f"explicit / fused {total['explicit'] / max(total['fused'], 1e-9):.2f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
