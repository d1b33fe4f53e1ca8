"""A trained model's folder: ``model.safetensors`` (every tensor of the state dict, the goal anchors
included) and ``config.json``, the flat config of :meth:`siptraj.config.SIPTrajConfig.to_dict`
(folders written before the config had sections load the same way, a field they predate taking its
default). ``siptraj train`` writes one, ``eval``, ``predict`` and ``av1-report`` read one.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from siptraj.config import SIPTrajConfig
from siptraj.model.network import SIPTraj

__all__ = ["CheckpointError", "load_inference", "save_inference"]


class CheckpointError(ValueError):
    """A checkpoint or model folder is unreadable, incomplete or from another preset; the message
    names the file."""


def save_inference(model: SIPTraj, out_dir: str | Path) -> tuple[Path, Path]:
    """Inference weights as ``model.safetensors`` + ``config.json`` (anchors included as a tensor)."""
    from safetensors.torch import save_file

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    w, c = out / "model.safetensors", out / "config.json"
    save_file(state, str(w.with_suffix(".tmp")))
    os.replace(w.with_suffix(".tmp"), w)
    c.write_text(json.dumps(model.config.to_dict(), indent=1))
    return w, c


def load_inference(model_dir: str | Path) -> SIPTraj:
    """Build the model from ``config.json`` and load ``model.safetensors``."""
    from safetensors.torch import load_file

    d = Path(model_dir)
    for name in ("config.json", "model.safetensors"):
        if not (d / name).exists():
            raise CheckpointError(f"{d / name}: missing (a model folder holds config.json and model.safetensors)")
    cfg = SIPTrajConfig.from_dict(json.loads((d / "config.json").read_text()), base=SIPTrajConfig())
    model = SIPTraj(cfg)
    try:
        state = load_file(str(d / "model.safetensors"))
        model.load_state_dict(state)
    except Exception as exc:  # noqa: BLE001
        raise CheckpointError(f"{d / 'model.safetensors'}: does not match config.json ({exc})") from exc
    return model.eval()
