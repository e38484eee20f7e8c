"""Coarse and refiner networks: a torchvision ResNet on the observed and rendered crops.

MegaPose's layout: the observed crop (3 channels) and the render at the hypothesis or the
current estimate (``render_channels``: RGB, optionally alpha/normals) are stacked as one
(3 + C)-channel image; the ResNet's first convolution is widened to take it; global average
pooling; one linear head. The coarse head gives one logit (is this hypothesis the right
one?), the refiner head the 9 update numbers of ``nerfpose.pose.update``. No pretrained
weights (none can be downloaded here): everything is trained from scratch.

Backbones: ``resnet34`` (MegaPose's, default), ``resnet18``, and ``narrow`` for the CPU: the
resnet18 layout (BasicBlocks, [2, 2, 2, 2]) at half the widths (32-64-128-256).
``stem_pool=False`` drops the stem's max-pool: every later feature map twice as large each way
(the narrow network's last one 4 x 3 instead of 2 x 2 at 64 x 48), about twice the network's
time per step (measured: narrow, 64 x 48, one CPU thread; pose README).

Fine-tuning into a different layout (``adapted``): a network given more rendered channels gets
zero weights for them, so it starts as the earlier network; dropping the max-pool keeps every
weight (convolutions do not depend on the map size) and changes what the filters see.

Several rendered views (``render_views``, refiner only; ``views.py``): the renders at the estimate
and at turned copies of it are stacked in channels, view 0 first, so the first convolution takes
3 + ``render_channels`` x ``render_views`` channels; ``render_channels`` stays what one view has.

The refiner's image-plane outputs are the linear head's two numbers times ``xy_output_scale``
(crop pixels per unit). Why: the update's targets differ in size by two orders (6D rotation
entries ~0.3, log depth ratio ~0.05, image-plane shift 2-30 crop pixels at 64 x 48), and Adam
moves every weight by about the learning rate per step, so at scale 1 the xy weights take
longer to reach their size while the zero-initialised head passes the backbone little
gradient (measured: translation learnt earlier, pose README). A scale proportional to the crop width keeps the raw targets the same at
any crop size (``default_xy_output_scale``).
"""

from __future__ import annotations

import torch
from torch import nn
from torchvision.models import resnet18, resnet34
from torchvision.models.resnet import BasicBlock, ResNet

HEAD_OUTPUTS = {"coarse": 1, "refiner": 9}
BACKBONES = ("resnet34", "resnet18", "narrow")


def default_xy_output_scale(crop_width: int) -> float:
    """Crop pixels per unit of the refiner's raw xy outputs: crop width / 6.4 (10 at 64 px)."""
    return float(crop_width) / 6.4


class NarrowResNet(ResNet):
    """torchvision's ResNet-18 layout with every width halved (stem 32, stages 32..256)."""

    def __init__(self, width: int = 32) -> None:
        super().__init__(BasicBlock, [2, 2, 2, 2])
        # Rebuild the stem and stages at the narrow widths (ResNet hard-codes 64..512).
        self.inplanes = width
        self.conv1 = nn.Conv2d(3, width, kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.layer1 = self._make_layer(BasicBlock, width, 2)
        self.layer2 = self._make_layer(BasicBlock, width * 2, 2, stride=2)
        self.layer3 = self._make_layer(BasicBlock, width * 4, 2, stride=2)
        self.layer4 = self._make_layer(BasicBlock, width * 8, 2, stride=2)
        self.fc = nn.Linear(width * 8, 1000)
        for m in self.modules():  # ResNet's own initialisation, for the rebuilt layers
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)


def _make_backbone(name: str) -> ResNet:
    if name == "resnet34":
        return resnet34(weights=None)
    if name == "resnet18":
        return resnet18(weights=None)
    return NarrowResNet()


