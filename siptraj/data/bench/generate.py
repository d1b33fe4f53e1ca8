"""Generate the synthetic benchmark's splits into the sample cache (:mod:`siptraj.data.dataset`).

The same seed gives identical files, bit for bit (scene k of split s is drawn from
``SeedSequence([seed, s, k])`` whatever the number of workers).
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from siptraj.config import DataConfig
from siptraj.data.bench.scene import generate_scene
from siptraj.data.bev_grid import BEV_CHANNELS
from siptraj.data.dataset import SPLITS, DatasetError, write_split

__all__ = ["generate_split"]


def _scene_job(args):
    seed, split_id, k, data, targets = args
    return generate_scene(np.random.SeedSequence([seed, split_id, k]), data, targets)


def generate_split(
    root: str | Path,
    split: str,
    n_samples: int,
    data: DataConfig,
    seed: int = 0,
    workers: int = 2,
    targets_per_scene: int = 4,
    progress: bool = True,
) -> Path:
    """Generate ``n_samples`` samples of ``split`` for the data contract ``data`` into ``root/split``
    and return that folder."""
    if split not in SPLITS:
        raise DatasetError(f"split: expected one of {sorted(SPLITS)}, got {split!r}")
    if n_samples < 1:
        raise DatasetError(f"n_samples: expected >= 1, got {n_samples}")
    samples, bevs, infos, scene_index = [], [], [], []
    k = 0
    chunk = 32
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_samples, desc=f"generating {split}", leave=False, dynamic_ncols=True)
    pool = ProcessPoolExecutor(workers) if workers > 1 else None
    try:
        while len(samples) < n_samples:
            jobs = [(seed, SPLITS[split], k + i, data, targets_per_scene) for i in range(chunk)]
            results = pool.map(_scene_job, jobs) if pool else map(_scene_job, jobs)
            for s, bev, info in results:
                if len(samples) >= n_samples:
                    break
                take = s[: n_samples - len(samples)]
                if not take:
                    continue
                scene_index += [len(bevs)] * len(take)
                bevs.append(np.round(np.clip(bev, 0, 1) * 255).astype(np.uint8))
                samples += take
                infos += info[: len(take)]
                if bar is not None:
                    bar.update(len(take))
            k += chunk
    finally:
        if pool:
            pool.shutdown()
        if bar is not None:
            bar.close()
    return write_split(root, split, samples, bevs, scene_index, infos, data, seed, bev_channel_names=BEV_CHANNELS)
