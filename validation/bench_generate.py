"""Generation speed of the synthetic benchmark: N samples with W workers, timed in this run.

python -m validation.bench_generate --n 20000 --workers 2
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time

from siptraj.config import SIPTrajConfig
from siptraj.data.bench.generate import generate_split


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--preset", default="cpu")
    args = ap.parse_args(argv)
    cfg = SIPTrajConfig.preset(args.preset)
    root = tempfile.mkdtemp()
    try:
        t = time.perf_counter()
        generate_split(root, "train", args.n, cfg.data, seed=0, workers=args.workers, progress=False)
        dt = time.perf_counter() - t
    finally:
        shutil.rmtree(root)
    print(
        f"{args.n} samples ({cfg.name} preset) with {args.workers} workers: {dt:.1f} s "
        f"({args.n / dt:.0f} samples/s), including worker start-up and writing the cache"
    )


if __name__ == "__main__":
    main()
