"""A capture loads in nerfstudio 1.1.5 as its two dataparsers read it.

nerfstudio is not installed here (it pulls torch extensions, open3d, gsplat, viser, ...), so
these tests restate its parsing rules from its source (nerfstudio 1.1.5, commit 50e0e3c):

* ``nerfstudio/data/dataparsers/blender_dataparser.py`` ``Blender._generate_dataparser_outputs``:
  reads ``transforms_<split>.json``; image = ``data / (file_path.replace("./", "") + ".png")``;
  ``focal = 0.5 * w / tan(0.5 * camera_angle_x)`` for fx and fy; ``cx = w / 2``, ``cy = h / 2``;
  ``camera_to_world = transform_matrix[:3]`` (OpenGL axes).
* ``nerfstudio/data/dataparsers/nerfstudio_dataparser.py`` ``Nerfstudio._generate_dataparser_outputs``
  and ``_get_fname``: reads ``transforms.json``; frames sorted by file name; ``mask_path`` and
  ``depth_file_path`` on every frame or none; ``<split>_filenames`` must all be image file names;
  images up to 1600 px use downscale factor 1 (the path as written); with
  ``--auto-scale-poses False`` the dataparser scale is 1 (by default it is 1 / max |t|,
  applied to poses and depth alike).
* ``nerfstudio/data/datasets/depth_dataset.py`` + ``data/utils/data_utils.py``
  ``get_depth_image_from_path``: ``cv2.imread(path, cv2.IMREAD_ANYDEPTH).astype(float32) *
  depth_unit_scale_factor * dataparser_scale``, ``depth_unit_scale_factor`` defaulting to 1e-3.
  A 16-bit greyscale PNG read with IMREAD_ANYDEPTH gives its uint16 values; the PNG's header is
  checked to be that, and the values are read with Pillow.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from nerfpose.formats.images import read_depth_exr, read_mask_png

DEPTH_UNIT_SCALE_FACTOR = 1e-3  # NerfstudioDataParserConfig default
MAX_AUTO_RESOLUTION = 1600


def captures(root: Path) -> list[Path]:
    return sorted((root / "captures").iterdir())


def png_header(path: Path) -> tuple[int, int, int, int]:
    """(width, height, bit depth, colour type) from a PNG's IHDR chunk."""
    data = path.read_bytes()[:33]
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR", path
    w, h, depth, colour = struct.unpack(">IIBB", data[16:26])
    return w, h, depth, colour


def blender_data_outputs(data: Path, split: str) -> dict:
    """What nerfstudio's Blender dataparser computes for a split (the rules in the docstring)."""
    meta = json.loads((data / f"transforms_{split}.json").read_text())
    image_filenames = [data / Path(fr["file_path"].replace("./", "") + ".png") for fr in meta["frames"]]
    poses = np.array([fr["transform_matrix"] for fr in meta["frames"]]).astype(np.float32)
    with Image.open(image_filenames[0]) as im:  # imageio.v2.imread -> shape[:2] = (h, w)
        w, h = im.size
    focal = 0.5 * w / np.tan(0.5 * float(meta["camera_angle_x"]))
    return {"image_filenames": image_filenames, "c2w": poses[:, :3], "fx": focal, "fy": focal, "cx": w / 2.0, "cy": h / 2.0}


@pytest.mark.parametrize("split", ["train", "val", "test"])
def test_blender_data_loads_transforms_split(smoke_build, split):
    for cap in captures(smoke_build):
        out = blender_data_outputs(cap, split)
        t = json.loads((cap / "transforms.json").read_text())
        assert out["image_filenames"] and all(p.is_file() for p in out["image_filenames"])
        # the same images as the nerfstudio-data split, in the same poses
        assert sorted(str(p.relative_to(cap)) for p in out["image_filenames"]) == sorted(t[f"{split}_filenames"])
        by_file = {fr["file_path"]: np.array(fr["transform_matrix"]) for fr in t["frames"]}
        for p, c2w in zip(out["image_filenames"], out["c2w"]):
            np.testing.assert_allclose(c2w, by_file[str(p.relative_to(cap))][:3], atol=1e-6)  # float32
        # its intrinsics (from camera_angle_x, centred principal point) are ours
        assert out["fx"] == pytest.approx(t["fl_x"], rel=1e-9) and out["fy"] == pytest.approx(t["fl_y"], rel=1e-9)
        assert out["cx"] == pytest.approx(t["cx"], abs=1e-9) and out["cy"] == pytest.approx(t["cy"], abs=1e-9)


