"""bpy helpers shared by the Blender jobs: reset, Cycles settings, meshes, materials, cameras.

Everything here runs inside a Blender (bpy module) process. Pure maths lives in
``nerfpose.geometry``; this module only translates it into Blender data.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import bpy
import mathutils
import numpy as np

GPU_BACKENDS = ("OPTIX", "CUDA", "HIP", "ONEAPI", "METAL")


class DeviceError(RuntimeError):
    """The requested render device is not available."""


def set_exact(owner, name: str, value, what: str) -> None:
    """``owner.name = value``, refusing Blender's silent clamp to the property's hard range.

    A clamped sample count or lens would render something other than what the job spec and
    the index record (nerfpose/spec/blender_limits.py refuses such manifests first).
    Floats compare at float32 precision, how Blender stores them.
    """
    setattr(owner, name, value)
    got = getattr(owner, name)
    same = math.isclose(got, value, rel_tol=1e-6, abs_tol=1e-12) if isinstance(value, float) else got == value
    if not same:
        prop = owner.bl_rna.properties[name]
        raise ValueError(f"{what}: {value!r} is outside Blender's range for {type(owner).__name__}.{name} "
                         f"({prop.hard_min:g}..{prop.hard_max:g}); Blender would render {got!r}")


def reset_scene() -> bpy.types.Scene:
    """Start from an empty factory scene (no default cube, light or camera)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    world = bpy.data.worlds.new("world")
    world.color = (0.0, 0.0, 0.0)
    scene.world = world
    return scene


def select_device(scene: bpy.types.Scene, device: str, gpu_index: int | None = None) -> str:
    """Configure the Cycles device; returns a description such as ``"CPU"`` or ``"CUDA: NVIDIA H100"``.

    ``auto`` tries the GPU backends in order and falls back to the CPU; an explicit GPU
    backend that finds no device raises DeviceError before anything renders. ``gpu_index``
    pins a worker to one GPU (Blender may ignore CUDA_VISIBLE_DEVICES).
    """
    cycles = scene.cycles
    if device == "cpu":
        cycles.device = "CPU"
        return "CPU"
    prefs = bpy.context.preferences.addons["cycles"].preferences
    backends = GPU_BACKENDS if device == "auto" else (device.upper(),)
    for backend in backends:
        try:
            prefs.compute_device_type = backend
        except TypeError:
            continue  # backend not compiled into this build
        prefs.get_devices()
        gpus = [d for d in prefs.devices if d.type == backend]
        if not gpus:
            continue
        for i, d in enumerate(gpus):
            d.use = gpu_index is None or i == gpu_index % len(gpus)
        for d in prefs.devices:
            if d.type == "CPU":
                d.use = False
        cycles.device = "GPU"
        used = [d.name for d in gpus if d.use]
        return f"{backend}: {', '.join(used)}"
    if device != "auto":
        raise DeviceError(f"render.device: {device!r} requested but Cycles found no {device.upper()} device on this machine")
    cycles.device = "CPU"
    return "CPU (auto: no GPU found)"


def configure_cycles(scene: bpy.types.Scene, render: dict, width: int, height: int, seed: int) -> None:
    """Apply a render-settings dict (see nerfpose.spec.manifest.RenderSpec) to the scene."""
    c = scene.cycles
    set_exact(c, "samples", int(render["samples"]), "render.samples")
    c.use_adaptive_sampling = render["adaptive_threshold"] > 0
    if render["adaptive_threshold"] > 0:
        set_exact(c, "adaptive_threshold", float(render["adaptive_threshold"]), "render.adaptive_threshold")
        set_exact(c, "adaptive_min_samples", int(render["adaptive_min_samples"]), "render.adaptive_min_samples")
    c.use_denoising = bool(render["denoise"])
    if render["denoise"]:
        c.denoiser = render["denoiser"].upper()
        c.denoising_input_passes = render["denoise_passes"].upper()
        c.denoising_prefilter = render["denoise_prefilter"].upper()
    lp = render["light_paths"]
    for prop, key in (("max_bounces", "max"), ("diffuse_bounces", "diffuse"), ("glossy_bounces", "glossy"),
                      ("transmission_bounces", "transmission"), ("transparent_max_bounces", "transparent"),
                      ("volume_bounces", "volume")):
        set_exact(c, prop, int(lp[key]), f"render.light_paths.{key}")
    c.caustics_reflective = lp["caustics"]
    c.caustics_refractive = lp["caustics"]
    set_exact(c, "filter_width", float(render["filter_width"]), "render.filter_width")
    set_exact(c, "sample_clamp_direct", float(render["clamp_direct"]), "render.clamp_direct")
    set_exact(c, "sample_clamp_indirect", float(render["clamp_indirect"]), "render.clamp_indirect")
    # Path guiding (CPU only; Cycles ignores it on GPUs) learns where light comes from: it
    # pays off on glass, whose caustic paths plain path tracing finds by chance.
    c.use_guiding = bool(render.get("path_guiding", False))
    c.use_deterministic_guiding = True
    c.use_light_tree = bool(render.get("light_tree", True))
    c.use_auto_tile = True
    set_exact(c, "tile_size", int(render["tile_size"]), "render.tile_size")
    c.seed = int(seed)
    c.use_animated_seed = False
    r = scene.render
    r.threads_mode = "FIXED" if render["threads"] else "AUTO"
    if render["threads"]:
        set_exact(r, "threads", int(render["threads"]), "render.threads")
    set_exact(r, "resolution_x", int(width), "resolution[0]")
    set_exact(r, "resolution_y", int(height), "resolution[1]")
    r.resolution_percentage = 100
    r.film_transparent = False
    r.use_persistent_data = bool(render["persistent_data"])  # keyframed views: sync once, not per frame
    # No date/time/render-time metadata in the files: same spec, same bytes.
    for prop in r.bl_rna.properties:
        if prop.identifier.startswith("use_stamp") and prop.type == "BOOLEAN" and not prop.is_readonly:
            setattr(r, prop.identifier, False)
    scene.view_settings.view_transform = "Standard"  # plain sRGB, what NeRF readers assume
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0


