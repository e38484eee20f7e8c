"""Training consumers read only through the dataset index and fail clearly on a changed file.

Uses the smoke build (real Blender renders) for the NeRF rays and its BOP scenes for the pose
samples, plus a tiny hand-written BOP dataset whose every value is known.
"""

from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pytest
from PIL import Image

from nerfpose.data import DatasetError, DatasetFileError, DatasetIndex, NerfRayDataset, PoseSampleDataset, load_views

GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])


@pytest.fixture
def smoke_copy(smoke_build, tmp_path):
    """A private copy of the smoke build that a test may damage."""
    return shutil.copytree(smoke_build, tmp_path / "copy")


def test_nerf_rays_match_the_capture(smoke_build):
    ds = NerfRayDataset.from_index(smoke_build, 1, "train")
    t = json.loads((smoke_build / "captures/obj_000001/transforms.json").read_text())
    train = t["train_filenames"]
    w, h = t["w"], t["h"]
    assert len(ds) == len(train) * w * h
    assert ds.views.rgb.shape == (len(train), h, w, 3) and ds.views.depth.shape == (len(train), h, w)
    np.testing.assert_allclose(np.linalg.norm(ds.directions.numpy(), axis=1), 1.0, atol=1e-6)
    K = np.array([[t["fl_x"], 0, t["cx"]], [0, t["fl_y"], t["cy"]], [0, 0, 1.0]])
    frames = {f["file_path"]: f for f in t["frames"]}
    rng = np.random.default_rng(0)
    for i in rng.integers(0, len(ds), 20):
        item = ds[int(i)]
        v, (col, row) = int(item["view"]), item["pixel"].tolist()
        fr = frames[train[v]]
        # independent: the OpenGL camera-to-world of the file, flipped to OpenCV here
        T_wc = np.array(fr["transform_matrix"]) @ GL_TO_CV
        np.testing.assert_allclose(item["origins"].numpy(), T_wc[:3, 3], atol=1e-6)
        p_cam = (item["origins"].numpy() + 0.3 * item["directions"].numpy() - T_wc[:3, 3]) @ T_wc[:3, :3]
        uv = (K @ p_cam)[:2] / p_cam[2]
        np.testing.assert_allclose(uv, [col + 0.5, row + 0.5], atol=1e-3)  # through the pixel centre
        img = np.asarray(Image.open(smoke_build / "captures/obj_000001" / fr["file_path"]).convert("RGB"))
        np.testing.assert_allclose(item["rgb"].numpy(), img[row, col] / 255.0, atol=1e-6)
        mask = np.asarray(Image.open(smoke_build / "captures/obj_000001" / fr["mask_path"])) > 127
        assert bool(item["mask"]) == bool(mask[row, col])
    assert 0.05 < ds.mask.float().mean() < 0.9
    # the boxes come from the capture and the crop box is 1.1 x the tight box
    np.testing.assert_allclose(ds.views.crop_box[1] - ds.views.crop_box[0], 1.1 * (ds.views.tight_box[1] - ds.views.tight_box[0]))


def test_splits_are_disjoint_and_complete(smoke_build):
    index = DatasetIndex.load(smoke_build)
    seen = []
    for split in ("train", "val", "test"):
        seen += load_views(index, 2, split, load_depth=False).frame_index
    assert sorted(seen) == list(range(36))


def test_changed_image_is_named(smoke_copy):
    t = json.loads((smoke_copy / "captures/obj_000001/transforms.json").read_text())
    rel = "captures/obj_000001/" + t["train_filenames"][3]
    path = smoke_copy / rel
    data = bytearray(path.read_bytes())
    data[-20] ^= 0xFF  # same size, different content
    path.write_bytes(bytes(data))
    with pytest.raises(DatasetFileError, match=rf"{rel}.*changed.*sha256"):
        NerfRayDataset.from_index(smoke_copy, 1, "train")
    load_views(DatasetIndex.load(smoke_copy), 1, "test")  # the other splits do not read it


