"""Time per training step of the ``av1`` preset with and without its BEV branch, in one process.

Both models are built from the same preset (``use_bev`` on / off), warmed up by one step, then
timed on the same batch of 32 training samples, interleaved (on, off, on, off, ...), so that a
change of the machine's speed hits both alike. One thread by default.

Run (after ``siptraj import av1``, e.g. by ``bash scripts/av1.sh``):
``.venv/bin/python -m validation.av1_step_time [--data runs/av1/data] [--steps 4] [--threads 1]``
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch

from siptraj.config import SIPTrajConfig
from siptraj.dataset import load_split
from siptraj.model import SIPTraj
from siptraj.train import fit_model_anchors, train_step


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="runs/av1/data")
    parser.add_argument("--steps", type=int, default=4)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--batch-size", type=int, default=32)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    models = {}
    for bev in (True, False):
        cfg = dataclasses.replace(SIPTrajConfig.preset("av1"), use_bev=bev)
        split = load_split(args.data, "train", cfg, verify=False)
        torch.manual_seed(0)
        model = SIPTraj(cfg)
        fit_model_anchors(model, split)
        opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
        batch = split.batch(np.arange(args.batch_size))
        train_step(model, model, opt, batch, cfg, 1.0)  # warm-up
        models[bev] = (cfg, model, opt, batch)
    times: dict[bool, list[float]] = {True: [], False: []}
    for _ in range(args.steps):
        for bev, (cfg, model, opt, batch) in models.items():
            t0 = time.perf_counter()
            train_step(model, model, opt, batch, cfg, 1.0)
            times[bev].append(time.perf_counter() - t0)
    for bev, t in times.items():
        print(
            f"use_bev {'on ' if bev else 'off'}: median {np.median(t):.3f} s, mean {np.mean(t):.3f} s, "
            f"max {np.max(t):.3f} s per step ({args.steps} steps, {args.threads} thread(s), batch {args.batch_size})"
        )
    print(f"off / on: {np.median(times[False]) / np.median(times[True]):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
