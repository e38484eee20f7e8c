"""Projection and planar depth checked on purpose-made captures (real Blender renders)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from conftest import build, smoke_data, write_manifest
from test_capture import GL_TO_CV, K_of, read_depth, read_mask, read_transforms

MARKER_AT = np.array([0.012, -0.008, 0.006])  # metres, in the object frame


@pytest.fixture(scope="module")
def marker_capture(tmp_path_factory):
    """A 2 mm sphere away from the origin: its mesh frame is kept, so it sits at MARKER_AT."""
    tmp = tmp_path_factory.mktemp("marker")
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.002)
    sphere.apply_translation(MARKER_AT)
    sphere.export(tmp / "marker.ply")
    data = smoke_data(
        scenes=None,  # captures only: a 4 mm marker cannot be framed by the scene cameras
        objects=[{"id": 7, "mesh": {"file": "marker.ply", "unit": "m"}, "shader": "metal/copper"}],
        capture={"resolution": [64, 48], "fov_deg": 50,
                 "spheres": {"radii": [0.06, 0.08, 0.1], "unit": "m", "elevations_deg": [-50, -10, 30, 70], "azimuths": 3},
                 "splits": {"val": 0.1, "test": 0.1}},
        render={"samples": 1, "denoise": False},
    )
    return build(write_manifest(tmp / "marker.yaml", data), tmp / "out") / "captures" / "obj_000007"


def test_marker_renders_where_K_and_pose_project_it(marker_capture):
    t = read_transforms(marker_capture)
    K = K_of(t)
    elevations = set()
    for fr in t["frames"]:
        T_cv = np.array(fr["transform_matrix"]) @ GL_TO_CV  # camera-to-world, OpenCV
        p_cam = np.linalg.inv(T_cv) @ np.append(MARKER_AT, 1.0)
        u, v = K[0, 0] * p_cam[0] / p_cam[2] + K[0, 2], K[1, 1] * p_cam[1] / p_cam[2] + K[1, 2]
        mask = read_mask(marker_capture / fr["mask_path"])
        assert mask.sum() >= 3, fr["file_path"]
        rows, cols = np.nonzero(mask)
        centroid = np.array([cols.mean() + 0.5, rows.mean() + 0.5])  # pixel centres at i + 0.5
        assert np.linalg.norm(centroid - [u, v]) < 1.0, (fr["file_path"], centroid, (u, v))
        # and the pixel the projection names is a marker pixel
        assert mask[int(np.floor(v)), int(np.floor(u))]
        elevations.add(fr["nerfpose"]["elevation_deg"])
    assert min(elevations) < 0 and {fr["nerfpose"]["sphere"] for fr in t["frames"]} == {0, 1, 2}


@pytest.fixture(scope="module")
def wall_capture(tmp_path_factory):
    """Cameras on the equator at azimuths 0/90/180/270: each faces one wall squarely."""
    tmp = tmp_path_factory.mktemp("wall")
    data = smoke_data(
        scenes=None,  # captures only
        objects=[{"id": 3, "mesh": {"procedural": "rod"}, "shader": "metal/chrome"}],
        capture={"resolution": [48, 32], "fov_deg": 60,
                 "spheres": {"radii": [1.5, 2.0, 2.6], "elevations_deg": [0], "azimuths": 4, "stagger": False},
                 "splits": {"val": 0.0, "test": 0.0}},
        render={"samples": 1, "denoise": False},
    )
    return build(write_manifest(tmp / "wall.yaml", data), tmp / "out") / "captures" / "obj_000003"


def test_depth_of_a_facing_wall_is_planar(wall_capture):
    t = read_transforms(wall_capture)
    half = json.loads((wall_capture / "capture.json").read_text())["room"]["half_size_m"]
    for fr in t["frames"]:
        depth = read_depth(wall_capture / fr["nerfpose"]["depth_exr"])
        wall = ~read_mask(wall_capture / fr["mask_path"])
        expected = fr["nerfpose"]["radius_m"] + half  # camera to the opposite wall, along the axis
        d = depth[wall]
        assert np.abs(d - expected).max() / expected < 0.01
        # radial distance would grow towards the corners by 1/cos(angle off-axis): not what we write
        K = K_of(t)
        corner_angle = np.arctan(np.hypot(t["w"] / 2, t["h"] / 2) / K[0, 0])
        assert 1 / np.cos(corner_angle) > 1.1
