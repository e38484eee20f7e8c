"""Planner of the physics-dropped scenes, and the pure sampling helpers their job uses.

One job renders a group of ``scenes.scenes_per_job`` scenes in one Blender process
(``blender_jobs/drop_scene.py``). Everything that does not depend on the simulation is
drawn here, from a seed per scene keyed by the root seed and the scene id (never by the
grouping or list order): the scene's object subset, the floor texture and the four lights.
A scene's spec holds only its own objects (model, drawn material, mass), so changing one
object's shader changes the specs (and hashes) of exactly the scenes that contain it.

What depends on the drop (initial placement, retries, cameras aimed at where the objects
came to rest) is drawn inside the job from the same per-scene seed, with the helpers below
(pure numpy, metres, world frame Z up, OpenCV cameras).
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import asdict

import numpy as np

from .. import __version__
from ..assets import ObjectAsset
from ..formats.bop import DEPTH_SCALE
from ..geometry import intrinsics_from_fov, look_at, make_pose
from ..spec.blender_limits import MIN_MASS_KG
from ..spec.manifest import Manifest, ObjectSpec, texture_images
from ..spec.scenes import ScenesSpec, scene_sections
from .jobs import PROCEDURAL_TEXTURES, Job, model_relpath, spec_hash
from ..spec.resolve import draw_material, load_object_asset, object_name
from ..spec.seeding import cycles_seed, derive_seed, rng_for

def scene_output(split: str, scene_id: int) -> str:
    return f"{split}/{scene_id:06d}"


def scene_seed(root_seed: int, split: str, scene_id: int) -> int:
    """The seed every random choice of one scene derives from: keyed by the split's name and the
    scene id (never by grouping), so two splits never share a seed."""
    return derive_seed(root_seed, "scene", split, f"{scene_id:06d}")


def first_section(manifest: Manifest) -> ScenesSpec:
    return scene_sections(manifest.scenes)[0][1]


def section_objects(manifest: Manifest, section: ScenesSpec) -> list[ObjectSpec]:
    """The objects a section draws from, in manifest order (``objects``, default all)."""
    if section.objects is None:
        return list(manifest.objects)
    wanted = set(section.objects)
    return [o for o in manifest.objects if o.id in wanted]


def size_groups(section: ScenesSpec, pool: list[ObjectSpec], diameters: dict[int, float] | None) -> list[list[ObjectSpec]]:
    """The section's objects split into size groups (see ``ScenesSpec``), each in manifest order."""
    if section.size_groups == "none" or len(pool) < 2:
        return [pool]
    if isinstance(section.size_groups, list):
        return [[o for o in pool if o.id in set(g)] for g in section.size_groups]
    if diameters is None:
        raise ValueError("size_groups: auto needs the objects' diameters")
    groups: list[list[ObjectSpec]] = []
    smallest = 0.0
    for o in sorted(pool, key=lambda o: (diameters[o.id], o.id)):
        if not groups or diameters[o.id] > section.size_ratio * smallest:
            groups.append([])
            smallest = diameters[o.id]
        groups[-1].append(o)
    order = {o.id: i for i, o in enumerate(pool)}
    return [sorted(g, key=lambda o: order[o.id]) for g in groups]


def draw_scene_objects(manifest: Manifest, scene_id: int, section: ScenesSpec | None = None,
                       diameters: dict[int, float] | None = None) -> list[ObjectSpec]:
    """The scene's distinct objects, a count within ``objects_per_scene`` (capped at the number
    it can draw from), in manifest order.

    Without size groups, drawn from the object list's length only (not from shaders or
    meshes), so editing one object never changes which objects the other scenes hold. With
    size groups, one object is drawn uniformly and the others from its group.
    """
    section = section or first_section(manifest)
    pool = section_objects(manifest, section)
    groups = size_groups(section, pool, diameters)
    rng = rng_for(scene_seed(manifest.seed, section.split, scene_id), "objects")
    if len(groups) > 1:
        anchor = pool[int(rng.integers(len(pool)))]
        pool = next(g for g in groups if anchor in g)
    lo, hi = (min(v, len(pool)) for v in section.objects_per_scene)
    n = int(rng.integers(lo, hi + 1))
    picked = sorted(int(i) for i in rng.choice(len(pool), size=n, replace=False))
    return [pool[i] for i in picked]


