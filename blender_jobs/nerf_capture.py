"""NeRF capture job: one object in a textured cube, cameras on concentric spheres.

Run as ``python -m blender_jobs.nerf_capture SPEC.json`` (one process per job). The spec
file holds ``{"spec": <the hashed job spec from nerfpose.farm.plan>, "run": {"work_dir": ...,
"out_root": ...}}``. The job owns ``work_dir`` and leaves there a complete capture folder
(DESIGN §4) ending with the ``_complete.json`` marker; the runner renames it into place.

Two animation renders: the beauty pass (all views keyed on one camera), then a one-sample
geometry pass with an emission override and a ~zero-width pixel filter, whose object-index
and Z passes give masks and planar depth sampled at pixel centres, whatever the glass looks
like.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

import bpy  # noqa: E402  (after numpy: bpy's numpy must be the venv's)

from blender_jobs import _bpy_scene as bs
from blender_jobs._room import build_room
from nerfpose.formats.images import read_exr_channels, strip_png_metadata, write_depth_exr, write_depth_png_mm, write_mask_png
from nerfpose.formats.nerf_capture import build_transforms, depth_exr_name, frame_names, write_json
from nerfpose.spec.shaders import principled_inputs

OBJECT_PASS_INDEX = 1
MARKER = "_complete.json"


def log(msg: str) -> None:
    print(f"[nerf_capture] {msg}", flush=True)


def load_model_m(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (metres) and faces of a BOP model PLY (millimetres on disk)."""
    try:
        tm = trimesh.load(path, process=False, force="mesh")
    except Exception as exc:  # trimesh raises many types on malformed files
        raise ValueError(f"{path}: cannot read the object model ({type(exc).__name__}: {exc})") from exc
    if len(tm.faces) == 0:
        raise ValueError(f"{path}: the object model has no faces")
    return np.asarray(tm.vertices, dtype=np.float64) / 1000.0, np.asarray(tm.faces, dtype=np.int64)


def build_scene(spec: dict, out_root: Path, threads: int, gpu_index: int | None) -> tuple[bpy.types.Scene, str]:
    scene = bs.reset_scene()
    render = dict(spec["render"])
    if threads:
        render["threads"] = threads
    cam = spec["camera"]
    device = bs.select_device(scene, render["device"], gpu_index)
    bs.configure_cycles(scene, render, cam["width"], cam["height"], spec["cycles_seed"])
    room = spec["room"]
    build_room(room["half_size_m"], room["walls"])
    for i, light in enumerate(spec["lights"]):
        bs.point_light(f"light{i}", light["location"], light["energy_w"], light["radius_m"], light["color"])
    verts, faces = load_model_m(out_root / spec["object"]["model"])
    obj = bs.mesh_object("object", verts, faces, bs.sharp_edges_by_angle(verts, faces))
    obj.pass_index = OBJECT_PASS_INDEX
    obj.data.materials.append(bs.principled_material("object", principled_inputs(spec["material"])))
    K = np.array(cam["K"], dtype=np.float64)
    poses_gl = [np.array(v["T_world_cam_gl"]) for v in spec["views"]]
    clip_end = 4.0 * room["half_size_m"]
    bs.keyframed_camera(scene, K, cam["width"], cam["height"], poses_gl, (1e-3, clip_end))
    return scene, device


