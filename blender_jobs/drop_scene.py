"""Scene job: objects dropped by physics onto a textured floor, written as BOP scenes.

Run as ``python -m blender_jobs.drop_scene SPEC.json`` (one process per group of scenes;
the spec comes from ``nerfpose.farm.plan_scenes``). For each scene of the group:

1. **Drop** (``_physics.drop``): collision-free random start poses, a Bullet rigid-body run
   with a settle test; objects that leave the floor or never rest are removed and logged.
2. **Scene**: the floor box with its drawn texture, four point lights, the kept objects with
   the materials they drew once (the same as in their captures), and cameras on a shell
   around the objects' point of interest; a view is rejected when anything is nearer than
   the minimum distance or no object is visible (a ray from the camera reaches one of its
   vertices first). Cameras that cannot be placed make the scene redraw its drop.
3. **Beauty** render: all views keyed on one camera, one animation render.
4. **Ground truth** from geometry: one more animation render with one sample, an emission
   override and a ~zero pixel filter, on a canvas 3x the image (the image is its centre,
   the same pixel rays), with one view layer holding everything (front-most object index
   -> ``mask_visib``; planar Z -> depth) and one view layer per object holding only that
   object (its full silhouette, truncated part included, whatever stands in front of it or
   how its glass looks -> ``mask``, ``px_count_all``, ``bbox_obj``).
5. **Write** with ``nerfpose.formats.bop`` (pure numpy), plus ``nerfpose_scene.json`` (what
   was dropped and why, the settle record) and ``overlay.png``; then the marker.

Timings go to ``timings.json`` in the first output folder (the runner moves it to logs/),
so the scene folders are the same bytes for the same spec.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.distance import pdist

import bpy  # noqa: E402  (after numpy: bpy's numpy must be the venv's)
import mathutils

from blender_jobs import _bpy_scene as bs
from blender_jobs._physics import Body, DropResult, drop
from blender_jobs._room import wall_material
from nerfpose.farm.exposure import choose_exposure
from nerfpose.formats import bop
from nerfpose.formats.images import png_to_jpeg, read_exr_channels, strip_png_metadata
from nerfpose.geometry import cv_to_gl
from nerfpose.farm.plan_scenes import floor_pose, in_image, sample_view, too_close
from nerfpose.spec.seeding import rng_for
from nerfpose.spec.shaders import principled_inputs

MARKER = "_complete.json"
GT_CANVAS = 3  # the ground-truth canvas is 3x the image, as the BOP toolkit's calc_gt_info renders
FLOOR_COLLECTION = "floor"
CLIP_NEAR_M, MIN_CLIP_FAR_M = 1e-3, 50.0  # Cycles' Z pass holds 1e10 where a ray meets no surface
VISIBILITY_SAMPLES = 48  # vertices per object ray-tested when checking that a view sees something


def log(msg: str) -> None:
    print(f"[drop_scene] {msg}", flush=True)


class SceneFailed(RuntimeError):
    """A scene could not be made within the manifest's redraw budget."""