def _floor_texture(manifest: Manifest, section: ScenesSpec, rng: np.random.Generator) -> dict:
    """A procedural texture (kind, scale, two contrasting colours) or an image of the floor folder."""
    kind = PROCEDURAL_TEXTURES[int(rng.integers(len(PROCEDURAL_TEXTURES)))]
    h = float(rng.uniform(0, 1))
    c1 = colorsys.hsv_to_rgb(h, float(rng.uniform(0.2, 0.7)), float(rng.uniform(0.5, 0.85)))
    c2 = colorsys.hsv_to_rgb((h + float(rng.uniform(0.3, 0.7))) % 1.0, float(rng.uniform(0.2, 0.7)), float(rng.uniform(0.08, 0.35)))
    # scale: pattern repeats per floor width; 4..12 keeps the pattern visible at 0.3-0.6 m.
    tex = {"kind": kind, "scale": round(float(rng.uniform(4.0, 12.0)), 6),
           "color1": [round(c, 6) for c in c1], "color2": [round(c, 6) for c in c2]}
    folder = section.floor.textures
    if folder != "procedural":
        images = texture_images(manifest.resolve(folder))
        tex = {**tex, "kind": "image", "scale": 1.0, "image": str(images[int(rng.integers(len(images)))].resolve())}
    return tex


def _scene_lights(section: ScenesSpec, rng: np.random.Generator) -> list[dict]:
    """Four point lights, one per quadrant around the drop centre, within the manifest ranges."""
    spec = section.lights
    lights = []
    for q in range(4):
        az = math.radians(90.0 * q + float(rng.uniform(10.0, 80.0)))
        d = float(rng.uniform(*spec.distance_m))
        z = float(rng.uniform(*spec.height_m))
        rgb = colorsys.hsv_to_rgb(float(rng.uniform(0, 1)), float(rng.uniform(*spec.saturation)), 1.0)
        lights.append({"location": [round(d * math.cos(az), 6), round(d * math.sin(az), 6), round(z, 6)],
                       "energy_w": round(float(rng.uniform(*spec.energy_w)), 6), "radius_m": spec.soft_radius_m,
                       "color": [round(c, 6) for c in rgb]})
    return lights


def _mass_kg(asset: ObjectAsset, density: float) -> float:
    """Mass from the mesh's volume (the convex hull's when the mesh is not closed), in kg.

    At least Blender's rigid-body minimum (1 g, spec/blender_limits.py): a lighter body
    simulates as 1 g, and the scene records the mass that was simulated.
    """
    mesh = asset.mesh
    volume = float(mesh.volume) if mesh.is_watertight and mesh.volume > 0 else float(mesh.convex_hull.volume)
    return max(round(volume * density, 9), MIN_MASS_KG)


def scene_spec(manifest: Manifest, section: ScenesSpec, scene_id: int, assets: dict[int, ObjectAsset],
               diameters: dict[int, float] | None = None) -> dict:
    """Everything one scene needs that does not depend on the simulation."""
    seed = scene_seed(manifest.seed, section.split, scene_id)
    density = section.physics.density_kg_m3
    if diameters is None:
        diameters = {o.id: assets[o.id].diameter() for o in section_objects(manifest, section)}
    objects = [{"id": o.id, "name": object_name(o), "model": model_relpath(o.id), "material": draw_material(manifest, o),
                "mass_kg": _mass_kg(assets[o.id], density)} for o in draw_scene_objects(manifest, scene_id, section, diameters)]
    return {"scene_id": scene_id, "output": scene_output(section.split, scene_id), "seed": seed, "cycles_seed": cycles_seed(seed),
            "objects": objects, "floor_texture": _floor_texture(manifest, section, rng_for(seed, "floor")),
            "lights": _scene_lights(section, rng_for(seed, "lights"))}


