"""The NeRF capture job, end to end on real Blender renders of manifests/smoke.yaml."""

from __future__ import annotations

import json

import numpy as np
import OpenEXR
import pytest
from PIL import Image

from conftest import iou, load_model_m, raycast

GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])
TOP_KEYS = ["fl_x", "fl_y", "cx", "cy", "w", "h", "camera_angle_x", "camera_angle_y", "camera_model",
            "k1", "k2", "p1", "p2", "aabb_scale", "train_filenames", "val_filenames", "test_filenames", "frames"]
FRAME_KEYS = ["file_path", "transform_matrix", "depth_file_path", "mask_path"]


def read_transforms(capture):
    return json.loads((capture / "transforms.json").read_text())


def K_of(t):
    return np.array([[t["fl_x"], 0, t["cx"]], [0, t["fl_y"], t["cy"]], [0, 0, 1.0]])


def read_depth(path):
    """Independent EXR read (OpenEXR directly, not our helper)."""
    with OpenEXR.File(str(path)) as f:
        (name, ch), = f.channels().items()
        return np.array(ch.pixels, dtype=np.float64)


def read_mask(path):
    return np.asarray(Image.open(path)) > 127


def captures(build_root):
    return sorted((build_root / "captures").iterdir())


def test_build_layout(smoke_build):
    index = json.loads((smoke_build / "dataset.json").read_text())
    assert [o["id"] for o in index["objects"]] == [1, 2]
    for cap in captures(smoke_build):
        for name in ("transforms.json", "transforms_train.json", "transforms_val.json", "transforms_test.json",
                     "capture.json", "contact_sheet.png", "camera_rig.png"):
            assert (cap / name).is_file(), name
        cj = json.loads((cap / "capture.json").read_text())
        model = (cap / cj["model_file"]).resolve()
        assert model == (smoke_build / "models" / f"obj_{cj['object']['id']:06d}.ply").resolve() and model.is_file()
        # the crop box is 1.1 x the tight box about its centre
        lo, hi = np.array(cj["object"]["tight_box"]["min"]), np.array(cj["object"]["tight_box"]["max"])
        clo, chi = np.array(cj["object"]["crop_box"]["min"]), np.array(cj["object"]["crop_box"]["max"])
        np.testing.assert_allclose(chi - clo, 1.1 * (hi - lo))
        np.testing.assert_allclose(chi + clo, hi + lo, atol=1e-12)
        # the material drawn is the one the index records for the object
        obj = next(o for o in index["objects"] if o["id"] == cj["object"]["id"])
        assert obj["material"] == cj["material"]


def test_transforms_json_fields_and_rig(smoke_build):
    for cap in captures(smoke_build):
        t = read_transforms(cap)
        for key in TOP_KEYS:
            assert key in t, key
        assert t["camera_model"] == "OPENCV" and t["k1"] == t["k2"] == t["p1"] == t["p2"] == 0
        assert t["w"] == 32 and t["h"] == 32
        assert t["camera_angle_x"] == pytest.approx(2 * np.arctan(t["w"] / (2 * t["fl_x"])))
        extra = t["nerfpose"]
        for key in ("object_id", "tight_box", "crop_box", "material"):
            assert key in extra
        radii = extra["radii_m"]
        assert len(radii) == 3
        box = extra["tight_box"]
        centre = 0.5 * (np.array(box["min"]) + np.array(box["max"]))  # the rig's centre (plan_capture)
        spheres_seen = set()
        for fr in t["frames"]:
            for key in FRAME_KEYS:
                assert key in fr
            for key in ("file_path", "depth_file_path", "mask_path"):
                assert (cap / fr[key]).is_file() and "." in fr[key].rsplit("/", 1)[-1]
            T = np.array(fr["transform_matrix"])
            R, c = T[:3, :3], T[:3, 3] - centre
            np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
            assert np.linalg.det(R) == pytest.approx(1.0)
            s = fr["nerfpose"]["sphere"]
            spheres_seen.add(s)
            assert np.linalg.norm(c) == pytest.approx(radii[s], rel=1e-6)
            # OpenGL: the camera looks down -z; the optical axis passes through the rig centre
            forward = -R[:, 2]
            assert np.linalg.norm(np.cross(forward, -c / np.linalg.norm(c))) < 1e-9 and forward @ c < 0
            # fixed in-plane rotation: camera x-axis horizontal, image up towards +z
            assert abs(R[2, 0]) < 1e-9 and R[2, 1] >= -1e-9
        assert spheres_seen == {0, 1, 2}
        assert min(fr["nerfpose"]["elevation_deg"] for fr in t["frames"]) < 0  # views below the equator
        files = [fr["file_path"] for fr in t["frames"]]
        splits = [set(t[f"{s}_filenames"]) for s in ("train", "val", "test")]
        assert sum(len(s) for s in splits) == len(files) and set.union(*splits) == set(files)
        for s in ("train", "val", "test"):
            st = json.loads((cap / f"transforms_{s}.json").read_text())
            # the Blender synthetic convention: file_path without its extension (blender-data appends .png)
            assert [f["file_path"] + ".png" for f in st["frames"]] == sorted(t[f"{s}_filenames"])
            assert st["fl_x"] == t["fl_x"]


