"""Physics-dropped BOP scenes, end to end: real bpy, real Bullet physics, real Cycles renders.

The scene builds here skip the NeRF captures (models, camera.json, then the scene jobs through
the farm runner), so they stay small; ``test_smoke_build_has_bop_scenes`` checks the full
``manifests/smoke.yaml`` build. Everything is read back with independent readers (json, PIL,
trimesh); poses are checked against an independent trimesh ray cast in BOP's own pixel
convention (pixel centres at integers).
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml
from PIL import Image
from scipy.spatial.distance import pdist

from conftest import iou, smoke_data, write_manifest
from nerfpose.farm.build import write_models
from nerfpose.farm.run import run_job
from nerfpose.formats import bop
from nerfpose.spec.manifest import ManifestError, load_manifest
from nerfpose.farm.plan import plan
from nerfpose.farm.plan_scenes import draw_scene_objects, plan_scene_jobs, scene_spec_hashes
from nerfpose.spec.resolve import load_object_asset
from nerfpose.spec.seeding import derive_seed

GLASS, METAL = {1, 2}, {3, 4}
SCENES = {
    "count": 2, "scenes_per_job": 2, "objects_per_scene": [3, 4], "views_per_scene": 4,
    "resolution": [64, 64], "fov_deg": 50,
    "camera": {"radius_m": [0.3, 0.45], "elevation_deg": [15, 55], "inplane_deg": 15, "min_distance_m": 0.1},
    "physics": {"spawn_radius_m": 0.05},  # a tight drop: objects land on each other and occlude
}
OBJECTS = [
    {"id": 1, "mesh": {"procedural": "beaker"}, "shader": "glass/clear"},
    {"id": 2, "mesh": {"procedural": "jar"}, "shader": "glass/tinted"},
    {"id": 3, "mesh": {"procedural": "bracket"}, "shader": "metal/brushed_aluminium"},
    {"id": 4, "mesh": {"procedural": "bowl"}, "shader": "metal/copper"},
]


def scenes_manifest(tmp: Path, seed: int = 0, **scene_overrides) -> Path:
    data = smoke_data(seed=seed, objects=copy.deepcopy(OBJECTS))
    data["scenes"] = {**copy.deepcopy(SCENES), **scene_overrides}
    return write_manifest(tmp / f"scenes_{seed}.yaml", data)


def build_scenes(manifest_path: Path, out: Path) -> Path:
    """Models, camera.json and the scene jobs of a manifest (no captures), through the runner."""
    m = load_manifest(manifest_path)
    assets = {o.id: load_object_asset(m, o) for o in m.objects}
    out.mkdir(parents=True, exist_ok=True)
    write_models(m, assets, out)
    bop.write_camera_json(out, np.array(plan_scene_jobs(m, assets)[0].spec["camera"]["K"]), *m.scenes.resolution)
    for job in plan_scene_jobs(m, assets):
        res = run_job(out, job, retries=0)
        assert res.status == "done", res.reason
    return out


@pytest.fixture(scope="module")
def scenes_out(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("scenes")
    return build_scenes(scenes_manifest(tmp), tmp / "out")


# ---------------------------------------------------------------------------------------
# Independent readers and geometry
# ---------------------------------------------------------------------------------------


def jload(path: Path):
    return json.loads(Path(path).read_text())


def png_mask(path: Path) -> np.ndarray:
    return np.asarray(Image.open(path)) > 127


def model_m(root: Path, obj_id: int) -> trimesh.Trimesh:
    mesh = trimesh.load(root / "models" / f"obj_{obj_id:06d}.ply", process=False, force="mesh")
    return trimesh.Trimesh(np.asarray(mesh.vertices) / 1000.0, mesh.faces, process=False)


def pose(R9, t3_mm) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.array(R9, dtype=np.float64).reshape(3, 3)
    T[:3, 3] = np.array(t3_mm, dtype=np.float64) / 1000.0
    return T


def scene_dirs(root: Path) -> list[Path]:
    return sorted(p for p in (root / "train_pbr").iterdir() if p.is_dir())


def bop_raycast(mesh_cam: trimesh.Trimesh, Kb: np.ndarray, w: int, h: int, pixels: np.ndarray | None = None):
    """Ray cast in BOP's convention: the ray of pixel (u, v) passes through (u - cx) / fx (centres
    at integers). Returns (hit mask, planar depth in metres) of the mesh given in the camera frame,
    for every pixel or only those where ``pixels`` is set."""
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    d = np.stack([(u - Kb[0, 2]) / Kb[0, 0], (v - Kb[1, 2]) / Kb[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    which = np.flatnonzero(pixels.reshape(-1)) if pixels is not None else np.arange(w * h)
    locs, ray_idx, _ = mesh_cam.ray.intersects_location(np.zeros((len(which), 3)), d[which], multiple_hits=False)
    hit = np.zeros(w * h, bool)
    depth = np.full(w * h, np.inf)
    hit[which[ray_idx]] = True
    if len(ray_idx):
        depth[which[ray_idx]] = np.asarray(locs).reshape(-1, 3)[:, 2]
    return hit.reshape(h, w), depth.reshape(h, w)


def in_camera(mesh: trimesh.Trimesh, T_cam_obj: np.ndarray) -> trimesh.Trimesh:
    return trimesh.Trimesh(mesh.vertices @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3], mesh.faces, process=False)


def np_bbox(mask: np.ndarray) -> list[int]:
    ys, xs = np.nonzero(mask)
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min()), int(ys.max() - ys.min())] if len(xs) else [-1] * 4


def views_of(root: Path):
    """(scene dir, im_id, camera entry, gt list, gt_info list, K_bop) for every image."""
    for sdir in scene_dirs(root):
        gt, cam, info = jload(sdir / "scene_gt.json"), jload(sdir / "scene_camera.json"), jload(sdir / "scene_gt_info.json")
        for im in sorted(cam, key=int):
            yield sdir, int(im), cam[im], gt[im], info[im], np.array(cam[im]["cam_K"]).reshape(3, 3)


# ---------------------------------------------------------------------------------------
# Layout, reader, cameras
# ---------------------------------------------------------------------------------------


def test_layout_and_our_reader(scenes_out):
    cam = jload(scenes_out / "camera.json")
    assert cam["width"] == 64 and cam["cx"] == 31.5 and cam["depth_scale"] == 0.1
    assert [p.name for p in scene_dirs(scenes_out)] == ["000000", "000001"]
    for sdir in scene_dirs(scenes_out):
        gt = jload(sdir / "scene_gt.json")
        assert sorted(gt, key=int) == ["0", "1", "2", "3"]
        for im, gts in gt.items():
            i = int(im)
            with Image.open(sdir / "rgb" / f"{i:06d}.jpg") as im:  # train_pbr colour is JPEG, as in BOP
                assert im.size == (64, 64) and im.format == "JPEG"
            assert Image.open(sdir / "depth" / f"{i:06d}.png").mode.startswith("I")  # 16 bit
            for k in range(len(gts)):
                for sub in ("mask", "mask_visib"):
                    assert Image.open(sdir / sub / f"{i:06d}_{k:06d}.png").mode == "L"
        assert (sdir / "overlay.png").is_file() and (sdir / "nerfpose_scene.json").is_file()
        assert not (sdir / "timings.json").exists()  # timings go to logs/, not into the dataset
        assert not [p for p in sdir.iterdir() if p.name.startswith("_geometry")]
    # our reader: metres and OpenCV poses, consistent with the raw files
    split = bop.read_split(str(scenes_out))
    raw = jload(scene_dirs(scenes_out)[0] / "scene_gt.json")
    g = split[0].gt[0][0]
    np.testing.assert_allclose(g.t * 1000.0, raw["0"][0]["cam_t_m2c"], atol=1e-9)
    np.testing.assert_allclose(g.R.reshape(-1), raw["0"][0]["cam_R_m2c"])
    depth = bop.read_depth(scenes_out, "train_pbr", 0, 0)
    raw_depth = np.asarray(Image.open(scene_dirs(scenes_out)[0] / "depth" / "000000.png"), dtype=np.float64)
    np.testing.assert_allclose(depth, raw_depth * 0.1 / 1000.0)


def test_same_material_as_the_capture_and_subset_from_the_planner(scenes_out, tmp_path):
    m = load_manifest(scenes_manifest(tmp_path))
    caps = {j.spec["object"]["id"]: j.spec["material"] for j in plan(m) if j.kind == "nerf_capture"}
    for sdir in scene_dirs(scenes_out):
        rec = jload(sdir / "nerfpose_scene.json")
        planned = [o.id for o in draw_scene_objects(m, rec["scene_id"])]
        kept = [o["obj_id"] for o in rec["objects"]] + [d["obj_id"] for d in rec["dropped"]]
        assert sorted(kept) == planned
        for o in rec["objects"]:
            assert o["material"] == caps[o["obj_id"]]  # drawn once per object, same everywhere


def test_cameras_on_the_shell_and_see_something(scenes_out):
    for sdir in scene_dirs(scenes_out):
        rec = jload(sdir / "nerfpose_scene.json")
        gt, cam, info = jload(sdir / "scene_gt.json"), jload(sdir / "scene_camera.json"), jload(sdir / "scene_gt_info.json")
        T_world_obj = [np.array(o["T_world_obj"]) for o in rec["objects"]]
        verts = [model_m(scenes_out, o["obj_id"]).vertices @ T[:3, :3].T + T[:3, 3] for o, T in zip(rec["objects"], T_world_obj)]
        poi = np.mean([0.5 * (v.min(0) + v.max(0)) for v in verts], axis=0)
        for im in cam:
            T_world_cam = np.linalg.inv(pose(cam[im]["cam_R_w2c"], cam[im]["cam_t_w2c"]))
            eye = T_world_cam[:3, 3]
            r = np.linalg.norm(eye - poi)
            el = np.degrees(np.arcsin((eye - poi)[2] / r))
            assert 0.3 - 1e-6 <= r <= 0.45 + 1e-6 and 15 - 1e-6 <= el <= 55 + 1e-6
            assert min(np.linalg.norm(v - eye, axis=1).min() for v in verts) >= 0.1
            # aimed at the point of interest: it projects near the image centre
            p = np.linalg.inv(T_world_cam) @ np.append(poi, 1.0)
            assert p[2] > 0 and abs(p[0] / p[2]) < 1e-6 and abs(p[1] / p[2]) < 1e-6
            assert max(i["px_count_visib"] for i in info[im]) > 0  # some object is visible


# ---------------------------------------------------------------------------------------
# Acceptance: resting objects
# ---------------------------------------------------------------------------------------


def check_resting(root: Path, sdir: Path) -> dict:
    """Acceptance checks of one scene's kept objects; returns what was measured (mm)."""
    rec = jload(sdir / "nerfpose_scene.json")
    gt, cam = jload(sdir / "scene_gt.json"), jload(sdir / "scene_camera.json")
    assert rec["floor"]["tilt_deg"] == 0 and rec["physics"]["settle_window_s"] == 0.5
    meshes, hulls, names, measured = [], [], [], {"moved": [], "floor": [], "leaning": []}
    for k, o in enumerate(rec["objects"]):
        # the pose in the BOP files, back in the world frame, is the same in every view
        Ts = [np.linalg.inv(pose(cam[im]["cam_R_w2c"], cam[im]["cam_t_w2c"])) @ pose(gt[im][k]["cam_R_m2c"], gt[im][k]["cam_t_m2c"])
              for im in cam]
        for T in Ts:
            np.testing.assert_allclose(T, Ts[0], atol=1e-6)
        np.testing.assert_allclose(Ts[0], np.array(o["T_world_obj"]), atol=1e-6)
        mesh = model_m(root, o["obj_id"])
        # motion over the last 0.5 s of the simulation, every vertex, absolute
        T0 = np.array(o["T_world_obj_window_start"])
        moved = np.linalg.norm((mesh.vertices @ Ts[0][:3, :3].T + Ts[0][:3, 3]) - (mesh.vertices @ T0[:3, :3].T + T0[:3, 3]), axis=1)
        assert moved.max() < 1e-3, f"{sdir.name} {o['name']}: moved {moved.max() * 1000:.3f} mm in the last 0.5 s"
        measured["moved"].append(moved.max() * 1000)
        world = mesh.copy()
        world.apply_transform(Ts[0])
        meshes.append(world)
        hulls.append(world.convex_hull)
        names.append(o["name"])
    for k, mesh in enumerate(meshes):
        z = mesh.vertices[:, 2].min()
        assert z > -2e-3, f"{names[k]} sinks {-z * 1000:.2f} mm into the floor"
        if z <= 2e-3:
            measured["floor"].append(z * 1000)
            continue
        # not on the floor: it must lean on another object. The collision shapes are
        # convex hulls, so contact is measured against the others' hulls.
        gaps = [np.abs(trimesh.proximity.signed_distance(hulls[j], mesh.vertices)).min()
                for j in range(len(meshes)) if j != k]
        assert gaps and min(gaps) <= 2e-3, f"{names[k]}: lowest vertex {z * 1000:.1f} mm up and {min(gaps) * 1000:.1f} mm from others"
        measured["leaning"].append(min(gaps) * 1000)
    return measured


