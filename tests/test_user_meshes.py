"""User meshes as a new user brings them: origin far from the geometry, implausible sizes, flat files.

One real build (Blender, tiny sizes) of four objects: a box whose origin lies 0.5 x its
diameter off its geometry (file in mm), a 2 mm bead (a likely wrong unit), a sphere that rolls
off a tilted floor in the one scene, and a hex nut that stays. Masks and files are read back
with independent readers (PIL, trimesh, json).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from conftest import REPO, smoke_data, write_manifest
from nerfpose.cli import main

BOX_EXTENTS_M = (0.06, 0.04, 0.03)
OFFSET_DIRECTION = np.array([1.0, -0.6, 0.4]) / np.linalg.norm([1.0, -0.6, 0.4])


def off_centre_box(path: Path) -> np.ndarray:
    """A box whose tight-box centre is 0.5 diameters from its origin, written in mm; returns that centre (m)."""
    box = trimesh.creation.box(extents=BOX_EXTENTS_M)
    diameter = float(np.linalg.norm(BOX_EXTENTS_M))  # a box's farthest vertices are opposite corners
    centre = 0.5 * diameter * OFFSET_DIRECTION
    box.apply_translation(centre)
    box.apply_scale(1000.0)
    box.export(path)
    return centre


def user_mesh_manifest(tmp: Path) -> Path:
    off_centre_box(tmp / "offset_box.obj")
    trimesh.creation.box(extents=(0.002, 0.002, 0.002)).export(tmp / "bead.ply")  # 3.5 mm across
    trimesh.creation.icosphere(subdivisions=3, radius=0.03).export(tmp / "sphere.ply")
    data = smoke_data(objects=[
        {"id": 1, "mesh": {"file": "offset_box.obj", "unit": "mm"}, "shader": "metal/brushed_aluminium"},
        {"id": 2, "mesh": {"file": "bead.ply", "unit": "m"}, "shader": "metal/copper"},
        {"id": 3, "mesh": {"file": "sphere.ply", "unit": "m"}, "shader": "metal/chrome"},
        {"id": 4, "mesh": {"procedural": "hex_nut"}, "shader": "metal/polished_steel"},
    ])
    data["render"] = {**data["render"], "denoise": False}  # masks, poses and warnings are under test, not the colour
    # Radii from 2 diameters: the object's bounding sphere then fills at most asin(1/4) = 14.5 deg of
    # the 20 deg half field of view, so a centred object never touches the border.
    data["capture"]["spheres"] = {"radii": [2.0, 2.4, 2.8], "unit": "diameter", "elevations_deg": [-40, 10, 60], "azimuths": 3}
    # One scene on a floor tilted by 15 degrees: the sphere rolls off it, the others rest.
    data["scenes"] = {"count": 1, "scenes_per_job": 1, "objects_per_scene": [4, 4], "views_per_scene": 2, "resolution": [32, 32],
                      "camera": {"radius_m": [0.2, 0.25], "min_distance_m": 0.05},
                      "floor": {"tilt_deg": 15, "size_m": 1.0},
                      "physics": {"min_objects": 1, "max_time_s": 4.0, "max_redraws": 3}}
    return write_manifest(tmp / "user_meshes.yaml", data)


@pytest.fixture(scope="module")
def user_build(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("user_meshes")
    manifest = user_mesh_manifest(tmp)
    out = tmp / "out"
    proc = subprocess.run([sys.executable, "-m", "nerfpose.cli", "dataset", "build", str(manifest), "--out", str(out), "--quiet"],
                          capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return tmp, out, proc.stderr


def warnings_of(stderr: str) -> list[str]:
    return [ln[len("warning: "):] for ln in stderr.splitlines() if ln.startswith("warning: ")]


def test_off_centre_mesh_is_whole_and_centred_in_every_view(user_build):
    tmp, out, _ = user_build
    cap = out / "captures" / "obj_000001"
    t = json.loads((cap / "transforms.json").read_text())
    w, h = t["w"], t["h"]
    assert len(t["frames"]) == 27  # 3 radii x 3 elevations x 3 azimuths
    for fr in t["frames"]:
        mask = np.asarray(Image.open(cap / fr["mask_path"])) > 127
        assert mask.sum() > 0.02 * w * h, f"{fr['mask_path']}: object nearly absent ({mask.sum()} px)"
        border = np.concatenate([mask[0], mask[-1], mask[:, 0], mask[:, -1]])
        assert not border.any(), f"{fr['mask_path']}: the object touches the image border (clipped)"
        ys, xs = np.nonzero(mask)
        centroid = np.array([xs.mean() + 0.5, ys.mean() + 0.5])  # pixel centres at i + 0.5
        assert np.linalg.norm(centroid - [w / 2, h / 2]) < 0.12 * w, f"{fr['mask_path']}: mask centroid {centroid} off-centre"


def test_off_centre_mesh_keeps_its_object_frame(user_build):
    """Poses and boxes stay in the file's frame: nothing was re-centred, only the cameras aim at the box."""
    tmp, out, _ = user_build
    source = trimesh.load(tmp / "offset_box.obj", force="mesh", process=False)
    lo, hi = np.asarray(source.bounds) / 1000.0  # mm file -> metres
    centre = 0.5 * (lo + hi)
    assert np.linalg.norm(centre) == pytest.approx(0.5 * np.linalg.norm(BOX_EXTENTS_M), rel=1e-6)
    cap = out / "captures" / "obj_000001"
    t = json.loads((cap / "transforms.json").read_text())
    extra = t["nerfpose"]
    np.testing.assert_allclose(extra["tight_box"]["min"], lo, atol=1e-9)
    np.testing.assert_allclose(extra["tight_box"]["max"], hi, atol=1e-9)
    clo, chi = np.array(extra["crop_box"]["min"]), np.array(extra["crop_box"]["max"])
    np.testing.assert_allclose(0.5 * (clo + chi), centre, atol=1e-9)  # the crop box about the box, in the object frame
    model = trimesh.load(out / "models" / "obj_000001.ply", force="mesh", process=False)
    np.testing.assert_allclose(np.asarray(model.bounds) / 1000.0, [lo, hi], atol=1e-6)  # the BOP model is not moved
    radii = extra["radii_m"]
    for fr in t["frames"]:
        T = np.array(fr["transform_matrix"])  # OpenGL camera-to-object
        eye = T[:3, 3]
        assert np.linalg.norm(eye - centre) == pytest.approx(radii[fr["nerfpose"]["sphere"]], rel=1e-6)
        forward = -T[:3, 2]
        to_centre = (centre - eye) / np.linalg.norm(centre - eye)
        assert np.linalg.norm(np.cross(forward, to_centre)) < 1e-9 and forward @ to_centre > 0