@pytest.mark.parametrize("obj", [0, 1], ids=["glass", "metal"])
def test_masks_and_depth_match_independent_raycast(smoke_build, obj):
    cap = captures(smoke_build)[obj]
    t = read_transforms(cap)
    cj = json.loads((cap / "capture.json").read_text())
    mesh = load_model_m((cap / cj["model_file"]).resolve())
    K = K_of(t)
    ious, depth_errs = [], []
    for fr in t["frames"]:
        T_cv = np.array(fr["transform_matrix"]) @ GL_TO_CV
        hit, depth_rc = raycast(mesh, K, T_cv, t["w"], t["h"])
        mask = read_mask(cap / fr["mask_path"])
        depth = read_depth(cap / fr["nerfpose"]["depth_exr"])  # the exact float EXR (depth_file_path: mm PNG)
        ious.append(iou(mask, hit))
        both = mask & hit
        depth_errs.append(np.abs(depth[both] - depth_rc[both]) / depth_rc[both])
    assert min(ious) >= 0.97, f"mask IoU min {min(ious):.4f}"
    errs = np.concatenate(depth_errs)
    assert errs.max() < 0.01, f"depth relative error max {errs.max():.4f}"


def _luminance(img):
    return img.astype(np.float64) @ [0.2126, 0.7152, 0.0722] / 255.0


def test_glass_not_black_and_metal_not_flat(smoke_build):
    glass, metal = captures(smoke_build)
    for cap, kind in ((glass, "glass"), (metal, "metal")):
        t = read_transforms(cap)
        obj_means, obj_stds, wall_means, wall_stds = [], [], [], []
        for fr in t["frames"]:
            lum = _luminance(np.asarray(Image.open(cap / fr["file_path"]).convert("RGB")))
            mask = read_mask(cap / fr["mask_path"])
            if mask.sum() < 20:
                continue
            obj_means.append(lum[mask].mean()), obj_stds.append(lum[mask].std())
            wall_means.append(lum[~mask].mean()), wall_stds.append(lum[~mask].std())
        ratio = np.mean(obj_means) / np.mean(wall_means)
        if kind == "glass":
            # glass shows the walls through it: about as bright as they are, never dark
            assert 0.6 < ratio < 1.6, f"glass/wall brightness ratio {ratio:.2f}"
        else:
            assert 0.3 < ratio < 2.0, f"metal/wall brightness ratio {ratio:.2f}"
            # reflections give a metal object real contrast, not a flat colour
            assert np.mean(obj_stds) > 0.3 * np.mean(wall_stds), f"metal spread {np.mean(obj_stds):.3f} vs walls {np.mean(wall_stds):.3f}"
