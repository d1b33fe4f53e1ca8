"""``torchrun --nproc_per_node 2`` trains on CPU (gloo) and matches one process within noise.

    python -m validation.ddp_check --out out/ddp

Generates a small benchmark, trains the cpu preset with the same seed and global batch once in
one process and once under ``torch.distributed.run`` with two processes (each takes half of
every batch; DDP averages the gradients), evaluates both on the same test split and prints the
metrics side by side.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path


def _run(cmd: list[str]) -> float:
    t = time.time()
    subprocess.run(cmd, check=True)
    return time.time() - t


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/ddp")
    ap.add_argument("--train", type=int, default=2000)
    ap.add_argument("--epochs", type=int, default=3)
    args = ap.parse_args(argv)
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
    t1 = _run([py, "-m", "siptraj", "train", *common, "--out", str(out / "one")])
    t2 = _run(
        [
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
            "--out",
            str(out / "two"),
        ]
    )
    res = {}
    for name in ("one", "two"):
        subprocess.run(
            [
                py,
                "-m",
                "siptraj",
                "eval",
                "--model",
                str(out / name / "model"),
                "--data",
                str(data),
                "--out",
                str(out / f"{name}.json"),
            ],
            check=True,
            stdout=subprocess.DEVNULL,
        )
        res[name] = json.loads((out / f"{name}.json").read_text())["all"]
    print(f"train time: 1 process {t1:.0f} s, 2 processes {t2:.0f} s")
    print("metric      1 process   2 processes")
    for k in ("mADE5", "mADE10", "mFDE1", "mFDE10", "MR"):
        print(f"{k:10s} {res['one'][k]:10.3f} {res['two'][k]:12.3f}")


if __name__ == "__main__":
    main()