def load_model(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Vertices (metres), faces, convex-hull vertices and diameter (metres; the largest distance
    between two vertices, as BOP's models_info) of a BOP model PLY (mm on disk)."""
    try:
        tm = trimesh.load(path, process=False, force="mesh")
    except Exception as exc:  # trimesh raises many types on malformed files
        raise ValueError(f"{path}: cannot read the object model ({type(exc).__name__}: {exc})") from exc
    v = np.asarray(tm.vertices, dtype=np.float64) / 1000.0
    f = np.asarray(tm.faces, dtype=np.int64)
    hull = np.asarray(trimesh.Trimesh(v, f, process=False).convex_hull.vertices, dtype=np.float64)
    return v, f, hull, float(pdist(hull).max()) if len(hull) > 1 else 0.0


# --------------------------------------------------------------------------------------
# Scene building
# --------------------------------------------------------------------------------------


def _floor_visual(size: float, T_world_floor: np.ndarray, texture: dict) -> bpy.types.Object:
    """The floor's top face (z = 0 in the floor frame) with UVs 0..1 across it, textured."""
    h = size / 2.0
    mesh = bpy.data.meshes.new("floor")
    mesh.from_pydata([(-h, -h, 0.0), (h, -h, 0.0), (h, h, 0.0), (-h, h, 0.0)], [], [(0, 1, 2, 3)])
    uv = mesh.uv_layers.new(name="UVMap")
    for loop, vidx in zip(mesh.polygons[0].loop_indices, (0, 1, 2, 3)):
        uv.data[loop].uv = ((0, 0), (1, 0), (1, 1), (0, 1))[vidx]
    obj = bpy.data.objects.new("floor", mesh)
    # Its own collection, so the per-object ground-truth layers can leave it out.
    coll = bpy.data.collections.new(FLOOR_COLLECTION)
    bpy.context.scene.collection.children.link(coll)
    coll.objects.link(obj)
    obj.matrix_world = mathutils.Matrix(T_world_floor.tolist())
    obj.data.materials.append(wall_material("floor", texture))
    return obj


def build_render_scene(spec: dict, scene_spec: dict, models: dict, kept: list[int], poses: list[np.ndarray],
                       run_cfg: dict) -> tuple[bpy.types.Scene, list[bpy.types.Object], str]:
    """A fresh scene with floor, lights and the kept objects (each in its own collection)."""
    scene = bs.reset_scene()
    render = dict(spec["render"])
    if run_cfg.get("threads"):
        render["threads"] = run_cfg["threads"]
    cam = spec["camera"]
    device = bs.select_device(scene, render["device"], run_cfg.get("gpu_index"))
    bs.configure_cycles(scene, render, cam["width"], cam["height"], scene_spec["cycles_seed"])
    T_world_floor = floor_pose(spec["floor"]["tilt_deg"])
    _floor_visual(spec["floor"]["size_m"], T_world_floor, scene_spec["floor_texture"])
    for i, light in enumerate(scene_spec["lights"]):
        lo = bs.point_light(f"light{i}", light["location"], light["energy_w"], light["radius_m"], light["color"])
        lo.visible_camera = False  # a light is no surface: it must not show up in images or depth
    objs = []
    for k, (i, T) in enumerate(zip(kept, poses)):
        o = scene_spec["objects"][i]
        v, f = models[o["id"]][:2]
        coll = bpy.data.collections.new(f"instance_{k:03d}")
        scene.collection.children.link(coll)
        obj = bs.mesh_object(f"obj_{k:03d}_{o['name']}", v, f, bs.sharp_edges_by_angle(v, f))
        scene.collection.objects.unlink(obj)
        coll.objects.link(obj)
        obj.pass_index = k + 1  # instance k -> index k + 1; the floor keeps 0
        obj.rotation_mode = "QUATERNION"
        obj.matrix_world = mathutils.Matrix(np.asarray(T).tolist())
        obj.data.materials.append(bs.principled_material(obj.name, principled_inputs(o["material"])))
        objs.append(obj)
    bpy.context.view_layer.update()
    return scene, objs, device


def _visible(scene, depsgraph, eye: np.ndarray, obj, points: np.ndarray) -> bool:
    """True when a ray from ``eye`` to one of ``points`` (world) hits ``obj`` first."""
    for p in points:
        d = p - eye
        dist = float(np.linalg.norm(d))
        hit, _, _, _, hit_obj, _ = scene.ray_cast(depsgraph, mathutils.Vector(eye.tolist()), mathutils.Vector((d / dist).tolist()),
                                                  distance=dist + 1e-4)
        if hit and hit_obj is not None and hit_obj.name == obj.name:
            return True
    return False


def sample_cameras(spec: dict, scene_spec: dict, scene, objs, models: dict, kept: list[int],
                   attempt: int) -> tuple[list[np.ndarray], int, list[dict]] | None:
    """``views_per_scene`` accepted camera poses (OpenCV camera-to-world), the rejection count and
    per view how it was framed.

    Two framings (``scenes.camera``): ``radius_m`` aims every view at the objects' mean box
    centre from a distance in metres; ``box_px`` aims view i at object i mod n (so each kept
    object gets views) from the distance at which that object's diameter spans the drawn
    number of pixels (``f * diameter / px``), so a 16 mm nut and a 20 cm glass both fill
    about that much of the image. Either way a view is rejected when the camera is too close
    to anything (or inside an object's bounding sphere) or sees no object (``box_px``: not
    its target).
    """
    shell, cam = spec["shell"], spec["camera"]
    K = np.array(cam["K"])
    T_world_floor = floor_pose(spec["floor"]["tilt_deg"])
    worlds = [np.array(o.matrix_world) for o in objs]
    verts = [models[scene_spec["objects"][i]["id"]][0] @ T[:3, :3].T + T[:3, 3] for i, T in zip(kept, worlds)]
    centres = [0.5 * (v.min(axis=0) + v.max(axis=0)) for v in verts]
    spheres = [(c, float(np.linalg.norm(v - c, axis=1).max())) for c, v in zip(centres, verts)]
    diameters = [models[scene_spec["objects"][i]["id"]][3] for i in kept]
    poi = np.mean(centres, axis=0)
    everything = np.vstack(verts + [np.array([lt["location"] for lt in scene_spec["lights"]])])
    samples = [v[np.linspace(0, len(v) - 1, min(len(v), VISIBILITY_SAMPLES)).astype(int)] for v in verts]
    depsgraph = bpy.context.evaluated_depsgraph_get()
    rng = rng_for(scene_spec["seed"], "cameras", attempt)
    box_px = shell.get("box_px")
    views, framing, rejected = [], [], 0
    for v in range(spec["views_per_scene"]):
        target = v % len(objs)
        for _ in range(shell["max_tries"]):
            if box_px:
                px = float(rng.uniform(*box_px))
                distance = K[0, 0] * diameters[target] / px
                T = sample_view(centres[target], {**shell, "radius_m": [distance, distance]}, rng)
                frame = {"target_gt_id": target, "box_px": round(px, 6), "distance_m": round(distance, 9)}
            else:
                T = sample_view(poi, shell, rng)
                frame = {"target_gt_id": None, "distance_m": round(float(np.linalg.norm(T[:3, 3] - poi)), 9)}
            eye = T[:3, 3]
            ok = not too_close(eye, everything, T_world_floor, shell["min_distance_m"])
            ok = ok and not any(np.linalg.norm(eye - c) < r for c, r in spheres)
            candidates = [(objs[target], samples[target])] if box_px else list(zip(objs, samples))
            ok = ok and any(_visible(scene, depsgraph, eye, o, s[in_image(K, T, s, cam["width"], cam["height"])])
                            for o, s in candidates)
            if ok:
                views.append(T)
                framing.append(frame)
                break
            rejected += 1
        else:
            return None
    return views, rejected, framing


# --------------------------------------------------------------------------------------
# Renders
# --------------------------------------------------------------------------------------


def meter_exposure(scene, spec: dict, tmp: Path, n: int) -> dict:
    """Film exposure per view (``scenes.exposure``), keyed on the scene before the beauty render.

    ``metered``: the views render once more at ``exposure.samples`` samples (denoised like the
    beauty pass) into linear EXRs, and ``nerfpose.farm.exposure.choose_exposure`` picks each
    view's stops from its pixels; ``fixed``: every view gets ``fixed_stops``. Returns the
    record ``nerfpose_scene.json`` keeps (per image: stops and what the metering predicted).
    """
    ex = spec.get("exposure") or {"mode": "fixed", "fixed_stops": 0.0}
    if ex["mode"] == "fixed":
        views = [{"im_id": i, "stops": float(ex["fixed_stops"])} for i in range(n)]
    else:
        c, r = scene.cycles, scene.render
        saved = (c.samples, c.use_adaptive_sampling, r.resolution_percentage)
        # Same cameras at a fraction of the pixels: the metering needs the image's brightness
        # distribution, not its detail.
        c.samples, c.use_adaptive_sampling, r.resolution_percentage = int(ex["samples"]), False, int(ex["resolution_percent"])
        bs.set_multilayer_exr_output(scene, str(tmp / "######"))
        bs.render_animation(scene)
        c.samples, c.use_adaptive_sampling, r.resolution_percentage = saved
        views = []
        for i in range(n):
            ch = read_exr_channels(tmp / f"{i:06d}.exr")
            key = next(k for k in ch if k.endswith("Combined.R"))[:-1]
            linear = np.stack([ch[key + c] for c in "RGB"], axis=-1)
            views.append({"im_id": i, **choose_exposure(linear, ex["target_mean"], ex["max_saturated"], tuple(ex["stops_range"]),
                                                                 ex["min_mean"])})
        shutil.rmtree(tmp)
    bs.keyframe_exposure(scene, [v["stops"] for v in views])
    return {**ex, "views": views}


def render_beauty(scene, folder: Path, n: int, rgb_format: str = "png") -> list[float]:
    """Renders PNGs; for ``rgb_format`` jpg re-encodes them (quality 95, 4:4:4) and removes the PNGs."""
    bs.set_png_output(scene, str(folder / "rgb" / "######"))
    seconds = bs.render_animation(scene)
    for i in range(n):
        png = folder / "rgb" / f"{i:06d}.png"
        if rgb_format == "jpg":
            png_to_jpeg(png, png.with_suffix(".jpg"))
        else:
            strip_png_metadata(png)
    return seconds


def render_ground_truth(scene, objs, cam_obj, tmp: Path) -> list[float]:
    """The geometry pass on the 3x canvas (see the module docstring); one EXR per view in ``tmp``."""
    bs.configure_geometry_pass(scene)
    r = scene.render
    r.resolution_x *= GT_CANVAS
    r.resolution_y *= GT_CANVAS
    # Same focal length in pixels and a centred principal point: the middle third of the
    # canvas has exactly the image's pixel rays.
    cam_obj.data.sensor_width *= GT_CANVAS
    override = bs.emission_material("geometry_override")
    layers = [scene.view_layers[0]]
    layers[0].name = "all"
    for k in range(len(objs)):
        layers.append(scene.view_layers.new(f"obj_{k:03d}"))
    for li, layer in enumerate(layers):
        layer.use_pass_z = True
        layer.use_pass_object_index = True
        layer.material_override = override
        if li > 0:  # object li - 1 alone: nothing in front of it, no floor
            for k in range(len(objs)):
                layer.layer_collection.children[f"instance_{k:03d}"].exclude = k != li - 1
            layer.layer_collection.children[FLOOR_COLLECTION].exclude = True
    bs.set_multilayer_exr_output(scene, str(tmp / "######"))
    return bs.render_animation(scene)


def clip_far_m(views: list[np.ndarray], floor_size_m: float, T_world_obj: list[np.ndarray], radii_m: list[float]) -> float:
    """A far clip beyond every surface of the scene from every camera: 50 m, or twice the
    farthest camera-to-scene distance for scenes that large (a 20 m object framed by box_px
    must not vanish behind the clip, nor a wide floor be cut off)."""
    reach = max([floor_size_m / np.sqrt(2.0)] + [float(np.linalg.norm(T[:3, 3])) + r for T, r in zip(T_world_obj, radii_m)])
    farthest = max(float(np.linalg.norm(T[:3, 3])) for T in views) + reach
    return max(MIN_CLIP_FAR_M, 2.0 * farthest)


def read_ground_truth(tmp: Path, n_views: int, n_objs: int, width: int, height: int, clip_far: float) -> list[dict]:
    """Per view: planar depth (m) and front-most index of the image, and full silhouettes on the canvas."""
    out = []
    for i in range(n_views):
        ch = read_exr_channels(tmp / f"{i:06d}.exr")
        ox, oy = width * (GT_CANVAS - 1) // 2, height * (GT_CANVAS - 1) // 2
        crop = (slice(oy, oy + height), slice(ox, ox + width))
        depth = ch["all.Depth.Z"][crop].astype(np.float64)
        depth[~(depth <= clip_far)] = np.inf  # no surface (background): not a depth to fit a scale to
        index = np.rint(ch["all.Object Index.X"][crop]).astype(np.int64)
        sils = [np.rint(ch[f"obj_{k:03d}.Object Index.X"]).astype(np.int64) == k + 1 for k in range(n_objs)]
        out.append({"depth": depth, "index": index, "silhouettes": sils, "offset": (ox, oy)})
    return out


# --------------------------------------------------------------------------------------
# One scene
# --------------------------------------------------------------------------------------


def make_scene(spec: dict, scene_spec: dict, models: dict, folder: Path, run_cfg: dict, out_root: Path) -> dict:
    """Drop, render and write one scene into ``folder``; returns its timings (seconds)."""
    t0 = time.perf_counter()
    physics, cam = spec["physics"], spec["camera"]
    T_world_floor = floor_pose(spec["floor"]["tilt_deg"])
    bodies = [Body(name=f"{o['name']}#{o['id']}", vertices=models[o["id"]][0], faces=models[o["id"]][1],
                   hull=models[o["id"]][2], mass_kg=o["mass_kg"]) for o in scene_spec["objects"]]
    t_physics, attempt, result, views = 0.0, 0, None, None
    while attempt <= physics["max_redraws"]:
        result = drop(bodies, physics, T_world_floor, spec["floor"]["size_m"], scene_spec["seed"], log=log, first_attempt=attempt)
        if result is None:
            raise SceneFailed(f"scene {scene_spec['scene_id']}: fewer than scenes.physics.min_objects = {physics['min_objects']} "
                              f"objects came to rest in {physics['max_redraws'] + 1} drops")
        t_physics += result.sim_seconds
        scene, objs, device = build_render_scene(spec, scene_spec, models, result.kept, result.T_world_obj, run_cfg)
        sampled = sample_cameras(spec, scene_spec, scene, objs, models, result.kept, result.attempt)
        if sampled is not None:
            views, rejected, framing = sampled
            break
        log(f"scene {scene_spec['scene_id']}: no camera found for a view in {spec['shell']['max_tries']} tries "
            f"(scenes.camera): redrawing")
        attempt = result.attempt + 1
    if views is None:
        raise SceneFailed(f"scene {scene_spec['scene_id']}: could not place {spec['views_per_scene']} cameras "
                          f"(scenes.camera) in {physics['max_redraws'] + 1} drops")
    # The poses Blender renders (float32 inside), read back so the files state exactly those.
    T_world_obj = [np.array(o.matrix_world, dtype=np.float64) for o in objs]
    K = np.array(cam["K"])
    radii = [float(np.linalg.norm(models[scene_spec["objects"][i]["id"]][0], axis=1).max()) for i in result.kept]
    clip_far = clip_far_m(views, spec["floor"]["size_m"], T_world_obj, radii)
    cam_obj = bs.keyframed_camera(scene, K, cam["width"], cam["height"], [cv_to_gl(T) for T in views], (CLIP_NEAR_M, clip_far))
    t_setup = (time.perf_counter() - t0) - t_physics
    n = len(views)
    t_meter = time.perf_counter()
    exposure = meter_exposure(scene, spec, folder.parent / f"_meter_{folder.name}", n)
    t_meter = time.perf_counter() - t_meter
    split = Path(scene_spec["output"]).parts[0]
    beauty = render_beauty(scene, folder, n, bop.rgb_format_for_split(split, spec.get("rgb_format")))
    t1 = time.perf_counter()
    tmp = folder.parent / f"_geometry_{folder.name}"
    render_ground_truth(scene, objs, cam_obj, tmp)
    gts = read_ground_truth(tmp, n, len(objs), cam["width"], cam["height"], clip_far)
    shutil.rmtree(tmp)
    t_gt = time.perf_counter() - t1
    t2 = time.perf_counter()
    obj_ids = [scene_spec["objects"][i]["id"] for i in result.kept]
    view_gts = [bop.ViewGroundTruth(T_world_cam=T, T_world_obj=T_world_obj, depth_m=g["depth"], visib_index=g["index"],
                                    silhouettes=g["silhouettes"], offset=g["offset"]) for T, g in zip(views, gts)]
    docs = bop.write_scene(folder, K, obj_ids, view_gts, cam["depth_scale"])
    # The overlay shows the view that sees the most objects (the first such view).
    infos = docs["scene_gt_info.json"]
    overlay_view = max(range(n), key=lambda i: (sum(e["px_count_visib"] > 0 for e in infos[str(i)]), -i))
    write_scene_record(spec, scene_spec, folder, result, T_world_obj, views, rejected, T_world_floor, device, overlay_view,
                       framing, exposure)
    write_overlay(folder, scene_spec["scene_id"], overlay_view, out_root)
    t_write = time.perf_counter() - t2
    return {"scene_id": scene_spec["scene_id"], "views": n, "objects": len(objs),
            "dropped": sum(d["attempt"] == result.attempt for d in result.dropped), "attempts": result.attempt + 1,
            "setup_s": t_setup, "physics_s": t_physics, "meter_s": t_meter, "render_s": sum(beauty), "gt_s": t_gt, "write_s": t_write,
            "wall_s": time.perf_counter() - t0, "sim_runs": result.runs, "device": device}


def _pose(T: np.ndarray) -> list[list[float]]:
    return [[float(round(v, 12)) + 0.0 for v in row] for row in np.asarray(T, dtype=np.float64)]


def write_scene_record(spec: dict, scene_spec: dict, folder: Path, result: DropResult, T_world_obj, views, rejected: int,
                       T_world_floor: np.ndarray, device: str, overlay_view: int, framing: list[dict], exposure: dict) -> None:
    """``nerfpose_scene.json``: our extras beside the BOP files (BOP tools ignore the file)."""
    from nerfpose.farm.jobs import spec_hash

    sim = result.sim
    kept = []
    for k, i in enumerate(result.kept):
        o = scene_spec["objects"][i]
        kept.append({"gt_id": k, "obj_id": o["id"], "name": o["name"], "material": o["material"], "mass_kg": o["mass_kg"],
                     "T_world_obj": _pose(T_world_obj[k]), "T_world_obj_window_start": _pose(sim.T_window_start[k]),
                     "motion_last_window_mm": round(sim.motion_m[k] * 1000.0, 6)})
    removed = [{"obj_id": scene_spec["objects"][d["index"]]["id"], "name": scene_spec["objects"][d["index"]]["name"],
                "reason": d["reason"], "detail": d["detail"], "attempt": d["attempt"]} for d in result.dropped]
    # "dropped": the planned objects missing from this scene, and why; earlier, redrawn drops apart.
    dropped = [d for d in removed if d["attempt"] == result.attempt]
    redrawn = [d for d in removed if d["attempt"] != result.attempt]
    record = {
        "format": "nerfpose.scene", "version": 1, "scene_id": scene_spec["scene_id"], "seed": scene_spec["seed"],
        "scene_spec_hash": spec_hash(scene_spec), "job_id": spec["job_id"],
        "units": "metres; poses 4x4 T_world_obj, OpenCV T_world_cam", "world": "Z up; floor top surface is z = 0 in the floor frame",
        "objects": kept, "dropped": dropped, "removed_in_redrawn_drops": redrawn,
        "physics": {"attempt": result.attempt, "simulations": result.runs, "simulated_s": sim.time_s, "frames": sim.frames,
                    "settle_window_s": spec["physics"]["settle_window_s"], "settle_mm": spec["physics"]["settle_mm"]},
        "floor": {"size_m": spec["floor"]["size_m"], "tilt_deg": spec["floor"]["tilt_deg"], "T_world_floor": _pose(T_world_floor),
                  "texture": scene_spec["floor_texture"]},
        "lights": scene_spec["lights"],
        "cameras": {"T_world_cam": [_pose(T) for T in views], "rejected": rejected, "shell": spec["shell"], "framing": framing},
        "exposure": exposure,
        "overlay": {"file": "overlay.png", "im_id": overlay_view},
        "render": {**spec["render"], "device_used": device}, "versions": {"blender": bpy.app.version_string},
    }
    (folder / "nerfpose_scene.json").write_text(json.dumps(record, indent=1) + "\n")


def write_overlay(folder: Path, scene_id: int, im_id: int, out_root: Path) -> None:
    from nerfpose.viz.bop import overlay_scene

    overlay_scene(folder.parent.parent, folder.parent.name, scene_id, im_id, folder / "overlay.png", models_root=out_root)


# --------------------------------------------------------------------------------------
# The job
# --------------------------------------------------------------------------------------


def run(job_file: Path) -> None:
    t0 = time.perf_counter()
    job = json.loads(Path(job_file).read_text())
    spec, run_cfg = job["spec"], job["run"]
    work, out_root = Path(run_cfg["work_dir"]), Path(run_cfg["out_root"])
    cam = spec["camera"]
    log(f"{spec['job_id']}: {len(spec['scenes'])} scenes x {spec['views_per_scene']} views at {cam['width']}x{cam['height']}, "
        f"{spec['render']['samples']} samples")
    models = {}
    for s in spec["scenes"]:
        for o in s["objects"]:
            if o["id"] not in models:
                models[o["id"]] = load_model(out_root / o["model"])
    per_scene = []
    total, done = len(spec["scenes"]) * spec["views_per_scene"], 0
    for s in spec["scenes"]:
        folder = work / s["output"]
        folder.mkdir(parents=True, exist_ok=True)
        per_scene.append(make_scene(spec, s, models, folder, run_cfg, out_root))
        t = per_scene[-1]
        log(f"scene {s['scene_id']}: {t['objects']} objects ({t['dropped']} dropped), {t['views']} views, "
            f"physics {t['physics_s']:.2f} s, render {t['render_s']:.2f} s, gt {t['gt_s']:.2f} s")
        done += t["views"]
        log(f"view {done}/{total}")  # the runner's progress bar reads these lines
    for s in spec["scenes"]:
        (work / s["output"] / MARKER).write_text(json.dumps({"job_id": spec["job_id"], "spec_hash": job["spec_hash"]}) + "\n")
    timings = {"job_id": spec["job_id"], "wall_s": time.perf_counter() - t0, "scenes": per_scene}
    first = work / spec["outputs"][0]
    (first / "timings.json").write_text(json.dumps(timings, indent=1) + "\n")
    log(f"done in {timings['wall_s']:.1f} s")


def main(argv: list[str] | None = None) -> int:
    return bs.job_main(run, "drop_scene", argv, {SceneFailed: 4})


if __name__ == "__main__":
    sys.exit(main())
