"""Checkpoints: one ``.pt`` file with the config, model weights, occupancy grid, optimiser
state and trainer state (step, time, random generator), written atomically so an interrupted
save never leaves a half file. Loads with ``torch.load(weights_only=True)``: only tensors
and plain containers are stored.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from .config import NerfConfig
from .model import NerfModel

FORMAT = "nerfpose.nerf"
VERSION = 1


def resolve_device(device: str | torch.device = "auto") -> torch.device:
    """``"auto"``: CUDA when available, else CPU; otherwise the named device, which must exist here
    (ValueError naming it otherwise: torch would fail later, deep in a .to() call)."""
    if isinstance(device, torch.device):
        return device
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except RuntimeError:
        raise ValueError(f"device {device!r}: expected auto, cpu, cuda or cuda:N") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device {device!r}: torch sees no CUDA GPU on this machine (use auto or cpu)")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"device {device!r}: this machine has {torch.cuda.device_count()} CUDA GPU(s)")
    elif dev.type != "cpu":
        raise ValueError(f"device {device!r}: expected auto, cpu, cuda or cuda:N")
    return dev


def save_checkpoint(path: str | Path, model: NerfModel, optimizer_state: Any = None, trainer_state: dict | None = None,
                    meta: dict | None = None) -> Path:
    """Write a checkpoint; ``meta`` holds plain facts about the run (dataset, object id...)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT, "version": VERSION,
        "config": model.cfg.to_dict(),
        "model": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "optimizer": optimizer_state,
        "trainer": trainer_state or {},
        "meta": meta or {},
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


CHECKPOINT_NAME = "checkpoint.pt"  # a run folder's checkpoint, NeRF and pose runs alike


def checkpoint_path(path: str | Path) -> Path:
    """A run folder (``OUT/nerf/obj_<id>``, a pose run) or a checkpoint file → the checkpoint file."""
    path = Path(path)
    return path / CHECKPOINT_NAME if path.is_dir() else path


def load_checkpoint(path: str | Path) -> dict:
    """The checkpoint's payload; ``path`` is a ``.pt`` file or a run folder holding ``checkpoint.pt``."""
    path = checkpoint_path(path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such checkpoint") from None
    except Exception as exc:  # truncated, corrupt, or not a torch file at all
        raise ValueError(f"{path}: not a readable checkpoint ({type(exc).__name__})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"{path}: not a nerfpose NeRF checkpoint (format {payload.get('format') if isinstance(payload, dict) else type(payload)})")
    if payload.get("version") != VERSION:
        raise ValueError(f"{path}: checkpoint version {payload.get('version')}, this code reads {VERSION}")
    return payload


def model_from_checkpoint(payload: dict, device: str | torch.device = "auto") -> NerfModel:
    cfg = NerfConfig.from_dict(payload["config"])
    state = payload["model"]
    model = NerfModel(cfg, state["aabb"], state["crop_box"])
    model.load_state_dict(state)
    return model.to(resolve_device(device))


def load_model(path: str | Path, device: str | torch.device = "auto") -> NerfModel:
    """A trained model from a checkpoint file, in eval mode."""
    return model_from_checkpoint(load_checkpoint(path), device).eval()
