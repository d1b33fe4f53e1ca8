"""Every real file in ../shared/data through ``kinprior describe``: errors, NaNs, flags, time.

Run: ``.venv/bin/python -m validation.real_data_describe``
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np

from kinprior.cli import main as cli_main

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
KEYS = (
    "position_m",
    "velocity_mps",
    "acceleration_mps2",
    "speed_mps",
    "heading_rad",
    "curvature_1pm",
    "descriptor",
    "descriptor_raw",
)


def inputs() -> list[Path]:
    out = list((SHARED / "av2" / "motion_forecasting").glob("*/scenario_*.parquet"))
    out += sorted(p for p in (SHARED / "av2" / "sensor").iterdir() if p.is_dir())
    out += sorted((SHARED / "kitti_tracking" / "label_02").glob("*.txt"))
    return out


def main() -> int:
    if not SHARED.is_dir():
        print(f"{SHARED} not found: nothing to validate")
        return 0
    print(f"{'input':<48} {'exit':>4} {'tracks':>6} {'>=3 obs':>7} {'with NaN':>8} {'flagged':>7} {'time s':>7}")
    failures = 0
    with tempfile.TemporaryDirectory() as tmp:
        for path in inputs():
            out = Path(tmp) / "d.json"
            t0 = time.perf_counter()
            code = cli_main(["describe", str(path), "--format", "json", "--out", str(out)])
            elapsed = time.perf_counter() - t0
            if code != 0:
                failures += 1
                print(f"{path.name:<48} {code:>4}")
                continue
            tracks = json.loads(out.read_text())["tracks"]
            usable = [t for t in tracks if sum(t["observed"]) >= 3]
            with_nan = sum(any(not np.all(np.isfinite(np.asarray(t[k], dtype=float))) for k in KEYS) for t in usable)
            flagged = sum(bool(t["flags"]) for t in tracks)
            failures += with_nan
            name = path.name if path.suffix != ".txt" else f"kitti/{path.name}"
            print(
                f"{name[:48]:<48} {code:>4} {len(tracks):>6} {len(usable):>7} {with_nan:>8} {flagged:>7} "
                f"{elapsed:>7.2f}"
            )
    print("all inputs described without error or NaN" if failures == 0 else f"{failures} failures")
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
