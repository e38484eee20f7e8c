"""Pose-stage renderers on the real smoke build: the mesh renderer against the captures' own
geometry masks and depth, batched against single renders, a briefly trained NeRF against the
mesh, and the registry's errors.

Capture files are read here independently of the code under test (PIL for masks, OpenEXR for
depth, transforms.json by hand; only the OpenGL -> OpenCV flip goes through the project's one
helper). NeRF work runs on one CPU thread (see test_nerf_train.py).
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import OpenEXR
import pytest
import torch
import trimesh
from PIL import Image

from conftest import iou
from test_nerf_train import small_config
from nerfpose.data import DatasetIndex, load_views
from nerfpose.geometry import gl_to_cv, intrinsics_from_fov, invert_pose, look_at, make_pose
from nerfpose.nerf import NerfTrainer
from nerfpose.nerf.checkpoint import load_checkpoint, save_checkpoint
from nerfpose.nerf.model import NerfModel
from nerfpose.nerf.config import NerfConfig
from nerfpose.pose.errors import PoseInputError
from nerfpose.pose.renderers import DEFAULT_ALBEDO, MeshRenderer, load_renderers

MESH_IOU_MIN = 0.98
MESH_DEPTH_REL = 0.01
NERF_IOU_MIN = 0.95
NERF_STEPS = 150          # ~10-20 s on one loaded CPU thread
NERF_OBJECT = 1           # the smoke beaker (glass)


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def capture_views(root, obj_id):
    """(K, w, h, [(T_cam_obj, mask, depth)]) of every frame of a capture, read independently."""
    cap = root / "captures" / f"obj_{obj_id:06d}"
    t = json.loads((cap / "transforms.json").read_text())
    K = np.array([[t["fl_x"], 0.0, t["cx"]], [0.0, t["fl_y"], t["cy"]], [0.0, 0.0, 1.0]])
    frames = []
    for fr in t["frames"]:
        T_cam_obj = invert_pose(gl_to_cv(np.array(fr["transform_matrix"])))
        mask = np.asarray(Image.open(cap / fr["mask_path"])) > 127
        # the float EXR (depth_file_path itself is a 16-bit mm PNG for other tools in newer captures)
        exr = fr.get("nerfpose", {}).get("depth_exr", fr["depth_file_path"])
        with OpenEXR.File(str(cap / exr)) as f:
            (_, ch), = f.channels().items()
            depth = np.array(ch.pixels, dtype=np.float64)
        frames.append((T_cam_obj, mask, depth))
    return K, int(t["w"]), int(t["h"]), frames


def random_poses(rng, n, distance):
    """n poses with random rotations, the object origin near the optical axis at ``distance``."""
    out = []
    for _ in range(n):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R = trimesh.transformations.quaternion_matrix(q)[:3, :3]
        out.append(make_pose(R, [rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01), distance]))
    return np.stack(out)


def novel_cameras(diameter, width, height):
    """Cameras on the capture rig's elevation range but at azimuths and radii it has none of."""
    K = intrinsics_from_fov(width, height, 40.0)
    poses = []
    for el, az, r in [(0, 20, 1.8), (40, 100, 2.2), (-20, 200, 1.7), (50, 300, 2.0), (25, 45, 2.4)]:
        e, a = np.radians(el), np.radians(az)
        eye = r * diameter * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        poses.append(invert_pose(look_at(eye, np.zeros(3))))
    return K, np.stack(poses)


# -- mesh renderer ---------------------------------------------------------------------------


@pytest.mark.parametrize("obj_id", [1, 2])
def test_mesh_renders_the_captures_masks_and_depth(smoke_build, obj_id):
    renderer = load_renderers(smoke_build, "mesh", [obj_id])[obj_id]
    K, w, h, frames = capture_views(smoke_build, obj_id)
    out = renderer.render_batch(K, np.stack([f[0] for f in frames]), w, h)
    ious, errs = [], []
    for v, (_, mask, depth) in enumerate(frames):
        hit = out["alpha"][v] > 0.5
        ious.append(iou(hit, mask))
        both = hit & mask
        errs.append(np.abs(out["depth"][v][both] - depth[both]) / depth[both])
        assert np.all(out["depth"][v][~hit] == 0) and np.all(out["rgb"][v][~hit] == 0)
    errs = np.concatenate(errs)
    print(f"\nobject {obj_id}: {len(frames)} views, mask IoU min {min(ious):.4f}, depth rel. error max {errs.max():.2e}")
    assert min(ious) >= MESH_IOU_MIN
    assert errs.max() < MESH_DEPTH_REL


