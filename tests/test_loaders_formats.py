"""Format pieces the loaders rely on: JPEG colour (quality 95, 4:4:4), the millimetre depth PNG,
the colour format of each split and its manifest option."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image, JpegImagePlugin

from conftest import smoke_data, write_manifest
from nerfpose.formats import bop
from nerfpose.formats.images import png_to_jpeg, read_depth_png_mm, write_depth_png_mm

# The luminance quantisation table of the JPEG standard (ITU-T T.81, Annex K.1), natural order.
STD_LUMINANCE = np.array([
    16, 11, 10, 16, 24, 40, 51, 61, 12, 12, 14, 19, 26, 58, 60, 55, 14, 13, 16, 24, 40, 57, 69, 56,
    14, 17, 22, 29, 51, 87, 80, 62, 18, 22, 37, 56, 68, 109, 103, 77, 24, 35, 55, 64, 81, 104, 113, 92,
    49, 64, 78, 87, 103, 121, 120, 101, 72, 92, 95, 98, 112, 100, 103, 99])


def ijg_table(quality: int) -> np.ndarray:
    """libjpeg's scaling of the standard table for a quality setting (jcparam.c)."""
    scale = 5000 // quality if quality < 50 else 200 - 2 * quality
    return np.clip((STD_LUMINANCE * scale + 50) // 100, 1, 255)


def test_smoke_train_pbr_colour_is_jpeg_quality_95_without_subsampling(smoke_build):
    files = sorted((smoke_build / "train_pbr").glob("*/rgb/*"))
    assert files and all(f.suffix == ".jpg" for f in files)
    for f in files:
        with Image.open(f) as im:
            assert im.format == "JPEG" and im.mode == "RGB"
            assert JpegImagePlugin.get_sampling(im) == 0  # 4:4:4
            assert np.array_equal(np.array(im.quantization[0]), ijg_table(95))  # natural order
            assert not any(k in im.info for k in ("exif", "comment"))


def test_png_to_jpeg_is_close_and_deterministic(tmp_path):
    rng = np.random.default_rng(0)
    img = np.kron(rng.integers(0, 256, (6, 6, 3)), np.ones((8, 8, 1))).astype(np.uint8)  # flat 8x8 blocks
    for name in ("a", "b"):
        Image.fromarray(img).save(tmp_path / f"{name}.png")
        png_to_jpeg(tmp_path / f"{name}.png", tmp_path / f"{name}.jpg")
        assert not (tmp_path / f"{name}.png").exists()
    assert (tmp_path / "a.jpg").read_bytes() == (tmp_path / "b.jpg").read_bytes()
    back = np.asarray(Image.open(tmp_path / "a.jpg")).astype(float)
    psnr = 10 * np.log10(255.0**2 / np.mean((back - img) ** 2))
    assert psnr > 35, psnr


def test_depth_png_millimetres_rounding_and_range(tmp_path):
    depth = np.array([[0.0, np.inf, np.nan, 0.0004], [0.0005001, 0.1234567, 65.535, 65.536]])
    values = write_depth_png_mm(tmp_path / "d.png", depth)
    assert values.tolist() == [[0, 0, 0, 0], [1, 123, 65535, 0]]
    with Image.open(tmp_path / "d.png") as im:
        assert im.mode in ("I;16", "I")
    back = read_depth_png_mm(tmp_path / "d.png")
    np.testing.assert_allclose(back, values * 1e-3)
    ok = values > 0
    assert np.abs(back[ok] - depth[ok]).max() <= 0.5e-3 + 1e-12


@pytest.mark.parametrize("split,requested,expected", [
    ("train_pbr", None, "jpg"), ("val_pbr", None, "jpg"), ("test", None, "png"), ("test_glass", None, "png"),
    ("val", None, "png"), ("train_pbr", "png", "png"), ("test", "jpg", "jpg"),
])
def test_rgb_format_by_split_name_unless_the_manifest_says(split, requested, expected):
    assert bop.rgb_format_for_split(split, requested) == expected


def test_manifest_rgb_format_option(tmp_path):
    from nerfpose.farm.build import prepare
    from nerfpose.spec.schema import SchemaError

    data = smoke_data()
    sections = data["scenes"] if isinstance(data["scenes"], list) else [data["scenes"]]  # one section per split
    for sec in sections:
        sec["rgb_format"] = "png"
    prep = prepare(write_manifest(tmp_path / "png.yaml", data))
    assert {j.spec["rgb_format"] for j in prep.jobs if j.kind == "drop_scene"} == {"png"}
    sections[0]["rgb_format"] = "bmp"
    with pytest.raises(SchemaError, match=r"scenes.*rgb_format"):
        prepare(write_manifest(tmp_path / "bmp.yaml", data))