def test_size_warning_in_build_output_and_index(user_build):
    _, out, stderr = user_build
    size = [w for w in warnings_of(stderr) if "diameter" in w]
    assert len(size) == 1, stderr  # only the bead: the 78 mm box, 60 mm sphere and the nut are plausible
    assert size[0].startswith("objects[1] (id 2, bead)") and "outside 5 mm - 2 m" in size[0] and "mesh.unit 'm'" in size[0]
    assert "3.46 mm" in size[0]
    assert size[0] in json.loads((out / "dataset.json").read_text())["warnings"]


def test_object_removed_from_every_scene_is_warned(user_build):
    _, out, stderr = user_build
    record = json.loads((out / "train_pbr" / "000000" / "nerfpose_scene.json").read_text())
    dropped = {d["obj_id"] for d in record["dropped"]}
    assert 3 in dropped and 3 not in {o["obj_id"] for o in record["objects"]}  # the sphere rolled off
    gt = json.loads((out / "train_pbr" / "000000" / "scene_gt.json").read_text())
    assert all(g["obj_id"] != 3 for gts in gt.values() for g in gts)
    index_warnings = json.loads((out / "dataset.json").read_text())["warnings"]
    expected_ids = sorted(dropped)  # every object that left the one scene it was drawn into
    removed = [w for w in warnings_of(stderr) if "removed from all" in w]
    assert [int(w.split("(id ", 1)[1].split(",")[0]) for w in removed] == expected_ids, stderr
    sphere = next(w for w in removed if w.startswith("objects[2] (id 3, sphere)"))
    assert "removed from all 1 scene(s) it was drawn into" in sphere and "left the floor" in sphere
    assert all(w in index_warnings for w in removed)


def test_validate_warns_about_sizes_without_rendering(tmp_path, capsys):
    trimesh.creation.box(extents=(4.0, 3.0, 2.0)).export(tmp_path / "crate.ply")  # 5.4 m: a model in mm read as m?
    data = smoke_data(objects=[{"id": 7, "mesh": {"file": "crate.ply", "unit": "m"}, "shader": "metal/copper"}])
    data.pop("scenes", None)
    manifest = write_manifest(tmp_path / "m.yaml", data)
    assert main(["dataset", "validate", str(manifest)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning: objects[0] (id 7, crate): diameter 5.39 m is outside 5 mm - 2 m"), err


def test_nan_vertices_dropped_by_the_loader_are_warned_about(tmp_path, capsys):
    """trimesh drops a vertex with a NaN coordinate and every face using it, silently; the object
    keeps the rest (a tetrahedron here) and validation says what was dropped."""
    tetra = "v 0 0 0\nv 0.05 0 0\nv 0 0.05 0\nv 0 0 0.05\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"
    (tmp_path / "clean.obj").write_text(tetra)
    (tmp_path / "holed.obj").write_text(tetra + "v nan 0.01 0.01\nf 1 2 5\n")
    for name, warned in (("clean", False), ("holed", True)):
        data = smoke_data(objects=[{"id": 7, "mesh": {"file": f"{name}.obj", "unit": "m"}, "shader": "metal/copper"}])
        data.pop("scenes", None)
        manifest = write_manifest(tmp_path / f"{name}.yaml", data)
        assert main(["dataset", "validate", str(manifest)]) == 0
        err = capsys.readouterr().err
        expected = f"{tmp_path / 'holed.obj'}: 1 vertices with a NaN or infinite coordinate were dropped"
        assert (expected in err) == warned, err


@pytest.mark.parametrize("name,obj,what", [
    ("collinear", "v 0 0 0\nv 0.05 0 0\nv 0.1 0 0\nv 0.02 0 0\nf 1 2 3\nf 1 3 4\n", "all vertices lie on a line"),
    ("single_quad", "v 0 0 0\nv 0.05 0 0\nv 0.05 0.03 0\nv 0 0.03 0\nf 1 2 3 4\n", "all vertices lie on a plane"),
])
def test_flat_mesh_refused_naming_the_field(tmp_path, capsys, name, obj, what):
    (tmp_path / f"{name}.obj").write_text(obj)
    data = smoke_data()
    data["objects"] = [data["objects"][0], {"id": 5, "mesh": {"file": f"{name}.obj", "unit": "m"}, "shader": "glass/clear"}]
    manifest = write_manifest(tmp_path / "m.yaml", data)
    out = tmp_path / "out"
    assert main(["dataset", "build", str(manifest), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert str(manifest) in err[0] and "objects[1].mesh:" in err[0] and what in err[0], err
    assert not out.exists()
    assert main(["dataset", "validate", str(manifest)]) == 2
    assert "objects[1].mesh:" in capsys.readouterr().err