def test_mesh_shading_and_planar_depth_of_a_facing_square():
    """A square facing the camera at z = 0.5 m: depth is 0.5 everywhere on it (planar, not the
    ray length), and the shade is Lambert with the light at the camera: albedo * (ambient +
    (1 - ambient) cos), cos the angle between the pixel's ray and the optical axis."""
    square = trimesh.Trimesh([[-0.1, -0.1, 0], [0.1, -0.1, 0], [0.1, 0.1, 0], [-0.1, 0.1, 0]], [[0, 1, 2], [0, 2, 3]],
                             process=False)
    albedo, ambient = (0.9, 0.5, 0.2), 0.25
    K = intrinsics_from_fov(40, 30, 60.0)
    T = make_pose(np.eye(3), [0.0, 0.0, 0.5])
    for T_cam_obj in (T, T @ make_pose(np.diag([1.0, -1.0, -1.0]), np.zeros(3))):  # either winding faces the camera
        out = MeshRenderer(square, albedo=albedo, ambient=ambient)(K, T_cam_obj, 40, 30)
        on = out["alpha"] > 0
        i, j = np.meshgrid(np.arange(40) + 0.5, np.arange(30) + 0.5)
        x, y = (i - K[0, 2]) / K[0, 0], (j - K[1, 2]) / K[1, 1]
        inside = (np.abs(x * 0.5) < 0.1) & (np.abs(y * 0.5) < 0.1)
        assert np.array_equal(on, inside)
        np.testing.assert_allclose(out["depth"][on], 0.5, rtol=1e-9)
        cos = 1.0 / np.sqrt(1.0 + x ** 2 + y ** 2)
        expected = np.asarray(albedo) * (ambient + (1 - ambient) * cos)[..., None]
        np.testing.assert_allclose(out["rgb"][on], expected[on], atol=1e-6)


def test_mesh_albedo_is_the_drawn_colour_for_opaque_objects_only(smoke_build, tmp_path):
    """Glass and metal render uniform grey (MegaPose's textureless look); an object whose index
    entry has a diffuse material renders with its base colour, sRGB-encoded."""
    root = tmp_path / "out"
    shutil.copytree(smoke_build, root, ignore=shutil.ignore_patterns("train_pbr", "logs"))
    data = json.loads((root / "dataset.json").read_text())
    linear = [0.05, 0.2, 0.6]
    data["objects"][1]["material"] = {"preset": "diffuse/matte_plastic", "base_color": linear}
    (root / "dataset.json").write_text(json.dumps(data))
    renderers = load_renderers(root, "mesh")
    K, w, h, frames = capture_views(root, 2)
    srgb = [1.055 * c ** (1 / 2.4) - 0.055 for c in linear]
    for obj_id, albedo in ((1, DEFAULT_ALBEDO), (2, srgb)):
        out = renderers[obj_id](K, frames[0][0], w, h)
        on = out["alpha"] > 0
        assert on.sum() > 20
        rgb = out["rgb"][on]
        # one shade per pixel times the albedo: channel ratios are the albedo's
        np.testing.assert_allclose(rgb / rgb[:, 2:3], np.broadcast_to(np.divide(albedo, albedo[2]), rgb.shape), rtol=1e-5)
        assert rgb[:, 2].max() <= albedo[2] + 1e-6


def test_mesh_render_batch_equals_single_calls(smoke_build):
    renderer = load_renderers(smoke_build, "mesh", [2])[2]
    rng = np.random.default_rng(3)
    T = random_poses(rng, 6, 0.08)
    K = np.stack([intrinsics_from_fov(40, 24, fov) for fov in (20, 25, 30, 35, 40, 45)])
    batch = renderer.render_batch(K, T, 40, 24)
    assert batch["alpha"].shape == (6, 24, 40) and batch["rgb"].shape == (6, 24, 40, 3)
    assert all(batch["alpha"][v].sum() > 10 for v in range(6))
    for v in range(6):
        single = renderer(K[v], T[v], 40, 24)
        for k in ("rgb", "alpha", "depth"):
            assert np.array_equal(batch[k][v], single[k]), (v, k)


# -- NeRF renderer ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def trained_nerf(smoke_build, tmp_path_factory):
    """The beaker trained briefly (mask-supervised object mode), saved where load_renderers looks."""
    index = DatasetIndex.load(smoke_build)
    train = load_views(index, NERF_OBJECT, "train", load_depth=False)
    trainer = NerfTrainer(small_config(), train, None, device="cpu")
    trainer.train(steps=NERF_STEPS, progress=False)
    nerf_root = tmp_path_factory.mktemp("nerf")
    trainer.save(nerf_root / f"obj_{NERF_OBJECT:06d}" / "checkpoint.pt")
    print(f"\nbeaker NeRF: {trainer.step} steps in {trainer.train_seconds:.1f} s")
    diameter = float(np.linalg.norm(train.tight_box[1] - train.tight_box[0]))
    return nerf_root, diameter