def plan_scene_jobs(manifest: Manifest, assets: dict[int, ObjectAsset] | None = None) -> list[Job]:
    """One ``drop_scene`` job per group of ``scenes_per_job`` consecutive scenes of each split
    (none without a scenes section); job ids ``scenes/<split>/group_<g:06d>``."""
    sections = scene_sections(manifest.scenes)
    if not sections:
        return []
    if assets is None:
        assets = {o.id: load_object_asset(manifest, o) for o in manifest.objects}
    jobs = []
    for path, sc in sections:
        width, height = sc.resolution
        K = intrinsics_from_fov(width, height, sc.fov_deg)
        render = asdict(manifest.render)
        if sc.samples is not None:
            render["samples"] = sc.samples
        pool = section_objects(manifest, sc)
        diameters = {o.id: assets[o.id].diameter() for o in pool}
        groups = size_groups(sc, pool, diameters)
        if min(len(g) for g in groups) < sc.physics.min_objects:
            raise ValueError(f"{path}.size_groups: a group of {min(len(g) for g in groups)} object(s) is smaller than "
                             f"{path}.physics.min_objects ({sc.physics.min_objects}); groups: {[[o.id for o in g] for g in groups]}")
        shell = {**asdict(sc.camera), "radius_m": sc.camera.radius_range_m()}
        for g, start in enumerate(range(0, sc.count, sc.scenes_per_job)):
            job_id = f"scenes/{sc.split}/group_{g:06d}"
            scenes = [scene_spec(manifest, sc, s, assets, diameters) for s in range(start, min(start + sc.scenes_per_job, sc.count))]
            spec = {
                "kind": "drop_scene",
                "job_id": job_id,
                "split": sc.split,
                "outputs": [s["output"] for s in scenes],
                "nerfpose_version": __version__,
                "seed": derive_seed(manifest.seed, job_id),
                "camera": {"width": width, "height": height, "K": K.tolist(), "fov_x_deg": sc.fov_deg, "depth_scale": DEPTH_SCALE},
                "views_per_scene": sc.views_per_scene,
                "shell": shell,
                "size_groups": [[o.id for o in grp] for grp in groups],
                "exposure": asdict(sc.exposure),
                "floor": {"size_m": sc.floor.size_m, "tilt_deg": sc.floor.tilt_deg},
                "physics": asdict(sc.physics),
                "render": render,
                "rgb_format": sc.rgb_format,  # None: by split name (formats.bop.rgb_format_for_split)
                "scenes": scenes,
            }
            jobs.append(Job(job_id, "drop_scene", tuple(spec["outputs"]), spec, spec_hash(spec), len(scenes) * sc.views_per_scene))
    return jobs


def scene_spec_hashes(job: Job) -> dict[int, str]:
    """scene id -> hash of that scene's own spec (what changes when one of its objects changes)."""
    return {s["scene_id"]: spec_hash(s) for s in job.spec["scenes"]}


# --------------------------------------------------------------------------------------
# Pure helpers used inside the job
# --------------------------------------------------------------------------------------


def floor_pose(tilt_deg: float) -> np.ndarray:
    """``T_world_floor``: the floor frame (its top surface is z = 0) tilted about world X."""
    a = math.radians(tilt_deg)
    R = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(a), -math.sin(a)], [0.0, math.sin(a), math.cos(a)]])
    return make_pose(R, np.zeros(3))


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly distributed 3x3 rotation (unit quaternion from three uniforms, Shoemake)."""
    u1, u2, u3 = rng.uniform(0.0, 1.0, 3)
    a, b = math.sqrt(1 - u1), math.sqrt(u1)
    x, y, z, w = a * math.sin(2 * math.pi * u2), a * math.cos(2 * math.pi * u2), b * math.sin(2 * math.pi * u3), b * math.cos(2 * math.pi * u3)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def yaw_rotation(angle_rad: float) -> np.ndarray:
    """3x3 rotation about +Z."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def bounding_sphere(vertices: np.ndarray) -> tuple[np.ndarray, float]:
    """(centre, radius) in the object frame: the box centre and the farthest vertex from it (metres)."""
    v = np.asarray(vertices, dtype=np.float64)
    c = 0.5 * (v.min(axis=0) + v.max(axis=0))
    return c, float(np.linalg.norm(v - c, axis=1).max())