def check_no_interpenetration(root: Path, sdir: Path, rng: np.random.Generator) -> int:
    """No kept object reaches more than 2 mm into another (vertices and surface samples); returns pairs checked."""
    rec = jload(sdir / "nerfpose_scene.json")
    meshes, pairs = [], 0
    for o in rec["objects"]:
        m = model_m(root, o["obj_id"])
        m.apply_transform(np.array(o["T_world_obj"]))
        pts = np.vstack([m.vertices, trimesh.sample.sample_surface_even(m, 3000, seed=int(rng.integers(1 << 31)))[0]])
        meshes.append((m, pts))
    for a, (ma, pa) in enumerate(meshes):
        for b, (mb, pb) in enumerate(meshes):
            if a == b:
                continue
            near = pa[np.linalg.norm(pa - mb.bounding_sphere.primitive.center, axis=1) <= mb.bounding_sphere.primitive.radius]
            inside = near[mb.contains(near)] if len(near) else near
            if len(inside):  # how deep: distance from the points inside to mb's surface
                depth = trimesh.proximity.closest_point(mb, inside)[1].max()
                assert depth <= 2e-3, f"{sdir.name}: object {a} is {depth * 1000:.2f} mm inside object {b}"
            pairs += 1
    return pairs


def test_objects_rest_on_the_floor_or_each_other(scenes_out):
    for sdir in scene_dirs(scenes_out):
        check_resting(scenes_out, sdir)


