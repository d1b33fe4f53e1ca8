"""Generate, cache and load benchmark splits.

A split is a folder of ``.npy`` arrays (one per sample field, stacked; BEVs once per scene as
uint8, indexed by ``scene_index``) plus ``manifest.json`` with the contract (dt, T_h, T_f, N,
BEV size), the seed, the counts and the SHA-256 of every file. The same seed gives identical
files, bit for bit (scene k of split s is drawn from ``SeedSequence([seed, s, k])`` whatever
the number of workers). Loading checks the manifest, the hashes and the contract and names
the file or field that is wrong.
"""

from __future__ import annotations

import hashlib
import json
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from siptraj.batch import Batch
from siptraj.bench.scene import generate_scene
from siptraj.config import SIPTrajConfig

__all__ = ["DatasetError", "SPLITS", "Split", "generate_split", "load_split"]

SPLITS = {"train": 0, "val": 1, "test": 2}
FIELDS = ("agent_hist", "agent_mask", "agent_pos", "agent_vel", "agent_heading", "phys", "phys_raw",
          "bev_from_target", "fut", "fut_mask", "agent_fut", "agent_fut_mask")
CONTRACT = ("dt_s", "history_steps", "future_steps", "max_agents", "bev_channels", "bev_height", "bev_width",
            "bev_resolution_m")
VERSION = 1


class DatasetError(ValueError):
    """A split is missing, corrupt, empty or made for another contract; the message names the file."""


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _scene_job(args):
    seed, split_id, k, cfg_dict, targets = args
    cfg = SIPTrajConfig(**cfg_dict)
    return generate_scene(np.random.SeedSequence([seed, split_id, k]), cfg, targets)


def generate_split(root: str | Path, split: str, n_samples: int, config: SIPTrajConfig, seed: int = 0,
                   workers: int = 2, targets_per_scene: int = 4, progress: bool = True) -> Path:
    """Generate ``n_samples`` samples of ``split`` into ``root/split`` and return that folder."""
    if split not in SPLITS:
        raise DatasetError(f"split: expected one of {sorted(SPLITS)}, got {split!r}")
    if n_samples < 1:
        raise DatasetError(f"n_samples: expected >= 1, got {n_samples}")
    out = Path(root) / split
    out.mkdir(parents=True, exist_ok=True)
    samples, bevs, infos, scene_index = [], [], [], []
    cfg_dict = config.to_dict()
    k = 0
    chunk = 32
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_samples, desc=f"generating {split}", leave=False, dynamic_ncols=True)
    pool = ProcessPoolExecutor(workers) if workers > 1 else None
    try:
        while len(samples) < n_samples:
            jobs = [(seed, SPLITS[split], k + i, cfg_dict, targets_per_scene) for i in range(chunk)]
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
    files = {}
    for name in FIELDS:
        np.save(out / f"{name}.npy", np.stack([s[name] for s in samples]))
    np.save(out / "bev.npy", np.stack(bevs))
    np.save(out / "scene_index.npy", np.asarray(scene_index, np.int64))
    (out / "info.json").write_text(json.dumps(infos))
    for p in sorted(out.glob("*.npy")) + [out / "info.json"]:
        files[p.name] = _sha256(p)
    manifest = {"version": VERSION, "split": split, "seed": seed, "n_samples": len(samples), "n_scenes": len(bevs),
                "contract": {c: cfg_dict[c] for c in CONTRACT}, "files": files}
    tmp = out / "manifest.json.tmp"
    tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True))
    os.replace(tmp, out / "manifest.json")
    return out


@dataclass
class Split:
    """A loaded split: arrays by field, the BEVs (n_scenes, C, H, W) uint8, per-sample info."""

    path: Path
    arrays: dict[str, np.ndarray]
    bev: np.ndarray
    scene_index: np.ndarray
    info: list[dict]

    def __len__(self) -> int:
        return len(self.scene_index)

    def batch(self, rows: np.ndarray) -> Batch:
        rows = np.asarray(rows)
        t = {name: torch.from_numpy(np.ascontiguousarray(self.arrays[name][rows])) for name in FIELDS}
        raw = self.bev[self.scene_index[rows]]
        scale = 1.0 / 255.0 if raw.dtype == np.uint8 else 1.0  # uint8 x 255, or float features as they are
        bev = torch.from_numpy(raw.astype(np.float32) * scale)
        return Batch(bev=bev, **t)


def load_split(root: str | Path, split: str, config: SIPTrajConfig, verify: bool = True) -> Split:
    """Load ``root/split``; raise :class:`DatasetError` naming what is missing, corrupt or mismatched."""
    path = Path(root) / split
    manifest_path = path / "manifest.json"
    if not manifest_path.exists():
        raise DatasetError(f"{manifest_path}: missing split {split!r} (run `siptraj generate` first)")
    try:
        manifest = json.loads(manifest_path.read_text())
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{manifest_path}: not valid JSON ({exc})") from exc
    if manifest.get("n_samples", 0) < 1:
        raise DatasetError(f"{manifest_path}: the split is empty")
    want = {c: getattr(config, c) for c in CONTRACT}
    for c, v in want.items():
        if manifest["contract"].get(c) != v:
            raise DatasetError(f"{manifest_path}: made for {c}={manifest['contract'].get(c)!r}, "
                               f"the config has {c}={v!r}")
    for name, digest in manifest["files"].items():
        p = path / name
        if not p.exists():
            raise DatasetError(f"{p}: missing file of split {split!r}")
        if verify and _sha256(p) != digest:
            raise DatasetError(f"{p}: corrupt (SHA-256 does not match the manifest); regenerate the split")
    try:
        arrays = {name: np.load(path / f"{name}.npy", mmap_mode="r") for name in FIELDS}
        bev = np.load(path / "bev.npy", mmap_mode="r")
        scene_index = np.load(path / "scene_index.npy")
    except (ValueError, OSError) as exc:
        raise DatasetError(f"{path}: cannot read arrays ({exc})") from exc
    info = json.loads((path / "info.json").read_text())
    return Split(path, arrays, bev, scene_index, info)
