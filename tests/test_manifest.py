"""Manifest validation: bad manifests fail fast with one line naming the field, exit 2, no output."""

from __future__ import annotations

import copy
import subprocess
import sys

import pytest
import yaml

from conftest import REPO, smoke_data
from nerfpose.cli import main
from nerfpose.spec.manifest import load_manifest


def _set(data: dict, path: str, value) -> dict:
    data = copy.deepcopy(data)
    keys = path.split(".")
    node = data
    for k in keys[:-1]:
        node = node[int(k)] if isinstance(node, list) else node.setdefault(k, {})
    if isinstance(node, list):
        node[int(keys[-1])] = value
    elif value is _DELETE:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value
    return data


_DELETE = object()

# (case id, edit to smoke.yaml, text the error must contain: the field path and the expectation)
BAD = [
    ("unknown_top_key", lambda d: _set(d, "colour", "red"), "colour: unknown key"),
    ("unknown_nested_key", lambda d: _set(d, "capture.spheres.radi", [1, 2, 3]), "capture.spheres.radi: unknown key"),
    ("wrong_type", lambda d: _set(d, "capture.resolution", "big"), "capture.resolution: expected a list of 2 values"),
    ("missing_mesh_file", lambda d: _set(d, "objects.0.mesh", {"file": "nope/missing.obj", "unit": "mm"}), "objects[0].mesh.file: mesh file not found"),
    ("unknown_shader", lambda d: _set(d, "objects.0.shader", "glass/unobtainium"), "objects[0].shader: unknown shader preset 'glass/unobtainium'"),
    ("negative_radius", lambda d: _set(d, "capture.spheres.radii", [-1.0, 2.0, 3.0]), "capture.spheres.radii[0]: expected a number > 0"),
    ("missing_required", lambda d: _set(d, "objects.1.shader", _DELETE), "objects[1].shader: missing required key"),
    ("duplicate_id", lambda d: _set(d, "objects.1.id", 1), "objects[1].id: duplicate object id 1"),
    ("unknown_procedural", lambda d: _set(d, "objects.0.mesh", {"procedural": "teapot"}), "objects[0].mesh.procedural: unknown procedural mesh 'teapot'"),
    ("bad_version", lambda d: _set(d, "version", 9), "version: expected 1"),
    ("bad_device", lambda d: _set(d, "render.device", "tpu"), "render.device: expected one of"),
    ("zero_samples", lambda d: _set(d, "render.samples", 0), "render.samples: expected a number >= 1"),
    ("no_training_views", lambda d: _set(d, "capture.splits", {"val": 0.5, "test": 0.5}), "capture.splits: val + test leave no training view"),
    ("radii_not_increasing", lambda d: _set(d, "capture.spheres.radii", [3.0, 2.0, 1.5]), "capture.spheres.radii: expected distinct radii in increasing order"),
    ("camera_inside_object", lambda d: _set(d, "capture.spheres.radii", [0.4, 2.0, 2.6]), "capture.spheres.radii[0]: expected > 0.5 diameters"),
    ("procedural_and_file", lambda d: _set(d, "objects.0.mesh", {"procedural": "beaker", "file": "x.obj"}), "objects[0].mesh: expected exactly one of"),
    ("bad_procedural_param", lambda d: _set(d, "objects.0.mesh", {"procedural": "beaker", "params": {"radius": -0.01}}), "objects[0].mesh: "),
    ("missing_texture_folder", lambda d: _set(d, "capture.room.textures", "no/such/folder"), "capture.room.textures: expected 'procedural' or an existing folder"),
    ("bad_unit", lambda d: _set(d, "objects.0.mesh", {"file": "m.obj", "unit": "furlong"}), "objects[0].mesh.unit: expected one of"),
    ("fov_out_of_range", lambda d: _set(d, "capture.fov_deg", 200), "capture.fov_deg: expected a number <= 170"),
    ("name_is_a_path", lambda d: _set(d, "name", "../../elsewhere"), "name: expected letters, digits, '.', '-' or '_'"),
    ("seed_not_int", lambda d: _set(d, "seed", 1.5), "seed: expected an integer"),
    ("no_objects", lambda d: _set(d, "objects", []), "objects: expected at least 1 entries"),
    # YAML's .inf and .nan pass a bare "is a number" check and fail only inside Blender
    ("infinite_number", lambda d: _set(d, "capture.room.half_size", float("inf")), "capture.room.half_size: expected a finite number, got inf"),
    ("integer_beyond_float", lambda d: _set(d, "capture.fov_deg", 10**400), "capture.fov_deg: expected a finite number, got an integer of 401 digits"),
    ("nan_number", lambda d: _set(d, "capture.lights.intensity", float("nan")), "capture.lights.intensity: expected a finite number, got nan"),
    # counts that would take the planner's time or memory before anything is refused
    ("huge_elevation_count", lambda d: _set(d, "capture.spheres.elevations_deg", {"min": -30, "max": 60, "count": 10**12}),
     "capture.spheres.elevations_deg.count: expected a number <= 10000"),
    ("too_many_capture_views", lambda d: _set(_set(d, "capture.spheres.elevations_deg", {"min": -30, "max": 60, "count": 500}),
                                              "capture.spheres.azimuths", 1000),
     "capture.spheres: expected at most 1,000,000 views per object (radii x elevations x azimuths), got 1,500,000"),
    ("huge_scene_count", lambda d: _set(d, "scenes.0.count", 10**12), "scenes[0].count: expected a number <= 100000"),
    ("huge_views_per_scene", lambda d: _set(d, "scenes.1.views_per_scene", 10**12), "scenes[1].views_per_scene: expected a number <= 10000"),
]