def test_truncated_and_missing_files_are_named(smoke_copy):
    cap = smoke_copy / "captures/obj_000002"
    t = json.loads((cap / "transforms.json").read_text())
    frames = {f["file_path"]: f for f in t["frames"]}
    first = frames[t["test_filenames"][0]]
    (cap / first["mask_path"]).unlink()
    with pytest.raises(DatasetFileError, match=rf"{first['mask_path']}.*missing"):
        load_views(DatasetIndex.load(smoke_copy), 2, "test")
    second = frames[t["train_filenames"][0]]
    with open(cap / second["nerfpose"]["depth_exr"], "ab") as f:  # the depth our readers use
        f.write(b"\0")
    with pytest.raises(DatasetFileError, match=rf"{second['nerfpose']['depth_exr']}.*size"):
        load_views(DatasetIndex.load(smoke_copy), 2, "train")


def test_transforms_checked_before_parsing(smoke_copy):
    p = smoke_copy / "captures/obj_000001/transforms.json"
    p.write_text(p.read_text().replace('"fl_x": ', '"fl_x":  '))
    with pytest.raises(DatasetFileError, match="transforms.json.*changed"):
        load_views(DatasetIndex.load(smoke_copy), 1, "val")


def test_unlisted_file_and_missing_index(smoke_copy, tmp_path):
    idx_path = smoke_copy / "dataset.json"
    index = json.loads(idx_path.read_text())
    index["files"] = [f for f in index["files"] if not f["path"].endswith("capture.json")]
    idx_path.write_text(json.dumps(index))
    with pytest.raises(DatasetFileError, match="capture.json: not listed"):
        load_views(DatasetIndex.load(smoke_copy), 1, "train")
    with pytest.raises(DatasetError, match="no dataset index"):
        DatasetIndex.load(tmp_path / "nowhere")
    with pytest.raises(DatasetError, match="no object with id 7"):
        DatasetIndex.load(smoke_copy).object(7)


# -- pose samples ------------------------------------------------------------------------------


def _write_index(root):
    files = []
    for p in sorted(root.rglob("*")):
        if p.is_file() and p.name != "dataset.json":
            files.append({"path": p.relative_to(root).as_posix(), "size": p.stat().st_size,
                          "sha256": hashlib.sha256(p.read_bytes()).hexdigest()})
    (root / "dataset.json").write_text(json.dumps({"objects": [{"id": 5, "model": "models/obj_000005.ply", "capture": None}], "files": files}))


@pytest.fixture
def tiny_bop(tmp_path):
    """One scene, two images (one with two objects, one empty), values chosen by hand."""
    root = tmp_path / "bop"
    sd = root / "train_pbr" / "000003"
    for d in ("rgb", "depth", "mask", "mask_visib"):
        (sd / d).mkdir(parents=True)
    (root / "models").mkdir()
    (root / "models" / "obj_000005.ply").write_text("ply\n")
    h, w = 12, 16
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[2:5, 3:9] = [200, 10, 30]
    Image.fromarray(rgb).save(sd / "rgb" / "000000.png")
    Image.fromarray(rgb[::-1]).save(sd / "rgb" / "000001.png")
    depth = np.full((h, w), 5000, np.uint16)  # x 0.1 mm = 0.5 m
    for i in (0, 1):
        Image.fromarray(depth).save(sd / "depth" / f"{i:06d}.png")
    m0 = np.zeros((h, w), np.uint8)
    m0[2:5, 3:9] = 255
    m1 = np.zeros((h, w), np.uint8)
    m1[6:10, 1:4] = 255
    for k, m in enumerate((m0, m1)):
        Image.fromarray(m).save(sd / "mask" / f"000000_{k:06d}.png")
        Image.fromarray(m).save(sd / "mask_visib" / f"000000_{k:06d}.png")
    K = [100.0, 0.0, 7.5, 0.0, 100.0, 5.5, 0.0, 0.0, 1.0]  # BOP: pixel centres at integers
    R = np.eye(3).ravel().tolist()
    gt = {"0": [{"obj_id": 5, "cam_R_m2c": R, "cam_t_m2c": [10.0, -20.0, 500.0]},
                {"obj_id": 5, "cam_R_m2c": R, "cam_t_m2c": [0.0, 0.0, 700.0]}], "1": []}
    cam = {str(i): {"cam_K": K, "depth_scale": 0.1} for i in (0, 1)}
    info = {"0": [{"bbox_obj": [3, 2, 6, 3], "bbox_visib": [3, 2, 6, 3], "visib_fract": 1.0},
                  {"bbox_obj": [1, 6, 3, 4], "bbox_visib": [1, 6, 3, 4], "visib_fract": 0.5}], "1": []}
    for name, d in (("scene_gt.json", gt), ("scene_camera.json", cam), ("scene_gt_info.json", info)):
        (sd / name).write_text(json.dumps(d))
    _write_index(root)
    return root


