"""The mirror average of the refiner (nerfpose/pose/mirror.py): real mesh renders, real networks.

The scene is mirrored in the camera's plane x = 0 (``M = diag(-1, 1, 1)``) with the principal
point at the image's centre, so the mirrored image is exactly the image of the mirrored scene,
and a box (mirror plane x = 0 in its own frame, ``S = M``) at pose (R, t) mirrors to the box at
the proper pose (M R S, M t).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import trimesh

from nerfpose.pose.checkpoint import load_pose_checkpoint, save_pose_checkpoint
from nerfpose.pose.estimation import PoseEstimator
from nerfpose.pose.mirror import mirror_inputs, mirror_plane, mirror_symmetric_objects, unmirror_output
from nerfpose.pose.networks import PoseNetwork
from nerfpose.pose.render_input import render_input
from nerfpose.pose.renderers import MeshRenderer
from nerfpose.pose.update import apply_refiner_update

M = np.diag([-1.0, 1.0, 1.0])
W, H = 64, 48
K = np.array([[120.0, 0.0, W / 2], [0.0, 120.0, H / 2], [0.0, 0.0, 1.0]])  # centred: mirrors onto itself


def _rotation(rng) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def _pose(rng, t=(0.01, -0.005, 0.3)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = _rotation(rng), t
    return T


def _mirrored(T: np.ndarray) -> np.ndarray:
    """The pose of the box in the mirrored scene (the box's own mirror S = M keeps it proper)."""
    Tm = np.eye(4)
    Tm[:3, :3], Tm[:3, 3] = M @ T[:3, :3] @ M, M @ T[:3, 3]
    return Tm


def _box() -> trimesh.Trimesh:
    return trimesh.creation.box((0.03, 0.05, 0.07))


def test_unmirrored_outputs_give_the_mirrored_update_exactly():
    """The update of the mirrored pose by ``out``, mirrored back, is the update of the pose by
    ``unmirror_output(out)``, for any outputs and crop camera (the update does not use cx, cy)."""
    rng = np.random.default_rng(0)
    B = 6
    T = torch.from_numpy(np.stack([_pose(rng, rng.uniform(-0.05, 0.05, 3) + [0, 0, 0.4]) for _ in range(B)]))
    Kc = torch.from_numpy(np.stack([np.array([[f, 0, c], [0, f, d], [0, 0, 1.0]])
                                    for f, c, d in rng.uniform([80, 5, 5], [300, 60, 40], (B, 3))]))
    out = torch.from_numpy(rng.normal(scale=0.3, size=(B, 9)))
    Mt = torch.from_numpy(M)
    T_m = T.clone()
    T_m[:, :3, :3] = Mt @ T[:, :3, :3]  # the mirrored world: an improper frame, mirrored back below
    T_m[:, :3, 3] = T[:, :3, 3] @ Mt
    back = apply_refiner_update(T_m, Kc, out)
    back[:, :3, :3] = Mt @ back[:, :3, :3]
    back[:, :3, 3] = back[:, :3, 3] @ Mt
    torch.testing.assert_close(back, apply_refiner_update(T, Kc, unmirror_output(out)), rtol=0, atol=1e-12)
    torch.testing.assert_close(unmirror_output(unmirror_output(out)), out, rtol=0, atol=0)


@pytest.mark.parametrize("channels", [3, 6])
def test_mirrored_inputs_are_the_render_of_the_mirrored_pose(channels):
    """Flipping a real render (and negating its normals' x) gives the render at the mirrored pose."""
    rng = np.random.default_rng(1)
    r = MeshRenderer(_box())
    T = _pose(rng)
    a = render_input(r.render_batch(K, T[None], W, H), channels, K[None])
    b = render_input(r.render_batch(K, _mirrored(T)[None], W, H), channels, K[None])
    obs = torch.rand(1, 3, H, W)
    obs_m, a_m = mirror_inputs(obs, a, channels)
    torch.testing.assert_close(obs_m, obs.flip(-1), rtol=0, atol=0)
    assert b[:, :3].abs().sum() > 100  # the box fills part of the image
    # equal but for pixel centres on a silhouette or triangle edge, where the ray cast may tie
    off = (a_m - b).abs().amax(dim=1)
    assert float((off > 1e-4).float().mean()) < 0.01, float((off > 1e-4).float().mean())
    if channels == 6:
        on = b[0, :3].sum(0) > 0
        assert float(b[0, 3][on].abs().mean()) > 0.1  # normals with an x part, so the sign is tested
    with pytest.raises(ValueError, match="6 channels"):
        mirror_inputs(obs, a[:, :3], 6)


def test_mirror_plane_is_found_for_symmetric_meshes_and_not_for_a_chiral_one():
    box = _box()
    for mesh in (box, trimesh.creation.cylinder(0.02, 0.07, sections=32),
                 trimesh.creation.cylinder(0.02, 0.01, sections=6),  # a hexagonal nut's prism
                 box.copy().apply_transform(trimesh.transformations.random_rotation_matrix(
                     np.random.default_rng(2).random(3)))):  # not aligned with its frame
        found = mirror_plane(mesh)
        assert found is not None
        n, c = found
        v = np.asarray(mesh.vertices)
        reflected = v - 2.0 * ((v - c) @ n)[:, None] * n[None]
        assert np.abs(trimesh.proximity.ProximityQuery(mesh).signed_distance(reflected)).max() < 0.02 * 0.1
    # the screw tetracube: four unit cubes, each turning the path by a right angle in a new axis
    cubes = [trimesh.creation.box((1, 1, 1), trimesh.transformations.translation_matrix(p))
             for p in [(0, 0, 0), (1, 0, 0), (1, 1, 0), (1, 1, 1)]]
    assert mirror_plane(trimesh.util.concatenate(cubes)) is None
    assert mirror_plane(trimesh.util.concatenate(cubes[:3])) is not None  # the flat L has one


def test_mirror_average_makes_the_refiner_mirror_consistent(tmp_path):
    """Refining the mirrored image from the mirrored pose ends at the mirrored result with the
    mirror average on (to the ray cast's ties), while a plain untrained refiner does not."""
    torch.manual_seed(5)
    net = PoseNetwork("refiner", backbone="narrow", render_channels=6)
    torch.nn.init.normal_(net.head.weight, std=0.05)
    torch.nn.init.normal_(net.head.bias, std=0.05)
    cfg = {"crop_size": [32, 24], "crop_scale": 1.4, "renderer": "mesh", "backbone": "narrow",
           "render_input": "rgb+normals"}
    refiner = load_pose_checkpoint(save_pose_checkpoint(tmp_path / "r", net, None, 0, cfg), "cpu", head="refiner")
    box = _box()
    renderer = MeshRenderer(box)
    rng = np.random.default_rng(3)
    T_gt = _pose(rng)
    shade = renderer.render_batch(K, T_gt[None], W, H)
    background = rng.uniform(0.2, 0.8, (H, W, 3))
    rgb = (255 * np.where(shade["alpha"][0, ..., None] > 0, shade["rgb"][0], background)).astype(np.uint8)
    T0 = T_gt.copy()  # ground truth turned by 11 degrees and moved by 1 cm
    T0[:3, :3] = T_gt[:3, :3] @ trimesh.transformations.rotation_matrix(0.2, [1, 1, 0])[:3, :3]
    T0[:3, 3] += (0.008, 0.004, 0.004)
    points = {1: np.asarray(box.vertices)}

    def gap(mirror_average) -> tuple[float, float]:
        est = PoseEstimator(None, refiner, {1: renderer}, iterations=2, points=points, mirror_average=mirror_average)
        T1, _ = est.refine(rgb, K, 1, T0)
        T1m, _ = est.refine(np.ascontiguousarray(rgb[:, ::-1]), K, 1, _mirrored(T0))
        assert np.linalg.norm(T1[:3, 3] - T0[:3, 3]) > 1e-4  # the refiner moves the pose
        want = _mirrored(T1)
        cos = (np.trace(want[:3, :3].T @ T1m[:3, :3]) - 1) / 2
        return float(np.degrees(np.arccos(np.clip(cos, -1, 1)))), float(np.linalg.norm(want[:3, 3] - T1m[:3, 3]))

    rot, trans = gap([1])
    assert rot < 0.05 and trans < 2e-5, (rot, trans)
    rot_plain, trans_plain = gap(())
    assert rot_plain > 10 * max(rot, 1e-3) or trans_plain > 10 * max(trans, 1e-6), (rot_plain, trans_plain)


def test_dataset_objects_are_checked_for_a_mirror_plane(smoke_build):
    info = json.loads((smoke_build / "models" / "models_info.json").read_text())
    found = mirror_symmetric_objects(str(smoke_build))
    assert sorted(found) == sorted(int(k) for k in info)
    assert all(found.values())  # the procedural objects are bodies of revolution, a nut and a bracket


def test_estimate_cli_refines_with_the_mirror_average(smoke_build, tmp_path, capsys):
    """`nerfpose pose estimate --mirror-average` reaches the refiner: same targets, other poses."""
    from nerfpose.cli import main
    from nerfpose.eval.results import read_results

    torch.manual_seed(7)
    cfg = {"crop_size": [32, 24], "crop_scale": 1.4, "renderer": "mesh", "backbone": "narrow"}
    refiner = PoseNetwork("refiner", backbone="narrow", render_channels=3)
    torch.nn.init.normal_(refiner.head.weight, std=0.05)
    ckpt = {"coarse": save_pose_checkpoint(tmp_path / "c", PoseNetwork("coarse", backbone="narrow"), None, 0, cfg),
            "refiner": save_pose_checkpoint(tmp_path / "r", refiner, None, 0, cfg)}
    runs = {}
    for name, extra in (("plain", []), ("mirror", ["--mirror-average"])):
        out = tmp_path / f"{name}.csv"
        rc = main(["pose", "estimate", "--dataset", str(smoke_build), "--split", "test", "--renderer", "mesh",
                   "--coarse", str(ckpt["coarse"]), "--refiner", str(ckpt["refiner"]), "--out", str(out),
                   "--device", "cpu", "--quiet", *extra])
        assert rc == 0, capsys.readouterr().err
        runs[name] = {(e.scene_id, e.im_id, e.obj_id): e for e in read_results(str(out))}
    assert runs["plain"].keys() == runs["mirror"].keys() and runs["plain"]
    moved = [np.linalg.norm(runs["plain"][k].t - runs["mirror"][k].t) for k in runs["plain"]]
    assert min(moved) > 1e-6