def keyframe_exposure(scene: bpy.types.Scene, stops: list[float]) -> None:
    """Film exposure (stops, the ``Standard`` view's exposure) keyed per frame 0..N-1.

    Only integer frames render, and a key's value holds exactly at its own frame whatever
    the interpolation, so view i gets ``stops[i]``.
    """
    for frame, value in enumerate(stops):
        scene.view_settings.exposure = float(value)
        scene.view_settings.keyframe_insert("exposure", frame=frame)


def configure_geometry_pass(scene: bpy.types.Scene) -> None:
    """One sample at the pixel centre, no bounces: the settings of every masks/depth pass."""
    c = scene.cycles
    c.samples = 1
    c.use_adaptive_sampling = False
    c.use_denoising = False
    c.filter_width = 0.01  # the one sample lands within 0.005 px of the pixel centre
    c.max_bounces = 0


def set_png_output(scene: bpy.types.Scene, filepath: str) -> None:
    s = scene.render.image_settings
    s.media_type = "IMAGE"
    s.file_format = "PNG"
    s.color_mode = "RGB"
    s.color_depth = "8"
    s.compression = 15
    scene.render.filepath = filepath


def set_multilayer_exr_output(scene: bpy.types.Scene, filepath: str) -> None:
    s = scene.render.image_settings
    s.media_type = "MULTI_LAYER_IMAGE"
    s.file_format = "OPEN_EXR_MULTILAYER"
    s.color_depth = "32"  # full float: depth must not be rounded to half precision
    s.exr_codec = "ZIP"
    scene.render.filepath = filepath


def mesh_object(name: str, vertices: np.ndarray, faces: np.ndarray, sharp_edges: np.ndarray | None = None) -> bpy.types.Object:
    """A mesh object from (N, 3) vertices in metres and (F, 3) triangles, smooth-shaded except
    along ``sharp_edges`` ((E, 2) vertex pairs), linked to the scene."""
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(np.asarray(vertices, dtype=np.float64).tolist(), [], np.asarray(faces, dtype=np.int64).tolist())
    mesh.validate()
    mesh.update()
    mesh.shade_smooth()
    if sharp_edges is not None and len(sharp_edges):
        wanted = {tuple(sorted(map(int, e))) for e in sharp_edges}
        ev = np.zeros(len(mesh.edges) * 2, dtype=np.int64)
        mesh.edges.foreach_get("vertices", ev)
        flags = [tuple(sorted(p)) in wanted for p in ev.reshape(-1, 2).tolist()]
        attr = mesh.attributes.get("sharp_edge") or mesh.attributes.new("sharp_edge", "BOOLEAN", "EDGE")
        attr.data.foreach_set("value", flags)
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def principled_material(name: str, inputs: dict) -> bpy.types.Material:
    """A Principled BSDF material with the given ``{input name: value}``."""
    mat = bpy.data.materials.new(name)
    bsdf = mat.node_tree.nodes.get("Principled BSDF")
    for key, value in inputs.items():
        bsdf.inputs[key].default_value = value
    return mat