def test_no_interpenetration(scenes_out):
    rng = np.random.default_rng(0)
    assert sum(check_no_interpenetration(scenes_out, sdir, rng) for sdir in scene_dirs(scenes_out)) >= 12


def test_stacked_objects_rest_on_each_other(tmp_path):
    """A cube dropped straight onto a tile stays on it: resting on another object, not the floor."""
    trimesh.creation.box((0.12, 0.12, 0.02)).export(tmp_path / "tile.ply")
    trimesh.creation.box((0.03, 0.03, 0.03)).export(tmp_path / "cube.ply")
    data = smoke_data(objects=[{"id": 1, "mesh": {"file": "tile.ply", "unit": "m"}, "shader": "metal/brushed_aluminium"},
                               {"id": 2, "mesh": {"file": "cube.ply", "unit": "m"}, "shader": "glass/clear"}])
    data["scenes"] = {"count": 1, "objects_per_scene": [2, 2], "views_per_scene": 1, "resolution": [32, 32],
                      "camera": {"radius_m": [0.3, 0.4]},
                      "physics": {"spawn_radius_m": 0.0, "drop_height_m": [0.0, 0.005], "orientation": "upright"}}
    out = build_scenes(write_manifest(tmp_path / "stack.yaml", data), tmp_path / "out")
    sdir = out / "train_pbr" / "000000"
    measured = check_resting(out, sdir)
    assert len(measured["floor"]) == 1 and len(measured["leaning"]) == 1  # the tile on the floor, the cube on the tile
    assert check_no_interpenetration(out, sdir, np.random.default_rng(0)) == 2