class PoseNetwork(nn.Module):
    """forward(observed (B, 3, h, w), rendered (B, C, h, w)) -> (B,) logits or (B, 9)."""

    def __init__(self, head: str, backbone: str = "resnet34", render_channels: int = 3,
                 xy_output_scale: float = 1.0, stem_pool: bool = True, render_views: int = 1) -> None:
        super().__init__()
        if head not in HEAD_OUTPUTS:
            raise ValueError(f"head: expected one of {sorted(HEAD_OUTPUTS)}, got {head!r}")
        if backbone not in BACKBONES:
            raise ValueError(f"backbone: expected one of {list(BACKBONES)}, got {backbone!r}")
        if not isinstance(render_channels, int) or isinstance(render_channels, bool) or render_channels < 1:
            raise ValueError(f"render_channels: expected a positive integer, got {render_channels!r}")
        if isinstance(xy_output_scale, bool) or not isinstance(xy_output_scale, (int, float)) or not xy_output_scale > 0:
            raise ValueError(f"xy_output_scale: expected a positive number, got {xy_output_scale!r}")
        if head != "refiner" and xy_output_scale != 1.0:
            raise ValueError(f"xy_output_scale: only the refiner has xy outputs (head {head!r}, got {xy_output_scale!r})")
        if not isinstance(stem_pool, bool):
            raise ValueError(f"stem_pool: expected true or false, got {stem_pool!r}")
        if isinstance(render_views, bool) or not isinstance(render_views, int) or render_views < 1:
            raise ValueError(f"render_views: expected a positive integer, got {render_views!r}")
        if head != "refiner" and render_views != 1:
            raise ValueError(f"render_views: only the refiner sees several views (head {head!r}, got {render_views})")
        self.head_kind, self.backbone_name, self.render_channels = head, backbone, render_channels
        self.xy_output_scale = float(xy_output_scale)
        self.stem_pool = stem_pool
        self.render_views = render_views

        net = _make_backbone(backbone)
        old = net.conv1
        net.conv1 = nn.Conv2d(3 + render_channels * render_views, old.out_channels, kernel_size=old.kernel_size,
                              stride=old.stride, padding=old.padding, bias=False)
        nn.init.kaiming_normal_(net.conv1.weight, mode="fan_out", nonlinearity="relu")
        n_features = net.fc.in_features
        net.fc = nn.Identity()  # the backbone ends with global average pooling + flatten
        if not stem_pool:
            net.maxpool = nn.Identity()
        self.backbone = net
        self.head = nn.Linear(n_features, HEAD_OUTPUTS[head])
        if head == "refiner":
            # Zero update at start: an untrained refiner returns its input pose unchanged.
            nn.init.zeros_(self.head.weight)
            nn.init.zeros_(self.head.bias)

    @property
    def config(self) -> dict:
        """Constructor arguments; ``PoseNetwork(**config)`` rebuilds the architecture."""
        cfg = {"head": self.head_kind, "backbone": self.backbone_name, "render_channels": self.render_channels}
        if self.head_kind == "refiner":
            cfg["xy_output_scale"] = self.xy_output_scale
        if not self.stem_pool:  # absent for the default, so older configs read the same
            cfg["stem_pool"] = False
        if self.render_views != 1:  # likewise
            cfg["render_views"] = self.render_views
        return cfg

    @classmethod
    def from_config(cls, config: dict) -> "PoseNetwork":
        # refiners saved before xy_output_scale existed had scale 1 (the constructor's default)
        unknown = sorted(set(config) - {"head", "backbone", "render_channels", "xy_output_scale", "stem_pool",
                                        "render_views"})
        if unknown:
            raise ValueError(f"network config: unknown key {unknown[0]!r}")
        return cls(**config)

    def forward(self, observed: torch.Tensor, rendered: torch.Tensor) -> torch.Tensor:
        if observed.ndim != 4 or observed.shape[1] != 3:
            raise ValueError(f"observed: expected (B, 3, h, w), got {tuple(observed.shape)}")
        c = self.render_channels * self.render_views
        if rendered.ndim != 4 or rendered.shape[1] != c:
            raise ValueError(f"rendered: expected (B, {c}, h, w), got {tuple(rendered.shape)}")
        if observed.shape[0] != rendered.shape[0] or observed.shape[2:] != rendered.shape[2:]:
            raise ValueError(f"observed {tuple(observed.shape)} and rendered {tuple(rendered.shape)}: "
                             "expected the same batch size and crop size")
        out = self.head(self.backbone(torch.cat([observed, rendered], dim=1)))
        if self.head_kind == "coarse":
            return out[:, 0]
        if self.xy_output_scale != 1.0:
            out = torch.cat([out[:, :6], out[:, 6:8] * self.xy_output_scale, out[:, 8:]], dim=1)
        return out


def adapted(network: PoseNetwork, render_channels: int, stem_pool: bool, render_views: int | None = None) -> PoseNetwork:
    """``network``'s weights in a network with ``render_channels`` rendered channels per view and
    ``render_views`` views (default the network's; at least as many of each: the new channels and
    views start at zero weight, so the result computes what ``network`` did) and the stem's
    max-pool on or off."""
    views = network.render_views if render_views is None else int(render_views)
    if render_channels < network.render_channels:
        raise ValueError(f"render_channels {render_channels}: fewer than the network's {network.render_channels}")
    if views < network.render_views:
        raise ValueError(f"render_views {views}: fewer than the network's {network.render_views}")
    cfg = dict(network.config, render_channels=render_channels, stem_pool=stem_pool)
    if views != 1:
        cfg["render_views"] = views
    out = PoseNetwork(**cfg)
    state = network.state_dict()
    w = state["backbone.conv1.weight"]
    c_old = network.render_channels
    wide = torch.zeros(w.shape[0], 3 + render_channels * views, *w.shape[2:], dtype=w.dtype)
    wide[:, :3] = w[:, :3]  # the observed crop
    for v in range(network.render_views):  # each earlier view's channels at its place in the new layout
        wide[:, 3 + v * render_channels:3 + v * render_channels + c_old] = w[:, 3 + v * c_old:3 + (v + 1) * c_old]
    state["backbone.conv1.weight"] = wide
    out.load_state_dict(state)
    return out.to(next(network.parameters()).device).train(network.training)
