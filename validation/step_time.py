"""Time per training step, today's step against the new one, interleaved in one process.

The variants (``--preset cpu`` on the synthetic benchmark, ``--preset av1`` on an imported
Argoverse 1 split), both built from the same preset and seed, timed on the same batches of
training samples in turn (A, B, A, B, ...), so a change of the machine's speed hits both alike:

* ``today``: the step as of 2026-12-20 before this benchmark: deterministic algorithms with
  their NaN fill of every new tensor, the BEV adapter's 1x1 layer on the full map
  (``defer_pointwise = False``), ``grid_sample`` in every deformable attention, the eager
  rollout step, ``scaled_dot_product_attention`` in every dense attention, one dense gradient of
  the BEV rows per deformable attention, and the physics losses composed of the standalone
  losses, each taking the kinematics again (``validation.bench_losses.former_physics_losses``,
  the composition before c0cfa49; the same values).
* ``new``: the physics losses with the kinematics taken once (``kinprior.losses.physics_losses``),
  no NaN fill (``torch.utils.deterministic.fill_uninitialized_memory = False``, as
  ``siptraj.training.train`` sets it; exact), the 1x1 layer applied to the samples
  (``siptraj.model.layers.deformable.DeferredBEV``, exact up to rounding), the deformable
  attentions' sampling as one gather of channels-last rows
  (``siptraj.model.layers.deformable.sample_and_pool``, equal up to rounding) and, with
  ``--compile-rollout`` (what the demo trains with), the bounded rollout's step compiled by
  ``torch.compile`` (``kinprior.dynamics.rollout.compile_rollout``; its compilation is timed
  apart and left out of the per-step figures), the dense attentions over at most
  ``siptraj.model.layers.attention.EXPLICIT_MAX_KEYS`` keys as explicit batched products, one
  gradient buffer for the BEV rows that every deformable attention gathers
  (``siptraj.model.layers.deformable.SharedRows``), gathered keys never projected
  (``MultiHeadAttention.fold_gathered``: the query taken to the keys' input space, the decoder's
  token projection folded in) and the first layers of PCAR's coupling and the pre-encoder's
  ``poly_mid`` by parts (``factored``); all equal up to rounding, tested. ``today``'s network
  is :func:`validation.today.todays_model`.

Both run with the allocator setting ``siptraj.training.train`` uses (``retain_freed_memory``), which
cannot be switched back within a process; ``--allocator N`` measures it alone, in alternating
child processes (each times the ``new`` step), and prints that ratio too; ``--processes N``
measures the whole change, allocator included: N rounds of a child process timing ``today``
alone with the default allocator and one timing ``new`` alone with the retained memory, in turn.

Printed per variant: median, mean, p90 and max seconds per step, and the ratios new / today of
the medians and of the means. Each step is a whole ``siptraj.training.train.train_step`` (forward, loss,
backward, clipping, AdamW) at the training's thread count and batch size.

Run::

    .venv/bin/python -m validation.step_time --preset cpu --data out/demo/data --compile-rollout
    .venv/bin/python -m validation.step_time --preset av1 --data runs/av1/data
"""

from __future__ import annotations

import argparse
import contextlib
import json
import subprocess
import sys
import time

import numpy as np
import torch

import siptraj.training.losses as siptraj_losses
from kinprior.dynamics import rollout
from siptraj.config import SIPTrajConfig
from siptraj.data.dataset import load_split
from siptraj.model.network import SIPTraj
from siptraj.training.train import fit_model_anchors, retain_freed_memory, train_step
from validation.bench_losses import former_physics_losses
from validation.today import todays_model


def summary(t: list[float]) -> dict[str, float]:
    """Median, mean, p90 and max of per-step seconds."""
    a = np.asarray(t)
    return {
        "median": float(np.median(a)),
        "mean": float(a.mean()),
        "p90": float(np.percentile(a, 90)),
        "max": float(a.max()),
    }