@pytest.mark.parametrize("case,edit,expected", BAD, ids=[b[0] for b in BAD])
def test_bad_manifest_fails_fast(tmp_path, capsys, case, edit, expected):
    manifest = tmp_path / f"{case}.yaml"
    manifest.write_text(yaml.safe_dump(edit(smoke_data()), sort_keys=False))
    out = tmp_path / "out"
    assert main(["dataset", "build", str(manifest), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert str(manifest) in err and expected in err, err
    assert not out.exists()


def test_invalid_yaml_and_missing_manifest(tmp_path, capsys):
    bad = tmp_path / "broken.yaml"
    bad.write_text("objects: [unclosed\n")
    assert main(["dataset", "build", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "not valid YAML at line" in capsys.readouterr().err
    assert main(["dataset", "build", str(tmp_path / "absent.yaml"), "--out", str(tmp_path / "o")]) == 2
    assert "cannot read manifest" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_duplicate_key_and_non_utf8_manifest(tmp_path, capsys):
    """PyYAML keeps the last of two equal keys silently; a manifest saying `seed` twice would build
    another dataset than its reader sees. Keys written beside a merge (`<<: *anchor`) still
    override the merged ones, as the shipped manifests' test sections do."""
    text = (REPO / "manifests" / "smoke.yaml").read_text()
    assert "<<: *train_pbr" in text  # the merge form stays valid: the shipped manifest validates
    lines = text.splitlines()
    at = next(i for i, line in enumerate(lines) if line.startswith("seed:"))
    dup = tmp_path / "dup.yaml"
    dup.write_text("\n".join(lines[:at + 1] + ["seed: 5"] + lines[at + 1:]) + "\n")
    assert main(["dataset", "build", str(dup), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: {dup}: line {at + 2}: duplicate key 'seed' (first at line {at + 1})", err
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\xff\xfe\x00seed: 1\n")
    assert main(["dataset", "build", str(binary), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: {binary}: not UTF-8 text (byte 0xff at offset 0)", err
    assert not (tmp_path / "o").exists()


def test_unreadable_texture_image_is_caught_before_rendering(tmp_path, capsys):
    """Blender renders a texture it cannot load as solid magenta and the job still succeeds, so a
    broken file in a texture folder made a whole capture magenta; it is refused up front."""
    from PIL import Image

    folder = tmp_path / "textures"
    folder.mkdir()
    Image.new("RGB", (8, 8), (90, 120, 30)).save(folder / "good.png")
    (folder / "broken.png").write_bytes(b"not an image at all")
    data = smoke_data(capture={"room": {"textures": "textures"}})
    manifest = tmp_path / "m.yaml"
    manifest.write_text(yaml.safe_dump(data, sort_keys=False))
    assert main(["dataset", "build", str(manifest), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert f"capture.room.textures: {folder / 'broken.png'}: not a readable image" in err, err
    assert not (tmp_path / "out").exists()
    (folder / "broken.png").unlink()
    assert main(["dataset", "validate", str(manifest)]) == 0  # the good image alone is a valid folder
    Image.new("RGB", (64, 64), (200, 10, 10)).save(folder / "whole.jpg", quality=90)
    (folder / "cut.jpg").write_bytes((folder / "whole.jpg").read_bytes()[:300])  # a download cut short
    capsys.readouterr()
    assert main(["dataset", "validate", str(manifest)]) == 2
    assert f"{folder / 'cut.jpg'}: not a readable image" in capsys.readouterr().err
    (folder / "cut.jpg").unlink()
    assert main(["dataset", "validate", str(manifest)]) == 0  # the whole JPEG passes


def test_unparsable_mesh_file_is_caught_before_rendering(tmp_path, capsys):
    (tmp_path / "garbage.obj").write_text("this is not an obj file\n\x00\x01")
    data = _set(smoke_data(), "objects.0.mesh", {"file": "garbage.obj", "unit": "mm"})
    manifest = tmp_path / "m.yaml"
    manifest.write_text(yaml.safe_dump(data))
    assert main(["dataset", "build", str(manifest), "--out", str(tmp_path / "o")]) == 2
    assert "objects[0].mesh" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_cli_exit_code_in_a_real_process(tmp_path):
    manifest = tmp_path / "bad.yaml"
    manifest.write_text(yaml.safe_dump(_set(smoke_data(), "render.samples", -3)))
    proc = subprocess.run([sys.executable, "-m", "nerfpose.cli", "dataset", "build", str(manifest), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 2 and "render.samples" in proc.stderr and not (tmp_path / "o").exists()


def test_shipped_manifests_validate():
    for name in ("default.yaml", "smoke.yaml"):
        m = load_manifest(REPO / "manifests" / name)
        assert len(m.objects) >= 2
    default = load_manifest(REPO / "manifests" / "default.yaml")
    families = [o.shader.split("/")[0] for o in default.objects]
    assert families.count("glass") >= 2 and families.count("metal") >= 2
    smoke = load_manifest(REPO / "manifests" / "smoke.yaml")
    assert max(smoke.capture.resolution) <= 32 and smoke.render.samples <= 4


def test_elevation_range_form(tmp_path):
    data = _set(smoke_data(), "capture.spheres.elevations_deg", {"min": -30, "max": 60, "count": 4})
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(data))
    m = load_manifest(tmp_path / "m.yaml")
    assert m.capture.spheres.elevation_list() == [-30.0, 0.0, 30.0, 60.0]


def test_a_manifest_that_renders_nothing_is_warned_about(tmp_path):
    from nerfpose.farm.build import prepare

    data = smoke_data(scenes=None)
    for obj in data["objects"]:
        obj["capture"] = False
    manifest = tmp_path / "nothing.yaml"
    manifest.write_text(yaml.safe_dump(data, sort_keys=False))
    prep = prepare(manifest)
    assert prep.jobs == [] and any(w.startswith("nothing to render") for w in prep.warnings)
    assert not any(w.startswith("nothing to render") for w in prepare(REPO / "manifests" / "smoke.yaml").warnings)