# ---------------------------------------------------------------------------------------
# Acceptance: poses match pixels, glass does not hide, depth, gt_info
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("family", ["glass", "metal"])
def test_projected_model_matches_mask(scenes_out, family):
    ids = GLASS if family == "glass" else METAL
    ious = []
    for sdir, im, cam, gts, infos, Kb in views_of(scenes_out):
        for k, g in enumerate(gts):
            if g["obj_id"] not in ids:
                continue
            mesh = in_camera(model_m(scenes_out, g["obj_id"]), pose(g["cam_R_m2c"], g["cam_t_m2c"]))
            hit, _ = bop_raycast(mesh, Kb, 64, 64)
            mask = png_mask(sdir / "mask" / f"{im:06d}_{k:06d}.png")
            if max(mask.sum(), hit.sum()) >= 30:  # IoU of a few pixels says little
                ious.append(iou(mask, hit))
    assert len(ious) >= 4, f"too few {family} silhouettes to test"
    assert min(ious) >= 0.97, f"{family}: IoU min {min(ious):.4f} over {len(ious)} silhouettes"


def test_glass_does_not_hide_what_is_behind_it(scenes_out):
    cases = 0
    for sdir, im, cam, gts, infos, Kb in views_of(scenes_out):
        visib = [png_mask(sdir / "mask_visib" / f"{im:06d}_{k:06d}.png") for k in range(len(gts))]
        full = [png_mask(sdir / "mask" / f"{im:06d}_{k:06d}.png") for k in range(len(gts))]
        for g, gg in enumerate(gts):
            for o, go in enumerate(gts):
                if gg["obj_id"] not in GLASS or go["obj_id"] not in METAL:
                    continue
                behind = visib[g] & full[o]  # glass is the front surface, the metal object is there too
                if behind.sum() < 3:
                    continue
                cases += 1
                hit, _ = bop_raycast(in_camera(model_m(scenes_out, go["obj_id"]), pose(go["cam_R_m2c"], go["cam_t_m2c"])), Kb, 64, 64)
                assert iou(full[o], hit) >= 0.97  # the full silhouette, the part seen through glass included
                assert not (visib[o] & behind).any()  # and it is not counted visible there
    assert cases >= 1, "no view with an opaque object behind a glass one"