def sample_drop_poses(spheres: list[tuple[np.ndarray, float]], physics: dict, T_world_floor: np.ndarray,
                      rng: np.random.Generator, tries: int = 200) -> list[np.ndarray]:
    """Collision-free random start poses ``T_world_obj`` above the floor.

    Each object's bounding sphere (centre in the object frame, radius) is placed with its
    lowest point ``drop_height_m`` above the floor, its centre within ``spawn_radius_m`` of
    the floor centre (in the floor frame) and at least ``spawn_gap_m`` from every sphere
    placed before; when no spot is free after ``tries`` draws, the object is stacked above
    the highest sphere so far. Orientations are uniform, or (``orientation: upright``) a
    uniform turn about the floor normal with the model's +Z along it.
    """
    placed: list[tuple[np.ndarray, float]] = []
    poses = []
    gap = physics["spawn_gap_m"]
    for c_obj, r in spheres:
        R = random_rotation(rng) if physics["orientation"] == "random" else yaw_rotation(float(rng.uniform(0, 2 * math.pi)))
        for _ in range(tries):
            rho = physics["spawn_radius_m"] * math.sqrt(float(rng.uniform(0, 1)))
            phi = float(rng.uniform(0, 2 * math.pi))
            p = np.array([rho * math.cos(phi), rho * math.sin(phi), r + float(rng.uniform(*physics["drop_height_m"]))])
            if all(np.linalg.norm(p - q) >= r + rq + gap for q, rq in placed):
                break
        else:
            top = max(q[2] + rq for q, rq in placed)
            p = np.array([p[0], p[1], top + gap + r])
        placed.append((p, r))
        T_floor_obj = make_pose(R, p - R @ np.asarray(c_obj))
        poses.append(T_world_floor @ T_floor_obj)
    return poses


def max_motion(T_a: np.ndarray, T_b: np.ndarray, points: np.ndarray) -> float:
    """Largest distance any of ``points`` (object frame) moves between poses T_a and T_b (metres)."""
    pts = np.asarray(points, dtype=np.float64)
    pa = pts @ T_a[:3, :3].T + T_a[:3, 3]
    pb = pts @ T_b[:3, :3].T + T_b[:3, 3]
    return float(np.linalg.norm(pb - pa, axis=1).max())


def inplane_rotation(angle_deg: float) -> np.ndarray:
    """4x4 roll about an OpenCV camera's optical axis (applied on the camera side)."""
    a = math.radians(angle_deg)
    return make_pose(np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]]), np.zeros(3))


def sample_view(poi: np.ndarray, shell: dict, rng: np.random.Generator) -> np.ndarray:
    """A camera-to-world pose (OpenCV) on the shell around ``poi``, aimed at it, with a random roll."""
    r = float(rng.uniform(*shell["radius_m"]))
    el = math.radians(float(rng.uniform(*shell["elevation_deg"])))
    az = float(rng.uniform(0, 2 * math.pi))
    eye = np.asarray(poi, dtype=np.float64) + r * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    roll = float(rng.uniform(-shell["inplane_deg"], shell["inplane_deg"])) if shell["inplane_deg"] > 0 else 0.0
    return look_at(eye, poi) @ inplane_rotation(roll)


def too_close(eye: np.ndarray, points_world: np.ndarray, T_world_floor: np.ndarray, min_distance: float) -> bool:
    """True when the camera centre is nearer than ``min_distance`` to any point or to the floor plane
    (or below it)."""
    if len(points_world) and float(np.linalg.norm(points_world - eye, axis=1).min()) < min_distance:
        return True
    n, o = T_world_floor[:3, 2], T_world_floor[:3, 3]
    return float((eye - o) @ n) < min_distance


def in_image(K: np.ndarray, T_world_cam: np.ndarray, points_world: np.ndarray, width: int, height: int) -> np.ndarray:
    """Boolean per point: in front of the camera and projecting inside the image (our pixel convention)."""
    T_cam_world = np.linalg.inv(T_world_cam)
    p = points_world @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * p[:, 0] / z + K[0, 2]
        v = K[1, 1] * p[:, 1] / z + K[1, 2]
    return (z > 1e-6) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