def nerfstudio_data_frames(data: Path, split: str) -> list[dict]:
    """The frames nerfstudio-data keeps for ``split`` with its file names (rules in the docstring)."""
    meta = json.loads((data / "transforms.json").read_text())
    for key in ("fl_x", "fl_y", "cx", "cy", "w", "h"):
        assert key in meta, key  # fixed intrinsics, so no per-frame ones are needed
    assert max(meta["w"], meta["h"]) <= MAX_AUTO_RESOLUTION  # downscale factor 1: paths as written
    frames = sorted(meta["frames"], key=lambda fr: str(data / fr["file_path"]))
    for key in ("mask_path", "depth_file_path"):
        assert all(key in fr for fr in frames) or not any(key in fr for fr in frames), key
    names = [data / fr["file_path"] for fr in frames]
    wanted = {data / f for f in meta[f"{split}_filenames"]}
    assert wanted <= set(names), f"{split}_filenames not among the images"
    return [{"image": data / fr["file_path"], "mask": data / fr["mask_path"], "depth": data / fr["depth_file_path"],
             "frame": fr} for fr, n in zip(frames, names) if n in wanted]


def test_nerfstudio_data_reads_depth_in_metres_within_1mm_of_the_exr(smoke_build):
    worst, checked = 0.0, 0
    for cap in captures(smoke_build):
        meta = json.loads((cap / "transforms.json").read_text())
        # default arguments: auto_scale_poses scales poses and depth by 1 / max |t| alike;
        # with --auto-scale-poses False that factor is 1 and depth comes out in metres
        t_max = float(np.max(np.abs(np.array([fr["transform_matrix"] for fr in meta["frames"]])[:, :3, 3])))
        for split in ("train", "val", "test"):
            for f in nerfstudio_data_frames(cap, split):
                w, h, bits, colour = png_header(f["depth"])
                assert (w, h, bits, colour) == (meta["w"], meta["h"], 16, 0), f["depth"]  # 16-bit greyscale
                with Image.open(f["depth"]) as im:
                    raw = np.asarray(im).astype(np.float32)
                for dataparser_scale in (1.0, 1.0 / t_max):
                    depth = raw * np.float32(DEPTH_UNIT_SCALE_FACTOR) * np.float32(dataparser_scale)
                    metres = depth / dataparser_scale
                    exr = read_depth_exr(cap / f["frame"]["nerfpose"]["depth_exr"])
                    mask = read_mask_png(f["mask"])
                    assert mask.any() and (raw[mask] > 0).all()  # every object pixel has depth
                    err = np.abs(metres[mask] - exr[mask])
                    worst = max(worst, float(err.max()))
                    checked += int(mask.sum())
    assert checked > 0
    assert worst <= 0.5e-3 + 1e-6, f"max |png - exr| on masked pixels {worst * 1e3:.3f} mm"  # rounding to 1 mm


def test_depth_png_zero_only_where_the_exr_has_no_surface(smoke_build):
    for cap in captures(smoke_build):
        meta = json.loads((cap / "transforms.json").read_text())
        for fr in meta["frames"]:
            with Image.open(cap / fr["depth_file_path"]) as im:
                raw = np.asarray(im)
            exr = read_depth_exr(cap / fr["nerfpose"]["depth_exr"])
            far = ~np.isfinite(exr) | (exr <= 0) | (exr > 65.535)
            assert ((raw == 0) == far).all()
