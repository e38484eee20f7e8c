"""The networks' rendered input layouts: normals from depth checked against the geometry they
come from (real mesh renders of a sphere, a box and a plane), the layouts' shapes, and that a
network widened for more channels or stripped of its stem's max-pool keeps what it had."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from nerfpose.pose.networks import PoseNetwork, adapted
from nerfpose.pose.render_input import RENDER_INPUTS, depth_normals, layout_of, render_input
from nerfpose.pose.renderers import MeshRenderer

W, H = 64, 48
K = np.array([[90.0, 0.0, 31.0], [0.0, 95.0, 25.0], [0.0, 0.0, 1.0]])


def _pose(axis, angle_deg, t):
    T = trimesh.transformations.rotation_matrix(math.radians(angle_deg), axis)
    T[:3, 3] = t
    return T


def _angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.einsum("...i,...i->...", a, b), -1.0, 1.0)))


def test_sphere_normals_match_the_analytic_ones():
    radius, centre = 0.05, np.array([0.01, -0.005, 0.4])
    r = MeshRenderer(trimesh.creation.icosphere(subdivisions=5, radius=radius))
    out = r.render_batch(K, _pose([0, 1, 0], 0.0, centre)[None], W, H)
    n = depth_normals(out["depth"], K)[0]
    has = np.linalg.norm(n, axis=-1) > 0
    hit = out["alpha"][0] > 0
    assert not np.any(has & ~hit)  # nothing off the object
    assert has.sum() >= 0.85 * hit.sum()  # only the rim may lack a neighbour
    v, u = np.nonzero(has)
    z = out["depth"][0][has]
    P = np.stack([(u + 0.5 - K[0, 2]) / K[0, 0] * z, (v + 0.5 - K[1, 2]) / K[1, 1] * z, z], axis=-1)
    truth = (P - centre) / np.linalg.norm(P - centre, axis=-1, keepdims=True)
    err = _angles_deg(n[has], truth)
    assert np.median(err) < 3.0 and np.percentile(err, 90) < 10.0, (np.median(err), np.percentile(err, 90))
    assert np.allclose(np.linalg.norm(n[has], axis=-1), 1.0, atol=1e-5)
    assert np.all(n[has][:, 2] < 0.2)  # facing the camera (z forward): a sphere's visible side


def test_box_normals_are_its_face_normals_and_a_plane_is_exact():
    T = _pose([1, 1, 0], 35.0, [0.0, 0.0, 0.45])
    out = MeshRenderer(trimesh.creation.box(extents=(0.1, 0.08, 0.06))).render_batch(K, T[None], W, H)
    n = depth_normals(out["depth"], K)[0]
    has = np.linalg.norm(n, axis=-1) > 0
    faces = np.concatenate([T[:3, :3], -T[:3, :3]], axis=1).T  # the six face normals, camera frame
    err = np.degrees(np.arccos(np.clip(np.max(n[has] @ faces.T, axis=1), -1, 1)))
    # all but the pixels next to a crease (where central differences span two faces)
    assert np.median(err) < 0.1 and np.mean(err < 1.0) > 0.85, (np.median(err), np.mean(err < 1.0))
    # a plane facing the camera: every pixel with neighbours gets (0, 0, -1) exactly
    z = np.full((1, H, W), 0.7)
    z[:, :, :5] = 0.0
    n = depth_normals(z, K)[0]
    assert np.allclose(n[:, 5:], [0.0, 0.0, -1.0], atol=1e-6) and np.all(n[:, :5] == 0)
    assert np.all(depth_normals(np.zeros((1, H, W)), K) == 0)


def test_layouts_and_their_channels():
    r = MeshRenderer(trimesh.creation.box(extents=(0.1, 0.1, 0.1)))
    T = np.stack([_pose([0, 1, 0], a, [0, 0, 0.5]) for a in (0.0, 40.0)])
    out = r.render_batch(K, T, W, H)
    for name, c in RENDER_INPUTS.items():
        x = render_input(out, c, np.stack([K, K]))
        assert layout_of(c) == name and x.shape == (2, c, H, W) and x.dtype == torch.float32
        assert torch.equal(x[:, :3], torch.from_numpy(out["rgb"]).permute(0, 3, 1, 2))
    assert torch.equal(render_input(out, 4, K)[:, 3], torch.from_numpy(out["alpha"]))
    with pytest.raises(ValueError, match="render_channels 5"):
        layout_of(5)


def test_adapted_network_starts_as_the_one_it_came_from():
    torch.manual_seed(0)
    net = PoseNetwork("refiner", "narrow", render_channels=3, xy_output_scale=10.0)
    torch.nn.init.normal_(net.head.weight, std=0.1)  # a non-zero update, so outputs say something
    net.eval()
    obs, rgb = torch.rand(2, 3, H, W), torch.rand(2, 3, H, W)
    wide = adapted(net, 6, stem_pool=True).eval()
    assert wide.config == {**net.config, "render_channels": 6}
    with torch.no_grad():
        assert torch.allclose(net(obs, rgb), wide(obs, torch.cat([rgb, torch.rand(2, 3, H, W)], 1)), atol=1e-6)
    flat = adapted(net, 3, stem_pool=False).eval()
    assert flat.config["stem_pool"] is False and PoseNetwork.from_config(flat.config).stem_pool is False
    for k, v in net.state_dict().items():
        assert torch.equal(v, flat.state_dict()[k]), k
    with torch.no_grad():  # the same weights, larger maps: the map after the stem is not pooled
        assert net.backbone.layer1(net.backbone.maxpool(torch.rand(1, 32, 24, 32))).shape[-1] == 16
        assert flat.backbone.layer1(flat.backbone.maxpool(torch.rand(1, 32, 24, 32))).shape[-1] == 32
    with pytest.raises(ValueError, match="fewer"):
        adapted(wide, 3, stem_pool=True)