def test_pose_samples_read_bop(tiny_bop):
    ds = PoseSampleDataset(tiny_bop)
    assert len(ds) == 2
    s = ds[0]
    assert s["scene_id"] == 3 and s["im_id"] == 0
    assert s["rgb"].shape == (12, 16, 3) and tuple(s["rgb"][3, 4].tolist()) == (200, 10, 30)
    np.testing.assert_allclose(s["K"].numpy(), [[100, 0, 8.0], [0, 100, 6.0], [0, 0, 1]])  # our centre convention
    assert s["obj_ids"].tolist() == [5, 5]
    np.testing.assert_allclose(s["T_cam_obj"][0].numpy()[:3, 3], [0.01, -0.02, 0.5])  # metres
    assert s["bbox_obj"].tolist()[1] == [1, 6, 3, 4]
    assert s["masks"].shape == (2, 12, 16) and int(s["masks"][0].sum()) == 18
    np.testing.assert_allclose(s["depth"].numpy(), 0.5, rtol=1e-6)
    assert ds[1]["obj_ids"].numel() == 0 and ds[1]["masks"].shape == (0, 12, 16)
    assert len(PoseSampleDataset(tiny_bop, skip_empty=True)) == 1


def test_pose_samples_changed_file(tiny_bop):
    p = tiny_bop / "train_pbr/000003/mask_visib/000000_000001.png"
    img = np.asarray(Image.open(p)).copy()
    img[0, 0] = 255
    Image.fromarray(img).save(p)
    with pytest.raises(DatasetFileError, match="mask_visib/000000_000001.png"):
        PoseSampleDataset(tiny_bop)
    _write_index(tiny_bop)  # accept the new mask, then lose an image
    (tiny_bop / "train_pbr/000003/rgb/000001.png").unlink()
    with pytest.raises(DatasetFileError, match="rgb/000001.png.*missing"):
        PoseSampleDataset(tiny_bop, hash_check=False)


def test_pose_samples_from_the_smoke_scenes(smoke_build):
    index = DatasetIndex.load(smoke_build)
    # smoke.yaml has a scenes section: a build without BOP scenes is a regression, not a skip
    assert any(p.startswith("train_pbr/") and p.endswith("scene_gt.json") for p in index.files)
    ds = PoseSampleDataset(smoke_build)
    assert len(ds) > 0
    for i in range(len(ds)):
        s = ds[i]
        n = s["obj_ids"].numel()
        assert s["T_cam_obj"].shape == (n, 4, 4) and s["masks"].shape[0] == n == s["bbox_obj"].shape[0]
        assert set(s["obj_ids"].tolist()) <= {1, 2}
        # each object is in front of the camera, within a metre
        assert ((s["T_cam_obj"][:, 2, 3] > 0) & (s["T_cam_obj"][:, 2, 3] < 1.0)).all()
        h, w = s["rgb"].shape[:2]
        assert s["depth"].shape == (h, w)
