"""``torchrun --nproc_per_node 2`` trains on CPU (gloo) and matches one process within noise.

    python -m validation.ddp_check --out out/ddp

Generates a small benchmark, trains the cpu preset with the same seed and global batch once in
one process and once under ``torch.distributed.run`` with two processes (each takes half of
every batch; DDP averages the gradients), evaluates both on the same test split and prints the
metrics side by side. With ``--rounds N`` the two trainings run N times in turn, the order swapped
every round (one, two; two, one; ...), and their wall times are summarised (median, mean, max)
with the ratio per round: on this machine a single pair, back to back, has given 0.85x and
1.32x. The metrics are those of the last round's models.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def _run(cmd: list[str]) -> float:
    t = time.time()
    subprocess.run(cmd, check=True)
    return time.time() - t


def _summary(t: list[float]) -> str:
    a = np.asarray(t)
    return f"median {np.median(a):.0f} s, mean {a.mean():.0f} s, max {a.max():.0f} s over {len(a)} run(s)"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/ddp")
    ap.add_argument("--train", type=int, default=2000)
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=1, help="pairs of trainings, in turn (order swapped each round)")
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error(f"--rounds: expected a whole number >= 1, got {args.rounds}")
    out = Path(args.out)
    py = sys.executable
    data = out / "data"
    if not (data / "test" / "manifest.json").exists():
        _run(
            [
                py,
                "-m",
                "siptraj",
                "generate",
                "--out",
                str(data),
                "--train",
                str(args.train),
                "--val",
                "200",
                "--test",
                "500",
                "--seed",
                "7",
            ]
        )
    common = ["--data", str(data), "--epochs", str(args.epochs), "--seed", "3"]
    one = [py, "-m", "siptraj", "train", *common]
    two = [
        py,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node",
        "2",
        "--standalone",
        "-m",
        "siptraj",
        "train",
        *common,
    ]
    times: dict[str, list[float]] = {"one": [], "two": []}
    for r in range(args.rounds):  # in turn, the order swapped every round: a drift hits both alike
        order = ("one", "two") if r % 2 == 0 else ("two", "one")
        for name in order:
            dest = out / (name if args.rounds == 1 else f"round{r}_{name}")
            shutil.rmtree(dest, ignore_errors=True)  # siptraj train resumes from a checkpoint it finds
            times[name].append(_run([*(one if name == "one" else two), "--out", str(dest)]))
        print(
            f"round {r}: 1 process {times['one'][-1]:.0f} s, 2 processes {times['two'][-1]:.0f} s, "
            f"ratio {times['two'][-1] / times['one'][-1]:.2f}",
            flush=True,
        )
    res = {}
    last = args.rounds - 1
    for name in ("one", "two"):
        model = out / (name if args.rounds == 1 else f"round{last}_{name}") / "model"
        subprocess.run(
            [
                py,
                "-m",
                "siptraj",
                "eval",
                "--model",
                str(model),
                "--data",
                str(data),
                "--out",
                str(out / f"{name}.json"),
            ],
            check=True,
            stdout=subprocess.DEVNULL,
        )
        res[name] = json.loads((out / f"{name}.json").read_text())["all"]
    for name, label in (("one", "1 process"), ("two", "2 processes")):
        print(f"train time, {label}: {_summary(times[name])}")
    ratios = np.asarray(times["two"]) / np.asarray(times["one"])
    print(
        f"2 processes / 1 process: ratio of the means {np.mean(times['two']) / np.mean(times['one']):.2f}, "
        f"per round {', '.join(f'{x:.2f}' for x in ratios)}"
    )
    print(f"metric      1 process   2 processes   (round {last}'s models)")
    for k in ("mADE5", "mADE10", "mFDE1", "mFDE10", "MR"):
        print(f"{k:10s} {res['one'][k]:10.3f} {res['two'][k]:12.3f}")


if __name__ == "__main__":
    main()
