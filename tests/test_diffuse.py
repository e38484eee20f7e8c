"""Opaque (diffuse) objects: a real Blender capture shows the drawn base colour, and the pose
stage's mesh renderer draws the object with that colour (sRGB-encoded)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from conftest import build, smoke_data, write_manifest


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def erode(mask: np.ndarray) -> np.ndarray:
    """3x3 erosion: drops silhouette pixels, whose colour mixes object and wall."""
    out = mask.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            out &= np.roll(np.roll(mask, dy, 0), dx, 1)
    return out


@pytest.fixture(scope="module")
def diffuse_build(tmp_path_factory) -> Path:
    """Two diffuse jars captured in a room with neutral grey walls (an image texture folder), so
    the only colour in the light reaching the object is the lights' white."""
    tmp = tmp_path_factory.mktemp("diffuse")
    (tmp / "tex").mkdir()
    checker = np.indices((64, 64)).sum(0) // 8 % 2
    Image.fromarray(np.where(checker, 150, 90).astype(np.uint8)).convert("RGB").save(tmp / "tex" / "grey.png")
    data = smoke_data(
        scenes=None,
        objects=[{"id": 1, "mesh": {"procedural": "jar"}, "shader": "diffuse/matte_plastic"},
                 {"id": 2, "mesh": {"procedural": "jar"}, "shader": "diffuse/glossy_plastic"}],
        capture={"resolution": [32, 32], "spheres": {"radii": [1.5, 2.0, 2.6], "elevations_deg": [10, 40], "azimuths": 2},
                 "splits": {"val": 0.0, "test": 0.17}, "room": {"textures": str(tmp / "tex")}},
    )
    return build(write_manifest(tmp / "diffuse.yaml", data), tmp / "out")


def mean_linear_colour_in_mask(capture: Path) -> np.ndarray:
    t = json.loads((capture / "transforms.json").read_text())
    pixels = []
    for fr in t["frames"]:
        img = np.asarray(Image.open(capture / fr["file_path"]).convert("RGB"), dtype=np.float64) / 255.0
        mask = np.asarray(Image.open(capture / fr["mask_path"]).convert("L")) > 127
        pixels.append(srgb_to_linear(img[erode(mask)]))
    pixels = np.concatenate(pixels)
    assert len(pixels) > 500
    return pixels.mean(0)


def test_capture_shows_the_drawn_base_colour(diffuse_build):
    index = json.loads((diffuse_build / "dataset.json").read_text())
    bases = {}
    for obj in index["objects"]:
        base = np.array(obj["material"]["base_color"])  # the drawn albedo, recorded in the index
        assert obj["material"]["preset"] == obj["shader"] and obj["material"]["metallic"] == 0
        capture_material = json.loads((diffuse_build / obj["capture"] / "capture.json").read_text())["material"]
        assert capture_material == obj["material"]
        observed = mean_linear_colour_in_mask(diffuse_build / obj["capture"])
        # Lambert under white light: observed linear colour = albedo x irradiance, the same
        # factor in every channel. Measured spread 0.6 %; 3 % leaves room for 8-bit rounding,
        # the white specular/coat highlights and 4-sample noise, and is far below the
        # channel-ratio differences between two drawn colours (checked below).
        ratio = observed / base
        assert ratio.max() / ratio.min() < 1.03, (obj["shader"], base, observed)
        assert 0.05 < ratio.mean() < 1.0  # lit, not blown out
        bases[obj["id"]] = base
    # the check can tell the two drawn colours apart: swapped, their ratios spread far more
    swapped = bases[1] / bases[2]
    assert swapped.max() / swapped.min() > 1.1


def srgb(x):
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def test_mesh_renderer_draws_the_capture_colour(diffuse_build):
    """load_renderers gives a diffuse object its drawn colour, sRGB-encoded: its renders and the
    Blender capture differ by one brightness factor shared by the channels."""
    from nerfpose.pose.renderers import load_renderers

    renderers = load_renderers(diffuse_build, "mesh")
    index = json.loads((diffuse_build / "dataset.json").read_text())
    frames = [json.loads(ln) for ln in (diffuse_build / "records" / "nerf_frames.jsonl").read_text().splitlines()]
    for obj in index["objects"]:
        base = np.array(obj["material"]["base_color"])
        blender, mesh = [], []
        for fr in (f for f in frames if f["object_id"] == obj["id"]):
            img = np.asarray(Image.open(diffuse_build / fr["image"]).convert("RGB"), dtype=np.float64) / 255.0
            mask = np.asarray(Image.open(diffuse_build / fr["mask"]).convert("L")) > 127
            r = renderers[obj["id"]](np.array(fr["K"]), np.linalg.inv(np.array(fr["T_world_cam"])), fr["width"], fr["height"])
            both = erode(mask) & erode(r["alpha"] > 0.5)
            blender.append(img[both])
            mesh.append(r["rgb"][both])
        blender, mesh = np.concatenate(blender).mean(0), np.concatenate(mesh).mean(0)
        ratio = blender / mesh
        # Blender shows srgb(base * E) (E: the irradiance factor of the first test), the renderer
        # srgb(base) * shade: equal up to one factor where sRGB is a power law. Allowed spread: the
        # curve's own departure from a power law at these colours, times the 3 % of the first test.
        E = (srgb_to_linear(blender) / base).mean()
        law = srgb(base * E) / srgb(base)
        assert ratio.max() / ratio.min() < 1.03 * law.max() / law.min(), (obj["shader"], blender, mesh)
    # glass and metal keep MegaPose's uniform grey: covered in tests/test_pose_renderers.py
