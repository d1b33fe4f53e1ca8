"""Throughput of ``siptraj predict`` and ``siptraj eval`` (scenarios per second), stage by stage.

A trained model folder and a split, timed in one process:

* **network**, at each ``--batch-sizes`` value: batch assembly (``Split.batch``) and the forward
  (``torch.inference_mode``), timed apart over the whole split, ``--repeats`` passes. The network
  as before the changes for speed (:func:`validation.today.todays_model`) is timed in the same
  loop, batch by batch in turn with the new one, and the ratio printed;
* **feasible output** (``feasible_output = "project"``): :func:`siptraj.evaluation.evaluate.
  feasible_after_state` on the network's modes, as ``predict`` runs it (with ``--workers``);
* **metrics**: :func:`siptraj.evaluation.baselines.evaluate_with_baselines`, what ``siptraj eval
  --format json`` computes (the baselines included).

Printed per stage: seconds per pass (median, mean, max over the repeats) and scenarios per
second at the median; then predict's and eval's whole throughput (network at batch 64 + feasible
output [+ metrics]).

Run::

    .venv/bin/python -m validation.predict_throughput --data runs/select/data \\
        --model runs/ablations_av1_1core/B3/seed0/model --threads 1
"""

from __future__ import annotations

import argparse
import copy
import time

import numpy as np
import torch

from siptraj.data.dataset import load_split
from siptraj.evaluation.baselines import evaluate_with_baselines
from siptraj.evaluation.evaluate import feasible_after_state
from siptraj.model.folder import load_inference
from validation.today import todays_model


def stats(t: list[float], n: int) -> str:
    """Seconds per pass over ``n`` scenarios: median, mean, max, and scenarios/s at the median."""
    a = np.asarray(t)
    return (
        f"median {np.median(a):.2f} s, mean {a.mean():.2f} s, max {a.max():.2f} s: {n / np.median(a):.1f} scenarios/s"
    )


def network_pass(models: dict, split, batch_size: int, times: dict) -> dict:
    """One pass over the split per model, batch by batch in turn; appends (assembly, forward)
    seconds per model to ``times`` and returns the last pass's modes per model."""
    rows = np.arange(len(split))
    acc = {name: [0.0, 0.0] for name in models}
    out: dict = {name: ([], []) for name in models}
    for i in range(0, len(rows), batch_size):
        for name, model in models.items():
            t0 = time.perf_counter()
            # today: the map in the loader's former layout, (C, H, W) in memory
            batch = split.batch(rows[i : i + batch_size], channels_last=False if name == "today" else None)
            t1 = time.perf_counter()
            res = model(batch)
            t2 = time.perf_counter()
            acc[name][0] += t1 - t0
            acc[name][1] += t2 - t1
            out[name][0].append(res.trajectories.numpy())
            out[name][1].append(res.probabilities.numpy())
    for name, (a, f) in acc.items():
        times[name]["assembly"].append(a)
        times[name]["forward"].append(f)
    return {name: (np.concatenate(p), np.concatenate(q)) for name, (p, q) in out.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--model", required=True)
    ap.add_argument("--split", default="val")
    ap.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 16, 64])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--workers", type=int, default=1, help="processes of the feasible output's projection")
    args = ap.parse_args(argv)
    for name in ("repeats", "threads", "workers"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name}: expected at least 1, got {getattr(args, name)}")
    if any(b < 1 for b in args.batch_sizes):
        raise SystemExit(f"--batch-sizes: expected sizes of at least 1, got {args.batch_sizes}")
    torch.set_num_threads(args.threads)
    model = load_inference(args.model).eval()
    split = load_split(args.data, args.split, model.config.data, verify=False)
    n = len(split)
    models = {"new": model}
    models["today"] = todays_model(copy.deepcopy(model))
    print(f"{args.model} on {args.split}: {n} scenarios, {args.threads} thread(s), {args.repeats} passes per stage")
    pred = prob = None
    net_s = {}
    with torch.inference_mode():
        for bs in args.batch_sizes:
            times = {name: {"assembly": [], "forward": []} for name in models}
            network_pass(models, split, bs, {name: {"assembly": [], "forward": []} for name in models})  # warm-up
            for _ in range(args.repeats):
                out = network_pass(models, split, bs, times)
            for name in models:
                for stage in ("assembly", "forward"):
                    print(f"  network, batch {bs:3d}, {name:5s} {stage:8s}: {stats(times[name][stage], n)}")
            if "today" in models:
                f_new, f_today = np.asarray(times["new"]["forward"]), np.asarray(times["today"]["forward"])
                med, mean = np.median(f_new) / np.median(f_today), f_new.mean() / f_today.mean()
                print(f"  network, batch {bs:3d}, forward new / today: median {med:.2f}, mean {mean:.2f}")
            whole = np.asarray(times["new"]["assembly"]) + np.asarray(times["new"]["forward"])
            net_s[bs] = float(np.median(whole))
            pred, prob = out["new"]
    rows = np.arange(n)
    dt_s = model.config.data.dt_s
    fo_s = 0.0
    if model.config.decoder.feasible_output == "project":
        t = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            fed, info = feasible_after_state(pred, split, rows, dt_s, workers=args.workers)
            t.append(time.perf_counter() - t0)
        fo_s = float(np.median(t))
        print(
            f"  feasible output ({info['projected']} projected, {info['tracked']} tracked of {info['modes']} modes): "
            f"{stats(t, n)}"
        )
        pred = fed
    t = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        evaluate_with_baselines(pred, prob, split, model.config, args.model, args.data)
        t.append(time.perf_counter() - t0)
    met_s = float(np.median(t))
    print(f"  metrics (evaluate_with_baselines): {stats(t, n)}")
    bs = 64 if 64 in net_s else max(net_s)
    print(f"  predict (network at batch {bs} + feasible output): {n / (net_s[bs] + fo_s):.1f} scenarios/s")
    print(f"  eval (predict + metrics): {n / (net_s[bs] + fo_s + met_s):.1f} scenarios/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
