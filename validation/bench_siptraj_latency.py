"""Inference latency and parameter count of SIPTraj presets on CPU.

    python -m validation.bench_siptraj_latency --preset paper --threads 2

Batch 1, 32 agents (paper preset), the preset's BEV; median over ``--repeats`` timed forwards
after warm-up, under ``torch.inference_mode``. Target for the paper preset: < 100 ms per scene
(the 10 Hz budget). ``--profile`` prints the top operations of one more forward by self time.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

import siptraj


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--profile", action="store_true", help="then the top operations of one forward (torch.profiler)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    cfg = siptraj.SIPTrajConfig.preset(args.preset)
    torch.manual_seed(0)
    model = siptraj.SIPTraj(cfg).eval()
    batch = siptraj.example_batch(cfg, batch_size=1, seed=0)
    times = []
    with torch.inference_mode():
        for _ in range(3):
            model(batch)
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            model(batch)
            times.append(1e3 * (time.perf_counter() - t0))
    times.sort()
    print(
        f"preset {cfg.name}: {model.parameter_count():,} parameters; batch 1, {batch.agent_hist.shape[1]} agents, "
        f"BEV {tuple(batch.bev.shape[1:])}; {args.threads} threads"
    )
    print(
        f"latency ms: median {statistics.median(times):.1f}  p90 {times[int(0.9 * (len(times) - 1))]:.1f}  "
        f"min {times[0]:.1f}  ({args.repeats} runs)"
    )
    if args.profile:
        from torch.profiler import ProfilerActivity, profile

        with torch.inference_mode(), profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
            model(batch)
        table = prof.key_averages(group_by_input_shape=True).table(
            sort_by="self_cpu_time_total", row_limit=8, max_name_column_width=28, max_shapes_column_width=50
        )
        print(table)


if __name__ == "__main__":
    main()
