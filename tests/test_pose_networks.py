"""Pose networks: shapes for every backbone, the refiner's identity start, checkpoint
config, and that a few optimiser steps lower the losses on a fixed batch."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nerfpose.pose.crops import crop_cameras, project_boxes
from nerfpose.pose.losses import coarse_loss, refiner_loss
from nerfpose.pose.networks import BACKBONES, PoseNetwork
from nerfpose.pose.update import apply_refiner_update

H, W = 48, 64


def batch(B: int, channels: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(B, 3, H, W, generator=g), torch.rand(B, channels, H, W, generator=g)


@pytest.mark.parametrize("backbone", BACKBONES)
def test_forward_shapes_for_each_backbone(backbone):
    torch.manual_seed(0)
    obs, ren = batch(2, 4)
    coarse = PoseNetwork("coarse", backbone, render_channels=4).eval()
    refiner = PoseNetwork("refiner", backbone, render_channels=4).eval()
    assert coarse.backbone.conv1.in_channels == 7
    with torch.no_grad():
        assert coarse(obs, ren).shape == (2,)
        out = refiner(obs, ren)
    assert out.shape == (2, 9)
    assert torch.all(out == 0)  # zero-initialised head: the identity update


def test_narrow_is_a_smaller_resnet():
    n = {b: sum(p.numel() for p in PoseNetwork("refiner", b).parameters()) for b in BACKBONES}
    assert n["narrow"] < n["resnet18"] < n["resnet34"]
    assert n["narrow"] < n["resnet18"] / 3


def test_config_rebuilds_the_network_and_bad_arguments_are_named():
    net = PoseNetwork("coarse", "narrow", render_channels=3)
    clone = PoseNetwork.from_config(net.config)
    clone.load_state_dict(net.state_dict())
    obs, ren = batch(3, 3)
    net.eval(), clone.eval()
    with torch.no_grad():
        assert torch.equal(net(obs, ren), clone(obs, ren))
    with pytest.raises(ValueError, match="backbone"):
        PoseNetwork("coarse", "resnet50")
    with pytest.raises(ValueError, match="head"):
        PoseNetwork("fine")
    with pytest.raises(ValueError, match="rendered"):
        net(obs, torch.rand(3, 4, H, W))


def test_untrained_refiner_returns_the_input_pose():
    net = PoseNetwork("refiner", "narrow").eval()
    T = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)
    T[:, :3, 3] = torch.tensor([[0.02, -0.01, 0.5], [0.0, 0.03, 0.8]], dtype=torch.float64)
    Kc = torch.tensor([[200.0, 0, 32], [0, 200.0, 24], [0, 0, 1]], dtype=torch.float64).repeat(2, 1, 1)
    with torch.no_grad():
        out = net(*batch(2, 3))
    assert torch.equal(apply_refiner_update(T, Kc, out.double()), T)


def _steps(net, loss_fn, n=6, lr=1e-3):
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    losses = []
    for _ in range(n):
        opt.zero_grad()
        loss = loss_fn()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    return losses


def test_gradient_steps_lower_the_coarse_loss_on_a_fixed_batch():
    torch.manual_seed(1)
    net = PoseNetwork("coarse", "narrow")
    obs, ren = batch(8, 3, seed=2)
    labels = torch.tensor([1, 0, 0, 0, 0, 1, 0, 0])
    losses = _steps(net, lambda: coarse_loss(net(obs, ren), labels))
    assert losses[-1] < 0.7 * losses[0]


def test_gradient_steps_lower_the_refiner_loss_on_a_fixed_batch():
    torch.manual_seed(3)
    rng = np.random.default_rng(3)
    B = 6
    T_gt = np.tile(np.eye(4), (B, 1, 1))
    T_gt[:, :3, 3] = np.c_[rng.uniform(-0.05, 0.05, (B, 2)), rng.uniform(0.4, 0.8, B)]
    T_in = T_gt.copy()
    T_in[:, :3, 3] += rng.normal(scale=0.01, size=(B, 3))
    points = rng.uniform(-0.03, 0.03, (40, 3))
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    Kc = torch.tensor(crop_cameras(K, project_boxes(K, T_in, points), W, H))
    net = PoseNetwork("refiner", "narrow")
    obs, ren = batch(B, 3, seed=4)
    T_in_t, T_gt_t = torch.tensor(T_in), torch.tensor(T_gt)
    pts = torch.tensor(points).expand(B, -1, -1)
    losses = _steps(net, lambda: refiner_loss(T_in_t, Kc, net(obs, ren).double(), T_gt_t, pts, None),
                    n=8, lr=1e-4)
    assert losses[-1] < 0.8 * losses[0]


def test_refiner_xy_outputs_are_the_head_times_the_scale():
    torch.manual_seed(5)
    plain = PoseNetwork("refiner", "narrow").eval()
    torch.nn.init.normal_(plain.head.weight, std=0.1)
    torch.nn.init.normal_(plain.head.bias, std=0.1)
    scaled = PoseNetwork.from_config({**plain.config, "xy_output_scale": 10.0}).eval()
    scaled.load_state_dict(plain.state_dict())
    obs, ren = batch(3, 3, seed=6)
    with torch.no_grad():
        a, b = plain(obs, ren), scaled(obs, ren)
    assert torch.equal(b[:, :6], a[:, :6]) and torch.equal(b[:, 8], a[:, 8])
    assert torch.allclose(b[:, 6:8], 10.0 * a[:, 6:8])
    assert scaled.config["xy_output_scale"] == 10.0
    # refiners saved before the scale existed have no key: they are rebuilt unscaled
    old = {k: v for k, v in plain.config.items() if k != "xy_output_scale"}
    assert PoseNetwork.from_config(old).xy_output_scale == 1.0
    assert "xy_output_scale" not in PoseNetwork("coarse", "narrow").config
    for bad in (0.0, -2.0, True, "10"):
        with pytest.raises(ValueError, match="xy_output_scale"):
            PoseNetwork("refiner", "narrow", xy_output_scale=bad)
    with pytest.raises(ValueError, match="xy_output_scale"):
        PoseNetwork("coarse", "narrow", xy_output_scale=10.0)


def test_refiner_ensemble_is_the_mean_of_its_members():
    from nerfpose.pose.ensemble import RefinerEnsemble

    torch.manual_seed(4)
    members = [PoseNetwork("refiner", "narrow", render_channels=3).eval() for _ in range(3)]
    for m in members:
        torch.nn.init.normal_(m.head.weight, std=0.1)
    obs, ren = batch(4, 3, seed=1)
    with torch.no_grad():
        outs = [m(obs, ren) for m in members]
        got = RefinerEnsemble(members).eval()(obs, ren)
        one = RefinerEnsemble(members[:1]).eval()(obs, ren)
    assert got.shape == (4, 9)
    np.testing.assert_allclose(got.numpy(), ((outs[0] + outs[1] + outs[2]) / 3).numpy(), rtol=1e-5, atol=1e-7)
    assert torch.equal(one, outs[0])
    assert not torch.allclose(outs[0], outs[1])  # the members differ, so the mean is not any one of them