def test_nerf_and_mesh_silhouettes_agree_on_novel_cameras(smoke_build, trained_nerf):
    nerf_root, diameter = trained_nerf
    nerf = load_renderers(smoke_build, "nerf", [NERF_OBJECT], nerf_root=nerf_root, device="cpu")[NERF_OBJECT]
    mesh = load_renderers(smoke_build, "mesh", [NERF_OBJECT])[NERF_OBJECT]
    K, T = novel_cameras(diameter, 48, 36)
    a, b = nerf.render_batch(K, T, 48, 36)["alpha"] > 0.5, mesh.render_batch(K, T, 48, 36)["alpha"] > 0.5
    ious = [iou(x, y) for x, y in zip(a, b)]
    print(f"\nNeRF vs mesh silhouette IoU on {len(ious)} novel cameras: {np.round(ious, 3).tolist()}")
    assert min(ious) >= NERF_IOU_MIN


def test_nerf_render_batch_equals_single_calls(smoke_build, trained_nerf):
    nerf_root, diameter = trained_nerf
    nerf = load_renderers(smoke_build, "nerf", [NERF_OBJECT], nerf_root=nerf_root, device="cpu")[NERF_OBJECT]
    K1, T = novel_cameras(diameter, 40, 24)
    K = np.stack([K1 * [[s], [s], [1]] for s in (0.8, 0.9, 1.0, 1.1, 1.2)])  # a different focal length per view
    batch = nerf.render_batch(K, T, 40, 24)
    assert batch["depth"].shape == (5, 24, 40) and batch["alpha"].max() > 0.5
    for v in range(5):
        single = nerf(K[v], T[v], 40, 24)
        for k in ("rgb", "alpha", "depth"):
            # the MLP's matmuls see other chunk shapes in a batch: equal up to float32 rounding
            np.testing.assert_allclose(batch[k][v], single[k], atol=2e-5, err_msg=f"view {v} {k}")


# -- registry errors -------------------------------------------------------------------------


def test_unknown_object_and_kind_are_named(smoke_build):
    with pytest.raises(PoseInputError, match=r"object 7: not in .*dataset.json \(objects: \[1, 2\]\)"):
        load_renderers(smoke_build, "mesh", [1, 7])
    with pytest.raises(PoseInputError, match="renderer kind 'voxel'"):
        load_renderers(smoke_build, "voxel")


def test_missing_checkpoint_is_named(smoke_build, tmp_path):
    with pytest.raises(PoseInputError, match=r"obj_000002/checkpoint.pt: no NeRF checkpoint for object 2"):
        load_renderers(smoke_build, "nerf", [2], nerf_root=tmp_path)


def test_mismatched_checkpoints_are_named(smoke_build, trained_nerf, tmp_path):
    nerf_root, _ = trained_nerf
    payload = load_checkpoint(nerf_root / f"obj_{NERF_OBJECT:06d}" / "checkpoint.pt")
    model = NerfModel(NerfConfig.from_dict(payload["config"]), payload["model"]["aabb"], payload["model"]["crop_box"])
    model.load_state_dict(payload["model"])
    # the beaker's checkpoint filed as the nut's
    save_checkpoint(tmp_path / "a" / "obj_000002" / "checkpoint.pt", model, meta=payload["meta"])
    with pytest.raises(PoseInputError, match=r"obj_000002/checkpoint.pt: checkpoint is of object 1, expected object 2"):
        load_renderers(smoke_build, "nerf", [2], nerf_root=tmp_path / "a")
    # trained on a capture other than the one the index lists (a rebuilt dataset)
    other = {**payload["meta"], "capture_sha256": {**payload["meta"]["capture_sha256"], "capture.json": "0" * 64}}
    save_checkpoint(tmp_path / "b" / "obj_000001" / "checkpoint.pt", model, meta=other)
    with pytest.raises(PoseInputError, match=r"obj_000001/checkpoint.pt: trained on another capture of object 1 \(capture.json"):
        load_renderers(smoke_build, "nerf", [1], nerf_root=tmp_path / "b")
    # a checkpoint that records no capture at all
    save_checkpoint(tmp_path / "c" / "obj_000001" / "checkpoint.pt", model, meta={"object_id": 1})
    with pytest.raises(PoseInputError, match=r"obj_000001/checkpoint.pt: checkpoint records no capture hashes"):
        load_renderers(smoke_build, "nerf", [1], nerf_root=tmp_path / "c")
    # not a checkpoint
    (tmp_path / "d" / "obj_000001").mkdir(parents=True)
    (tmp_path / "d" / "obj_000001" / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(PoseInputError, match=r"obj_000001/checkpoint.pt: not a readable NeRF checkpoint for object 1"):
        load_renderers(smoke_build, "nerf", [1], nerf_root=tmp_path / "d")
