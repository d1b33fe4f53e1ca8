"""How the training step's time and memory grow with the batch, the agents per scene and the horizon.

Each row is one configuration of a preset (``av1`` or ``cpu``) with one size changed, run in its
own child process (so its peak resident memory, ``ru_maxrss`` from ``os.wait4``, is its own): the
model built from the preset with the change, ``example_batch`` batches (random, physically valid
scenes with a varying number of agents), ``siptraj.training.train.train_step`` as training runs it (threads,
deterministic algorithms, the allocator setting), one warm-up step, then ``--steps`` timed steps.
Printed as a markdown table: median and p90 seconds per step, peak memory (MiB, the whole
process: Python, torch and the model included), and the ratio to the preset's own row.

Run::

    .venv/bin/python -m validation.cost_scaling --preset av1
    .venv/bin/python -m validation.cost_scaling --preset av1 --data runs/av1/data   # real batches
    .venv/bin/python -m validation.cost_scaling --preset cpu --steps 3
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

#: (label, field, values) per axis; the preset's own value is added to each axis
AXES = (
    ("batch", "batch_size", (8, 16, 32, 64)),
    ("agents per scene", "max_agents", (8, 16, 32)),
    ("future steps", "future_steps", (15, 30, 60)),
)


def child(preset: str, field: str, value: int, steps: int, threads: int, data: str | None = None) -> dict:
    """One configuration, timed in this process (batches of the ``data`` split's train samples
    when given, else ``example_batch``)."""
    import torch

    from siptraj.config import SIPTrajConfig
    from siptraj.data.example import example_batch
    from siptraj.model.network import SIPTraj
    from siptraj.training.train import retain_freed_memory, train_step

    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)
    torch.utils.deterministic.fill_uninitialized_memory = False
    retain_freed_memory()
    cfg = SIPTrajConfig.preset(preset)
    batch_size = 32
    if field == "batch_size":
        batch_size = value
    else:
        cfg = cfg.replace(**{field: value})
    torch.manual_seed(0)
    model = SIPTraj(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, fused=True)
    if data:
        from siptraj.data.dataset import load_split
        from siptraj.training.train import fit_model_anchors

        split = load_split(data, "train", cfg.data, verify=False)
        fit_model_anchors(model, split)
        rng = np.random.default_rng(0)
        batches = [split.batch(np.sort(rng.choice(len(split), batch_size, replace=False))) for _ in range(steps + 1)]
    else:
        batches = [example_batch(cfg, batch_size, seed=s) for s in range(steps + 1)]
    times = []
    for i, b in enumerate(batches):
        t0 = time.perf_counter()
        train_step(model, model, opt, b, cfg, 1.0)
        if i:
            times.append(time.perf_counter() - t0)
    return {"median_s": float(np.median(times)), "p90_s": float(np.percentile(times, 90))}


def run_child(preset: str, field: str, value: int, steps: int, threads: int, data: str | None = None) -> dict:
    cmd = [sys.executable, "-m", "validation.cost_scaling", "--child", preset, field, str(value)]
    cmd += ["--steps", str(steps), "--threads", str(threads)] + (["--data", data] if data else [])
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    out = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode:
        raise RuntimeError(f"{field}={value}: the child exited with {proc.returncode}")
    res = json.loads(out.strip().splitlines()[-1])
    res["peak_mib"] = usage.ru_maxrss / 1024  # kilobytes on Linux
    return res


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", choices=("av1", "cpu"), default="av1")
    parser.add_argument("--steps", type=int, default=4)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--data",
        default=None,
        help="time batches of this split's train samples (the batch axis only; a split's agents and horizon are fixed)",
    )
    parser.add_argument("--child", nargs=3, metavar=("PRESET", "FIELD", "VALUE"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        preset, field, value = args.child
        print(json.dumps(child(preset, field, int(value), args.steps, args.threads, args.data)))
        return 0
    from siptraj.config import SIPTrajConfig

    cfg = SIPTrajConfig.preset(args.preset)
    own = {"batch_size": 32, "max_agents": cfg.data.max_agents, "future_steps": cfg.data.future_steps}
    base = run_child(args.preset, "batch_size", 32, args.steps, args.threads, args.data)
    source = f"batches of {args.data}" if args.data else "example_batch scenes"
    print(
        f"preset {args.preset} (batch 32, {cfg.data.max_agents} agents, {cfg.data.future_steps} future steps), "
        f"{source}, "
        f"{args.threads} thread(s), {args.steps} timed steps per row, each row its own process\n"
    )
    print("| axis | value | median s / step | p90 s / step | x the preset's step | samples / s | peak memory MiB |")
    print("|---|---|---|---|---|---|---|")
    print(
        f"| (the preset) | | {base['median_s']:.3f} | {base['p90_s']:.3f} | 1.00 | {32 / base['median_s']:.0f} | "
        f"{base['peak_mib']:.0f} |"
    )
    for label, field, values in AXES[:1] if args.data else AXES:
        for value in values:
            if value == own[field]:
                continue
            r = run_child(args.preset, field, value, args.steps, args.threads, args.data)
            per_step = value if field == "batch_size" else 32
            print(
                f"| {label} | {value} | {r['median_s']:.3f} | {r['p90_s']:.3f} | "
                f"{r['median_s'] / base['median_s']:.2f} | {per_step / r['median_s']:.0f} | {r['peak_mib']:.0f} |",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