def test_masks_partition_and_gt_info(scenes_out):
    for sdir, im, cam, gts, infos, Kb in views_of(scenes_out):
        visib = np.stack([png_mask(sdir / "mask_visib" / f"{im:06d}_{k:06d}.png") for k in range(len(gts))])
        full = np.stack([png_mask(sdir / "mask" / f"{im:06d}_{k:06d}.png") for k in range(len(gts))])
        depth = np.asarray(Image.open(sdir / "depth" / f"{im:06d}.png"))
        assert visib.sum(axis=0).max() <= 1  # mask_visib images of one view never overlap
        assert (visib <= full).all()
        for k, info in enumerate(infos):
            assert info["px_count_visib"] == visib[k].sum()
            assert info["px_count_all"] >= full[k].sum()  # also counts the part outside the image
            assert info["visib_fract"] == (info["px_count_visib"] / info["px_count_all"] if info["px_count_all"] else 0.0)
            assert info["px_count_valid"] == (full[k] & (depth > 0)).sum()
            assert info["bbox_visib"] == np_bbox(visib[k])
            if info["px_count_visib"] == 0:
                assert info["bbox_obj"] == [-1, -1, -1, -1]
            elif info["px_count_all"] == full[k].sum():  # not truncated: the box of the mask
                assert info["bbox_obj"] == np_bbox(full[k])
            else:  # truncated: the mask's box lies inside the whole silhouette's box
                x, y, w, h = info["bbox_obj"]
                mx, my, mw, mh = np_bbox(full[k])
                assert x <= mx and y <= my and mx + mw <= x + w and my + mh <= y + h


def test_depth_matches_geometry(scenes_out):
    checked = 0
    for sdir, im, cam, gts, infos, Kb in views_of(scenes_out):
        scene = trimesh.util.concatenate([in_camera(model_m(scenes_out, g["obj_id"]), pose(g["cam_R_m2c"], g["cam_t_m2c"])) for g in gts])
        depth_mm = np.asarray(Image.open(sdir / "depth" / f"{im:06d}.png"), dtype=np.float64) * cam["depth_scale"]
        objects = np.zeros((64, 64), bool)
        for k in range(len(gts)):
            objects |= png_mask(sdir / "mask_visib" / f"{im:06d}_{k:06d}.png")
        _, depth_rc = bop_raycast(scene, Kb, 64, 64, pixels=objects)  # the nearest surface of any object
        err = np.abs(depth_mm[objects] - depth_rc[objects] * 1000.0)
        assert (err <= np.maximum(1.0, 0.005 * depth_rc[objects] * 1000.0)).all(), f"max error {err.max():.3f} mm"
        checked += objects.sum()
    assert checked > 500


@pytest.mark.parametrize("radius_m,fov_deg,scale", [([8, 9], 2.0, 0.2), ([55, 60], 0.25, 1.0), ([1375, 1500], 0.01, 50.0)])
def test_far_camera_keeps_its_depth_with_a_coarser_scale(tmp_path, radius_m, fov_deg, scale):
    """A camera 8-9 m away is beyond BOP's 0.1 mm x uint16 (6.5535 m): the image gets a coarser
    depth_scale of its own instead of a depth image of zeros, and its depth still matches geometry.
    At 55-60 m the object is also beyond the 50 m that was once a fixed far clip. 0.01 degrees over
    32 px is the narrowest field of view the manifest accepts (blender_limits.MIN_FOV_DEG_PER_PX):
    float32 geometry still matches there, 1.4 km away."""
    data = smoke_data(objects=[{"id": 1, "mesh": {"procedural": "beaker"}, "shader": "metal/copper"}])
    data["scenes"] = {"count": 1, "objects_per_scene": [1, 1], "views_per_scene": 2, "resolution": [32, 32],
                      "fov_deg": fov_deg, "floor": {"size_m": 40}, "camera": {"radius_m": radius_m, "elevation_deg": [40, 60]}}
    out = build_scenes(write_manifest(tmp_path / "far.yaml", data), tmp_path / "out")
    assert jload(out / "camera.json")["depth_scale"] == 0.1  # the dataset's finest scale is unchanged
    for sdir, im, cam, gts, infos, Kb in views_of(out):
        assert cam["depth_scale"] == scale  # 0.2 mm x 65535 = 13.1 m, 1 mm x 65535 = 65.5 m
        raw = np.asarray(Image.open(sdir / "depth" / f"{im:06d}.png"), dtype=np.float64)
        visib = png_mask(sdir / "mask_visib" / f"{im:06d}_000000.png")
        assert visib.sum() > 20 and (raw[visib] > 0).all() and infos[0]["px_count_valid"] == visib.sum()
        mesh = in_camera(model_m(out, 1), pose(gts[0]["cam_R_m2c"], gts[0]["cam_t_m2c"]))
        _, depth_rc = bop_raycast(mesh, Kb, 32, 32, pixels=visib)
        err_mm = np.abs(raw[visib] * cam["depth_scale"] - depth_rc[visib] * 1000.0)
        assert (err_mm <= np.maximum(1.0, 0.005 * depth_rc[visib] * 1000.0)).all(), f"max error {err_mm.max():.3f} mm"
        np.testing.assert_allclose(bop.read_depth(out, "train_pbr", 0, im), raw * scale / 1000.0)  # our reader agrees


