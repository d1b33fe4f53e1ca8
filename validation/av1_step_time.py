"""Time per training step of the ``av1`` preset, two variants in one process.

``--compare bev`` (the default): without the BEV branch (``use_bev`` off, the preset) against the
BEV branch as the paper builds it (``use_bev`` on: a 3x3 + 1x1 convolution adapter over the map,
4 deformable points per head) and two cheaper scene-grounding paths: the ``linear`` adapter (the
six raw channels sampled directly, each attention's value projection acting on the samples: no
convolution over the map) and that with one deformable point per head (``deform_points = 1``).
``--compare packing``: the pre-encoder on the valid agent slots only (``packed``, the default)
against every slot (``packed = False``, the former layout), with fused AdamW against the plain
loop (the rest of the train step as in ``siptraj.training.train``).

Both models are built from the same preset and seed, warmed up by one step, then timed on the
same batches of training samples, interleaved (A, B, A, B, ...), so that a change of the
machine's speed hits both alike. Printed: median, mean, p90 and max per step, and the ratio of
the medians and of the means. One thread by default.

Run (after ``siptraj import av1``, e.g. by ``bash scripts/av1.sh``):
``.venv/bin/python -m validation.av1_step_time [--data runs/av1/data] [--compare bev|packing]
[--steps 4] [--threads 1]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from siptraj.config import SIPTrajConfig
from siptraj.data.dataset import load_split
from siptraj.model.network import SIPTraj
from siptraj.training.train import fit_model_anchors, retain_freed_memory, train_step


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="runs/av1/data")
    parser.add_argument("--compare", choices=("bev", "packing"), default="bev")
    parser.add_argument("--steps", type=int, default=4)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--batch-size", type=int, default=32)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.use_deterministic_algorithms(True)  # as siptraj.training.train, with its settings:
    torch.utils.deterministic.fill_uninitialized_memory = False
    retain_freed_memory()
    base = SIPTrajConfig.preset("av1")
    if args.compare == "bev":
        variants = {
            "use_bev off": (base.replace(use_bev=False), True, True),
            "use_bev on": (base.replace(use_bev=True), True, True),
            "bev linear": (base.replace(use_bev=True, bev_adapter="linear"), True, True),
            "bev linear, 1 point": (base.replace(use_bev=True, bev_adapter="linear", deform_points=1), True, True),
        }
    else:
        variants = {"packed, fused AdamW": (base, True, True), "every slot, plain AdamW": (base, False, False)}
    rng = np.random.default_rng(0)
    models = {}
    for name, (cfg, packed, fused) in variants.items():
        split = load_split(args.data, "train", cfg.data, verify=False)
        torch.manual_seed(0)
        model = SIPTraj(cfg)
        model.pre_encoder.packed = packed
        fit_model_anchors(model, split)
        opt = torch.optim.AdamW(model.parameters(), lr=1e-4, fused=fused)
        models[name] = (cfg, model, opt, split)
    batches = [np.sort(rng.choice(len(split), args.batch_size, replace=False)) for _ in range(args.steps + 1)]
    times: dict[str, list[float]] = {name: [] for name in models}
    for i, rows in enumerate(batches):
        for name, (cfg, model, opt, split) in models.items():
            batch = split.batch(rows)
            t0 = time.perf_counter()
            train_step(model, model, opt, batch, cfg, 1.0)
            if i > 0:  # the first is the warm-up
                times[name].append(time.perf_counter() - t0)
    for name, t in times.items():
        print(
            f"{name}: median {np.median(t):.3f} s, mean {np.mean(t):.3f} s, p90 {np.percentile(t, 90):.3f} s, "
            f"max {np.max(t):.3f} s per step ({args.steps} steps, {args.threads} thread(s), batch {args.batch_size})"
        )
    first, *rest = list(times)
    a = times[first]
    for name in rest:
        b = times[name]
        print(f"{name} / {first}: median {np.median(b) / np.median(a):.2f}, mean {np.mean(b) / np.mean(a):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
