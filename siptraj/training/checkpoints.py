"""What training writes and reads back: atomic per-epoch checkpoints (the model, optimiser,
schedule and RNG state, the flat config and the training settings), and the tensors of a trained
model folder to start from (``--init``). The model folder itself: :mod:`siptraj.model.folder`.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from siptraj.config import SIPTrajConfig
from siptraj.model.folder import CheckpointError
from siptraj.model.network import SIPTraj

__all__ = ["atomic_save", "init_from_model", "load_checkpoint"]


def atomic_save(obj, path: Path) -> None:
    """``torch.save`` ``obj`` to ``path`` through a temporary file, synced then renamed (a killed
    run leaves the previous file or the new one, never a cut one)."""
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_checkpoint(path: str | Path, config: SIPTrajConfig | None = None) -> dict:
    """Read a training checkpoint; check it is complete and (if given) made for ``config``."""
    path = Path(path)
    try:
        ck = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is reported the same way
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {exc})") from exc
    if not isinstance(ck, dict) or ck.get("complete") is not True or "model" not in ck:
        raise CheckpointError(f"{path}: incomplete checkpoint")
    if config is not None and ck["config"] != config.to_dict():
        diff = sorted(k for k in ck["config"] if ck["config"][k] != config.to_dict().get(k))
        raise CheckpointError(
            f"{path}: made for another config (preset {ck['config'].get('name')!r}; fields differ: {diff})"
        )
    return ck


def init_from_model(model: SIPTraj, model_dir: str | Path) -> tuple[int, int]:
    """Copy every tensor of ``model_dir/model.safetensors`` whose name and shape match ``model``'s
    (e.g. the synthetic benchmark's weights into the av1 preset); returns (copied, total)."""
    from safetensors.torch import load_file

    path = Path(model_dir) / "model.safetensors"
    if not path.exists():
        raise CheckpointError(f"{path}: missing (--init expects a model folder written by siptraj train)")
    src = load_file(str(path))
    own = model.state_dict()
    take = {k: v for k, v in src.items() if k in own and own[k].shape == v.shape and k.rsplit(".", 1)[-1] != "anchors"}
    own.update(take)
    model.load_state_dict(own)
    return len(take), len(own)
