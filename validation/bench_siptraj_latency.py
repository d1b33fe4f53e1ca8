"""Inference latency and parameter count of SIPTraj presets on CPU.

    python -m validation.bench_siptraj_latency --preset paper --threads 2

Batch 1, 32 agents (paper preset), the preset's BEV, under ``torch.inference_mode``: two models
with the same weights, ``today`` (the network as before the changes for speed,
:func:`validation.today.todays_model`: ``grid_sample`` in every deformable attention, the fused
attention kernel everywhere, gathered keys projected one by one, the concatenations) and ``new``
(the defaults), timed in turn on the same batch after warm-up; median, mean, p90 and max of
each, and the ratios. Each forward's batch is assembled from the stored map first
(:func:`siptraj.data.dataset.bev_tensor`, what ``Split.batch`` does): ``today`` in the former
layout (C, H, W), ``new`` in the default one (channels-last from 16 channels, so the map's
transposition happens inside the dtype conversion and not as a copy in the forward). The
forward alone ("latency") and the assembly plus the forward are both printed. Target for the
paper preset: < 100 ms per scene (the 10 Hz budget). ``--profile`` prints the top operations of
one more forward of ``new`` by self time. ``--bf16`` times a third variant, ``new`` under
``torch.autocast("cpu", dtype=torch.bfloat16)``, in the same interleaved loop, and prints its
ratio to ``new`` and its largest difference from it.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import time

import numpy as np
import torch

import siptraj
from siptraj.data.dataset import bev_tensor
from validation.today import todays_model


def summary_ms(t: list[float]) -> str:
    a = np.asarray(t)
    return f"median {np.median(a):.1f}, mean {a.mean():.1f}, p90 {np.percentile(a, 90):.1f}, max {a.max():.1f}"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--profile", action="store_true", help="then the top operations of one forward (torch.profiler)")
    ap.add_argument("--bf16", action="store_true", help="also time new under bf16 autocast")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    cfg = siptraj.SIPTrajConfig.preset(args.preset)
    models = {}
    for name in ("today", "new"):
        torch.manual_seed(0)
        models[name] = siptraj.SIPTraj(cfg).eval()
    todays_model(models["today"])
    model = models["new"]
    batch = siptraj.example_batch(cfg, batch_size=1, seed=0)
    stored = batch.bev.numpy().copy()  # the map as a split stores it: (1, C, H, W) float features
    # each variant: (model, a fresh context for one forward, the map's layout from the loader:
    # today's NCHW, or what siptraj.data.dataset.bev_tensor hands out by default)
    variants = {name: (m, contextlib.nullcontext, name != "today") for name, m in models.items()}
    if args.bf16:
        variants["bf16"] = (model, lambda: torch.autocast("cpu", dtype=torch.bfloat16), True)

    def assemble(default_layout: bool):
        bev = bev_tensor(stored, None if default_layout else False)
        return dataclasses.replace(batch, bev=bev)

    times: dict[str, list[float]] = {name: [] for name in variants}
    loads: dict[str, list[float]] = {name: [] for name in variants}
    with torch.inference_mode():
        out = {}
        for name, (m, ctx, layout) in variants.items():
            with ctx():
                out[name] = m(assemble(layout)).trajectories.float()
        for _ in range(2):
            for m, ctx, layout in variants.values():
                with ctx():
                    m(assemble(layout))
        for _ in range(args.repeats):  # interleaved: a change of the machine's speed hits both
            for name, (m, ctx, layout) in variants.items():
                t0 = time.perf_counter()
                b = assemble(layout)
                t1 = time.perf_counter()
                with ctx():
                    m(b)
                times[name].append(1e3 * (time.perf_counter() - t1))
                loads[name].append(1e3 * (t1 - t0))
    print(
        f"preset {cfg.name}: {model.parameter_count():,} parameters; batch 1, {batch.agent_hist.shape[1]} agents, "
        f"BEV {tuple(batch.bev.shape[1:])}; {args.threads} threads; {args.repeats} forwards each, interleaved"
    )
    whole = {name: np.asarray(times[name]) + np.asarray(loads[name]) for name in variants}
    for name, t in times.items():
        print(f"  {name:5s} latency ms: {summary_ms(t)}")
        print(f"  {name:5s} map assembly ms: {summary_ms(loads[name])}")
        print(f"  {name:5s} map assembly + forward ms: {summary_ms(whole[name])}")
    for name in [v for v in variants if v != "new"]:
        a, b = ("new", name) if name == "today" else (name, "new")
        for label, series in (("latency", times), ("map assembly + forward", whole)):
            num, den = np.asarray(series[a]), np.asarray(series[b])
            med, mean = np.median(num) / np.median(den), num.mean() / den.mean()
            print(f"  {label}, {a} / {b}: median {med:.2f}, mean {mean:.2f}")
        diff = (out[a] - out[b]).abs().max().item()
        print(f"  largest difference of the modes, {a} against {b}: {diff:.2e} m")
    if args.profile:
        from torch.profiler import ProfilerActivity, profile

        b = assemble(True)
        with torch.inference_mode(), profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
            model(b)
        table = prof.key_averages(group_by_input_shape=True).table(
            sort_by="self_cpu_time_total", row_limit=8, max_name_column_width=28, max_shapes_column_width=50
        )
        print(table)


if __name__ == "__main__":
    main()
