"""Several refiners used as one: each iteration's update is the mean of their 9 outputs.

The outputs are additive in ``update.py``'s parametrisation (a 6D offset from the identity, crop
pixels, the log of the depth ratio), so their mean is one update of the same kind; members whose
updates are close average to the update between them. On a CPU with two cores, two refiners
trained side by side on one thread each cost the wall-clock time of one, and their mean uses both.

Members that see the same inputs (crop size and growth, render channels, rendered views and their
angle: ``inputs_of``) run as one ``RefinerEnsemble`` on one crop and render; anything else
(backbone, training data, seed, renderer trained on) may differ within it. Members that see other
inputs form further groups (``load_refiner_groups``), each with its own crop and render; their
image-plane outputs are then compared in normalised image coordinates (crop pixels over the crop's
focal length, which is what ``update.py`` applies), so a 96 x 72 refiner and a 64 x 48 one average
to one update (``estimation.PoseEstimator``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch
from torch import nn

from .checkpoint import PoseCheckpoint, check_checkpoint, load_pose_checkpoint
from .errors import PoseInputError
from .views import DEFAULT_VIEW_ANGLE_DEG


class RefinerEnsemble(nn.Module):
    """forward(observed, rendered) -> the mean of the members' (B, 9) refiner outputs."""

    def __init__(self, members: list[nn.Module]) -> None:
        super().__init__()
        if not members:
            raise ValueError("RefinerEnsemble: expected at least one member network")
        self.members = nn.ModuleList(members)
        first = members[0]
        self.head_kind = "refiner"
        self.render_channels = int(first.render_channels)
        self.render_views = int(getattr(first, "render_views", 1))
        self.stem_pool = getattr(first, "stem_pool", True)

    @property
    def config(self) -> dict:
        return {"ensemble": [m.config for m in self.members]}

    def forward(self, observed: torch.Tensor, rendered: torch.Tensor) -> torch.Tensor:
        return torch.stack([m(observed, rendered) for m in self.members]).mean(dim=0)


def inputs_of(ck: PoseCheckpoint) -> dict:
    """What a refiner's inputs depend on: members must agree on all of it."""
    views = int(getattr(ck.network, "render_views", 1))
    return {"crop_size": tuple(ck.crop_size), "crop_scale": float(ck.crop_scale),
            "render_channels": int(ck.render_channels), "render_views": views,
            "border_mask": bool(ck.train_config.get("border_mask", False)),
            "crop_in_image": bool(ck.train_config.get("crop_in_image", False)),
            "view_angle_deg": float(ck.train_config.get("view_angle_deg", DEFAULT_VIEW_ANGLE_DEG)) if views > 1 else None}


def combine_refiners(checkpoints: list[PoseCheckpoint], option: str = "--refiner") -> PoseCheckpoint:
    """One PoseCheckpoint whose network is the members' mean (a single member is returned as is).

    The result keeps the first member's facts (path, step, training config) and lists every
    member's path and step in ``extra["members"]``. Members that fail ``check_checkpoints`` as a
    refiner, or that see other inputs than the first, are a PoseInputError naming the file and
    the field, and the option they were given as (``option``: ``--refiner``, ``--final-refiner``, ...).
    """
    if not checkpoints:
        raise PoseInputError(f"{option}: expected at least one refiner checkpoint")
    for ck in checkpoints:  # each on its own: head, crop size, render channels
        check_checkpoint(ck, "refiner", option)
    if len(checkpoints) == 1:
        return checkpoints[0]
    first = inputs_of(checkpoints[0])
    for ck in checkpoints[1:]:
        for key, value in inputs_of(ck).items():
            if value != first[key]:
                raise PoseInputError(f"{ck.path}: {key} {value}, but the first {option} "
                                     f"({checkpoints[0].path}) has {first[key]}: refiners used together must see the same inputs")
    members = [{"path": str(ck.path), "step": ck.step} for ck in checkpoints]
    net = RefinerEnsemble([ck.network for ck in checkpoints]).eval()
    return dataclasses.replace(checkpoints[0], network=net, optimizer_state=None,
                               extra={**checkpoints[0].extra, "members": members})


def load_refiner_groups(paths, device: str | torch.device = "auto",
                        option: str = "--refiner") -> list[tuple[PoseCheckpoint, int]]:
    """``paths`` loaded and grouped by ``inputs_of`` in the order first seen: [(the group's members
    combined by ``combine_refiners``, its member count)]. One group when every member sees the same
    inputs; a coarse checkpoint among them is named as given to ``option``."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    if not paths:
        raise PoseInputError(f"{option}: expected at least one refiner checkpoint")
    groups: dict[str, list[PoseCheckpoint]] = {}
    for p in paths:
        ck = load_pose_checkpoint(p, device)
        groups.setdefault(repr(sorted(inputs_of(ck).items())), []).append(ck)
    return [(combine_refiners(members, option), len(members)) for members in groups.values()]
