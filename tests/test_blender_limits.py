"""The manifest's bounds on Blender settings are Blender's own hard ranges, and a job refuses a clamp.

Blender clips an out-of-range property without a word (a 3 x 3 capture came out as 4 x 4 PNGs
beside a transforms.json saying 3 x 3; a 176° fov rendered at 173.6°), so both the schema and
the job check. The ranges are read from the installed bpy in a subprocess, not restated.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from conftest import REPO, smoke_data, write_manifest
from nerfpose.spec import blender_limits as bl
from nerfpose.spec.manifest import ManifestError, load_manifest

READ_RANGES = r"""
import json, bpy
from blender_jobs._bpy_scene import set_exact
s = bpy.context.scene
c, r, cam = s.cycles, s.render, bpy.data.cameras.new("probe")
def rng(owner, name):
    p = owner.bl_rna.properties[name]
    return [p.hard_min, p.hard_max]
out = {name: rng(c, name) for name in ("samples", "adaptive_min_samples", "adaptive_threshold", "filter_width",
                                       "sample_clamp_direct", "sample_clamp_indirect", "tile_size", "max_bounces",
                                       "diffuse_bounces", "glossy_bounces", "transmission_bounces",
                                       "transparent_max_bounces", "volume_bounces")}
out.update({name: rng(r, name) for name in ("resolution_x", "resolution_y", "threads")})
out["lens"] = rng(cam, "lens")
out["fps"] = rng(r, "fps")
out["frame_end"] = rng(s, "frame_end")
bpy.ops.mesh.primitive_cube_add()
bpy.ops.rigidbody.world_add()
bpy.ops.rigidbody.object_add()
out["mass"] = rng(bpy.context.object.rigid_body, "mass")
world = s.rigidbody_world
out.update({name: rng(world, name) for name in ("substeps_per_frame", "solver_iterations")})
out["cache_frame_end"] = rng(world.point_cache, "frame_end")
errors = {}
for owner, name, value in ((cam, "lens", 0.5), (c, "samples", 10**9), (r, "resolution_x", 3)):
    try:
        set_exact(owner, name, value, "field")
    except ValueError as exc:
        errors[name] = str(exc)
set_exact(c, "adaptive_threshold", 0.05, "field")  # float32 storage is not a clamp
out["errors"] = errors
print("RANGES" + json.dumps(out))
"""


@pytest.fixture(scope="module")
def blender() -> dict:
    proc = subprocess.run([sys.executable, "-c", READ_RANGES], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    line = next(x for x in proc.stdout.splitlines() if x.startswith("RANGES"))
    return json.loads(line[len("RANGES"):])


def test_bounds_are_blenders_hard_ranges(blender):
    assert blender["samples"][1] == bl.MAX_SAMPLES
    assert blender["adaptive_min_samples"][1] == bl.MAX_ADAPTIVE_MIN_SAMPLES
    assert blender["adaptive_threshold"][1] == pytest.approx(bl.MAX_ADAPTIVE_THRESHOLD)
    assert blender["filter_width"] == pytest.approx([bl.MIN_FILTER_WIDTH_PX, bl.MAX_FILTER_WIDTH_PX])
    assert blender["sample_clamp_direct"][1] == blender["sample_clamp_indirect"][1] == pytest.approx(bl.MAX_CLAMP)
    assert blender["tile_size"] == [bl.MIN_TILE_SIZE_PX, bl.MAX_TILE_SIZE_PX]
    for name in ("max_bounces", "diffuse_bounces", "glossy_bounces", "transmission_bounces",
                 "transparent_max_bounces", "volume_bounces"):
        assert blender[name][1] == bl.MAX_BOUNCES, name
    assert blender["resolution_x"][0] == blender["resolution_y"][0] == bl.MIN_RESOLUTION_PX
    assert blender["threads"][1] == bl.MAX_RENDER_THREADS
    assert blender["fps"][1] == bl.MAX_FPS
    assert blender["frame_end"][1] == blender["cache_frame_end"][1] == bl.MAX_FRAME
    assert blender["mass"][0] == pytest.approx(bl.MIN_MASS_KG)
    assert blender["substeps_per_frame"][1] == bl.MAX_SUBSTEPS
    assert blender["solver_iterations"][1] == bl.MAX_SOLVER_ITERATIONS
    # the jobs' 36 mm sensor: the widest fov a lens at Blender's minimum gives
    widest = 2 * math.degrees(math.atan(18.0 / blender["lens"][0]))
    assert bl.MAX_FOV_DEG < widest


def test_set_exact_refuses_a_clamp(blender):
    errors = blender["errors"]
    assert set(errors) == {"lens", "samples", "resolution_x"}
    assert "field: 1000000000 is outside Blender's range" in errors["samples"]
    assert "would render 16777216" in errors["samples"]
    assert "field: 0.5 is outside Blender's range for Camera.lens (1..3.40282e+38)" in errors["lens"]


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["capture"].update(fov_deg=176), "capture.fov_deg: expected a number <= 170"),
    (lambda d: d["capture"].update(resolution=[3, 3]), "capture.resolution[0]: expected 4..16384 pixels, got 3"),
    (lambda d: d["render"].update(samples=10**9), "render.samples: expected a number <= 16777216"),
    (lambda d: d["render"].update(light_paths={"transmission": 5000}), "render.light_paths.transmission: expected a number <= 1024"),
    (lambda d: d["render"].update(filter_width=0.001), "render.filter_width: expected a number >= 0.01"),
    (lambda d: d["render"].update(tile_size=10**5), "render.tile_size: expected a number <= 8192"),
    (lambda d: d["scenes"][0].update(fov_deg=175), "scenes[0].fov_deg: expected a number <= 170"),
    (lambda d: d["capture"].update(fov_deg=1e-9), "capture.fov_deg: expected at least"),
    (lambda d: d["scenes"][0].update(fov_deg=0.01, resolution=[128, 128]),
     "scenes[0].fov_deg: expected at least 0.0384 degrees over 128 px (0.0003 per pixel"),
    (lambda d: d["scenes"][0].update(resolution=[2, 48]), "scenes[0].resolution[0]: expected 4..8192 pixels, got 2"),
    (lambda d: d["scenes"][0].update(physics={"substeps": 40000}), "scenes[0].physics.substeps: expected a number <= 32767"),
    (lambda d: d["scenes"][0].update(physics={"max_time_s": 1e5}),
     "scenes[0].physics.max_time_s: expected at most 1,048,573 frames at 24 fps (43,691 s), got 100000.0"),
])
def test_manifest_refuses_what_blender_would_clamp(tmp_path, edit, message):
    data = smoke_data()
    edit(data)
    with pytest.raises(ManifestError, match=None) as info:
        load_manifest(write_manifest(tmp_path / "m.yaml", data))
    assert message in str(info.value)


def test_a_body_under_a_gram_records_the_mass_blender_simulates():
    from nerfpose.assets.procedural import make_procedural
    from nerfpose.farm.plan_scenes import _mass_kg

    nut = make_procedural("hex_nut")
    grams = _mass_kg(nut, 2500.0) * 1000
    assert grams > 1  # the default nut: its own mass
    assert _mass_kg(nut, 2500.0 / grams / 4) == bl.MIN_MASS_KG  # a quarter gram of it simulates as 1 g