def render_beauty(scene, work: Path, n_views: int) -> list[float]:
    bs.set_png_output(scene, str(work / "images" / "####"))
    step = max(1, n_views // 10)
    return bs.render_animation(scene, on_frame=lambda k: (k % step == 0 or k == n_views) and log(f"view {k}/{n_views}"))


def render_geometry(scene, work: Path) -> list[float]:
    """Masks and depth: 1 sample at the pixel centre, no bounces, emission override."""
    bs.configure_geometry_pass(scene)
    layer = scene.view_layers[0]
    layer.use_pass_z = True
    layer.use_pass_object_index = True
    layer.material_override = bs.emission_material("geometry_override")
    bs.set_multilayer_exr_output(scene, str(work / "_geometry" / "####"))
    return bs.render_animation(scene)


def convert_geometry(work: Path, n_views: int) -> None:
    (work / "depth").mkdir(exist_ok=True)
    (work / "masks").mkdir(exist_ok=True)
    for i in range(n_views):
        ch = read_exr_channels(work / "_geometry" / f"{i:04d}.exr")
        depth = next(v for k, v in ch.items() if k.endswith("Depth.Z"))
        index = next(v for k, v in ch.items() if k.endswith("Object Index.X"))
        names = frame_names(i)
        write_depth_exr(work / depth_exr_name(i), depth)  # exact, for our readers
        write_depth_png_mm(work / names["depth_file_path"], depth)  # 1 mm steps, for nerfstudio / instant-ngp
        write_mask_png(work / names["mask_path"], np.rint(index) == OBJECT_PASS_INDEX)
    shutil.rmtree(work / "_geometry")


def write_metadata(spec: dict, spec_hash: str, work: Path, device: str) -> None:
    cam = spec["camera"]
    obj = spec["object"]
    K = np.array(cam["K"], dtype=np.float64)
    poses_cv = [np.array(v["T_world_cam"]) for v in spec["views"]]
    frame_extras = [{k: v[k] for k in ("sphere", "radius_m", "elevation_deg", "azimuth_deg")} for v in spec["views"]]
    extra = {
        "object_id": obj["id"], "object_name": obj["name"], "model": obj["model"],
        "tight_box": obj["tight_box"], "crop_box": obj["crop_box"], "material": spec["material"],
        "radii_m": spec["rig"]["radii_m"],
        "depth": "planar z; nerfpose.depth_exr: metres, float32 EXR channel Y; depth_file_path/depth_path: uint16 PNG, mm (0 = none)",
        "masks": "object silhouette from geometry (255 = object)", "pixel_centre": "i + 0.5",
    }
    files = build_transforms(K, cam["width"], cam["height"], poses_cv, frame_extras, spec["splits"], extra,
                             spec["ngp"]["scale"], spec["ngp"]["aabb_scale"])
    for name, data in files.items():
        write_json(work / name, data)
    capture = {
        "format": "nerfpose.capture", "version": 1,
        "job_id": spec["job_id"], "spec_hash": spec_hash, "seed": spec["seed"], "cycles_seed": spec["cycles_seed"],
        "object": obj, "material": spec["material"],
        "model_file": str(Path("..", "..", obj["model"])),  # relative to this folder
        "camera": {**cam, "pixel_centre": "i + 0.5", "frame": "OpenCV inside nerfpose; OpenGL in transforms"},
        "rig": spec["rig"], "splits": spec["splits"], "room": spec["room"], "lights": spec["lights"],
        "render": {**spec["render"], "device_used": device},
        "versions": {"blender": bpy.app.version_string},
        # Timings vary from run to run, so they live beside the job log, keeping this file reproducible.
        "timings": "../../logs/" + spec["job_id"].replace("/", "__") + ".timings.json",
        "views": len(spec["views"]),
    }
    write_json(work / "capture.json", capture)


def write_pictures(spec: dict, work: Path) -> None:
    from nerfpose.viz.rig import contact_sheet, plot_rig

    n = len(spec["views"])
    contact_sheet([work / frame_names(i)["file_path"] for i in range(n)], work / "contact_sheet.png")
    cam = spec["camera"]
    plot_rig([np.array(v["T_world_cam"]) for v in spec["views"]], [v["sphere"] for v in spec["views"]],
             np.array(cam["K"]), cam["width"], cam["height"], spec["rig"]["radii_m"],
             spec["object"]["tight_box"], work / "camera_rig.png")


def run(job_file: Path) -> None:
    t0 = time.perf_counter()
    job = json.loads(Path(job_file).read_text())
    spec, run_cfg = job["spec"], job["run"]
    work, out_root = Path(run_cfg["work_dir"]) / spec["outputs"][0], Path(run_cfg["out_root"])
    work.mkdir(parents=True, exist_ok=True)
    n = len(spec["views"])
    log(f"{spec['job_id']}: {n} views at {spec['camera']['width']}x{spec['camera']['height']}, {spec['render']['samples']} samples")
    scene, device = build_scene(spec, out_root, run_cfg.get("threads", 0), run_cfg.get("gpu_index"))
    log(f"device: {device}")
    t_setup = time.perf_counter() - t0
    beauty = render_beauty(scene, work, n)
    for i in range(n):
        strip_png_metadata(work / frame_names(i)["file_path"])
    geometry = render_geometry(scene, work)
    t1 = time.perf_counter()
    convert_geometry(work, n)
    write_metadata(spec, job["spec_hash"], work, device)
    write_pictures(spec, work)
    wall = time.perf_counter() - t0
    timings = {
        "views": n, "wall_s": wall, "setup_s": t_setup, "render_s": sum(beauty), "geometry_s": sum(geometry),
        "write_s": time.perf_counter() - t1, "render_s_per_view": sum(beauty) / n,
        "overhead_ratio": wall / sum(beauty), "device": device,
    }
    write_json(work / "timings.json", timings)
    write_json(work / MARKER, {"job_id": spec["job_id"], "spec_hash": job["spec_hash"]})
    log(f"done in {wall:.1f} s ({timings['render_s_per_view']:.3f} s/view rendering, overhead x{timings['overhead_ratio']:.2f})")


def main(argv: list[str] | None = None) -> int:
    return bs.job_main(run, "nerf_capture", argv)


if __name__ == "__main__":
    sys.exit(main())
