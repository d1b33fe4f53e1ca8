"""The sample cache that ``siptraj train`` / ``eval`` read, whatever made it.

A split is a folder of ``.npy`` arrays (one per sample field, stacked; BEVs once per scene,
indexed by ``scene_index``) plus ``manifest.json`` with the contract (dt, T_h, T_f, N, BEV size),
the seed, the counts and the SHA-256 of every file, and ``info.json`` (one dict per sample).
Writers: the synthetic benchmark (:func:`siptraj.data.bench.generate.generate_split`), the
Argoverse 1 import (:mod:`siptraj.data.av1`), the Argoverse 2 import (:mod:`siptraj.data.av2`) and
the tracks import (:mod:`siptraj.data.tracks`). Loading checks the manifest, the hashes and the
contract and names the file or field that is wrong.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from siptraj.config import GATHER_MIN_CHANNELS, DataConfig
from siptraj.data.batch import Batch

__all__ = [
    "CONTRACT",
    "DatasetError",
    "FIELDS",
    "SPLITS",
    "Split",
    "bev_tensor",
    "load_split",
    "sha256_of",
    "write_split",
]

SPLITS = {"train": 0, "val": 1, "test": 2}
FIELDS = (
    "agent_hist",
    "agent_mask",
    "agent_pos",
    "agent_vel",
    "agent_heading",
    "phys",
    "phys_raw",
    "bev_from_target",
    "fut",
    "fut_mask",
    "agent_fut",
    "agent_fut_mask",
)
#: The fields of :class:`siptraj.config.DataConfig` a split records and loads only with.
CONTRACT = (
    "dt_s",
    "history_steps",
    "future_steps",
    "max_agents",
    "bev_channels",
    "bev_height",
    "bev_width",
    "bev_resolution_m",
)
VERSION = 1


class DatasetError(ValueError):
    """A split is missing, corrupt, empty or made for another contract; the message names the file."""


def sha256_of(path: Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_split(
    root: str | Path,
    split: str,
    samples: Sequence[dict],
    bevs: Sequence[np.ndarray],
    scene_index: Sequence[int],
    infos: Sequence[dict],
    data: DataConfig,
    seed: int,
    bev_channel_names: Sequence[str] | None = None,
) -> Path:
    """Write ``root/split`` atomically (the manifest last) and return that folder.

    Args:
        samples: one dict per sample with every name in :data:`FIELDS` (numpy arrays).
        bevs: one (C, H, W) array per scene (uint8 x 255, or float features).
        scene_index: (n_samples,) index into ``bevs`` for each sample.
        infos: one JSON-serialisable dict per sample.
        data: the data contract the samples follow (kept in the manifest).
        bev_channel_names: the BEV channels' names in order (kept in the manifest; the mirror
            augmentation reads them to find direction-coded channels).
    """
    if split not in SPLITS:
        raise DatasetError(f"split: expected one of {sorted(SPLITS)}, got {split!r}")
    if not samples:
        raise DatasetError(f"{split}: no samples to write")
    if not (len(samples) == len(scene_index) == len(infos)):
        raise DatasetError(
            f"{split}: samples, scene_index and infos differ in length "
            f"({len(samples)}, {len(scene_index)}, {len(infos)})"
        )
    out = Path(root) / split
    out.mkdir(parents=True, exist_ok=True)
    files = {}
    for name in FIELDS:
        np.save(out / f"{name}.npy", np.stack([s[name] for s in samples]))
    np.save(out / "bev.npy", np.stack(bevs))
    np.save(out / "scene_index.npy", np.asarray(scene_index, np.int64))
    (out / "info.json").write_text(json.dumps(infos))
    for p in sorted(out.glob("*.npy")) + [out / "info.json"]:
        files[p.name] = sha256_of(p)
    manifest = {
        "version": VERSION,
        "split": split,
        "seed": seed,
        "n_samples": len(samples),
        "n_scenes": len(bevs),
        "contract": {c: getattr(data, c) for c in CONTRACT},
        "files": files,
    }
    if bev_channel_names is not None:
        if len(bev_channel_names) != data.bev_channels:
            raise DatasetError(
                f"{split}: bev_channel_names has {len(bev_channel_names)} names for {data.bev_channels} channels"
            )
        manifest["bev_channel_names"] = list(bev_channel_names)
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
    bev_channel_names: tuple[str, ...] | None = None

    def __len__(self) -> int:
        return len(self.scene_index)

    def batch(self, rows: np.ndarray, channels_last: bool | None = None) -> Batch:
        """The samples ``rows`` as a :class:`siptraj.Batch` (BEVs scaled to [0, 1] if uint8; their
        memory layout as :func:`bev_tensor` chooses, or ``channels_last`` says)."""
        rows = np.asarray(rows)
        t = {name: torch.from_numpy(np.ascontiguousarray(self.arrays[name][rows])) for name in FIELDS}
        return Batch(bev=bev_tensor(self.bev[self.scene_index[rows]], channels_last), **t)


def bev_tensor(raw: np.ndarray, channels_last: bool | None = None) -> torch.Tensor:
    """Stored BEVs (B, C, H, W) (uint8 x 255, or float features) -> the batch's float32 tensor of
    that shape, uint8 scaled to [0, 1].

    ``channels_last`` (default: from :data:`~siptraj.config.GATHER_MIN_CHANNELS` channels up)
    lays it out channels-last in memory, the layout the deformable attentions gather rows of
    (:class:`~siptraj.model.modules.bev.BEVAdapter`). The transposition is then part of the one
    pass that converts the dtype, instead of a second copy of the whole map in the forward.
    """
    if raw.ndim != 4:
        raise DatasetError(f"bev: expected stored maps (B, C, H, W), got shape {raw.shape}")
    scale = 1.0 / 255.0 if raw.dtype == np.uint8 else 1.0  # uint8 x 255, or float features as they are
    if channels_last is None:
        channels_last = raw.shape[1] >= GATHER_MIN_CHANNELS
    if not channels_last:
        return torch.from_numpy(raw.astype(np.float32) * scale)
    out = np.empty((raw.shape[0], *raw.shape[2:], raw.shape[1]), np.float32)  # (B, H, W, C)
    out[...] = raw.transpose(0, 2, 3, 1)
    if scale != 1.0:
        out *= np.float32(scale)
    return torch.from_numpy(out).permute(0, 3, 1, 2)  # (B, C, H, W), channels-last strides


def load_split(root: str | Path, split: str, data: DataConfig, verify: bool = True) -> Split:
    """Load ``root/split`` made for the data contract ``data``; raise :class:`DatasetError` naming
    what is missing, corrupt or mismatched."""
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
    want = {c: getattr(data, c) for c in CONTRACT}
    for c, v in want.items():
        if manifest["contract"].get(c) != v:
            raise DatasetError(
                f"{manifest_path}: made for {c}={manifest['contract'].get(c)!r}, the config has {c}={v!r}"
            )
    for name, digest in manifest["files"].items():
        p = path / name
        if not p.exists():
            raise DatasetError(f"{p}: missing file of split {split!r}")
        if verify and sha256_of(p) != digest:
            raise DatasetError(f"{p}: corrupt (SHA-256 does not match the manifest); regenerate the split")
    try:
        arrays = {name: np.load(path / f"{name}.npy", mmap_mode="r") for name in FIELDS}
        bev = np.load(path / "bev.npy", mmap_mode="r")
        scene_index = np.load(path / "scene_index.npy")
    except (ValueError, OSError) as exc:
        raise DatasetError(f"{path}: cannot read arrays ({exc})") from exc
    info = json.loads((path / "info.json").read_text())
    names = manifest.get("bev_channel_names")
    return Split(path, arrays, bev, scene_index, info, tuple(names) if names is not None else None)
