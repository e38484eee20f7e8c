"""A capture loads in instant-ngp as its loader reads it.

instant-ngp is a CUDA application, not a Python package, so these tests restate the rules of
its loader (NVlabs/instant-ngp, commit abe236e, ``src/nerf_loader.cu`` ``load_nerf`` and
``src/testbed_nerf.cu``):

* ``--scene`` a directory loads every ``*.json`` in it (so a capture is opened with its
  ``transforms.json``: the per-split files would add their frames a second time);
* frames are sorted by ``file_path`` (natural order); a path without extension resolves to the
  first existing ``<path>.<ext>`` of png, jpg, jpeg, ...;
* ``aabb_scale`` and ``scale`` are read from the top level; camera positions go to
  ``p * scale + offset``;
* depth is loaded when ``integer_depth_scale`` > 0 and the frame has a ``depth_path`` that
  exists: a 16-bit single-channel image of the frame's resolution, turned into
  ``value * integer_depth_scale * scale`` (its units), and used as the distance along the
  optical axis: the training target is ``length(d) * depth`` for a ray ``d`` with camera-space
  z = 1, i.e. planar z-depth, which is what captures store (tests/test_capture_geometry.py
  checks it on a wall facing the camera).
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
from PIL import Image

from nerfpose.formats.images import read_depth_exr, read_mask_png

SUPPORTED_IMAGE_FORMATS = ("png", "jpg", "jpeg", "bmp", "gif", "tga", "pic", "pnm", "psd", "exr")


def resolve_path(base: Path, local: str) -> Path:
    """instant-ngp's ``resolve_path``: try the image extensions when the path has none."""
    path = base / local
    if path.suffix == "" and not path.exists():
        for ext in SUPPORTED_IMAGE_FORMATS:
            if path.with_suffix("." + ext).exists():
                return path.with_suffix("." + ext)
    return path


def captures(root: Path) -> list[Path]:
    return sorted((root / "captures").iterdir())


def test_transforms_json_loads_with_depth_in_metres(smoke_build):
    for cap in captures(smoke_build):
        meta = json.loads((cap / "transforms.json").read_text())
        scale, depth_scale = float(meta["scale"]), float(meta["integer_depth_scale"])
        assert depth_scale > 0 and meta["aabb_scale"] in (1, 2, 4, 8, 16, 32, 64, 128)
        for fr in meta["frames"]:
            image = resolve_path(cap, fr["file_path"])
            assert image.is_file()
            with Image.open(image) as im:
                res = im.size
            depth_file = resolve_path(cap, fr["depth_path"])
            assert depth_file.is_file()
            data = depth_file.read_bytes()[:26]
            w, h, bits, colour = struct.unpack(">IIBB", data[16:26])
            assert (w, h) == res and bits == 16 and colour == 0  # load_stbi_16(..., 1 channel)
            with Image.open(depth_file) as im:
                ngp_units = np.asarray(im).astype(np.float32) * np.float32(depth_scale * scale)
            metres = ngp_units / scale  # its units back to ours: transform_matrix is in metres
            exr = read_depth_exr(cap / fr["nerfpose"]["depth_exr"])
            mask = read_mask_png(cap / fr["mask_path"])
            assert np.abs(metres[mask] - exr[mask]).max() <= 0.5e-3 + 1e-6


def test_split_files_resolve_without_extension(smoke_build):
    for cap in captures(smoke_build):
        for split in ("train", "val", "test"):
            meta = json.loads((cap / f"transforms_{split}.json").read_text())
            for fr in meta["frames"]:
                assert "." not in fr["file_path"].rsplit("/", 1)[-1]
                assert resolve_path(cap, fr["file_path"]).suffix == ".png"