def emission_material(name: str, color=(1.0, 1.0, 1.0, 1.0)) -> bpy.types.Material:
    """Flat emission: the cheapest override for a geometry-only (mask and depth) pass."""
    mat = bpy.data.materials.new(name)
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    out = nodes.new("ShaderNodeOutputMaterial")
    em = nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = color
    links.new(em.outputs["Emission"], out.inputs["Surface"])
    return mat


def point_light(name: str, location, energy_w: float, radius_m: float, color=(1.0, 1.0, 1.0)) -> bpy.types.Object:
    data = bpy.data.lights.new(name, type="POINT")
    data.energy = float(energy_w)
    data.shadow_soft_size = float(radius_m)
    data.color = tuple(color)
    obj = bpy.data.objects.new(name, data)
    obj.location = tuple(float(v) for v in location)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def keyframed_camera(scene: bpy.types.Scene, K: np.ndarray, width: int, height: int,
                     poses_world_cam_gl: list[np.ndarray], clip: tuple[float, float]) -> bpy.types.Object:
    """One camera keyed to a pose per frame (frames 0..N-1): the views render as one animation.

    Only a centred principal point and square pixels are supported (what the rig uses);
    anything else raises rather than rendering with silently wrong intrinsics.
    """
    if abs(K[0, 2] - width / 2) > 1e-9 or abs(K[1, 2] - height / 2) > 1e-9 or abs(K[0, 0] - K[1, 1]) > 1e-9:
        raise ValueError(f"camera: expected square pixels and a centred principal point, got K={K.tolist()}")
    data = bpy.data.cameras.new("camera")
    data.sensor_fit = "HORIZONTAL"
    data.sensor_width = 36.0
    # fx [px] = lens / sensor_width * width
    set_exact(data, "lens", float(K[0, 0]) * data.sensor_width / width, "fov_deg (camera lens)")
    data.clip_start, data.clip_end = clip
    cam = bpy.data.objects.new("camera", data)
    scene.collection.objects.link(cam)
    scene.camera = cam
    cam.rotation_mode = "QUATERNION"
    for frame, T in enumerate(poses_world_cam_gl):
        M = mathutils.Matrix(np.asarray(T).tolist())
        cam.location = M.to_translation()
        cam.rotation_quaternion = M.to_quaternion()
        cam.keyframe_insert("location", frame=frame)
        cam.keyframe_insert("rotation_quaternion", frame=frame)
    scene.frame_start, scene.frame_end = 0, len(poses_world_cam_gl) - 1
    return cam


class RenderTimer:
    """Sums the time Cycles spends per frame (render_pre -> render_post handlers)."""

    def __init__(self, on_frame=None):
        self.frame_seconds: list[float] = []
        self._start = None
        self._on_frame = on_frame

    def __enter__(self):
        bpy.app.handlers.render_pre.append(self._pre)
        bpy.app.handlers.render_post.append(self._post)
        return self

    def __exit__(self, *exc):
        bpy.app.handlers.render_pre.remove(self._pre)
        bpy.app.handlers.render_post.remove(self._post)

    def _pre(self, *args):
        self._start = time.perf_counter()

    def _post(self, *args):
        self.frame_seconds.append(time.perf_counter() - self._start)
        if self._on_frame:
            self._on_frame(len(self.frame_seconds))


def render_animation(scene: bpy.types.Scene, on_frame=None) -> list[float]:
    """Render frames frame_start..frame_end to the configured output; per-frame seconds."""
    with RenderTimer(on_frame) as timer:
        bpy.ops.render.render(animation=True)
    return timer.frame_seconds


def sharp_edges_by_angle(vertices: np.ndarray, faces: np.ndarray, angle_deg: float = 30.0) -> np.ndarray:
    """Vertex pairs of edges whose adjacent faces meet at more than ``angle_deg``."""
    import trimesh

    tm = trimesh.Trimesh(vertices, faces, process=False)
    sharp = tm.face_adjacency_angles > math.radians(angle_deg)
    return tm.face_adjacency_edges[sharp]


def job_main(run, module: str, argv: list[str] | None, exit_codes: dict[type, int] | None = None) -> int:
    """Entry point shared by the jobs: ``python -m blender_jobs.<module> SPEC.json``.

    Known failures print one ``error:`` line and exit with their code (device errors 3);
    anything else is a bug and keeps its traceback in the job log.
    """
    import sys

    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print(f"usage: python -m blender_jobs.{module} SPEC.json", file=sys.stderr)
        return 2
    codes = {DeviceError: 3, **(exit_codes or {})}
    try:
        run(Path(argv[0]))
    except tuple(codes) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return next(code for kind, code in codes.items() if isinstance(exc, kind))
    return 0
