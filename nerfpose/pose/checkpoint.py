"""Pose-network checkpoints: a run folder RUN/ holds ``checkpoint.pt`` and ``config.json``.

``checkpoint.pt`` is one ``torch.save`` dict of tensors and plain containers (loaded with
``weights_only=True``): the network's rebuild config and weights, the optimiser state, the step,
the training config (a plain dict) and ``extra`` (what the trainer needs to resume exactly:
random-generator states, sampler position; the dataset it was trained on). It is written to a
temporary name and renamed, so an interrupted save never leaves a half file. ``config.json`` is
the same training config for people to read.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from ..nerf.checkpoint import CHECKPOINT_NAME  # noqa: F401 (re-exported: one name for every run folder)
from ..nerf.checkpoint import checkpoint_path as checkpoint_file  # a run folder or a file → the file
from ..nerf.checkpoint import resolve_device as _resolve_device
from .errors import PoseInputError
from .render_input import layout_of

FORMAT = "nerfpose.pose"
VERSION = 1
CONFIG_NAME = "config.json"
HEADS = ("coarse", "refiner")


def resolve_device(device: str | torch.device = "auto") -> torch.device:
    """The NeRF stage's device rule (one for both stages), its refusal a PoseInputError."""
    try:
        return _resolve_device(device)
    except ValueError as exc:
        raise PoseInputError(f"--{exc}") from None


@dataclass
class PoseCheckpoint:
    network: torch.nn.Module          # PoseNetwork, eval mode, on the requested device
    head: str                         # "coarse" | "refiner"
    crop_size: tuple[int, int]        # (width, height) of the network's crops
    crop_scale: float                 # box growth of the crop camera (MegaPose's 1.4)
    render_channels: int
    renderer_kind: str                # "mesh" | "nerf": what rendered its training inputs
    step: int
    train_config: dict
    dataset: dict                     # what it was trained on: {"root", "split", "obj_ids"...}
    path: Path
    optimizer_state: Any = None       # for resuming; None when not saved
    extra: dict = field(default_factory=dict)


def save_pose_checkpoint(path: str | Path, network: torch.nn.Module, optimizer: torch.optim.Optimizer | None,
                         step: int, train_config: dict, extra: dict | None = None) -> Path:
    """Write RUN/checkpoint.pt (``path`` is the run folder or the .pt file) and config.json beside it.

    ``train_config`` must be JSON-able and carry ``crop_size`` (w, h), ``renderer`` and optionally
    ``crop_scale``; ``extra`` may carry ``dataset`` (a dict) and the trainer's resume state.
    """
    path = Path(path)
    ckpt = path / CHECKPOINT_NAME if (path.is_dir() or path.suffix != ".pt") else path
    ckpt.parent.mkdir(parents=True, exist_ok=True)
    net_config = dict(network.config)
    payload = {
        "format": FORMAT, "version": VERSION,
        "network_config": net_config,
        "network": {k: v.detach().cpu() for k, v in network.state_dict().items()},
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "step": int(step),
        "train_config": train_config,
        "extra": extra or {},
    }
    tmp = ckpt.with_name(ckpt.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, ckpt)
    cfg_tmp = ckpt.parent / (CONFIG_NAME + ".tmp")
    cfg_tmp.write_text(json.dumps({"network": net_config, "step": int(step), **train_config}, indent=2, default=str) + "\n")
    os.replace(cfg_tmp, ckpt.parent / CONFIG_NAME)
    return ckpt