# ---------------------------------------------------------------------------------------
# Acceptance: models, determinism, unsettled objects
# ---------------------------------------------------------------------------------------


def test_models_info_matches_the_ply(scenes_out):
    info = jload(scenes_out / "models" / "models_info.json")
    for obj_id in (1, 2, 3, 4):
        mesh = trimesh.load(scenes_out / "models" / f"obj_{obj_id:06d}.ply", process=False, force="mesh")
        assert len(mesh.faces) > 0
        v = np.unique(np.asarray(mesh.vertices), axis=0)
        assert info[str(obj_id)]["diameter"] == pytest.approx(pdist(v).max(), rel=1e-3)
        # millimetres: the same extents as the asset in metres x 1000
        asset = load_object_asset(load_manifest(scenes_out.parent / "scenes_0.yaml"), next(
            o for o in load_manifest(scenes_out.parent / "scenes_0.yaml").objects if o.id == obj_id))
        np.testing.assert_allclose(v.max(0) - v.min(0), (asset.mesh.bounds[1] - asset.mesh.bounds[0]) * 1000, rtol=1e-6)
        e = info[str(obj_id)]
        np.testing.assert_allclose([e["size_x"], e["size_y"], e["size_z"]], v.max(0) - v.min(0), atol=1e-3)
    # revolved glass: a continuous symmetry about its axis; the bracket: a discrete one
    assert info["1"]["symmetries_continuous"][0]["axis"] == [0.0, 0.0, 1.0]
    assert len(info["3"]["symmetries_discrete"]) == 1


def _annotations(root: Path) -> dict[str, bytes]:
    return {f"{s.name}/{n}": (s / n).read_bytes() for s in scene_dirs(root)
            for n in ("scene_gt.json", "scene_camera.json", "scene_gt_info.json", "nerfpose_scene.json")}


def test_same_seed_same_annotations_other_seed_different(scenes_out, tmp_path):
    again = build_scenes(scenes_manifest(tmp_path), tmp_path / "again")
    first, second = _annotations(scenes_out), _annotations(again)
    assert first == second
    # the pixels too: masks and depth (geometry) and the colour images (seeded Cycles)
    for sdir in scene_dirs(scenes_out):
        for sub in ("mask", "mask_visib", "depth", "rgb"):
            for f in sorted((sdir / sub).iterdir()):
                assert f.read_bytes() == (again / "train_pbr" / sdir.name / sub / f.name).read_bytes(), f"{sub}/{f.name}"
    other = build_scenes(scenes_manifest(tmp_path, seed=1), tmp_path / "seed1")
    third = _annotations(other)
    assert all(third[k] != first[k] for k in first if "scene_gt" in k or "scene_camera" in k)


def tilted_manifest(tmp_path: Path, floor_m: float, max_time_s: float, min_objects: int = 1, max_redraws: int = 3) -> Path:
    """A 3 cm sphere and a hex nut dropped on a floor tilted by 15 degrees: the sphere rolls."""
    trimesh.creation.icosphere(subdivisions=3, radius=0.03).export(tmp_path / "sphere.ply")
    data = smoke_data(objects=[
        {"id": 1, "mesh": {"file": "sphere.ply", "unit": "m"}, "shader": "metal/chrome"},
        {"id": 2, "mesh": {"procedural": "hex_nut"}, "shader": "metal/polished_steel"},
    ])
    data["scenes"] = {"count": 1, "objects_per_scene": [2, 2], "views_per_scene": 2, "resolution": [32, 32],
                      "camera": {"radius_m": [0.15, 0.2], "min_distance_m": 0.05},
                      "floor": {"tilt_deg": 15, "size_m": floor_m},
                      "physics": {"min_objects": min_objects, "max_time_s": max_time_s, "max_redraws": max_redraws}}
    return write_manifest(tmp_path / "tilt.yaml", data)


