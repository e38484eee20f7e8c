"""Weight averaging ("model soup"): one network whose weights are the mean of several runs'.

An ensemble (ensemble.py) runs every member at every iteration and averages their outputs; a
soup averages the weights once, so it costs what one network costs. The mean of two networks'
weights is only a good network when both lie in one basin of the loss, which fine-tunes of one
parent do (Wortsman et al. 2022, "Model soups"); networks trained from different starts average
to noise. That is not checked here (a run's lineage is not recorded well enough to check): it is
the caller's choice, and benchmarks say whether it worked.

Members must have the same network (``network_config``: head, backbone, channels, output
scale), the same weight names and shapes, see the same inputs (crop, crop growth, rendered views)
and have been trained with the same renderer. Floating-point tensors, batch-norm running
statistics included, are averaged; integer ones (batch-norm's step counters) take the largest
value. The soup has no optimiser state: it cannot be resumed, only used or fine-tuned (``--init``).
"""

from __future__ import annotations

from pathlib import Path

import torch

from .checkpoint import CHECKPOINT_NAME, PoseCheckpoint, load_pose_checkpoint, save_pose_checkpoint
from .ensemble import inputs_of
from .errors import PoseInputError


def average_state_dicts(states: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Float tensors: the mean (in float64, cast back); other tensors: the element-wise maximum."""
    out = {}
    for name, first in states[0].items():
        stacked = torch.stack([s[name] for s in states])
        if first.is_floating_point():
            out[name] = stacked.double().mean(dim=0).to(first.dtype)
        else:
            out[name] = stacked.max(dim=0).values
    return out


def _check_members(paths: list[Path]) -> list[PoseCheckpoint]:
    """Every member loaded (its weights checked against its config), refused (PoseInputError
    naming the file and the field) when it cannot be averaged with the first."""
    members = [load_pose_checkpoint(p, device="cpu") for p in paths]
    first = members[0]
    first_inputs = inputs_of(first)
    first_shapes = {k: tuple(v.shape) for k, v in first.network.state_dict().items()}
    for path, ck in zip(paths[1:], members[1:]):
        if ck.network.config != first.network.config:
            raise PoseInputError(f"{path}: network {ck.network.config}, but {paths[0]} has "
                                 f"{first.network.config}: only networks of one architecture can be averaged")
        if {k: tuple(v.shape) for k, v in ck.network.state_dict().items()} != first_shapes:
            raise PoseInputError(f"{path}: its weights' names or shapes differ from those of {paths[0]}")
        for key, value in inputs_of(ck).items():
            if value != first_inputs[key]:
                raise PoseInputError(f"{path}: {key} {value}, but {paths[0]} has {first_inputs[key]}: "
                                     "networks averaged into one must see the same inputs")
        if ck.renderer_kind != first.renderer_kind:
            raise PoseInputError(f"{path}: trained on {ck.renderer_kind} renders, but {paths[0]} on "
                                 f"{first.renderer_kind} renders: average runs of one renderer")
    return members


def write_soup(out: str | Path, members: list[str | Path]) -> Path:
    """Average the run folders (or checkpoint.pt files) ``members`` into the run folder ``out``.

    Every check comes before anything is written; ``out`` must not hold a checkpoint already.
    The soup keeps the first member's training config and dataset, its step is the largest
    member's, and ``extra["soup"]`` lists every member's path and step. Returns the checkpoint.
    """
    from .networks import PoseNetwork

    out = Path(out)
    if len(members) < 2:
        raise PoseInputError(f"expected at least two checkpoints to average, got {len(members)}")
    if (out / CHECKPOINT_NAME).exists() or (out.suffix == ".pt" and out.exists()):
        raise PoseInputError(f"--out {out}: already holds a checkpoint (choose another --out)")
    paths = [Path(m) for m in members]
    checkpoints = _check_members(paths)
    first = checkpoints[0]
    network = PoseNetwork(**first.network.config)
    network.load_state_dict(average_state_dicts([ck.network.state_dict() for ck in checkpoints]))
    soup = [{"path": str(path), "step": ck.step, "init_from": ck.extra.get("init_from")}
            for path, ck in zip(paths, checkpoints)]
    step = max(s["step"] for s in soup)
    return save_pose_checkpoint(out, network, None, step, dict(first.train_config), {"dataset": first.dataset, "soup": soup})