def read_pose_payload(path: str | Path) -> dict:
    """The raw checkpoint dict, checked for format and version (PoseInputError otherwise)."""
    ckpt = checkpoint_file(path)
    if not ckpt.is_file():
        raise PoseInputError(f"{ckpt}: no such pose checkpoint (expected a run folder with {CHECKPOINT_NAME} or a .pt file)")
    try:
        payload = torch.load(ckpt, map_location="cpu", weights_only=True)
    except Exception as exc:  # corrupt, truncated, or not a torch file at all
        raise PoseInputError(f"{ckpt}: unreadable pose checkpoint ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        got = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise PoseInputError(f"{ckpt}: not a nerfpose pose checkpoint (format {got!r}, expected {FORMAT!r})")
    if payload.get("version") != VERSION:
        raise PoseInputError(f"{ckpt}: pose checkpoint version {payload.get('version')}, this code reads {VERSION}")
    head = payload.get("network_config", {}).get("head")
    if head not in HEADS:
        raise PoseInputError(f"{ckpt}: network head {head!r}, expected one of {HEADS}")
    return payload


def load_pose_checkpoint(path: str | Path, device: str | torch.device = "auto", head: str | None = None) -> PoseCheckpoint:
    """A trained pose network (eval mode) with the facts needed to use it.

    ``path`` is a run folder or its checkpoint.pt; ``head`` ("coarse"/"refiner"), when given, is
    checked: a refiner checkpoint passed as --coarse is a PoseInputError naming the file.
    """
    from .networks import PoseNetwork  # imported here: networks pull in torchvision

    ckpt = checkpoint_file(path)
    payload = read_pose_payload(ckpt)
    net_config = payload["network_config"]
    if head is not None and net_config["head"] != head:
        raise PoseInputError(f"{ckpt}: a {net_config['head']} checkpoint, expected a {head} checkpoint")
    try:
        network = PoseNetwork(**net_config)
        network.load_state_dict(payload["network"])
    except Exception as exc:  # weights that do not fit the config they came with
        raise PoseInputError(f"{ckpt}: network weights do not match its config {net_config} ({type(exc).__name__})") from None
    network = network.to(resolve_device(device)).eval()
    tc = payload.get("train_config") or {}
    extra = payload.get("extra") or {}
    crop = tc.get("crop_size", (64, 48))
    return PoseCheckpoint(
        network=network, head=net_config["head"], crop_size=(int(crop[0]), int(crop[1])),
        crop_scale=float(tc.get("crop_scale", 1.4)),
        render_channels=int(net_config.get("render_channels", 3)),
        renderer_kind=str(tc.get("renderer", "mesh")), step=int(payload.get("step", 0)),
        train_config=tc, dataset=dict(extra.get("dataset") or tc.get("dataset") or {}),
        path=ckpt, optimizer_state=payload.get("optimizer"), extra=extra)


def check_checkpoints(coarse: PoseCheckpoint | None, refiner: PoseCheckpoint) -> None:
    """Heads, crop sizes and render channels must be usable together (PoseInputError otherwise)."""
    for ck, head, opt in ((coarse, "coarse", "--coarse"), (refiner, "refiner", "--refiner")):
        if ck is not None:
            check_checkpoint(ck, head, opt)


def check_checkpoint(ck: PoseCheckpoint, head: str, opt: str) -> None:
    """``ck`` usable as a ``head`` network given as option ``opt`` (PoseInputError naming both otherwise)."""
    if ck.head != head:
        raise PoseInputError(f"{ck.path}: a {ck.head} checkpoint given as {opt}, expected a {head} checkpoint")
    w, h = ck.crop_size
    if w <= 0 or h <= 0:
        raise PoseInputError(f"{ck.path}: crop_size {ck.crop_size}, expected positive (width, height)")
    net_c = int(getattr(ck.network, "render_channels", ck.render_channels))
    tc = ck.train_config.get("render_channels", net_c)
    if net_c != ck.render_channels or int(tc) != net_c:
        raise PoseInputError(f"{ck.path}: render_channels inconsistent (network {net_c}, "
                             f"checkpoint {ck.render_channels}, training config {tc})")
    try:
        layout = layout_of(net_c)
    except ValueError as exc:
        raise PoseInputError(f"{ck.path}: {exc}") from None
    if ck.train_config.get("render_input", layout) != layout:
        raise PoseInputError(f"{ck.path}: training config says render_input {ck.train_config['render_input']!r}, "
                             f"its network sees {layout} ({net_c} channels)")