@pytest.mark.parametrize("floor_m,max_time_s,reason,detail", [
    (1.0, 4.0, "left_floor", "left the floor"),  # rolls off the edge
    (30.0, 1.5, "not_settled", "not at rest after 1.5 s"),  # a long ramp: still rolling at the end
], ids=["leaves_floor", "never_settles"])
def test_unsettled_object_is_dropped_and_logged(tmp_path, floor_m, max_time_s, reason, detail):
    """A sphere on a tilted floor is removed and logged, never written with a wrong pose; the nut stays."""
    out = build_scenes(tilted_manifest(tmp_path, floor_m, max_time_s), tmp_path / "out")
    sdir = out / "train_pbr" / "000000"
    rec = jload(sdir / "nerfpose_scene.json")
    assert [o["obj_id"] for o in rec["objects"]] == [2]
    assert [(d["obj_id"], d["reason"]) for d in rec["dropped"]] == [(1, reason)]
    gt = jload(sdir / "scene_gt.json")
    assert all([g["obj_id"] for g in gts] == [2] for gts in gt.values())  # no pose written for the sphere
    log = (out / "logs" / "scenes__train_pbr__group_000000.log").read_text()
    assert f"removed sphere#1: {detail}" in log
    # the nut kept on the slope is at rest on it: its lowest vertex within 2 mm of the tilted plane
    T_floor_world = np.linalg.inv(np.array(rec["floor"]["T_world_floor"]))
    T = T_floor_world @ np.array(rec["objects"][0]["T_world_obj"])
    assert abs((model_m(out, 2).vertices @ T[:3, :3].T + T[:3, 3])[:, 2].min()) <= 2e-3


def test_too_few_objects_left_redraws_then_fails_naming_the_field(tmp_path):
    m = load_manifest(tilted_manifest(tmp_path, 1.0, 4.0, min_objects=2, max_redraws=1))
    out = tmp_path / "out"
    out.mkdir()
    write_models(m, {o.id: load_object_asset(m, o) for o in m.objects}, out)
    (job,) = plan_scene_jobs(m)
    res = run_job(out, job, retries=0)
    assert res.status == "failed" and "exit code 4" in res.reason
    log = (out / "logs" / "scenes__train_pbr__group_000000.log").read_text()
    assert "attempt 0: only 1 object(s) left (scenes.physics.min_objects = 2): redrawing" in log
    assert "attempt 1: removed sphere#1" in log  # a new placement was drawn and dropped
    assert "fewer than scenes.physics.min_objects = 2 objects came to rest in 2 drops" in log
    assert not (out / "train_pbr").exists()  # nothing partial is left in place


# ---------------------------------------------------------------------------------------
# Planner and manifest (no Blender)
# ---------------------------------------------------------------------------------------


