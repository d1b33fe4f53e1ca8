"""How fast this CPU multiplies at the sizes of the ``av1`` step, against one large product.

    python -m validation.small_products --threads 1

The ``av1`` step's attention cores multiply hundreds of tiny matrices per call (PCAR: 32 scenes x
6 modes x 4 heads = 768 products of 30 x 8 by 8 x 30; the pre-encoder: one per agent and head,
20 x 12 by 12 x 20), and its linear layers multiply thousands of rows by 32 x 32 or 48 x 48
weights. Each shape below is timed (median, mean and max of ``--repeats`` calls, interleaved with
the others) and given in GFLOP/s (2 x multiply-adds / time), beside one 1024 x 1024 x 1024
product in the same loop, which shows what the library reaches when a product is large. The
softmax over rows of 30 is timed in ns per element for the same reason.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

#: name -> (operands' shapes, multiply-adds); every product is torch.matmul of the two operands
SHAPES = {
    "PCAR logits q k^T, 768 x (30 x 8 @ 8 x 30)": (((768, 30, 8), (768, 8, 30)), 768 * 30 * 30 * 8),
    "PCAR weighted values, 768 x (30 x 30 @ 30 x 8)": (((768, 30, 30), (768, 30, 8)), 768 * 30 * 30 * 8),
    "pre-encoder logits, 1140 x (20 x 12 @ 12 x 20)": (((1140, 20, 12), (1140, 12, 20)), 1140 * 20 * 20 * 12),
    "PCAR linear, 5760 x 32 @ 32 x 32": (((5760, 32), (32, 32)), 5760 * 32 * 32),
    "pre-encoder linear, 5700 x 48 @ 48 x 48": (((5700, 48), (48, 48)), 5700 * 48 * 48),
    "large, 1024 x 1024 @ 1024 x 1024": (((1024, 1024), (1024, 1024)), 1024**3),
}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=30)
    args = ap.parse_args(argv)
    if args.threads < 1 or args.repeats < 1:
        raise SystemExit(f"--threads and --repeats: expected at least 1, got {args.threads}, {args.repeats}")
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    operands = {name: (torch.randn(sa), torch.randn(sb)) for name, ((sa, sb), _) in SHAPES.items()}
    ops = {name: (lambda ab=operands[name]: ab[0] @ ab[1], macs) for name, (_, macs) in SHAPES.items()}
    logits = torch.randn(192, 4, 30, 30)
    ops["softmax over rows of 30, 192 x 4 x 30 x 30"] = (lambda: torch.softmax(logits, -1), None)
    times: dict[str, list[float]] = {name: [] for name in ops}
    for r in range(args.repeats + 3):  # interleaved; the first 3 rounds warm up
        for name, (fn, _) in ops.items():
            t0 = time.perf_counter()
            fn()
            if r >= 3:
                times[name].append(time.perf_counter() - t0)
    print(f"{args.threads} thread(s), {args.repeats} calls each, interleaved")
    for name, (_, macs) in ops.items():
        t = np.asarray(times[name])
        med = float(np.median(t))
        rate = f"{2 * macs / med / 1e9:6.1f} GFLOP/s" if macs else f"{med / logits.numel() * 1e9:6.2f} ns/element"
        print(f"  {name:48s} median {1e3 * med:8.3f} ms, mean {1e3 * t.mean():8.3f}, max {1e3 * t.max():8.3f}: {rate}")


if __name__ == "__main__":
    main()
