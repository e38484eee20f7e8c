"""The ``experiment:`` section of a manifest: what ``nerfpose experiment`` trains and tests.

The rest of the manifest is an ordinary dataset manifest (``nerfpose dataset build`` reads it
and ignores this section). Splits are named by the manifest's ``scenes`` sections; the
materials compared (glass, metal) come from each test object's shader family.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from ..pose.render_input import RENDER_INPUTS
from ..spec.schema import SchemaError, load_dataclass


@dataclass(frozen=True)
class NerfStepSpec:
    steps: int = field(default=1500, metadata={"ge": 1})  # per object


@dataclass(frozen=True)
class StageSpec:
    """One training stage of both networks (coarse and refiner) on one split."""

    split: str
    renderer: str  # mesh | nerf
    coarse_steps: int = field(default=200, metadata={"ge": 1})
    refiner_steps: int = field(default=200, metadata={"ge": 1})
    # what the observed crops are: the split's rendered scenes, or the mesh renderer's on-the-fly
    # synthetic crops of the split's objects (DESIGN §7), or a mix (`pose train --source`)
    source: str = "scenes"
    synthetic_fraction: float = field(default=0.5, metadata={"ge": 0.0, "le": 1.0})
    # refiner loss (`pose train --loss-scale / --rotation-weight`); None: pose train's default
    # (fine-tuning: the pretrained refiner's, which --init carries over).
    # Unset fields stay out of the step keys, so experiments written before they existed keep theirs.
    loss_scale: str | None = None
    rotation_weight: float | None = field(default=None, metadata={"gt": 0.0})
    # the learning rate times lr_decay from these fractions of each network's steps on (`pose train
    # --lr-decay-steps`; pose README: a drop by 10 after the plateau); None: a constant rate
    lr_decay_at: tuple[float, ...] | None = None
    lr_decay: float = field(default=0.1, metadata={"gt": 0.0, "le": 1.0})
    # what both networks see of a render (`pose train --render-input`); None: pose train's default
    # (rgb), or, fine-tuning, the pretrained network's
    render_input: str | None = None

    def check(self, path: str) -> None:
        if self.renderer not in ("mesh", "nerf"):
            raise SchemaError(f"{path}.renderer", f"expected 'mesh' or 'nerf', got {self.renderer!r}")
        if self.source not in ("scenes", "synthetic", "mixed"):
            raise SchemaError(f"{path}.source", f"expected 'scenes', 'synthetic' or 'mixed', got {self.source!r}")
        if self.loss_scale not in (None, "diameter", "balanced", "metres"):
            raise SchemaError(f"{path}.loss_scale",
                              f"expected 'diameter', 'balanced' or 'metres', got {self.loss_scale!r}")
        if self.render_input is not None and self.render_input not in RENDER_INPUTS:
            raise SchemaError(f"{path}.render_input",
                              f"expected one of {', '.join(map(repr, RENDER_INPUTS))}, got {self.render_input!r}")
        if self.lr_decay_at is not None:
            at = list(self.lr_decay_at)
            if not at or any(not 0.0 < f < 1.0 for f in at) or at != sorted(set(at)):
                raise SchemaError(f"{path}.lr_decay_at",
                                  f"expected increasing fractions of the steps in (0, 1), got {at}")
            for net in ("coarse", "refiner"):
                steps = self.decay_steps(net)
                if len(steps) != len(at):
                    raise SchemaError(f"{path}.lr_decay_at", f"{at} of {net}_steps {getattr(self, net + '_steps')} "
                                      f"gives the steps {steps}: expected one distinct step per fraction")

    def decay_steps(self, net: str) -> list[int]:
        """The steps from which ``net``'s learning rate drops (`pose train --lr-decay-steps`)."""
        steps = self.coarse_steps if net == "coarse" else self.refiner_steps
        return sorted({max(1, round(f * steps)) for f in self.lr_decay_at or ()})

    def key_inputs(self, net: str) -> dict:
        """What identifies this stage's training of ``net`` (coarse | refiner) in a step key: the
        refiner-only loss fields are left out when unset, and always for the coarse network; the
        decay fields when there is no decay."""
        unset = {k for k in ("loss_scale", "rotation_weight") if self.__dict__[k] is None or net != "refiner"}
        if self.lr_decay_at is None:
            unset |= {"lr_decay_at", "lr_decay"}
        if self.render_input is None:
            unset.add("render_input")
        return {k: v for k, v in self.__dict__.items() if k not in unset}