@contextlib.contextmanager
def physics_losses_of(variant: str):
    """The physics losses the ``variant``'s step trains with: ``today`` the former composition,
    ``new`` kinprior's (what ``siptraj.training.losses`` imports)."""
    current = siptraj_losses.physics_losses
    if variant == "today":
        siptraj_losses.physics_losses = former_physics_losses
    try:
        yield
    finally:
        siptraj_losses.physics_losses = current


def build(cfg: SIPTrajConfig, split, today: bool):
    """(model, optimiser) for one variant, the same weights for both (seed 0); ``today``'s network
    computes as before (:func:`validation.today.todays_model`)."""
    torch.manual_seed(0)
    model = SIPTraj(cfg)
    if today:
        todays_model(model)
    fit_model_anchors(model, split)
    return model, torch.optim.AdamW(model.parameters(), lr=1e-4, fused=True)


def run(args) -> dict:
    torch.set_num_threads(args.threads)
    torch.use_deterministic_algorithms(True)  # as siptraj.training.train
    if not args.no_retain:
        retain_freed_memory()
    cfg = SIPTrajConfig.preset(args.preset)
    split = load_split(args.data, "train", cfg.data, verify=False)
    names = (args.only,) if args.only else ("today", "new")
    models = {name: build(cfg, split, name == "today") for name in names}
    rng = np.random.default_rng(0)
    batches = [np.sort(rng.choice(len(split), args.batch_size, replace=False)) for _ in range(args.steps + 2)]
    compiled = args.compile_rollout and cfg.decoder.output_head == "bounded_rollout"
    times: dict[str, list[float]] = {name: [] for name in models}
    compile_s = 0.0
    for i, rows in enumerate(batches):
        # today: the map in the loader's former layout, (C, H, W) in memory, whatever its channels
        layouts = {name: split.batch(rows, channels_last=False if name == "today" else None) for name in models}
        for name, (model, opt) in models.items():
            rollout.compile_rollout(compiled and name == "new")
            torch.utils.deterministic.fill_uninitialized_memory = name == "today"
            with physics_losses_of(name):
                t0 = time.perf_counter()
                train_step(model, model, opt, layouts[name], cfg, 1.0)
                dt = time.perf_counter() - t0
            if i < 2:  # warm-up (the first holds the compilation)
                compile_s += dt if (name == "new" and compiled and i == 0) else 0.0
            else:
                times[name].append(dt)
    phases = None
    if args.phases:  # where one step of new goes: forward, loss, backward, clipping + AdamW
        from siptraj.training.losses import siptraj_loss

        rollout.compile_rollout(compiled)
        model, opt = models["new"]
        rows_t: list[tuple[float, float, float, float]] = []
        for rows in batches:
            batch = split.batch(rows)
            t0 = time.perf_counter()
            out = model(batch)
            t1 = time.perf_counter()
            loss = siptraj_loss(out, batch, cfg)
            t2 = time.perf_counter()
            opt.zero_grad(set_to_none=True)
            loss.total.backward()
            t3 = time.perf_counter()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            rows_t.append((t1 - t0, t2 - t1, t3 - t2, time.perf_counter() - t3))
        med = np.median(np.asarray(rows_t[2:]), axis=0)
        phases = dict(zip(("forward", "loss", "backward", "clip + AdamW"), med.tolist()))
    profile_table = ""
    if args.profile:  # where the new step goes: 2 more steps of it under torch.profiler, by self time
        from torch.profiler import ProfilerActivity, profile

        rollout.compile_rollout(compiled)
        torch.utils.deterministic.fill_uninitialized_memory = False
        model, opt = models["new"]
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for rows in batches[:2]:
                train_step(model, model, opt, split.batch(rows), cfg, 1.0)
        events = prof.key_averages()
        calls = sum(e.count for e in events if e.key.startswith("aten::")) / 2
        self_ms = sum(e.self_cpu_time_total for e in events) / 2e3
        dense_ms = sum(e.self_cpu_time_total for e in events if e.key in ("aten::mm", "aten::addmm", "aten::bmm")) / 2e3
        bmm_ms = sum(e.self_cpu_time_total for e in events if e.key == "aten::bmm") / 2e3
        profile_table = (
            f"  per profiled step: {self_ms:.0f} ms of self time, {dense_ms:.0f} ms of it in mm / addmm / bmm "
            f"({bmm_ms:.0f} ms in bmm), {calls:.0f} aten calls\n"
        ) + events.table(sort_by="self_cpu_time_total", row_limit=15, max_name_column_width=45)
    modules = None
    if args.modules:  # where the forward of new goes: each top-level module (layer lists per layer)
        modules = module_times(models["new"], split, batches, cfg, compiled)
    flops = None
    if args.flops:  # the work of one step of new: multiply-adds of the dense products x 2 (FlopCounterMode)
        from torch.utils.flop_counter import FlopCounterMode

        rollout.compile_rollout(False)
        model, opt = models["new"]
        counter = FlopCounterMode(display=False)
        with counter:
            train_step(model, model, opt, split.batch(batches[0]), cfg, 1.0)
        by_op = {str(k): int(v) for k, v in counter.get_flop_counts().get("Global", {}).items()}
        flops = {"total": int(counter.get_total_flops()), "by_op": by_op}
    rollout.compile_rollout(False)
    return {
        "modules": modules,
        "phases": phases,
        "flops": flops,
        "times": {k: summary(v) for k, v in times.items()},
        "compile_s": compile_s,
        "compiled": compiled,
        "profile": profile_table,
    }


