"""The BOP writer and reader (pure numpy, no Blender): units, conventions, gt_info semantics.

Files are read back with independent readers (json, PIL) as well as with our reader.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from PIL import Image

from nerfpose.formats import bop, bop_read
from nerfpose.geometry import intrinsics_from_fov, look_at, make_pose


def test_reader_is_reexported():
    # one module for both directions, the evaluation's reader behind it (not a second reader)
    assert bop.read_scene is bop_read.read_scene and bop.read_camera is bop_read.read_camera
    assert bop.BOPFormatError is bop_read.BOPFormatError


def test_camera_json_uses_bop_pixel_convention(tmp_path):
    K = intrinsics_from_fov(64, 48, 50.0)  # ours: cx = w / 2
    bop.write_camera_json(tmp_path, K, 64, 48)
    cam = json.loads((tmp_path / "camera.json").read_text())
    assert cam["cx"] == 31.5 and cam["cy"] == 23.5  # BOP: pixel centres at integers
    assert cam["fx"] == pytest.approx(K[0, 0]) and cam["width"] == 64 and cam["height"] == 48
    assert cam["depth_scale"] == 0.1
    back = bop.read_camera(str(tmp_path))
    np.testing.assert_allclose(bop.pixel_centre_K(back.K), K)


def test_bbox_as_the_bop_toolkit_computes_it():
    m = np.zeros((10, 12), bool)
    m[2:5, 3:9] = True  # rows 2..4, columns 3..8
    assert bop.bbox_of(m) == [3, 2, 5, 2]  # w = x_max - x_min, h = y_max - y_min
    assert bop.bbox_of(np.zeros((4, 4), bool)) == [-1, -1, -1, -1]
    assert bop.bbox_of(m, offset=(4, 1)) == [-1, 1, 5, 2]


def test_gt_info_counts_the_truncated_part():
    h, w = 8, 10
    canvas = np.zeros((3 * h, 3 * w), bool)
    canvas[h + 2:h + 5, w - 3:w + 4] = True  # 3 rows x 7 cols, 3 cols left of the image
    visib = np.zeros((h, w), bool)
    visib[2:5, 0:2] = True  # partly hidden inside the image
    depth = np.ones((h, w), np.uint16)
    depth[2, 0] = 0  # one pixel without depth
    info = bop.gt_info_entry(canvas, (w, h), visib, depth)
    assert info["px_count_all"] == 21 and info["px_count_visib"] == 6
    assert info["px_count_valid"] == 12 - 1  # in-image silhouette pixels with depth
    assert info["visib_fract"] == pytest.approx(6 / 21)
    assert info["bbox_obj"] == [-3, 2, 6, 2]  # reaches outside the image, as in BOP
    assert info["bbox_visib"] == [0, 2, 1, 2]
    hidden = bop.gt_info_entry(canvas, (w, h), np.zeros((h, w), bool), depth)
    assert hidden["bbox_obj"] == [-1, -1, -1, -1] and hidden["visib_fract"] == 0.0  # nothing visible


def test_depth_scale_for_the_deepest_surface():
    assert bop.depth_scale_for(np.array([[0.5, np.inf], [0.0, np.nan]])) == 0.1   # fits: BOP's PBR scale
    assert bop.depth_scale_for(np.full((2, 2), np.inf)) == 0.1                   # nothing to fit
    assert bop.depth_scale_for(np.array([6.5535])) == 0.1 and bop.depth_scale_for(np.array([6.5536])) == 0.2
    assert bop.depth_scale_for(np.array([7.0])) == 0.2 and bop.depth_scale_for(np.array([20.0])) == 0.5
    assert bop.depth_scale_for(np.array([60.0])) == 1.0 and bop.depth_scale_for(np.array([1000.0])) == 20.0
    for d in (7.0, 20.0, 60.0, 1000.0, 123456.0):   # the chosen scale holds the depth to half a step
        s = bop.depth_scale_for(np.array([d]))
        v = bop.depth_to_png_values(np.array([d]), s)
        assert 0 < v[0] <= 65535 and abs(v[0] * s - d * 1000.0) <= s / 2 + 1e-9


def test_depth_png_round_trip_in_mm(tmp_path):
    d = np.array([[0.5, 1.23456], [np.inf, 7.0]])  # metres; inf = no surface, 7 m > 6.5535 m
    values = bop.write_depth_png(tmp_path / "d.png", d)
    raw = np.asarray(Image.open(tmp_path / "d.png"))
    assert raw.dtype in (np.uint16, np.int32) and Image.open(tmp_path / "d.png").mode.startswith("I")
    np.testing.assert_array_equal(raw, values)
    assert raw[0, 0] == 5000 and raw[0, 1] == 12346 and raw[1, 0] == 0 and raw[1, 1] == 0
    assert raw[0, 1] * 0.1 == pytest.approx(1234.56, abs=0.05)  # value x depth_scale = mm


def _tiny_scene(tmp_path):
    """One image, two instances, known poses; written with the writer."""
    w, h = 16, 12
    K = intrinsics_from_fov(w, h, 60.0)
    T_world_cam = look_at(np.array([0.3, -0.2, 0.4]), np.zeros(3))
    a = math.radians(30)
    T1 = make_pose([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]], [0.01, 0.02, 0.03])
    T2 = make_pose(np.eye(3), [-0.05, 0.0, 0.01])
    index = np.zeros((h, w), np.int64)
    index[3:6, 4:8] = 1
    index[6:9, 8:12] = 2
    sil1 = np.zeros((3 * h, 3 * w), bool)
    sil1[h + 3:h + 7, w + 4:w + 8] = True  # one more row hidden behind instance 2
    sil2 = np.zeros((3 * h, 3 * w), bool)
    sil2[h + 6:h + 9, w + 8:w + 12] = True
    depth = np.where(index > 0, 0.45, 0.0)
    view = bop.ViewGroundTruth(T_world_cam, [T1, T2], depth, index, [sil1, sil2], (w, h))
    docs = bop.write_scene(tmp_path / "train_pbr" / "000003", K, [5, 7], [view])
    return K, T_world_cam, (T1, T2), docs


def test_scene_files_independent_read(tmp_path):
    K, T_world_cam, (T1, T2), docs = _tiny_scene(tmp_path)
    sdir = tmp_path / "train_pbr" / "000003"
    gt = json.loads((sdir / "scene_gt.json").read_text())
    cam = json.loads((sdir / "scene_camera.json").read_text())
    info = json.loads((sdir / "scene_gt_info.json").read_text())
    assert gt == docs["scene_gt.json"] and list(gt) == ["0"]
    assert [g["obj_id"] for g in gt["0"]] == [5, 7]
    # cam_R_m2c row-major, cam_t_m2c in mm: T_cam_obj = T_cam_world @ T_world_obj
    T_cam_obj = np.linalg.inv(T_world_cam) @ T1
    np.testing.assert_allclose(np.array(gt["0"][0]["cam_R_m2c"]).reshape(3, 3), T_cam_obj[:3, :3], atol=1e-11)
    np.testing.assert_allclose(gt["0"][0]["cam_t_m2c"], T_cam_obj[:3, 3] * 1000, atol=1e-5)
    # world-to-camera in mm, K in BOP's convention
    np.testing.assert_allclose(np.array(cam["0"]["cam_R_w2c"]).reshape(3, 3), np.linalg.inv(T_world_cam)[:3, :3], atol=1e-11)
    np.testing.assert_allclose(cam["0"]["cam_t_w2c"], np.linalg.inv(T_world_cam)[:3, 3] * 1000, atol=1e-5)
    Kb = np.array(cam["0"]["cam_K"]).reshape(3, 3)
    assert Kb[0, 2] == K[0, 2] - 0.5 and cam["0"]["depth_scale"] == 0.1
    # masks: full silhouette vs visible partition
    m1 = np.asarray(Image.open(sdir / "mask" / "000000_000000.png")) > 127
    v1 = np.asarray(Image.open(sdir / "mask_visib" / "000000_000000.png")) > 127
    assert m1.sum() == 16 and v1.sum() == 12 and (v1 <= m1).all()
    assert info["0"][0]["visib_fract"] == pytest.approx(12 / 16) and info["0"][0]["bbox_visib"] == [4, 3, 3, 2]
    assert info["0"][1]["px_count_all"] == 12 and info["0"][1]["visib_fract"] == 1.0


def test_reader_returns_metres_and_opencv(tmp_path):
    K, T_world_cam, (T1, T2), _ = _tiny_scene(tmp_path)
    scene = bop.read_scene(str(tmp_path), "train_pbr", 3)
    assert [g.obj_id for g in scene.gt[0]] == [5, 7]
    np.testing.assert_allclose(scene.gt[0][1].T_cam_obj, np.linalg.inv(T_world_cam) @ T2, atol=1e-9)
    np.testing.assert_allclose(bop.T_world_cam_of(scene.camera[0]), T_world_cam, atol=1e-9)
    depth = bop.read_depth(tmp_path, "train_pbr", 3, 0)
    assert depth[4, 5] == pytest.approx(0.45) and depth[0, 0] == 0.0
    assert bop.read_mask(tmp_path, "train_pbr", 3, 0, 1, visib=True).sum() == 12
    gt = bop.read_scene_ground_truth(tmp_path, 3)
    np.testing.assert_allclose(gt["K"][0], K)
    with pytest.raises(bop.BOPFormatError, match="file not found"):
        bop.read_rgb(tmp_path, "train_pbr", 3, 0)  # the writer leaves rgb/ to the renderer


def test_json_has_no_volatile_content(tmp_path):
    _, _, _, docs = _tiny_scene(tmp_path)
    first = {n: (tmp_path / "train_pbr" / "000003" / n).read_bytes() for n in docs}
    _tiny_scene(tmp_path / "again")
    for n, b in first.items():
        assert (tmp_path / "again" / "train_pbr" / "000003" / n).read_bytes() == b