@dataclass(frozen=True)
class PoseSpec:
    backbone: str = "resnet18"
    crop: tuple[int, int] = (64, 48)
    batch_size: int = field(default=8, metadata={"ge": 1})
    seed: int = field(default=0, metadata={"ge": 0})
    iterations: int = field(default=3, metadata={"ge": 0})  # refiner iterations at test time
    # coarse hypotheses refined at test time, the best rescored kept (pose estimate --pose-hypotheses)
    pose_hypotheses: int = field(default=1, metadata={"ge": 1, "le": 104})
    # refiner updates averaged with the mirrored crops' for objects with a mirror plane
    # (pose estimate --mirror-average; nerfpose/pose/mirror.py)
    mirror_average: bool = False
    lr: float = field(default=1e-4, metadata={"gt": 0.0})  # Adam, after warm-up (pose train --lr)
    device: str = "auto"
    # torch CPU threads of the pose steps (None: torch's default); on a shared 2-core machine one
    # thread is faster than two (nerfpose/nerf/README.md, "Threads")
    threads: int | None = field(default=None, metadata={"ge": 1})

    def check(self, path: str) -> None:
        # what `pose train` would refuse only after the build and the NeRFs, refused here
        from ..pose.networks import BACKBONES

        if self.backbone not in BACKBONES:
            raise SchemaError(f"{path}.backbone", f"expected one of {', '.join(map(repr, BACKBONES))}, got {self.backbone!r}")
        if min(self.crop) < 16:
            raise SchemaError(f"{path}.crop", f"expected at least 16 x 16 pixels, got {list(self.crop)}")
        if not re.fullmatch(r"auto|cpu|cuda(:\d+)?", self.device):
            raise SchemaError(f"{path}.device", f"expected 'auto', 'cpu', 'cuda' or 'cuda:N', got {self.device!r}")


@dataclass(frozen=True)
class ExperimentSpec:
    pretrain: StageSpec = field(default_factory=lambda: StageSpec("pretrain", "mesh"))
    finetune: StageSpec = field(default_factory=lambda: StageSpec("train_pbr", "nerf", 100, 100))
    test_split: str = "test"
    nerf: NerfStepSpec = field(default_factory=NerfStepSpec)
    pose: PoseSpec = field(default_factory=PoseSpec)
    materials: tuple[str, ...] = ("glass", "metal")  # shader families reported apart
    overlay_images: int = field(default=4, metadata={"ge": 0})  # test images per configuration on the sheet

    def check(self, path: str) -> None:
        # fine-tuning starts from the pretrained networks (`pose train --init`), which carries their
        # weights into as many rendered channels or more, never fewer
        pre = RENDER_INPUTS[self.pretrain.render_input or "rgb"]
        if self.finetune.render_input is not None and RENDER_INPUTS[self.finetune.render_input] < pre:
            raise SchemaError(f"{path}.finetune.render_input",
                              f"expected a layout with at least the {pre} rendered channels of pretrain.render_input "
                              f"{self.pretrain.render_input!r} (fine-tuning starts from those networks), "
                              f"got {self.finetune.render_input!r}")


#: The paper's three rows: (name, renderer, trained networks).
CONFIGURATIONS = (
    ("MegaPose", "mesh", "pretrain"),
    ("Ours", "nerf", "pretrain"),
    ("Ours(f)", "nerf", "finetune"),
)


def parse_experiment(data: dict | None) -> ExperimentSpec:
    """The manifest's ``experiment`` mapping (None: every default); errors name ``experiment.<field>``."""
    return load_dataclass(ExperimentSpec, data or {}, "experiment")