def module_times(model_opt, split, batches, cfg: SIPTrajConfig, compiled: bool) -> dict[str, float]:
    """Median forward seconds of each top-level module of the model (each layer of a layer list
    apart) over whole training steps on ``batches`` after the first two, by forward hooks."""
    model, opt = model_opt
    rollout.compile_rollout(compiled)
    torch.utils.deterministic.fill_uninitialized_memory = False
    spent: dict[str, list[float]] = {}
    started: dict[str, float] = {}

    def begin(key):
        return lambda _m, _a: started.__setitem__(key, time.perf_counter())

    def end(key):
        return lambda _m, _a, _o: spent[key].append(time.perf_counter() - started[key])

    handles = []
    for name, child in model.named_children():
        layers = isinstance(child, torch.nn.ModuleList)
        for key, m in [(f"{name}.{i}", m) for i, m in enumerate(child)] if layers else [(name, child)]:
            spent[key] = []
            handles += [m.register_forward_pre_hook(begin(key)), m.register_forward_hook(end(key))]
    steps = []
    try:
        for rows in batches:
            batch = split.batch(rows)
            t0 = time.perf_counter()
            train_step(model, model, opt, batch, cfg, 1.0)
            steps.append(time.perf_counter() - t0)
    finally:
        for h in handles:
            h.remove()
    out = {key: float(np.median(v[2:])) for key, v in spent.items() if len(v) > 2}
    out["(whole step)"] = float(np.median(steps[2:]))
    return out


def alternate(args, settings: dict[str, tuple[str, bool]], rounds: int) -> dict[str, list[dict]]:
    """``rounds`` rounds of one child process per setting, in turn; a setting is (the variant the
    child times alone, whether it retains freed memory)."""
    per: dict[str, list[dict]] = {name: [] for name in settings}
    for _ in range(rounds):
        for name, (variant, retain) in settings.items():
            cmd = [sys.executable, "-m", "validation.step_time", "--preset", args.preset, "--data", args.data]
            cmd += ["--steps", str(args.steps), "--threads", str(args.threads), "--batch-size", str(args.batch_size)]
            cmd += ["--only", variant, "--json"] + (["--compile-rollout"] if args.compile_rollout else [])
            cmd += [] if retain else ["--no-retain"]
            out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1]
            per[name].append(json.loads(out)["times"][variant])
    return per