def test_planner_groups_seeds_and_per_scene_hashes(tmp_path):
    m = load_manifest(scenes_manifest(tmp_path, count=7, scenes_per_job=3, objects_per_scene=[1, 3]))
    jobs = plan_scene_jobs(m)
    assert [j.job_id for j in jobs] == ["scenes/train_pbr/group_000000", "scenes/train_pbr/group_000001",
                                          "scenes/train_pbr/group_000002"]
    assert jobs[1].outputs == ("train_pbr/000003", "train_pbr/000004", "train_pbr/000005")
    assert jobs[2].outputs == ("train_pbr/000006",) and all(j.kind == "drop_scene" for j in jobs)
    assert [j.spec["seed"] for j in jobs] == [derive_seed(0, j.job_id) for j in jobs]
    assert [j.n_images for j in jobs] == [12, 12, 4]
    # the whole plan: captures first, then the scene groups
    assert [j.kind for j in plan(m)] == ["nerf_capture"] * 4 + ["drop_scene"] * 3
    # changing one object's shader changes exactly the scenes that contain it
    data = yaml.safe_load(scenes_manifest(tmp_path, count=7, scenes_per_job=3, objects_per_scene=[1, 3]).read_text())
    data["objects"][3]["shader"] = "metal/chrome"
    m2 = load_manifest(write_manifest(tmp_path / "changed.yaml", data))
    before = {k: v for j in jobs for k, v in scene_spec_hashes(j).items()}
    after = {k: v for j in plan_scene_jobs(m2) for k, v in scene_spec_hashes(j).items()}
    with4 = {s for s in range(7) if 4 in [o.id for o in draw_scene_objects(m, s)]}
    assert [o.id for s in range(7) for o in draw_scene_objects(m, s)] == [o.id for s in range(7) for o in draw_scene_objects(m2, s)]
    assert {s for s in range(7) if before[s] != after[s]} == with4
    assert 0 < len(with4) < 7
    counts = [len(draw_scene_objects(m, s)) for s in range(7)]
    assert min(counts) >= 1 and max(counts) <= 3 and len(set(counts)) > 1
    # four lights per scene, one per quadrant, within the manifest's (default) ranges
    for spec in (sp for j in jobs for sp in j.spec["scenes"]):
        lights = spec["lights"]
        assert len(lights) == 4
        for q, lt in enumerate(lights):
            x, y, z = lt["location"]
            assert 0.5 <= np.hypot(x, y) <= 1.0 and 0.4 <= z <= 1.0 and 15 <= lt["energy_w"] <= 45
            assert int((np.degrees(np.arctan2(y, x)) % 360) // 90) == q
            assert max(lt["color"]) == pytest.approx(1.0) and min(lt["color"]) >= 0.75 - 1e-6  # saturation <= 0.25
    assert len({json.dumps(sp["lights"]) for j in jobs for sp in j.spec["scenes"]}) == 7  # drawn per scene
    # more objects per scene than the manifest has: capped at all of them
    many = load_manifest(scenes_manifest(tmp_path, objects_per_scene=[5, 9]))
    assert [o.id for o in draw_scene_objects(many, 0)] == [1, 2, 3, 4]


BAD = [
    ("scenes.objects_per_scene", [3, 2], "scenes.objects_per_scene: expected [lo, hi] with lo <= hi"),
    ("scenes.camera", {"radius_m": [0.5, 0.3]}, "scenes.camera.radius_m: expected [lo, hi] with lo <= hi"),
    ("scenes.camera", {"elevation_deg": [10, 95]}, "scenes.camera.elevation_deg[1]: expected a number <= 89"),
    ("scenes.camera", {"radius": [0.3, 0.5]}, "scenes.camera.radius: unknown key"),
    ("scenes.floor", {"textures": "no/such/folder"}, "scenes.floor.textures: expected 'procedural' or an existing folder"),
    ("scenes.physics", {"settle_window_s": 9.0}, "scenes.physics.settle_window_s: expected less than max_time_s"),
    ("scenes.physics", {"friction": -1}, "scenes.physics.friction: expected a number >= 0"),
    ("scenes.physics", {"min_objects": 4}, "scenes.physics.min_objects: expected at most objects_per_scene min (3)"),
    ("scenes.views_per_scene", 0, "scenes.views_per_scene: expected a number >= 1"),
    ("scenes.resolution", [64], "scenes.resolution: expected a list of 2 values"),
]


@pytest.mark.parametrize("key,value,message", BAD, ids=[b[2].split(":")[0] + "-" + str(i) for i, b in enumerate(BAD)])
def test_bad_scenes_section_fails_naming_the_field(tmp_path, key, value, message):
    data = yaml.safe_load(scenes_manifest(tmp_path).read_text())
    data["scenes"][key.split(".")[1]] = value
    with pytest.raises(ManifestError) as exc:
        load_manifest(write_manifest(tmp_path / "bad.yaml", data))
    assert message in str(exc.value)


def test_floor_texture_folder(tmp_path):
    (tmp_path / "floors").mkdir()
    Image.new("RGB", (8, 8), (200, 10, 10)).save(tmp_path / "floors" / "red.png")
    m = load_manifest(scenes_manifest(tmp_path, floor={"textures": "floors"}))
    tex = plan_scene_jobs(m)[0].spec["scenes"][0]["floor_texture"]
    assert tex["kind"] == "image" and tex["image"].endswith("red.png")


# ---------------------------------------------------------------------------------------
# Pictures and the full smoke build
# ---------------------------------------------------------------------------------------


def test_overlay_picture(scenes_out):
    from nerfpose.viz.bop import AXIS_COLOURS, COLOURS

    for sdir in scene_dirs(scenes_out):
        img = np.asarray(Image.open(sdir / "overlay.png").convert("RGB"))
        assert img.shape[1] >= 384
        im = jload(sdir / "nerfpose_scene.json")["overlay"]["im_id"]
        infos = jload(sdir / "scene_gt_info.json")
        assert sum(e["px_count_visib"] > 0 for e in infos[str(im)]) == max(sum(e["px_count_visib"] > 0 for e in v) for v in infos.values())
        for k, e in enumerate(infos[str(im)]):  # each visible object's contour/box colour, and the axes, are drawn
            if e["px_count_visib"] > 0:
                assert (img == COLOURS[k]).all(-1).sum() > 20
        for c in AXIS_COLOURS:
            assert (img == c).all(-1).sum() > 5


def test_smoke_build_has_bop_scenes(smoke_build):
    cam = jload(smoke_build / "camera.json")
    assert cam["width"] == 48 and cam["depth_scale"] == 0.1
    index = jload(smoke_build / "dataset.json")
    shards = [s for s in index["shards"] if s["kind"] == "drop_scene" and s["job_id"].startswith("scenes/train_pbr/")]
    assert [s["outputs"] for s in shards] == [["train_pbr/000000", "train_pbr/000001"]]
    paths = {f["path"] for f in index["files"]}
    assert "camera.json" in paths and "train_pbr/000001/scene_gt_info.json" in paths
    split = bop.read_split(str(smoke_build))
    assert sorted(split) == [0, 1]
    for scene in split.values():
        assert len(scene.gt) == 3 and all(g.obj_id in (1, 2) for gts in scene.gt.values() for g in gts)