def report(per: dict[str, list[dict]], label: str, num: str, den: str) -> None:
    """Each setting's per-process medians and means, and the ratio of the medians of medians."""
    for name, rows in per.items():
        med = np.round([r["median"] for r in rows], 3).tolist()
        mean = np.round([r["mean"] for r in rows], 3).tolist()
        print(f"  {label}, {name:8s}: medians {med} s, means {mean} s")
    ratio = np.median([r["median"] for r in per[num]]) / np.median([r["median"] for r in per[den]])
    ratio_mean = np.mean([r["mean"] for r in per[num]]) / np.mean([r["mean"] for r in per[den]])
    print(
        f"  {label}: {num} / {den} (alternating processes): median of medians {ratio:.2f}, "
        f"mean of means {ratio_mean:.2f}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", choices=("cpu", "av1"), default="cpu")
    parser.add_argument("--data", required=True, help="a folder with a train split for the preset")
    parser.add_argument("--steps", type=int, default=10, help="timed steps per variant (after 2 warm-up steps)")
    parser.add_argument("--threads", type=int, default=2, help="as siptraj.training.train's default")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--compile-rollout", action="store_true", help="the new step compiles the rollout step")
    parser.add_argument("--allocator", type=int, default=0, metavar="N", help="also N child processes per setting")
    parser.add_argument("--profile", action="store_true", help="then profile 2 steps of new (torch.profiler)")
    parser.add_argument("--flops", action="store_true", help="then count the FLOPs of one step of new")
    parser.add_argument("--phases", action="store_true", help="then time forward, loss, backward, AdamW apart")
    parser.add_argument("--modules", action="store_true", help="then time each top-level module's forward of new")
    parser.add_argument(
        "--processes", type=int, default=0, metavar="N", help="also N child processes of today and of new, in turn"
    )
    parser.add_argument("--only", choices=("today", "new"), default=None, help=argparse.SUPPRESS)
    parser.add_argument("--no-retain", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    res = run(args)
    if args.json:
        print(json.dumps(res))
        return 0
    print(
        f"preset {args.preset}, batch {args.batch_size}, {args.threads} thread(s), {args.steps} steps per variant "
        f"after 2 warm-up steps{'; new compiles the rollout step' if res['compiled'] else ''}"
    )
    for name, s in res["times"].items():
        print(
            f"  {name:6s} median {s['median']:.3f} s, mean {s['mean']:.3f} s, "
            f"p90 {s['p90']:.3f} s, max {s['max']:.3f} s"
        )
    if res["compiled"]:
        print(f"  first step of new (with the compilation): {res['compile_s']:.1f} s")
    t, n = res["times"].get("today"), res["times"]["new"]
    if t:
        print(f"  new / today: median {n['median'] / t['median']:.2f}, mean {n['mean'] / t['mean']:.2f}")
    if res["phases"]:
        total = sum(res["phases"].values())
        parts = ", ".join(f"{k} {1e3 * v:.0f} ms ({100 * v / total:.0f} %)" for k, v in res["phases"].items())
        print(f"  one step of new by phase (medians of {args.steps} steps, timed apart): {parts}")
    if res["modules"]:
        m = dict(res["modules"])
        whole = m.pop("(whole step)")
        forward = sum(m.values())
        print(
            f"  forward of new by module (medians; whole step {1e3 * whole:.0f} ms, "
            f"the modules' medians summed {1e3 * forward:.0f} ms):"
        )
        for key, v in sorted(m.items(), key=lambda kv: -kv[1]):
            print(f"    {key:14s} {1e3 * v:7.2f} ms ({100 * v / forward:4.1f} % of the forward)")
    if res["flops"]:
        f = res["flops"]
        med = n["median"]
        by_size = sorted(f["by_op"].items(), key=lambda kv: -kv[1])
        ops = ", ".join(f"{k.split('.')[-1]} {v / 1e9:.2f}" for k, v in by_size)
        print(
            f"  work of one step: {f['total'] / 1e9:.2f} GFLOP ({ops}; attention kernels not counted): "
            f"{f['total'] / 1e9 / med:.1f} GFLOP/s at the median step of new"
        )
    if res["profile"]:
        print(res["profile"])
    if args.allocator:  # the allocator alone: new with and without it, alternating processes
        per = alternate(args, {"default": ("new", False), "retained": ("new", True)}, args.allocator)
        report(per, "allocator", "retained", "default")
    if args.processes:  # the whole change, the allocator included: today vs new, alternating processes
        per = alternate(args, {"today": ("today", False), "new": ("new", True)}, args.processes)
        report(per, "whole step", "new", "today")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
